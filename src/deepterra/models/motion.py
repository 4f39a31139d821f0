"""Motion models: for a window of wheel commands and the robot's state at its start, the body velocity at every
step of the horizon, the path it integrates to, and a 90 % interval for the end pose — the question a planner asks
before it acts. Three side by side, each a registry entry:

- ``idd``: the ideal differential drive of the commanded wheel speeds (DRIVE's naive model);
- ``drive``: DRIVE's slip-based model (Baril et al., "DRIVE: Data-driven Robot Input Vector Exploration", ICRA
  2024), re-implemented from the paper's description: a first-order-lag-plus-delay powertrain per side, clipped to
  the wheel speeds seen, through the ideal differential drive, minus a body slip per axis from Bayesian linear
  regression (x on vx; y on vx·ω; yaw on vx·ω, vx and ω) fitted on steady-state windows, one per session or terrain;
- ``gbm``: deepterra's: the same powertrain, then gradient-boosted trees for the slip of every axis and step, over
  the powertrain's speeds, the commands, the measured start state and the terrain (a category; a window of a
  terrain it was not told, or never saw, answers as the terrain-free part of the training taught it).

Every model but ``idd`` sets its interval the same way (split-conformal, cross-fitted): the end-pose errors of
out-of-fold predictions on grouped folds of its training side, scaled by the predicted travel, give an ellipsoid
holding 90 % of them. Its coverage on unseen sessions and terrains is measured, not assumed.
"""

from __future__ import annotations

import inspect
import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..errors import DeepterraError
from .registry import register
from .splits import grouped_folds

MOTION_FILE, TREES_FILE = "motion.json", "trees.skops"

#: The end-pose interval's share.
COVERAGE = 0.90
#: Folds of the training side whose out-of-fold errors set the interval.
INTERVAL_FOLDS = 3
#: Scales of the end-pose error [m, rad]: position errors grow with the distance driven, yaw errors with the turn.
POSITION_FLOOR, YAW_FLOOR = 0.10, 0.05


@dataclass
class MotionInputs:
    """What a motion model reads for n windows of T steps, never the truth: the commanded wheel speeds (n, T)
    [rad/s], the measured wheel speeds, yaw rate and forward acceleration at the window's start (n,), the terrain
    of each window where known (None: not told), the step [s] and the robot's wheel radius and track [m]."""

    cmd_left: np.ndarray
    cmd_right: np.ndarray
    wheel_left: np.ndarray
    wheel_right: np.ndarray
    gyro_z: np.ndarray
    accel_x: np.ndarray
    terrain: np.ndarray | None
    dt: float
    wheel_radius: float
    track: float
    groups: np.ndarray | None = field(default=None, repr=False)  # sessions: DRIVE's model is one per group

    def __len__(self) -> int:
        return len(self.cmd_left)

    def take(self, rows) -> MotionInputs:
        rows = np.asarray(rows)
        cut = lambda a: None if a is None else a[rows]  # noqa: E731
        return replace(
            self,
            **{k: cut(getattr(self, k)) for k in ("cmd_left", "cmd_right", "wheel_left", "wheel_right", "gyro_z")},
            accel_x=self.accel_x[rows],
            terrain=cut(self.terrain),
            groups=cut(self.groups),
        )


def idd(left: np.ndarray, right: np.ndarray, radius: float, track: float) -> np.ndarray:
    """Body velocity (…, 3): vx, vy = 0, yaw rate, of the ideal differential drive of wheel speeds [rad/s]."""
    return np.stack([radius * (left + right) / 2, np.zeros_like(left), radius * (right - left) / track], axis=-1)


def integrate(velocity: np.ndarray, dt: float, start: np.ndarray | None = None) -> np.ndarray:
    """The path (n, T + 1, 3) of body velocities (n, T, 3), from ``start`` (n, 3; the origin unless given)."""
    n, steps, _ = velocity.shape
    path = np.zeros((n, steps + 1, 3))
    if start is not None:
        path[:, 0] = start
    if n == 1:  # one window (an answer on the robot): plain floats, a tenth of numpy's per-call cost
        x, y, yaw = path[0, 0].tolist()
        for t, (vx, vy, w) in enumerate(velocity[0].tolist()):
            c, s = math.cos(yaw), math.sin(yaw)
            x, y, yaw = x + dt * (c * vx - s * vy), y + dt * (s * vx + c * vy), yaw + dt * w
            path[0, t + 1] = x, y, yaw
        return path
    for t in range(steps):
        yaw = path[:, t, 2]
        c, s = np.cos(yaw), np.sin(yaw)
        vx, vy, w = velocity[:, t, 0], velocity[:, t, 1], velocity[:, t, 2]
        path[:, t + 1] = path[:, t] + dt * np.stack([c * vx - s * vy, s * vx + c * vy, w], axis=-1)
    return path


def body_velocity(path: np.ndarray, dt: float) -> np.ndarray:
    """The body velocities (n, T - 1, 3) that :func:`integrate` turns back into ``path`` (n, T, 3)."""
    yaw = path[:, :-1, 2]
    d = np.diff(path, axis=1) / dt
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1], d[..., 2]], axis=-1)


def path_errors(pred: np.ndarray, true: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per window, DRIVE's metric: the mean position error [m] and mean |yaw error| [rad] over the horizon."""
    pos = np.hypot(*(pred[:, 1:, :2] - true[:, 1:, :2]).transpose(2, 0, 1)).mean(axis=1)
    yaw = np.abs(np.angle(np.exp(1j * (pred[:, 1:, 2] - true[:, 1:, 2])))).mean(axis=1)
    return pos, yaw


class Powertrain:
    """Wheel speed per side after a command: held for ``delay`` steps, then a first-order lag of time constant
    ``tau`` [s] towards it, clipped to the speeds seen in training; from the measured speed at the window's start."""

    TAUS = np.geomspace(0.02, 2.0, 40)
    DELAYS = np.arange(0, 11)

    def __init__(self, tau=(0.2, 0.2), delay=(0, 0), low=(-np.inf, -np.inf), high=(np.inf, np.inf)):
        self.tau, self.delay, self.low, self.high = list(tau), list(delay), list(low), list(high)

    @staticmethod
    def _run(cmd, start, tau, delay, dt, low, high):
        gain = 1 - math.exp(-dt / tau)
        if len(cmd) == 1:  # one window: plain floats, as integrate
            w, out = min(max(float(start[0]), low), high), []
            for t, c in enumerate(cmd[0].tolist()):
                if t >= delay:
                    w = min(max(w + gain * (c - w), low), high)
                out.append(w)
            return np.array([out])
        out = np.empty_like(cmd)
        w = np.clip(start, low, high)
        for t in range(cmd.shape[1]):
            if t >= delay:
                w = np.clip(w + gain * (cmd[:, t] - w), low, high)
            out[:, t] = w
        return out

    def fit(self, X: MotionInputs, measured: tuple[np.ndarray, np.ndarray]) -> Powertrain:
        """Each side's tau and delay: the least squared error against the measured wheel speeds of every window."""
        for side, (cmd, start, seen) in enumerate(
            ((X.cmd_left, X.wheel_left, measured[0]), (X.cmd_right, X.wheel_right, measured[1]))
        ):
            low, high = float(seen.min()), float(seen.max())
            best = min(
                (float(np.mean((self._run(cmd, start, tau, d, X.dt, low, high) - seen) ** 2)), tau, d)
                for tau in self.TAUS
                for d in self.DELAYS
            )
            self.tau[side], self.delay[side], self.low[side], self.high[side] = float(best[1]), int(best[2]), low, high
        return self

    def wheels(self, X: MotionInputs) -> tuple[np.ndarray, np.ndarray]:
        return tuple(
            self._run(cmd, start, self.tau[i], self.delay[i], X.dt, self.low[i], self.high[i])
            for i, (cmd, start) in enumerate(((X.cmd_left, X.wheel_left), (X.cmd_right, X.wheel_right)))
        )

    def to_dict(self) -> dict:
        return {"tau": self.tau, "delay": self.delay, "low": self.low, "high": self.high}


class MotionModel:
    """The contract: ``fit(X, y)`` with X :class:`MotionInputs` and y the true body velocities (n, T - 1, 3), with
    the measured wheel speeds (n, T) per side as ``wheels`` and the windows' steady-state flags as ``steady`` for the
    models that read them; ``predict(X)`` the body velocities; ``paths(X, start)`` and ``end_interval(X, start)``
    what a planner reads. Saved as plain numbers (model.json) and, for trees, a skops file."""

    regresses = False
    task = "motion"
    calibrator_ = None
    input_shape_ = ()
    intervals = True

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

    # -- the interval ---------------------------------------------------------------------------------------------

    @staticmethod
    def _scales(path: np.ndarray) -> np.ndarray:
        """Per window, the error scale of each end-pose axis: the distance travelled and the turn, with a floor."""
        travel = np.hypot(*np.diff(path[..., :2], axis=1).transpose(2, 0, 1)).sum(axis=1)
        turn = np.abs(np.diff(path[..., 2], axis=1)).sum(axis=1)
        return np.stack([POSITION_FLOOR + travel, POSITION_FLOOR + travel, YAW_FLOOR + turn], axis=1)

    @staticmethod
    def _end_error(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
        """The true end pose in the predicted one's frame (n, 3)."""
        d = true[:, -1, :2] - pred[:, -1, :2]
        c, s = np.cos(pred[:, -1, 2]), np.sin(pred[:, -1, 2])
        yaw = np.angle(np.exp(1j * (true[:, -1, 2] - pred[:, -1, 2])))
        return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], yaw], axis=1)

    def _fit_interval(self, X, y, wheels, steady, groups):
        groups = np.arange(len(X)) if groups is None else np.asarray(groups)
        labels = np.zeros(len(X), dtype=int)
        true = integrate(y, X.dt)
        z = []
        for tr, va in grouped_folds(labels, groups, INTERVAL_FOLDS, 0):
            probe = self.__class__(**self.get_params())
            probe.intervals = False
            probe._fit(X.take(tr), y[tr], _rows(wheels, tr), _rows(steady, tr))
            pred = probe.paths(X.take(va))
            z.append(self._end_error(pred, true[va]) / self._scales(pred))
        z = np.concatenate(z)
        self.interval_cov_ = np.cov(z, rowvar=False) + 1e-9 * np.eye(3)
        d2 = np.einsum("ij,jk,ik->i", z, np.linalg.inv(self.interval_cov_), z)
        level = min(1.0, np.ceil((len(d2) + 1) * COVERAGE) / len(d2))  # split-conformal: the finite-sample quantile
        self.interval_q_ = float(np.quantile(d2, level))

    def end_inside(self, X: MotionInputs, true_path: np.ndarray) -> np.ndarray:
        """Per window, whether the true end pose lies inside the 90 % interval about the predicted one."""
        pred = self.paths(X, true_path[:, 0])
        z = self._end_error(pred, true_path) / self._scales(pred)
        return np.einsum("ij,jk,ik->i", z, np.linalg.inv(self.interval_cov_), z) <= self.interval_q_

    def end_interval(self, pred_path: np.ndarray) -> np.ndarray:
        """Half-widths (n, 3) of the 90 % interval about each predicted end pose: forward, lateral [m], yaw [rad]."""
        return np.sqrt(self.interval_q_ * np.diag(self.interval_cov_)) * self._scales(pred_path)

    def interval_dict(self) -> dict:
        return {"cov": self.interval_cov_.tolist(), "q": self.interval_q_} if self.intervals else {}


def _rows(a, rows):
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


class PowertrainModel(MotionModel):
    """A model on the powertrain's wheel speeds: fitted first, saved in model.json."""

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
            self.interval_cov_, self.interval_q_ = np.asarray(doc["interval"]["cov"]), float(doc["interval"]["q"])
        self._load_state(doc, Path(folder))


#: DRIVE's slip regressors per body axis: the powertrain's IDD speeds they are linear in.
BLR_FEATURES = {0: ("vx",), 1: ("vx_w",), 2: ("vx_w", "vx", "w")}


def _blr_features(v: np.ndarray, axis: int) -> np.ndarray:
    named = {"vx": v[..., 0], "w": v[..., 2], "vx_w": v[..., 0] * v[..., 2]}
    return np.stack([named[k] for k in BLR_FEATURES[axis]], axis=-1)


@register("motion-drive")
class DriveMotion(PowertrainModel):
    """DRIVE's model, re-implemented from the paper (Baril et al., ICRA 2024): powertrain, IDD, minus a body slip
    per axis from Bayesian linear regression (no intercept) on the steady-state windows; one per ``per`` ("group":
    the windows' groups, sessions in DRIVE's protocol; "terrain"; None: one for all). A window of a group or terrain
    the model has none for answers with the pooled one."""

    def __init__(self, per: str | None = "terrain"):
        self.per = per

    def _keys(self, X) -> np.ndarray:
        if self.per == "group" and X.groups is not None:
            return np.asarray(X.groups, dtype=object)
        if self.per == "terrain" and X.terrain is not None:
            return np.asarray(X.terrain, dtype=object)
        return np.full(len(X), "", dtype=object)

    def _fit(self, X, y, wheels, steady):
        from sklearn.linear_model import BayesianRidge

        v, _ = self._powertrain(X, wheels)
        slip = v - y
        keys = self._keys(X)
        steady = np.ones(len(X), bool) if steady is None else np.asarray(steady, bool)
        self.weights_ = {}
        for key in ["", *sorted(set(keys) - {""})]:
            rows = steady & ((keys == key) if key else True)
            if rows.sum() < 2:
                continue
            w = []
            for axis in range(3):
                f = _blr_features(v[rows], axis).reshape(-1, len(BLR_FEATURES[axis]))
                w.append(BayesianRidge(fit_intercept=False).fit(f, slip[rows, :, axis].ravel()).coef_.tolist())
            self.weights_[key] = w
        return self

    def predict(self, X: MotionInputs) -> np.ndarray:
        v, _ = self._powertrain(X, None)
        keys = self._keys(X)
        out = v.copy()
        for key in set(keys):
            rows = keys == key
            w = self.weights_.get(key, self.weights_[""])
            for axis in range(3):
                out[rows, :, axis] -= _blr_features(v[rows], axis) @ np.asarray(w[axis])
        return out

    def _state(self) -> dict:
        return {"weights": self.weights_}

    def _load_state(self, doc: dict, folder: Path) -> None:
        self.weights_ = doc["weights"]


#: A training window's terrain is hidden at this rate, so the trees learn to answer without it.
TERRAIN_DROPOUT = 0.2
#: The trees answer every this many steps of a window (and its last), the steps between linearly interpolated:
#: neighbouring steps say nearly the same, and a third of the rows is a third of an answer's time.
ROW_STRIDE = 3


def knots(steps: int) -> tuple[np.ndarray, np.ndarray]:
    """The steps the trees answer of ``steps``, and the (steps, knots) weights that interpolate the others."""
    at = np.unique(np.r_[np.arange(0, steps, ROW_STRIDE), steps - 1])
    return at, np.stack([np.interp(np.arange(steps), at, np.eye(len(at))[j]) for j in range(len(at))], axis=1)


@register("motion-gbm")
class GBMMotion(PowertrainModel):
    """deepterra's motion model: the powertrain, then the slip of each axis and step by histogram gradient boosting
    over the powertrain's wheel and body speeds, the commands, the time into the window, the measured start state
    (wheel speeds, yaw rate, forward acceleration) and the terrain (one-hot; all zero where not told or never
    seen, as for a share of the training windows). One model for every terrain."""

    def __init__(self, max_iter: int = 200, learning_rate: float = 0.1, max_leaf_nodes: int = 31, terrain: bool = True):
        self.max_iter, self.learning_rate, self.max_leaf_nodes, self.terrain = (
            max_iter,
            learning_rate,
            max_leaf_nodes,
            terrain,
        )

    def _rows(self, X: MotionInputs, v: np.ndarray, wheels, terrain: np.ndarray) -> np.ndarray:
        """Per window and step the trees' features, from the powertrain's body velocity ``v`` and ``wheels``;
        ``terrain`` (n, terrains) one-hot, all zero where unknown."""
        n, steps, _ = v.shape
        left, right = wheels
        per_step = [left[:, :-1], right[:, :-1], v[..., 0], v[..., 2], X.cmd_left[:, :-1], X.cmd_right[:, :-1]]
        per_step.append(np.broadcast_to(np.arange(steps) * X.dt, (n, steps)))
        start = [X.wheel_left, X.wheel_right, X.gyro_z, X.accel_x, *terrain.T]
        cols = [a.reshape(n, steps) for a in per_step] + [np.repeat(a[:, None], steps, axis=1) for a in start]
        return np.stack(cols, axis=-1).astype(np.float32)

    def _one_hot(self, X: MotionInputs) -> np.ndarray:
        known = np.zeros((len(X), len(self.terrains_)))
        if X.terrain is not None:
            for j, t in enumerate(self.terrains_):
                known[:, j] = np.asarray(X.terrain) == t
        return known

    def _fit(self, X, y, wheels, steady):
        from sklearn.ensemble import HistGradientBoostingRegressor

        v, speeds = self._powertrain(X, wheels)
        self.terrains_ = sorted({str(t) for t in X.terrain}) if self.terrain and X.terrain is not None else []
        terrain = self._one_hot(X)
        terrain[np.random.default_rng(0).random(len(X)) < TERRAIN_DROPOUT] = 0
        at, _ = knots(v.shape[1])
        rows = self._rows(X, v, speeds, terrain)[:, at]
        slip = (v - y)[:, at]
        features = rows.reshape(-1, rows.shape[-1])
        self.trees_ = [
            HistGradientBoostingRegressor(
                max_iter=self.max_iter,
                learning_rate=self.learning_rate,
                max_leaf_nodes=self.max_leaf_nodes,
                random_state=0,
            ).fit(features, slip[..., axis].ravel())
            for axis in range(3)
        ]
        return self

    def predict(self, X: MotionInputs) -> np.ndarray:
        v, speeds = self._powertrain(X, None)
        at, weights = knots(v.shape[1])
        rows = self._rows(X, v, speeds, self._one_hot(X))[:, at]
        flat = rows.reshape(-1, rows.shape[-1])
        if getattr(self, "session_", None) is not None:
            slip = self.session_.run(None, {"features": flat})[0].astype(float)
        else:
            slip = np.stack([t.predict(flat) for t in self.trees_], axis=-1)
        return v - np.einsum("tk,nka->nta", weights, slip.reshape(len(v), len(at), 3))

    def compile(self) -> str | None:
        """Answer on the three axes' trees as one ONNX graph (ONNX Runtime, one thread: a window's answer in tens
        of microseconds where scikit-learn takes milliseconds), checked against them on a probe batch; None, or why
        it answers from the trees."""
        n_features = self.trees_[0].n_features_in_
        try:
            session = _trees_session(self.trees_, n_features)
        except Exception as exc:  # an exporter's failure is a reason to answer from the trees, not to stop
            return f"no ONNX graph ({type(exc).__name__}: {str(exc).splitlines()[0][:100] if str(exc) else ''})"
        probe = (5 * np.random.default_rng(0).standard_normal((256, n_features))).astype(np.float32)
        mine = np.stack([t.predict(probe) for t in self.trees_], axis=-1)
        gap = float(np.abs(session.run(None, {"features": probe})[0] - mine).max())
        if not gap <= PARITY:
            return f"its ONNX graph answers a probe batch {gap:.2g} away from the trees (allowed {PARITY:g})"
        self.session_ = session
        return None

    def _state(self) -> dict:
        return {"terrains": self.terrains_}

    def save_files(self, folder: Path) -> None:
        import skops.io as sio

        super().save_files(folder)
        sio.dump(self.trees_, Path(folder) / TREES_FILE)

    def _load_state(self, doc: dict, folder: Path) -> None:
        import skops.io as sio

        from .classical import _TRUSTED

        self.terrains_ = doc["terrains"]
        path = folder / TREES_FILE
        untrusted = set(sio.get_untrusted_types(file=path))
        if untrusted - _TRUSTED:
            raise DeepterraError(f"{path}: refuses to load types {sorted(untrusted - _TRUSTED)}; not a deepterra model")
        self.trees_ = sio.load(path, trusted=sorted(untrusted))


#: The largest difference of a slip [m/s, rad/s] between the trees and their graph taken as the same.
PARITY = 1e-4


def _trees_session(trees, n_features: int):
    """One ONNX Runtime session (one thread) answering the three axes' trees side by side, ``slip`` (n, 3)."""
    import onnxruntime as ort
    from onnx import TensorProto, helper

    from .onnx import ML_OPSET, OPSET
    from .onnx_graphs import trees_graph

    nodes, outs = [], []
    for axis, hgb in enumerate(trees):
        for node in trees_graph(hgb, n_features, classify=False).graph.node:
            if node.op_type == "Cast":  # the features in float64, once for the three
                nodes += [] if axis else [node]
                continue
            node.input[:] = [i if i == "features64" else f"{i}{axis}" for i in node.input]
            node.output[:] = [f"{o}{axis}" for o in node.output]
            nodes.append(node)
        outs.append(f"variable{axis}")
    nodes.append(helper.make_node("Concat", outs, ["slip"], axis=1))
    graph = helper.make_graph(
        nodes,
        "motion_trees",
        [helper.make_tensor_value_info("features", TensorProto.FLOAT, ["n", n_features])],
        [helper.make_tensor_value_info("slip", TensorProto.FLOAT, ["n", 3])],
    )
    model = helper.make_model(
        graph, opset_imports=[helper.make_opsetid("", OPSET), helper.make_opsetid("ai.onnx.ml", ML_OPSET)]
    )
    options = ort.SessionOptions()
    options.intra_op_num_threads = options.inter_op_num_threads = 1
    options.log_severity_level = 3
    return ort.InferenceSession(model.SerializeToString(), options, providers=["CPUExecutionProvider"])
