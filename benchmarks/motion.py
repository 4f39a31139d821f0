"""Slip ahead on DRIVE's windows (the shared Warthog sessions): the motion study's protocols, the terrain's worth,
a learning curve and the time a fit and an answer take.

    python benchmarks/bench.py motion [protocols|terrain|curve|corrects|intervals|speed|budget|husky] [--json]

* **protocols**: every model under DRIVE's protocol (each session's first half trains, its second half validates),
  by session (each session of a terrain with another held out) and leaving each terrain out: the median errors,
  pooled and per terrain, their reduction against the naive model (the ideal drive of the commands), and the 90 %
  interval's coverage (``deepterra motion evaluate``'s own table);
* **terrain**: each held-out session of the by-session protocol answered by deepterra's model fitted on every
  other session with the terrain, by the same model fitted on that terrain's other sessions alone, and by it
  pooled without the terrain; DRIVE's model per terrain and pooled beside;
* **curve**: DRIVE's protocol with only the first S seconds of each session's training half: the error against
  seconds of training drive (DRIVE reports convergence within 46 s);
* **corrects**: what deepterra's trees correct, DRIVE's slip regression (per terrain; pooled where the terrain is
  withheld) or the powertrain alone, with and without the terrain, under DRIVE's protocol and by session;
* **intervals**: the 90 % box under each protocol (per terrain, shrunk toward the pooled factor): coverage pooled
  and per terrain, and per axis (forward, lateral, yaw in the predicted end pose's frame) its coverage, median
  half-width and interval score (Winkler's), beside the constant-width box of the same coverage fitted on the same
  out-of-fold errors, and each axis's own constant 90 % interval (which together hold fewer than 90 % of the poses);
* **speed**: a fit on every window, its export, and one window's answer on one thread (the online estimator, from
  the folder, compiled, and from the exported file), median and p99 of 200; 1,000 candidate command windows rolled out in one call (a planner's cycle)
  against 1,000 single answers, and their largest difference.
* **budget**: deepterra's ``gbm`` with fewer trees (a larger learning rate) or fewer rows a window (the trees
  answering every ``row_stride``-th step): the median errors under DRIVE's protocol and by session (pooled over the
  held-out sessions; fitted without the interval) and on another robot (the husky stage's split), and 1,000
  candidates of 40 steps answered in one call on the compiled trees, one thread (median of 10 after 2), beside
  DRIVE's model: what a planner's cycle buys.
* **husky**: another robot's own 20 Hz drive (DRIVE's ``test_husky`` windows, a Clearpath Husky: r 0.165 m, b 0.555
  m; its wheels saturate well below the commands), its first ten minutes to fit, the next ten to score: the naive
  model, deepterra's ``gbm``, DRIVE's model, ``auto`` choosing on the first ten minutes only (blocks of them), and a
  least-squares slip regression as a user would write it (the commands clipped to the wheel speeds seen in training,
  each body axis a linear fit of their ideal drive).
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

STAGES = ("protocols", "terrain", "curve", "corrects", "intervals", "speed", "budget", "husky")
#: A Clearpath Husky's wheel radius and track [m] (the robot of DRIVE's test_husky windows).
HUSKY_RADIUS, HUSKY_TRACK = 0.165, 0.555
HUSKY_FIT_WINDOWS = 300  # ten minutes of 2 s windows
ROLLOUT_CANDIDATES = 1000  # a sampling planner's (MPPI's) candidates a cycle
CURVE_SECONDS = (10, 20, 46, 100, 200, 400)
#: deepterra's gbm at smaller budgets: (iterations, learning rate, row stride); the first is the default.
BUDGETS = ((200, 0.1, 3), (100, 0.2, 3), (200, 0.1, 6), (100, 0.2, 6), (50, 0.3, 6), (100, 0.2, 13))


def _medians(est, sub) -> tuple[float, float]:
    """The median translation and rotation errors of ``est`` on the windows ``sub``."""
    from deepterra.models.kinematics import path_errors
    from deepterra.studies.motion import motion_inputs

    return tuple(float(np.median(e)) for e in path_errors(est.paths(motion_inputs(sub), sub.path[:, 0]), sub.path))


def _errors(pos: float, yaw: float, naive: tuple[float, float]) -> dict:
    return {
        "translation_error_median": pos,
        "rotation_error_median": yaw,
        "translation_reduction": 1 - pos / naive[0],
        "rotation_reduction": 1 - yaw / naive[1],
    }


def _drive():
    from deepterra.data.drive import load_drive_windows
    from deepterra.data.sources import resolve

    return load_drive_windows(resolve("drive"))


def protocols(rows: list):
    from deepterra.studies.motion import PROTOCOLS, MotionStudy

    for protocol in PROTOCOLS:
        doc = MotionStudy(protocol=protocol).run("drive", show_progress=False)
        for r in doc.results:
            rows.append({"stage": "protocols", "protocol": protocol, **r, **doc.timings[r["model"]]})
        print(f"{protocol}: {doc.wall_seconds:.0f} s", file=sys.stderr)


def terrain(rows: list):
    """Each held-out session (by-session protocol) under five fits: with the terrain on every other session, on its
    terrain's other sessions alone, pooled without the terrain; DRIVE's per terrain and pooled."""
    from deepterra.studies.motion import fit_model, make_model, protocol_folds

    w = _drive()
    for session, train, test, _ in protocol_folds(w, "session"):
        sub = w.take(test)
        same = train[w.terrain[train] == sub.terrain[0]]
        variants = {
            "gbm, every session, terrain given": ("gbm", train),
            "gbm, its terrain's sessions only": ("gbm", same),
            "gbm, every session, no terrain": ("gbm_no_terrain", train),
            "drive, per terrain": ("drive", train),
            "drive, pooled": ("drive_pooled", train),
            "idd": ("idd", train),
        }
        errs = {}
        for name, (model, rows_) in variants.items():
            errs[name] = _medians(fit_model(make_model(model), w, rows_), sub)
        for name, (pos, yaw) in errs.items():
            row = {"stage": "terrain", "session": session, "terrain": sub.terrain[0], "n": len(sub), "variant": name}
            rows.append({**row, **_errors(pos, yaw, errs["idd"])})
        print(f"terrain: {session} done", file=sys.stderr)


def curve(rows: list):
    from deepterra.studies.motion import fit_model, make_model, protocol_folds

    w = _drive()
    ((_, train, test, groups),) = protocol_folds(w, "drive")
    sub = w.take(test)
    window_s = w.path.shape[1] * w.dt
    naive = _medians(make_model("idd"), sub)
    for seconds in CURVE_SECONDS:
        keep = train[w.order[train] < seconds / window_s]
        for model in ("drive", "gbm"):
            est = fit_model(make_model(model, "drive"), w, keep, groups[np.isin(train, keep)])
            row = {"stage": "curve", "seconds_per_session": seconds, "training_windows": len(keep), "model": model}
            rows.append({**row, **_errors(*_medians(est, sub), naive)})


def corrects(rows: list):
    """``gbm`` correcting DRIVE's slip regression or the powertrain alone, with the terrain and without, under
    DRIVE's protocol and by session: the median errors pooled and per terrain against ``idd``, and the coverage."""
    from deepterra.models import create
    from deepterra.models.kinematics import path_errors
    from deepterra.studies.motion import error_table, fit_model, make_model, motion_inputs, protocol_folds

    w = _drive()
    variants = {
        f"gbm correcting {base}{'' if terrain else ', no terrain'}": {"corrects": base, "terrain": terrain}
        for base in ("drive", "powertrain")
        for terrain in (True, False)
    }
    for protocol in ("drive", "session"):
        paths = {name: np.zeros_like(w.path) for name in ["idd", *variants]}
        inside = {name: np.zeros(len(w), bool) for name in variants}
        tested = np.zeros(len(w), bool)
        for _, train, test, groups in protocol_folds(w, protocol):
            sub, tested[test] = w.take(test), True
            X = motion_inputs(sub)
            paths["idd"][test] = make_model("idd").paths(X, sub.path[:, 0])
            for name, params in variants.items():
                est = fit_model(create("motion-gbm", task="motion", **params), w, train, groups)
                paths[name][test] = est.paths(X, sub.path[:, 0])
                inside[name][test] = est.end_inside(paths[name][test], sub.path, sub.terrain)
        keep = np.flatnonzero(tested)
        errors = {m: path_errors(p[keep], w.path[keep]) for m, p in paths.items()}
        table = error_table(errors, "idd", w.terrain[keep], {m: v[keep] for m, v in inside.items()})
        rows += [{"stage": "corrects", "protocol": protocol, **r} for r in table]
        print(f"corrects: {protocol} done", file=sys.stderr)


def winkler(errors: np.ndarray, half: np.ndarray, alpha: float = 0.1) -> np.ndarray:
    """The interval score of symmetric intervals (Winkler 1972; Gneiting & Raftery 2007): the width, plus 2 / alpha
    times how far the truth falls outside; lower is better, per window and axis."""
    e = np.abs(errors)
    return 2 * half + (2 / alpha) * np.maximum(e - half, 0)


def intervals(rows: list):
    """Each protocol's folds for ``gbm`` and ``drive``: the 90 % box per terrain (the default), per axis (forward,
    lateral, yaw in the predicted end pose's frame) its coverage, median half-width and interval score, beside the
    constant-width box fitted on the same out-of-fold errors; the joint coverage pooled and per terrain."""
    from deepterra.models.kinematics import end_errors
    from deepterra.studies.motion import fit_model, make_model, motion_inputs, protocol_folds

    w = _drive()
    for protocol in ("drive", "session", "terrain"):
        for model in ("drive", "gbm"):
            errors, halves, constant, axis, terrain, inside = [], [], [], [], [], []
            for _, train, test, groups in protocol_folds(w, protocol):
                sub = w.take(test)
                est = fit_model(make_model(model, protocol), w, train, groups)
                pred = est.paths(motion_inputs(sub), sub.path[:, 0])
                errors.append(end_errors(pred, sub.path))
                halves.append(est.end_interval(pred, sub.terrain))
                constant.append(np.broadcast_to(est.interval_constant_, (len(sub), 3)))
                axis.append(np.broadcast_to(est.interval_axis_q_, (len(sub), 3)))
                inside.append(est.end_inside(pred, sub.path, sub.terrain))
                terrain.append(sub.terrain)
            e, h, c, q = (np.concatenate(v) for v in (errors, halves, constant, axis))
            terrain, inside = np.concatenate(terrain), np.concatenate(inside)
            row = {"stage": "intervals", "protocol": protocol, "model": model, "coverage_90": float(inside.mean())}
            row["coverage_per_terrain"] = {t: float(inside[terrain == t].mean()) for t in sorted(set(terrain))}
            row["constant_coverage_90"] = float((np.abs(e) <= c).all(axis=1).mean())
            row["axis_coverage_90"] = float((np.abs(e) <= q).all(axis=1).mean())
            for a, name_a in enumerate(("forward", "lateral", "yaw")):
                for name, width in (("box", h), ("constant", c), ("axis", q)):
                    row[f"{name}_{name_a}_coverage"] = float((np.abs(e[:, a]) <= width[:, a]).mean())
                    row[f"{name}_{name_a}_half_median"] = float(np.median(width[:, a]))
                    row[f"{name}_{name_a}_winkler"] = float(winkler(e[:, a], width[:, a]).mean())
            row["yaw_half_at_pi_share"] = float((h[:, 2] >= np.pi - 1e-12).mean())
            rows.append(row)
            print(f"intervals: {protocol} {model} done", file=sys.stderr)


def speed(rows: list):
    """A fit on every window, then one window's answer on one thread from the folder and compiled (the node's way),
    the median and p99 of 200 after 20 to warm up, and from its ONNX export (``deepterra export``)."""
    from deepterra.app.models import open_model
    from deepterra.studies.motion import MotionStudy, OnlineMotionEstimator

    w = _drive()
    for model in ("drive", "gbm"):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            MotionStudy().fit("drive", Path(tmp) / model, model, show_progress=False)
            fit_s = time.perf_counter() - t0
            t0 = time.perf_counter()
            open_model(Path(tmp) / model).export(Path(tmp) / f"{model}.onnx")
            export_s = time.perf_counter() - t0
            for source, compile in ((model, False), (model, True), (f"{model}.onnx", False)):
                est = OnlineMotionEstimator(Path(tmp) / source, compile=compile)
                times = []
                for k in range(220):
                    t = time.perf_counter()
                    est.answer_window(w, k % len(w))
                    times.append(time.perf_counter() - t)
                row = {
                    "stage": "speed",
                    "model": model,
                    "runtime": est.runtime,
                    "windows": len(w),
                    "fit_seconds": fit_s,
                    "export_seconds": export_s,
                    "answer_ms_median": 1e3 * float(np.median(times[20:])),
                    "answer_ms_p99": 1e3 * float(np.quantile(times[20:], 0.99)),
                }
                row.update(_rollout_times(est))
                rows.append(row)


def budget(rows: list):
    """deepterra's gbm at each of :data:`BUDGETS`, DRIVE's model beside: median errors under two protocols, and a
    planner's cycle of 1,000 candidates from one state in one call on the compiled trees."""
    from deepterra.models import create
    from deepterra.models.kinematics import path_errors
    from deepterra.studies.common import one_thread
    from deepterra.studies.motion import fit_model, make_model, motion_inputs, protocol_folds

    w, husky = _drive(), husky_windows()
    husky_train, husky_test = (
        husky.take(np.arange(HUSKY_FIT_WINDOWS)),
        husky.take(np.arange(HUSKY_FIT_WINDOWS, len(husky))),
    )
    husky_naive = _medians(make_model("idd"), husky_test)
    variants = [("drive", None)] + [
        (f"gbm {i}/{r}/{s}", dict(max_iter=i, learning_rate=r, row_stride=s)) for i, r, s in BUDGETS
    ]
    for name, params in variants:
        row = {"stage": "budget", "model": name, **(params or {})}
        for protocol in ("drive", "session"):
            errors, naive = [], []
            for _, train, test, groups in protocol_folds(w, protocol):
                est = make_model("drive", protocol) if params is None else create("motion-gbm", task="motion", **params)
                est.intervals = False
                fit_model(est, w, train, groups)
                sub = w.take(test)
                X = motion_inputs(sub)
                errors.append(path_errors(est.paths(X, sub.path[:, 0]), sub.path))
                naive.append(path_errors(make_model("idd").paths(X, sub.path[:, 0]), sub.path))
            pos, yaw = (float(np.median(np.concatenate([e[a] for e in errors]))) for a in (0, 1))
            naive_pos, naive_yaw = (float(np.median(np.concatenate([e[a] for e in naive]))) for a in (0, 1))
            row.update({f"{protocol}_{k}": v for k, v in _errors(pos, yaw, (naive_pos, naive_yaw)).items()})
        fit_husky = make_model("drive") if params is None else create("motion-gbm", task="motion", **params)
        fit_husky.intervals = False
        fit_model(fit_husky, husky_train, np.arange(len(husky_train)))
        row.update({f"husky_{k}": v for k, v in _errors(*_medians(fit_husky, husky_test), husky_naive).items()})
        est = make_model("drive") if params is None else create("motion-gbm", task="motion", **params)
        est.intervals = False
        t = time.perf_counter()
        fit_model(est, w, np.arange(len(w)))
        row["fit_seconds"] = time.perf_counter() - t
        if hasattr(est, "compile"):
            assert est.compile() is None
        rng = np.random.default_rng(0)
        X = motion_inputs(w.take(np.zeros(ROLLOUT_CANDIDATES, int)))  # one state, 1,000 random command sequences
        X.cmd_left[:], X.cmd_right[:] = (rng.uniform(-10, 10, X.cmd_left.shape) for _ in range(2))
        times = []
        with one_thread(est)():
            for _ in range(12):
                t = time.perf_counter()
                est.answer(X, {"sand": 1.0})
                times.append(time.perf_counter() - t)
        row["rollout_ms_median"] = 1e3 * float(np.median(times[2:]))
        rows.append(row)
        print(f"budget: {name} done", file=sys.stderr)


def _rollout_times(est, k: int = ROLLOUT_CANDIDATES) -> dict:
    """A planner's cycle: ``k`` random command sequences of the model's horizon from one state, in one call (median
    of 20 after 3 to warm up), against ``k`` single answers of the same sequences; the largest difference."""
    rng = np.random.default_rng(0)
    left, right = rng.uniform(-10, 10, (k, est.steps)), rng.uniform(-10, 10, (k, est.steps))
    state = dict(wheel_left=2.0, wheel_right=2.5, gyro_z=0.1, accel_x=0.0, terrain="sand")
    times = []
    for _ in range(23):
        t = time.perf_counter()
        batch = est.rollout(left, right, **state)
        times.append(time.perf_counter() - t)
    t = time.perf_counter()
    singles = np.stack(
        [est.answer(left[i], right[i], *list(state.values())[:4], terrain="sand").path for i in range(k)]
    )
    singles_s = time.perf_counter() - t
    return {
        "rollout_candidates": k,
        "rollout_ms_median": 1e3 * float(np.median(times[3:])),
        "singles_ms": 1e3 * singles_s,
        "rollout_max_difference": float(np.abs(batch.paths - singles).max()),
    }


def husky_windows():
    """DRIVE's test_husky windows (its torch-ready table: commands, measured wheel speeds, the IMU, the ICP path in
    each window's frame) in time order, as motion windows."""
    import pandas as pd

    from deepterra.data.drive import SAMPLES_PER_WINDOW
    from deepterra.data.motion import MotionWindows
    from deepterra.data.sources import resolve

    df = pd.read_csv(resolve("drive") / "test_husky__torch_ready_dataframe.csv.gz")
    columns = {"cmd_left": "cmd_left", "cmd_right": "cmd_right", "wheel_left": "left_wheel_vel"}
    columns |= {"wheel_right": "right_wheel_vel", "gyro_z": "imu_yaw", "accel_x": "imu_acceleration_x"}
    columns |= {"x": "icp_x", "y": "icp_y", "yaw": "icp_yaw"}
    blocks = {k: df[[f"{c}_{i}" for i in range(SAMPLES_PER_WINDOW)]].to_numpy(float) for k, c in columns.items()}
    blocks["yaw"] = np.unwrap(blocks["yaw"], axis=1)
    n = len(df)
    return MotionWindows(
        blocks=blocks,
        session=np.full(n, "test_husky", dtype=object),
        terrain=np.full(n, "test_husky", dtype=object),
        order=np.arange(n),
        steady=df["steady_state_mask"].to_numpy(float) > 0.5,
        source="drive/test_husky__torch_ready_dataframe.csv.gz",
        dt=0.05,
        wheel_radius=HUSKY_RADIUS,
        track=HUSKY_TRACK,
    )


class LeastSquaresSlip:
    """The baseline a user writes in twenty lines: the commands clipped to the wheel speeds seen in training, their
    ideal drive, and each body axis a least-squares fit of it (forward and yaw rate on both, lateral on their
    product), integrated from the start pose."""

    def fit(self, w):
        from deepterra.models.kinematics import body_velocity

        wheels = np.concatenate([w.blocks["wheel_left"], w.blocks["wheel_right"]])
        self.lo, self.hi = np.percentile(wheels, 0.5), np.percentile(wheels, 99.5)
        A, v = self._design(w), body_velocity(w.path, w.dt)
        self.coef = [
            np.linalg.lstsq(A[k].reshape(-1, A[k].shape[-1]), v[..., k].ravel(), rcond=None)[0] for k in range(3)
        ]
        return self

    def _design(self, w):
        from deepterra.models.kinematics import idd

        clip = lambda c: np.clip(c[:, :-1], self.lo, self.hi)  # noqa: E731
        ideal = idd(clip(w.blocks["cmd_left"]), clip(w.blocks["cmd_right"]), w.wheel_radius, w.track)
        one = np.ones(ideal.shape[:2])
        vx, wz = ideal[..., 0], ideal[..., 2]
        forward = np.stack([vx, wz, one], -1)
        return [forward, np.stack([vx * wz, one], -1), forward]

    def paths(self, w):
        from deepterra.models.kinematics import integrate

        A = self._design(w)
        v = np.stack([A[k] @ self.coef[k] for k in range(3)], axis=-1)
        return integrate(v, w.dt, w.path[:, 0])


def husky(rows: list):
    from deepterra.models.kinematics import path_errors
    from deepterra.studies.motion import choose_model, fit_model, make_model

    w = husky_windows()
    fit_rows, test_rows = np.arange(HUSKY_FIT_WINDOWS), np.arange(HUSKY_FIT_WINDOWS, len(w))
    train, test = w.take(fit_rows), w.take(test_rows)
    naive = _medians(make_model("idd"), test)
    row = {"stage": "husky", "fit_windows": len(train), "test_windows": len(test)}
    rows.append({**row, "model": "idd", **_errors(*naive, naive)})
    for model in ("gbm", "gbm_drive", "drive", "drive_pooled"):
        t0 = time.perf_counter()
        est = fit_model(make_model(model), train, np.arange(len(train)))
        rows.append(
            {**row, "model": model, "fit_seconds": time.perf_counter() - t0, **_errors(*_medians(est, test), naive)}
        )
    t0 = time.perf_counter()
    chosen, report = choose_model(train)
    est = fit_model(make_model(chosen), train, np.arange(len(train)))
    rows.append(
        {
            **row,
            "model": f"auto ({chosen})",
            "fit_seconds": time.perf_counter() - t0,
            "inner": {r["model"]: [r["translation_reduction"], r["rotation_reduction"]] for r in report["table"]},
            **_errors(*_medians(est, test), naive),
        }
    )
    lsq = LeastSquaresSlip().fit(train)
    pos, yaw = (float(np.median(e)) for e in path_errors(lsq.paths(test), test.path))
    rows.append({**row, "model": "least-squares slip regression", **_errors(pos, yaw, naive)})


def _pct(v: float) -> str:
    return f"{100 * v:+.1f} %"


def markdown(rows: list) -> str:
    """The rows as BENCHMARKS.md shows them: a table per stage."""
    out = []
    protocols = [r for r in rows if r["stage"] in ("protocols", "corrects")]
    for stage, protocol in dict.fromkeys((r["stage"], r["protocol"]) for r in protocols):
        mine = [r for r in protocols if r["protocol"] == protocol and r["stage"] == stage]
        terrains = list(dict.fromkeys(r["terrain"] for r in mine))
        out += [
            f"**{'Protocol' if stage == 'protocols' else 'What the trees correct, protocol'} {protocol}**: median "
            "translation [m] / rotation [rad] error over the horizon, reduction against `idd`, 90 % coverage"
            + ("; fit seconds a fold" if stage == "protocols" else ""),
            "",
            "| model | " + " | ".join(terrains) + (" | fit s |" if stage == "protocols" else " |"),
            "|---|" + "---|" * (len(terrains) + (stage == "protocols")),
        ]
        for model in dict.fromkeys(r["model"] for r in mine):
            cells = []
            for t in terrains:
                r = next(x for x in mine if x["model"] == model and x["terrain"] == t)
                cell = f"{r['translation_error_median']:.3f} / {r['rotation_error_median']:.3f}"
                if model != "idd":
                    cell += f" ({_pct(r['translation_reduction'])} / {_pct(r['rotation_reduction'])})"
                if "coverage_90" in r:
                    cell += f", {100 * r['coverage_90']:.1f} %"
                cells.append(cell + f" (n {r['n']})" if model == "idd" else cell)
            fit = next(x for x in mine if x["model"] == model).get("fit_seconds")
            out.append(f"| {model} | " + " | ".join(cells) + (" |" if fit is None else f" | {fit:.1f} |"))
        out.append("")
    terrain = [r for r in rows if r["stage"] == "terrain"]
    if terrain:
        variants = list(dict.fromkeys(r["variant"] for r in terrain))
        out += [
            "**The terrain's worth** (each held-out session, reduction against `idd`, translation / rotation)",
            "",
            "| session | terrain | n | " + " | ".join(variants) + " |",
            "|---|---|---|" + "---|" * len(variants),
        ]
        for session in dict.fromkeys(r["session"] for r in terrain):
            rs = {r["variant"]: r for r in terrain if r["session"] == session}
            first = next(iter(rs.values()))
            cells = [f"{_pct(rs[v]['translation_reduction'])} / {_pct(rs[v]['rotation_reduction'])}" for v in variants]
            out.append(f"| {session} | {first['terrain']} | {first['n']} | " + " | ".join(cells) + " |")
        weights = {}
        for v in variants:
            rs = [r for r in terrain if r["variant"] == v]
            n = np.array([r["n"] for r in rs])
            weights[v] = [
                np.average([r[k] for r in rs], weights=n) for k in ("translation_reduction", "rotation_reduction")
            ]
        out.append(
            "| windows-weighted mean | | | " + " | ".join(f"{_pct(a)} / {_pct(b)}" for a, b in weights.values()) + " |"
        )
        out.append("")
    curve = [r for r in rows if r["stage"] == "curve"]
    if curve:
        out += [
            "**Learning curve** (DRIVE's protocol; reduction against `idd`)",
            "",
            "| seconds a session | windows | model | reduction |",
            "|---|---|---|---|",
        ]
        for r in curve:
            out.append(
                f"| {r['seconds_per_session']} | {r['training_windows']} | {r['model']} | "
                f"{_pct(r['translation_reduction'])} / {_pct(r['rotation_reduction'])} |"
            )
        out.append("")
    intervals = [r for r in rows if r["stage"] == "intervals"]
    if intervals:
        out += [
            "**The 90 % box** (per terrain; pooled coverage, its lowest and highest terrain; per axis forward / lateral "
            "/ yaw: coverage, median half-width [m, m, rad], mean interval score; beside it the constant-width box "
            "of the same coverage, and each axis's own constant 90 % interval)",
            "",
            "| protocol | model | box | coverage | lowest terrain | highest terrain | coverage per axis | median half-width "
            "| interval score |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        axes = ("forward", "lateral", "yaw")
        for r in intervals:
            lo, hi = (f(r["coverage_per_terrain"].items(), key=lambda kv: kv[1]) for f in (min, max))
            for name in ("box", "constant", "axis"):
                cov = " / ".join(f"{100 * r[f'{name}_{a}_coverage']:.1f}" for a in axes)
                half = " / ".join(f"{r[f'{name}_{a}_half_median']:.3f}" for a in axes)
                score = " / ".join(f"{r[f'{name}_{a}_winkler']:.3f}" for a in axes)
                joint = r[{"box": "coverage_90", "constant": "constant_coverage_90", "axis": "axis_coverage_90"}[name]]
                where = f"{lo[0]} {100 * lo[1]:.1f} % | {hi[0]} {100 * hi[1]:.1f} %" if name == "box" else "— | —"
                label = {"box": "box", "constant": "constant box", "axis": "each axis's 90 %"}[name]
                out.append(
                    f"| {r['protocol']} | {r['model']} | {label} | {100 * joint:.1f} % | {where} | {cov} | {half} | "
                    f"{score} |"
                )
        out.append("")
    husky_rows = [r for r in rows if r["stage"] == "husky"]
    if husky_rows:
        first = husky_rows[0]
        out += [
            f"**Another robot's own drive** (DRIVE's test_husky: the first {first['fit_windows']} windows fit, the "
            f"next {first['test_windows']} score; median errors, reduction against `idd`)",
            "",
            "| model | translation m | rotation rad | reduction | fit s |",
            "|---|---|---|---|---|",
        ]
        for r in husky_rows:
            fit = f"{r['fit_seconds']:.1f}" if "fit_seconds" in r else "—"
            out.append(
                f"| {r['model']} | {r['translation_error_median']:.3f} | {r['rotation_error_median']:.3f} | "
                f"{_pct(r['translation_reduction'])} / {_pct(r['rotation_reduction'])} | {fit} |"
            )
        out.append("")
    speed = [r for r in rows if r["stage"] == "speed"]
    if speed:
        out += [
            "| model | runtime | fit on every window / export, s | answer median / p99, ms | 1,000 candidates in one call, ms "
            "| as 1,000 single answers, ms | largest difference, m or rad |",
            "|---|---|---|---|---|---|---|",
        ]
        for r in speed:
            out.append(
                f"| {r['model']} | {r['runtime']} | {r['fit_seconds']:.1f} / {r['export_seconds']:.1f} | "
                f"{r['answer_ms_median']:.3f} / {r['answer_ms_p99']:.3f} | {r['rollout_ms_median']:.1f} | "
                f"{r['singles_ms']:.0f} | {r['rollout_max_difference']:.1e} |"
            )
        out.append("")
    budget = [r for r in rows if r["stage"] == "budget"]
    if budget:
        out += [
            "| model (iterations / learning rate / row stride) | DRIVE's protocol: translation / rotation (reduction) "
            "| by session | husky, its next ten minutes | fit on every window, s | 1,000 candidates in one call, ms |",
            "|---|---|---|---|---|---|",
        ]
        for r in budget:
            cells = [
                f"{r[f'{p}_translation_error_median']:.3f} m / {r[f'{p}_rotation_error_median']:.3f} rad "
                f"({_pct(r[f'{p}_translation_reduction'])} / {_pct(r[f'{p}_rotation_reduction'])})"
                for p in ("drive", "session", "husky")
            ]
            out.append(
                f"| {r['model']} | {' | '.join(cells)} | {r['fit_seconds']:.1f} | {r['rollout_ms_median']:.1f} |"
            )
        out.append("")
    return "\n".join(out)


def run(as_json: bool = False, stages=STAGES):
    rows: list = []
    for stage in stages:
        globals()[stage](rows)
    print(json.dumps(rows, indent=1) if as_json else markdown(rows))
