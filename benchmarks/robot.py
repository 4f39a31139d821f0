"""A robot nobody tuned for (issue 51): every wheel mapped, what moves accuracy on unseen drives, what ``auto`` costs
and chooses, and DRIVE's slip under both labels.

    python benchmarks/bench.py robot [wheels|levers|auto|label] [--runs N] [--json]

* **wheels**: logs written as a three-omni-wheel robot and a six-wheeled rover write them (:mod:`deepterra.sim.robots`:
  ``;``, header rows, ms, constant set points, a folder per surface), GBM on the proprio windows by run, with every
  motor mapped (lists), one, two, the two forced onto the left/right roles (the only way before lists), and every
  motor without the cross-wheel channels;
* **levers**: on BorealTC by experiment and DRIVE by session (slip classes per sample), GBM on the study's windows
  with one lever at a time: cross-wheel channels of the left/right pairs; the features a terramechanics engineer
  would compute (current per unit of measured speed, the current's slope against the acceleration, vibration per
  metre travelled); the seconds before the window (causal: the 10 s before it at a tenth of the rate); an ensemble of
  ``auto``'s candidates (GBM on 1.7 s and 5 s windows, their probabilities averaged on the windows both have);
* **auto**: ``fit --model gbm`` against ``fit --model auto`` on BorealTC (wall time on this machine, the choice, its
  inner estimate against the by-experiment accuracy);
* **label**: DRIVE by session, GBM on the proprio input and the paper's SVM on the filtered features, the slip label
  against the measured wheel speeds (the default) and against DRIVE's powertrain.

Every accuracy has the majority class's beside it, on the same splits.
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

STAGES = ("wheels", "levers", "auto", "label")
CONTEXT_SECONDS = 10.0


def _scores(make, X, y, splits, n_classes) -> dict:
    """Pooled class metrics of ``make()`` fitted on each split, with the majority's, mean and std over splits."""
    from deepterra.evaluation.protocol import baseline_metrics, class_metrics

    runs = []
    for train, test in splits:
        est = make().fit(X[train], y[train])
        runs.append(
            {
                **class_metrics(y[test], est.predict_proba(X[test]).argmax(1)),
                "majority": baseline_metrics(y[train], y[test], n_classes)["accuracy"],
            }
        )
    out = {}
    for key in runs[0]:
        values = [r[key] for r in runs]
        out[f"{key}_mean"], out[f"{key}_std"] = float(np.mean(values)), float(np.std(values))
    return out


def _gbm(n_classes: int, **params):
    from deepterra.models import create
    from deepterra.studies.proprio import MODEL_PARAMS

    def make():
        est = create("gbm", n_classes=n_classes, **{**MODEL_PARAMS["gbm"], **params})
        est.calibration = "none"
        return est

    return make


# -- wheels ------------------------------------------------------------------------------------------------------


def _mappings(robot: str, channels: dict) -> dict:
    """Every mapping the stage compares: role -> columns (lists for several wheels)."""
    base = {k: v for k, v in channels.items() if not k.startswith(("current", "wheel_speed"))}
    if robot == "omni3":
        cur, spd = channels["current"], channels["wheel_speed"]
        return {
            "every motor (lists)": {**base, "current": cur, "wheel_speed": spd},
            "one motor (1st)": {**base, "current": cur[0], "wheel_speed": spd[0]},
            "two motors (2nd, 3rd; lists)": {**base, "current": cur[1:], "wheel_speed": spd[1:]},
            "two forced onto left/right (2nd, 3rd)": {
                **base,
                "current_left": cur[1],
                "current_right": cur[2],
                "wheel_speed_left": spd[1],
                "wheel_speed_right": spd[2],
            },
        }
    side = lambda k: {  # noqa: E731 - the k-th wheel of each side
        "current_left": channels["current_left"][k],
        "current_right": channels["current_right"][k],
        "wheel_speed_left": channels["wheel_speed_left"][k],
        "wheel_speed_right": channels["wheel_speed_right"][k],
    }
    every = {r: channels[r] for r in ("current_left", "current_right", "wheel_speed_left", "wheel_speed_right")}
    return {
        "every wheel (three a side, lists)": {**base, **every},
        "front wheels only": {**base, **side(0)},
        "middle wheels only": {**base, **side(1)},
    }


def wheels(rows: list, runs: int):
    from deepterra.data.mapping import LogMapping
    from deepterra.features.signals import is_wheel_stat
    from deepterra.sim.robots import write_logs
    from deepterra.studies.proprio import ProprioStudy

    for robot in ("omni3", "rover6"):
        with tempfile.TemporaryDirectory() as tmp:
            root = Path(tmp) / robot
            channels = write_logs(root, robot, runs_per_surface=12, seconds=8.0, seed=1)
            mapping = LogMapping.from_toml(root / "deepterra.toml")
            for label, chosen in _mappings(robot, channels).items():
                study = ProprioStudy(mapping=LogMapping(**{**mapping.__dict__, "channels": chosen}))
                ds = study.load(root)
                classes = study.classes(ds)
                inp = study.build(ds, "proprio")
                y, groups = study.labels(inp, classes), study.groups(inp)
                splits = study.protocol(runs, 0).splits(y, groups)
                views = {label: inp.X}
                if label.startswith("every"):
                    keep = [i for i, c in enumerate(inp.channels) if not is_wheel_stat(c)]
                    views[f"{label}, no cross-wheel channels"] = inp.X[:, :, keep]
                for name, X in views.items():
                    t0 = time.perf_counter()
                    row = {"stage": "wheels", "robot": robot, "mapping": name, "channels": int(X.shape[2])}
                    row |= {"n": int(len(y)), "runs_of_logs": int(len(np.unique(groups)))}
                    rows.append({**row, **_scores(_gbm(len(classes)), X, y, splits, len(classes))})
                    rows[-1]["seconds"] = time.perf_counter() - t0
                    print(json.dumps(rows[-1]), file=sys.stderr, flush=True)


# -- levers ------------------------------------------------------------------------------------------------------


def _pairs(channels: list[str]) -> list[tuple[int, int, str]]:
    """The left/right pairs of a window's channels: (left index, right index, role)."""
    out = []
    for i, c in enumerate(channels):
        if c.endswith("_left") and c.replace("_left", "_right") in channels:
            out.append((i, channels.index(c.replace("_left", "_right")), c[: -len("_left")]))
    return out


def cross_wheel(X: np.ndarray, channels: list[str]) -> np.ndarray:
    """Each left/right pair's spread (half the difference's size), largest and smallest, per sample."""
    extra = []
    for a, b, _ in _pairs(channels):
        left, right = X[:, :, a], X[:, :, b]
        extra += [np.abs(left - right) / 2, np.maximum(left, right), np.minimum(left, right)]
    return np.concatenate([X, np.stack(extra, axis=2)], axis=2) if extra else X


def terramechanics(X: np.ndarray, channels: list[str], dt: float) -> np.ndarray | None:
    """Per window: the motor current per unit of measured wheel speed (each side; where the log has both), the
    current's least-squares slope against the forward acceleration, and the vibration energy per metre travelled
    (vertical acceleration's variance times the window's duration over the wheel odometry's distance)."""
    find = {c: i for i, c in enumerate(channels)}
    feats = []
    for side in ("left", "right"):
        cur, spd = find.get(f"current_{side}"), find.get(f"wheel_speed_{side}")
        if cur is not None and spd is not None:
            per = X[:, :, cur] / np.maximum(np.abs(X[:, :, spd]), 0.05)
            feats += [per.mean(1), np.median(per, 1)]
    current = [find[c] for c in ("current_left", "current_right", "current", "torque") if c in find]
    if current and "accel_x" in find:
        c = X[:, :, current].mean(2)
        a = X[:, :, find["accel_x"]]
        ac = a - a.mean(1, keepdims=True)
        feats.append((ac * (c - c.mean(1, keepdims=True))).sum(1) / np.maximum((ac**2).sum(1), 1e-6))
    if "accel_z" in find and "odom_speed" in find:
        distance = np.abs(X[:, :, find["odom_speed"]]).sum(1) * dt
        energy = X[:, :, find["accel_z"]].var(1) * X.shape[1] * dt
        feats.append(energy / np.maximum(distance, 0.05))
    return np.column_stack(feats) if feats else None


def context(ds, inp, study, kind: str, width: int, rate: float) -> np.ndarray:
    """Per window, the mean and standard deviation of each channel over the ``CONTEXT_SECONDS`` before the window
    starts, at a tenth of the rate (causal: nothing at or after the window's start; NaN where the run holds none)."""
    from deepterra.features.signals import proprio_series

    span, step = int(round(CONTEXT_SECONDS * rate)), 10
    out = np.full((len(inp.X), 2 * len(inp.channels)), np.nan, dtype=np.float32)
    by_run = {r.run_id: r for r in ds.runs}
    for run_id in np.unique(inp.runs):
        run = by_run[run_id]
        series = proprio_series(run, inp.channels, width)[::step]
        rows = np.flatnonzero(inp.runs == run_id)
        ends = np.searchsorted(run.time, inp.time[rows])
        for row, end in zip(rows, ends):
            start = end - width + 1
            lo, hi = max(0, (start - span) // step), max(0, start // step)
            if hi > lo:
                part = series[lo:hi]
                out[row] = np.concatenate([part.mean(0), part.std(0)])
    return out


def _datasets():
    from deepterra.studies.proprio import ProprioStudy
    from deepterra.studies.slip import SlipStudy

    yield "BorealTC by experiment", ProprioStudy(), "borealtc"
    yield "DRIVE by session (slip classes)", SlipStudy(group="session", max_samples=15000), "drive"


def levers(rows: list, runs: int):
    from deepterra.data.timebase import common_rate
    from deepterra.models.classical import window_statistics
    from deepterra.studies.common import subsample
    from deepterra.studies.proprio import MODEL_PARAMS

    bands = MODEL_PARAMS["gbm"]["spectral_bands"]
    for name, study, data in _datasets():
        ds = study.load(data)
        classes = study.classes(ds)
        rate = common_rate(ds.runs)
        inp = study.build(ds, "proprio")
        keep = subsample(len(inp.X), study.max_samples, 0)
        width = inp.X.shape[1]
        y, groups = study.labels(inp, classes)[keep], study.groups(inp)[keep]
        splits = study.protocol(runs, 0).splits(y, groups)
        X = inp.X[keep]
        base = window_statistics(X, bands)
        views = {"baseline (the study's GBM on proprio)": base}
        views["+ cross-wheel channels (left/right pairs)"] = window_statistics(cross_wheel(X, inp.channels), bands)
        terra = terramechanics(X, inp.channels, 1 / rate)
        if terra is not None:
            views["+ terramechanics (current per speed, its slope on acceleration, vibration per metre)"] = np.hstack(
                [base, terra]
            )
        sub = type(inp)(**{**inp.__dict__, "X": X, "runs": inp.runs[keep], "time": inp.time[keep]})
        views[f"+ the {CONTEXT_SECONDS:g} s before the window at a tenth of the rate"] = np.hstack(
            [base, context(ds, sub, study, "proprio", width, rate)]
        )
        for label, F in views.items():
            t0 = time.perf_counter()
            row = {"stage": "levers", "data": name, "lever": label, "n": int(len(y)), "features": int(F.shape[1])}
            rows.append({**row, **_scores(_gbm(len(classes)), F, y, splits, len(classes))})
            rows[-1]["seconds"] = time.perf_counter() - t0
            print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
        if name.startswith("BorealTC"):
            rows.append(_window_ensemble(study, ds, classes, runs))
            print(json.dumps(rows[-1]), file=sys.stderr, flush=True)


def _window_ensemble(study, ds, classes, runs: int) -> dict:
    """GBM on 1.7 s and on 5 s windows, each alone and their probabilities averaged, on the windows both have (those
    ending 5 s or more into a drive), on the same experiment splits."""
    from deepterra.evaluation.protocol import baseline_metrics, class_metrics

    built = {w: study.variant(window=w).build(ds, "proprio") for w in ("1.7s", "5s")}
    key = lambda inp: [f"{r}@{t:.3f}" for r, t in zip(inp.runs, inp.time)]  # noqa: E731
    long = {k: i for i, k in enumerate(key(built["5s"]))}
    short_rows = np.array([i for i, k in enumerate(key(built["1.7s"])) if k in long])
    long_rows = np.array([long[k] for k in np.array(key(built["1.7s"]))[short_rows]])
    y = study.labels(built["5s"], classes)[long_rows]
    groups = study.groups(built["5s"])[long_rows]
    splits = study.protocol(runs, 0).splits(y, groups)
    make = _gbm(len(classes))
    scores = {"1.7 s": [], "5 s": [], "1.7 s + 5 s averaged": [], "majority": []}
    for train, test in splits:
        proba = {}
        for w, rows in (("1.7 s", short_rows), ("5 s", long_rows)):
            X = built[w.replace(" ", "")].X[rows]
            proba[w] = make().fit(X[train], y[train]).predict_proba(X[test])
        proba["1.7 s + 5 s averaged"] = (proba["1.7 s"] + proba["5 s"]) / 2
        for k, p in proba.items():
            scores[k].append(class_metrics(y[test], p.argmax(1)))
        scores["majority"].append(baseline_metrics(y[train], y[test], len(classes)))
    out = {"stage": "levers", "data": "BorealTC by experiment", "lever": "ensemble of auto's windows", "n": len(y)}
    for k, found in scores.items():
        for m in ("accuracy", "balanced_accuracy", "macro_f1"):
            values = [f[m] for f in found]
            out[f"{k}: {m}_mean"], out[f"{k}: {m}_std"] = float(np.mean(values)), float(np.std(values))
    return out


# -- auto and the label --------------------------------------------------------------------------------------------


def auto(rows: list, runs: int):
    from deepterra.app.models import open_model
    from deepterra.studies.proprio import ProprioStudy

    with tempfile.TemporaryDirectory() as tmp:
        seconds = {}
        for model in ("gbm", "auto"):
            t0 = time.perf_counter()
            ProprioStudy().fit("borealtc", Path(tmp) / model, model, None if model == "auto" else "proprio")
            seconds[model] = time.perf_counter() - t0
        report = open_model(Path(tmp) / "auto").meta["auto"]
    rows.append(
        {
            "stage": "auto",
            "data": "BorealTC",
            "gbm_fit_seconds": seconds["gbm"],
            "auto_fit_seconds": seconds["auto"],
            "ratio": seconds["auto"] / seconds["gbm"],
            "choice": report["choice"]["name"],
            "expected": report["expected"],
            "table": report["table"],
            "thinned_every": report["thinned_every"],
        }
    )


def label(rows: list, runs: int):
    from deepterra.studies.slip import SlipStudy

    for reference in ("wheels", "powertrain"):
        study = SlipStudy(group="session", slip_reference=reference)
        for models, inputs in ((["gbm"], ["proprio", "filtered"]), (["svm"], ["filtered"])):
            doc = study.run(
                "drive",
                models=models,
                inputs=inputs,
                runs=runs,
                show_progress=False,
                learning_curve=False,
                calibration="none",
            )
            for r in doc.results:
                rows.append(
                    {
                        "stage": "label",
                        "slip_reference": reference,
                        "model": r["model"],
                        "input": r["input"],
                        "n": doc.dataset["n_samples"],
                        "majority": doc.dataset["baseline"]["accuracy"],
                        **{k: r[k] for k in r if k.endswith(("_mean", "_std")) and isinstance(r[k], float)},
                    }
                )
                print(json.dumps(rows[-1]), file=sys.stderr, flush=True)


# -- the tables --------------------------------------------------------------------------------------------------


def _cell(r: dict, key: str) -> str:
    return f"{100 * r[f'{key}_mean']:.1f} ± {100 * r[f'{key}_std']:.1f}"


def markdown(rows: list, runs: int) -> str:
    out = []
    w = [r for r in rows if r["stage"] == "wheels"]
    if w:
        out += [
            f"**Every wheel** (generated logs, GBM on proprio windows of 1.7 s, {runs} runs split by run of the logs)",
            "",
            "| robot | mapping | channels | accuracy % | balanced % | macro-F1 % | majority % |",
            "|---|---|---|---|---|---|---|",
        ]
        for r in w:
            out.append(
                f"| {r['robot']} | {r['mapping']} | {r['channels']} | {_cell(r, 'accuracy')} | "
                f"{_cell(r, 'balanced_accuracy')} | {_cell(r, 'macro_f1')} | {100 * r['majority_mean']:.1f} |"
            )
        out.append("")
    lv = [r for r in rows if r["stage"] == "levers" and "accuracy_mean" in r]
    if lv:
        out += [
            f"**Levers on unseen drives** (GBM, {runs} leak-free splits each; one lever at a time)",
            "",
            "| data | lever | features | accuracy % | balanced % | macro-F1 % | majority % |",
            "|---|---|---|---|---|---|---|",
        ]
        for r in lv:
            out.append(
                f"| {r['data']} | {r['lever']} | {r['features']} | {_cell(r, 'accuracy')} | "
                f"{_cell(r, 'balanced_accuracy')} | {_cell(r, 'macro_f1')} | {100 * r['majority_mean']:.1f} |"
            )
        out.append("")
    for r in (r for r in rows if r.get("lever") == "ensemble of auto's windows"):
        out += [f"**{r['data']}, {r['lever']}** ({r['n']} windows both lengths have)", ""]
        out += ["| answer | accuracy % | balanced % |", "|---|---|---|"]
        for k in ("1.7 s", "5 s", "1.7 s + 5 s averaged", "majority"):
            out.append(f"| {k} | {_cell(r, f'{k}: accuracy')} | {_cell(r, f'{k}: balanced_accuracy')} |")
        out.append("")
    for r in (r for r in rows if r["stage"] == "auto"):
        out += [
            f"**auto on {r['data']}**: fit --model gbm {r['gbm_fit_seconds']:.0f} s, --model auto "
            f"{r['auto_fit_seconds']:.0f} s ({r['ratio']:.1f}x); chose {r['choice']}, expecting "
            f"{100 * r['expected']['accuracy']:.1f} % (majority {100 * r['expected']['majority_accuracy']:.1f} %); "
            f"inner fits on one window in {r['thinned_every']}",
            "",
        ]
        out += ["| candidate | inner accuracy % | balanced % |", "|---|---|---|"]
        for t in r["table"]:
            out.append(f"| {t['name']} | {100 * t['accuracy']:.1f} | {100 * t['balanced_accuracy']:.1f} |")
        out.append("")
    lb = [r for r in rows if r["stage"] == "label"]
    if lb:
        out += [
            f"**DRIVE by session, the slip label** ({runs} runs)",
            "",
            "| slip label | model · input | accuracy % | balanced % | macro-F1 % | majority % |",
            "|---|---|---|---|---|---|",
        ]
        for r in lb:
            out.append(
                f"| {r['slip_reference']} | {r['model']} · {r['input']} | {_cell(r, 'accuracy')} | "
                f"{_cell(r, 'balanced_accuracy')} | {_cell(r, 'macro_f1')} | {100 * r['majority']:.1f} |"
            )
        out.append("")
    return "\n".join(out)


def run(as_json: bool = False, stages=STAGES, runs: int = 3):
    rows: list = []
    for stage in stages:
        globals()[stage](rows, runs)
    print(json.dumps(rows, indent=1) if as_json else markdown(rows, runs))
