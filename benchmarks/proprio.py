"""Terrain from proprioception on drives never seen: what pays on BorealTC split by experiment.

    python benchmarks/bench.py proprio [--runs N] [--json]

On the study's own windows (``proprio``, 1.7 s every 0.1 s) and its first N grouped splits (whole experiments on
one side, the headline protocol), GBM with the study's settings against one change at a time:

* **drive-normalised**: each window minus the running mean of its drive's earlier windows (causal: only the past
  of the drive), so a drive's own offsets (mounting, slope, tyre pressure, battery) leave the window;
* **raw + drive-normalised**: both, side by side;
* **16 spectral bands** in place of 8 (finer vibration spectra);
* **shallower trees** (15 leaves, rate 0.05, 300 rounds): less room to learn a drive by heart.

For the default's probabilities also the answer smoothed along each drive over the last 2, 5, 10 and 20 s (the
mean of the window probabilities, :func:`deepterra.evaluation.drives.smooth_proba`) and over 5 s as a geometric
mean. Every row: accuracy, balanced accuracy, macro-F1, the majority baseline, and the drives the model gets
wrong (accuracy under 50 %) over the runs.
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np

CANDIDATES = {
    "defaults": ({}, "raw"),
    "drive-normalised": ({}, "normalised"),
    "raw + drive-normalised": ({}, "both"),
    "16 spectral bands": ({"spectral_bands": 16}, "raw"),
    "shallower trees": ({"max_leaf_nodes": 15, "learning_rate": 0.05, "max_iter": 300}, "raw"),
}
HORIZONS = (2.0, 5.0, 10.0, 20.0)


def drive_normalised(X: np.ndarray, runs: np.ndarray, time: np.ndarray) -> np.ndarray:
    """Each (W, C) window minus the mean over its drive's windows so far (this one included) of their channel means."""
    out = np.empty_like(X)
    for r in np.unique(runs):
        idx = np.flatnonzero(runs == r)
        idx = idx[np.argsort(time[idx], kind="stable")]
        means = X[idx].mean(axis=1)
        running = np.cumsum(means, axis=0) / np.arange(1, len(idx) + 1)[:, None]
        out[idx] = X[idx] - running[:, None, :]
    return out


def _metrics(y, pred) -> dict:
    from deepterra.evaluation.protocol import class_metrics

    return class_metrics(y, pred)


def run(as_json: bool = False, runs: int = 3):
    from deepterra.evaluation.drives import smooth_proba
    from deepterra.studies.common import make_factory
    from deepterra.studies.options import RunOptions
    from deepterra.studies.proprio import MODEL_PARAMS, ProprioStudy

    study = ProprioStudy()
    ds = study.load("borealtc")
    classes = study.classes(ds)
    inp = study.build(ds, "proprio")
    y, groups = study.labels(inp, classes), study.groups(inp)
    splits = study.protocol(runs, 0).splits(y, groups)
    views = {"raw": inp.X}
    views["normalised"] = drive_normalised(inp.X, inp.runs, inp.time)
    views["both"] = np.concatenate([inp.X, views["normalised"]], axis=2)
    rows = []
    for label, (params, view) in CANDIDATES.items():
        X = views[view]
        factory = make_factory(
            "gbm", len(classes), 0, RunOptions(calibration="none"), **{**MODEL_PARAMS["gbm"], **params}
        )
        per_run, smoothed, wrong, fits = [], {}, {}, []
        for i, (tr, te) in enumerate(splits):
            t0 = time.perf_counter()
            est = factory(i).fit(X[tr], y[tr])
            fits.append(time.perf_counter() - t0)
            proba = est.predict_proba(X[te])
            m = _metrics(y[te], proba.argmax(1))
            m["majority"] = float(np.mean(y[te] == np.bincount(y[tr]).argmax()))
            per_run.append(m)
            for g in np.unique(inp.runs[te]):
                at = inp.runs[te] == g
                if (proba[at].argmax(1) == y[te][at]).mean() < 0.5:
                    wrong[str(g)] = wrong.get(str(g), 0) + 1
            if label == "defaults":
                for h in HORIZONS:
                    smoothed.setdefault(f"{h:g} s", []).append(
                        _metrics(y[te], smooth_proba(proba, inp.runs[te], inp.time[te], h).argmax(1))
                    )
                geometric = smooth_proba(np.log(np.clip(proba, 1e-6, 1)), inp.runs[te], inp.time[te], 5.0)
                smoothed.setdefault("5 s, geometric mean", []).append(_metrics(y[te], geometric.argmax(1)))
        row = {
            "candidate": label,
            "params": params,
            "view": view,
            "fit_seconds_mean": float(np.mean(fits)),
            **_pooled(per_run),
            "wrong_drives": dict(sorted(wrong.items())),
        }
        rows.append(row)
        print(json.dumps(row), file=sys.stderr, flush=True)
        for h, ms in smoothed.items():
            rows.append({"candidate": f"defaults, smoothed over {h}", **_pooled(ms)})
            print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    if as_json:
        print(json.dumps(rows, indent=1))
        return
    majority = np.mean([m["majority"] for m in rows[0]["runs"]])
    print(
        f"GBM on BorealTC by experiment, the first {runs} grouped splits (majority baseline {100 * majority:.1f} %)\n"
    )
    print(
        "| candidate | accuracy % | balanced % | macro-F1 | drives under 50 % (times) | fit s |\n|---|---|---|---|---|---|"
    )
    for r in rows:
        wrong = ", ".join(f"{g} ({n})" for g, n in r.get("wrong_drives", {}).items()) or "—"
        fit = f"{r['fit_seconds_mean']:.0f}" if "fit_seconds_mean" in r else "—"
        print(
            f"| {r['candidate']} | {100 * r['accuracy_mean']:.1f} ± {100 * r['accuracy_std']:.1f} | "
            f"{100 * r['balanced_accuracy_mean']:.1f} | {r['macro_f1_mean']:.3f} | {wrong} | {fit} |"
        )


def _pooled(per_run: list[dict]) -> dict:
    out = {"runs": per_run}
    for key in ("accuracy", "balanced_accuracy", "macro_f1"):
        values = [m[key] for m in per_run]
        out[f"{key}_mean"], out[f"{key}_std"] = float(np.mean(values)), float(np.std(values))
    return out
