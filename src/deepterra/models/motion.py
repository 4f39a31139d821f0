"""Motion models: for a window of wheel commands and the robot's state at its start, the body velocity at every
step of the horizon, the path it integrates to, and a 90 % interval for the end pose — the question a planner asks
before it acts. Three side by side, each a registry entry:

- ``idd``: the ideal differential drive of the commanded wheel speeds (DRIVE's naive model);
- ``drive``: DRIVE's slip-based model (Baril et al., "DRIVE: Data-driven Robot Input Vector Exploration", ICRA
  2024), re-implemented from the paper's description: a first-order-lag-plus-delay powertrain per side, clipped to
  the wheel speeds seen, through the ideal differential drive, minus a body slip per axis from Bayesian linear
  regression (x on vx; y on vx·ω; yaw on vx·ω, vx and ω) fitted on steady-state windows, one per session or terrain;
- ``gbm`` (:mod:`.motion_trees`): deepterra's: the same powertrain, then gradient-boosted trees for the slip of
  every axis and step, over the powertrain's speeds, the commands, the measured start state and the terrain.

Every model but ``idd`` sets its interval the same way (split-conformal, cross-fitted): the end-pose errors of
out-of-fold predictions on grouped folds of its training side, in the predicted end pose's frame (forward, lateral,
yaw), give a box about the predicted end pose: each axis's half-width its error spread for the window (a least-squares
fit of the errors' size on the predicted travel and turn) times one factor, the conformal quantile of the largest of
the three scaled errors, so that the box holds 90 % of the end poses; the yaw's half-width is never wider than pi. A
model that reads the terrain sizes the factor per terrain, shrunk toward the pooled one by the terrain's out-of-fold
windows (Mondrian conformal prediction: the coverage holds on each terrain, not only on their mix), and pooled on a
terrain it never saw. Beside it, for comparison, the constant-width box of the same coverage (each axis's 90 %
quantile of the same errors, :attr:`interval_axis_q_`, times the one factor that makes the box hold 90 %:
:attr:`interval_constant_`). Its coverage on unseen sessions and terrains is measured, not assumed.
"""

from __future__ import annotations

import inspect
import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..errors import DeepterraError
from .kinematics import MotionInputs, Powertrain, end_errors, idd, integrate
from .registry import register
from .splits import grouped_folds

MOTION_FILE = "motion.json"

#: The end-pose interval's share.
COVERAGE = 0.90
#: Folds of the training side whose out-of-fold errors set the interval.
INTERVAL_FOLDS = 3
#: The smallest error spread of each end-pose axis [m, m, rad]: no interval narrower than this times its factor.
SPREAD_FLOOR = np.array([0.02, 0.02, 0.01])
#: A terrain's factor is shrunk toward the pooled one as if the pooled one were this many windows of it; a terrain with
#: fewer out-of-fold windows than :data:`TERRAIN_INTERVAL_MIN` keeps the pooled factor.
TERRAIN_SHRINK, TERRAIN_INTERVAL_MIN = 50, 20


class MotionModel:
    """The contract: ``fit(X, y)`` with X :class:`MotionInputs` and y the true body velocities (n, T - 1, 3), with
    the measured wheel speeds (n, T) per side as ``wheels`` and the windows' steady-state flags as ``steady`` for the
    models that read them; ``predict(X)`` the body velocities; ``paths(X, start)`` and ``end_interval(path)`` (of
    the predicted path) what a planner reads. Saved as plain numbers (model.json) and, for trees, a skops file."""

    regresses = False
    task = "motion"
    calibrator_ = None
    input_shape_ = ()
    intervals = True
    interval_q_terrain_: dict = {}
    #: The steps a command waits before the wheels answer it; none for the ideal drive.
    dead_steps = 0

    def get_params(self, deep: bool = True) -> dict:
        """Its constructor's parameters, as scikit-learn's estimators give them (what model.json records); the
        module imports no scikit-learn, so a command line that only lists the studies stays light."""
        if type(self).__init__ is object.__init__:
            return {}
        named = inspect.signature(type(self).__init__).parameters.values()
        return {p.name: getattr(self, p.name) for p in named if p.name != "self" and p.kind is not p.VAR_KEYWORD}

    def __repr__(self) -> str:
        return f"{type(self).__name__}({', '.join(f'{k}={v!r}' for k, v in self.get_params().items())})"

    def fit(self, X: MotionInputs, y: np.ndarray, wheels=None, steady=None, groups=None):
        if self.intervals:
            self._fit_interval(X, y, wheels, steady, groups)
        self._fit(X, y, wheels, steady)
        return self

    def paths(self, X: MotionInputs, start: np.ndarray | None = None) -> np.ndarray:
        return integrate(self.predict(X), X.dt, start)

    def answer(self, X: MotionInputs, mix: dict, start=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What a planner reads of ``X``'s windows (their own terrain ignored) on the terrains of ``mix`` ({a terrain,
        or None for one not told: its share of each window, a number or one per window}): the answers on each terrain
        mixed by the shares (each window's normalised by their sum), body velocities (n, T - 1, 3) and 90 %
        half-widths (n, 3; NaN without an interval) alike, and the path (n, T, 3) of the mixed velocity from
        ``start`` (n, 3; the origin unless given). The ONNX export answers the same (:mod:`.onnx_motion`)."""
        n = len(X)
        shares = {name: np.broadcast_to(np.asarray(share, float), (n,)) for name, share in mix.items()}
        total = sum(shares.values())
        velocity, half = None, np.zeros((n, 3))
        for name, share in shares.items():
            rows = np.flatnonzero(share > 0)
            if not len(rows):
                continue
            part = X if len(rows) == n else X.take(rows)
            part = replace(part, terrain=None if name is None else np.full(len(rows), name, dtype=object))
            v = self.predict(part)
            if velocity is None:
                velocity = np.zeros((n, *v.shape[1:]))
            w = share[rows] / total[rows]
            velocity[rows] += w[:, None, None] * v
            if self.intervals:
                half[rows] += w[:, None] * self._box(self._velocity_features(v, X.dt), part.terrain)
        if velocity is None:
            raise DeepterraError(f"terrain shares {mix}: expected shares >= 0 with a positive sum for every window")
        half = half if self.intervals else np.full((n, 3), np.nan)
        return velocity, integrate(velocity, X.dt, None if start is None else np.broadcast_to(start, (n, 3))), half

    def onnx_velocity(self, g) -> str:
        """Its body velocity (S or 1, K, T - 1, 3) on each terrain slot of the export's graph ``g``
        (:class:`.onnx_motion.MotionGraph`)."""
        raise NotImplementedError

    # -- the interval ---------------------------------------------------------------------------------------------

    @staticmethod
    def _spread_features(path: np.ndarray) -> np.ndarray:
        """Per window, what its error spread grows with: 1, the predicted distance travelled and absolute turn."""
        travel = np.hypot(*np.diff(path[..., :2], axis=1).transpose(2, 0, 1)).sum(axis=1)
        turn = np.abs(np.diff(path[..., 2], axis=1)).sum(axis=1)
        return np.stack([np.ones(len(path)), travel, turn], axis=1)

    @staticmethod
    def _velocity_features(velocity: np.ndarray, dt: float) -> np.ndarray:
        """:meth:`_spread_features` of the path ``velocity`` (n, T - 1, 3) integrates to, without integrating it."""
        travel = dt * np.hypot(velocity[..., 0], velocity[..., 1]).sum(axis=1)
        return np.stack([np.ones(len(velocity)), travel, dt * np.abs(velocity[..., 2]).sum(axis=1)], axis=1)

    def reads_terrain(self) -> bool:
        """Whether its answer depends on the windows' terrain (then so does its interval)."""
        return False

    def _fit_interval(self, X, y, wheels, steady, groups):
        groups = np.arange(len(X)) if groups is None else np.asarray(groups)
        labels = np.zeros(len(X), dtype=int)
        true = integrate(y, X.dt)
        errors, paths, where = [], [], []
        for tr, va in grouped_folds(labels, groups, INTERVAL_FOLDS, 0):
            probe = self.__class__(**self.get_params())
            probe.intervals = False
            probe._fit(X.take(tr), y[tr], _subset(wheels, tr), _subset(steady, tr))
            pred = probe.paths(X.take(va))
            errors.append(end_errors(pred, true[va]))
            paths.append(self._spread_features(pred))
            where.append(va)
        e, F = np.abs(np.concatenate(errors)), np.concatenate(paths)
        self.interval_spread_ = np.stack([_nonnegative_fit(F, e[:, a]) for a in range(3)], axis=1)  # (3 features, 3)
        score = (e / np.maximum(F @ self.interval_spread_, SPREAD_FLOOR)).max(axis=1)
        self.interval_q_ = _conformal_quantile(score)
        self.interval_axis_q_ = np.array([_conformal_quantile(e[:, a]) for a in range(3)])
        self.interval_constant_ = self.interval_axis_q_ * _conformal_quantile((e / self.interval_axis_q_).max(axis=1))
        self.interval_q_terrain_ = {}
        if self.reads_terrain() and X.terrain is not None:
            terrain = np.asarray(X.terrain, dtype=object)[np.concatenate(where)]
            for t in sorted(set(terrain)):
                n = int((terrain == t).sum())
                if n >= TERRAIN_INTERVAL_MIN:
                    own = _conformal_quantile(score[terrain == t])
                    self.interval_q_terrain_[str(t)] = (n * own + TERRAIN_SHRINK * self.interval_q_) / (
                        n + TERRAIN_SHRINK
                    )

    def _quantiles(self, n: int, terrain) -> np.ndarray:
        """The interval's factor for each of ``n`` windows: their terrain's where it has one, else the pooled."""
        q = np.full(n, self.interval_q_)
        if terrain is not None:
            terrain = np.asarray(terrain, dtype=object)
            for t, qt in self.interval_q_terrain_.items():
                q[terrain == t] = qt
        return q

    def end_inside(self, pred_path: np.ndarray, true_path: np.ndarray, terrain=None) -> np.ndarray:
        """Per window, whether the true end pose lies inside the 90 % box about the predicted path's end (the path
        from the true start, as :meth:`paths` gives it); ``terrain`` the windows' (None: not known)."""
        return (np.abs(end_errors(pred_path, true_path)) <= self.end_interval(pred_path, terrain)).all(axis=1)

    def end_interval(self, pred_path: np.ndarray, terrain=None) -> np.ndarray:
        """Half-widths (n, 3) of the 90 % box about each predicted end pose: forward, lateral [m], yaw [rad] (at most
        pi: every heading)."""
        return self._box(self._spread_features(pred_path), terrain)

    def _box(self, features: np.ndarray, terrain) -> np.ndarray:
        """The 90 % box's half-widths (n, 3) of windows whose :meth:`_spread_features` are ``features``: each axis's
        fitted error spread (with a floor) times the terrain's factor, the yaw's at most pi."""
        spread = np.maximum(features @ self.interval_spread_, SPREAD_FLOOR)
        half = self._quantiles(len(features), terrain)[:, None] * spread
        half[:, 2] = np.minimum(half[:, 2], np.pi)
        return half

    def interval_dict(self) -> dict:
        if not self.intervals:
            return {}
        return {
            "spread": self.interval_spread_.tolist(),
            "q": self.interval_q_,
            "q_terrain": self.interval_q_terrain_,
            "constant": self.interval_constant_.tolist(),
            "axis_quantiles": self.interval_axis_q_.tolist(),
        }

    def load_interval(self, doc: dict, where) -> None:
        """The interval :meth:`interval_dict` saved; one saved before the per-axis box (an ellipsoid) is refused."""
        if "spread" not in doc:
            raise DeepterraError(
                f"{where}: its 90 % interval predates the per-axis box (deepterra 0.1 of 2026-12-21); refit it"
            )
        self.interval_spread_, self.interval_q_ = np.asarray(doc["spread"], float), float(doc["q"])
        self.interval_q_terrain_, self.interval_constant_ = doc.get("q_terrain", {}), np.asarray(doc["constant"], float)
        self.interval_axis_q_ = np.asarray(doc["axis_quantiles"], float)


def _nonnegative_fit(F: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Least squares of ``target`` on the columns of ``F`` with coefficients >= 0 (a spread does not shrink as the
    robot travels or turns more)."""
    from scipy.optimize import nnls

    return nnls(F, target)[0]


def _conformal_quantile(d2: np.ndarray) -> float:
    """Split-conformal: the finite-sample quantile of the out-of-fold distances that holds ``COVERAGE``."""
    return float(np.quantile(d2, min(1.0, np.ceil((len(d2) + 1) * COVERAGE) / len(d2))))


def _subset(a, rows):
    return None if a is None else (tuple(v[rows] for v in a) if isinstance(a, tuple) else a[rows])


@register("motion-idd")
class IDDMotion(MotionModel):
    """The ideal differential drive of the commanded wheel speeds: DRIVE's naive model. Nothing to fit."""

    intervals = False

    def _fit(self, X, y, wheels, steady):
        return self

    def save_files(self, folder: Path) -> None:
        pass

    def load_files(self, folder: Path) -> None:
        pass

    def predict(self, X: MotionInputs) -> np.ndarray:
        return idd(X.cmd_left, X.cmd_right, X.wheel_radius, X.track)[:, :-1]

    def onnx_velocity(self, g) -> str:
        return g.op("Unsqueeze", g.ideal_drive(g.cmd), g.ints(0))


class PowertrainModel(MotionModel):
    """A model on the powertrain's wheel speeds: fitted first, saved in model.json."""

    @property
    def dead_steps(self) -> int:
        """The steps a command waits before the wheels answer it (the powertrain's delay, both sides' mean)."""
        return int(round(float(np.mean(self.powertrain_.delay))))

    def _powertrain(self, X, wheels) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
        """The powertrain (fitted on ``wheels`` when given): the IDD body velocity (n, T - 1, 3) of its wheel speeds,
        and those speeds per side (n, T)."""
        if wheels is not None:
            self.powertrain_ = Powertrain().fit(X, wheels)
        left, right = self.powertrain_.wheels(X)
        return idd(left, right, X.wheel_radius, X.track)[:, :-1], (left, right)

    def save_files(self, folder: Path) -> None:
        doc = {"powertrain": self.powertrain_.to_dict(), "interval": self.interval_dict(), **self._state()}
        (Path(folder) / MOTION_FILE).write_text(json.dumps(doc))

    def load_files(self, folder: Path) -> None:
        doc = json.loads((Path(folder) / MOTION_FILE).read_text())
        self.powertrain_ = Powertrain(**doc["powertrain"])
        if doc["interval"]:
            self.load_interval(doc["interval"], Path(folder))
        self._load_state(doc, Path(folder))


#: DRIVE's slip regressors per body axis: the powertrain's IDD speeds they are linear in.
BLR_FEATURES = {0: ("vx",), 1: ("vx_w",), 2: ("vx_w", "vx", "w")}


def _blr_features(v: np.ndarray, axis: int) -> np.ndarray:
    named = {"vx": v[..., 0], "w": v[..., 2], "vx_w": v[..., 0] * v[..., 2]}
    return np.stack([named[k] for k in BLR_FEATURES[axis]], axis=-1)


def fit_blr(v: np.ndarray, slip: np.ndarray, keys: np.ndarray, steady: np.ndarray | None) -> dict:
    """DRIVE's slip regression: per key ("" pooled over all), per axis, the weights of a Bayesian linear regression
    without intercept of the slip on :data:`BLR_FEATURES` of the powertrain's body velocity ``v``, on the steady
    windows; a key of fewer than two has none."""
    from sklearn.linear_model import BayesianRidge

    steady = np.ones(len(v), bool) if steady is None else np.asarray(steady, bool)
    weights = {}
    for key in ["", *sorted(set(keys) - {""})]:
        rows = steady & ((keys == key) if key else True)
        if rows.sum() < 2:
            continue
        w = []
        for axis in range(3):
            f = _blr_features(v[rows], axis).reshape(-1, len(BLR_FEATURES[axis]))
            w.append(BayesianRidge(fit_intercept=False).fit(f, slip[rows, :, axis].ravel()).coef_.tolist())
        weights[key] = w
    return weights


def blr_slip(v: np.ndarray, keys: np.ndarray, weights: dict) -> np.ndarray:
    """The slip (n, T, 3) ``fit_blr``'s weights answer for ``v``, each window by its key's (the pooled where none)."""
    slip = np.zeros_like(v)
    for key in set(keys):
        rows = keys == key
        w = weights.get(key, weights[""])
        for axis in range(3):
            slip[rows, :, axis] = _blr_features(v[rows], axis) @ np.asarray(w[axis])
    return slip


@register("motion-drive")
class DriveMotion(PowertrainModel):
    """DRIVE's model, re-implemented from the paper (Baril et al., ICRA 2024): powertrain, IDD, minus a body slip
    per axis from Bayesian linear regression (no intercept) on the steady-state windows; one per ``per`` ("group":
    the windows' groups, sessions in DRIVE's protocol; "terrain"; None: one for all). A window of a group or terrain
    the model has none for answers with the pooled one."""

    def __init__(self, per: str | None = "terrain"):
        self.per = per

    def reads_terrain(self) -> bool:
        return self.per is not None

    def _keys(self, X) -> np.ndarray:
        if self.per == "group" and X.groups is not None:
            return np.asarray(X.groups, dtype=object)
        if self.per == "terrain" and X.terrain is not None:
            return np.asarray(X.terrain, dtype=object)
        return np.full(len(X), "", dtype=object)

    def _fit(self, X, y, wheels, steady):
        v, _ = self._powertrain(X, wheels)
        self.weights_ = fit_blr(v, v - y, self._keys(X), steady)
        return self

    def predict(self, X: MotionInputs) -> np.ndarray:
        v, _ = self._powertrain(X, None)
        return v - blr_slip(v, self._keys(X), self.weights_)

    def onnx_velocity(self, g) -> str:
        v = g.ideal_drive(g.powertrain(self.powertrain_))
        slip = g.slip_regression(v, self.weights_, keyed=self.per == "terrain")  # per group: pooled on the robot
        return g.op("Sub", g.op("Unsqueeze", v, g.ints(0)), slip)

    def _state(self) -> dict:
        return {"weights": self.weights_}

    def _load_state(self, doc: dict, folder: Path) -> None:
        self.weights_ = doc["weights"]
