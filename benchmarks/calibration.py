"""Calibrated probabilities: which calibration the studies default to, measured on each study's leak-free split.

    python benchmarks/bench.py calibration [--runs N] [--studies slip,proprio,terrain] [--folds 3,5] [--json]

For the best classical model of each study, on its headline split (the first N runs):

* **slip**: DRIVE split by session, GBM on ``proprio``, slip labelled per steady command step (``--label step``);
* **proprio**: BorealTC split by experiment, GBM on ``proprio`` with the study's settings;
* **terrain**: colour terrain-11 (built from the shared AI4Mars and Deep Pavements folders) split by source image,
  logistic regression on the frozen ImageNet embedding (``embed``), the best classical row there.

Each run fits the model once on the whole training side (the refit, whose answers every row scores) and fits probes
on parts of it to calibrate, in each of two ways, the probes' probabilities on what they did not see fitting each
calibration (temperature, isotonic):

* **inner split**: one probe on 80 % of the training side, whole groups held out (the studies' way before issue 34);
* **k grouped folds** (``--folds``, 3 and 5 by default): a probe per fold, fitted without the fold's groups, so every
  training group is answered once by a model that never saw it (:func:`deepterra.models.splits.grouped_folds`,
  ``out_of_fold_proba``: the library's own functions).
* **top-label isotonic, k grouped folds** (here only, not a method of the library yet): a monotone map of the
  largest probability to the share of such answers that were right (Gupta & Ramdas, "Top-label calibration", ICLR
  2022), the other classes rescaled to sum to one, the answer kept; fitted on the same out-of-fold answers;
* **k grouped folds, cross-fit**: the same probes answer the test side themselves, each through the calibration
  their out-of-fold answers fitted, averaged (an ensemble of k models on (k - 1)/k of the training side each, no
  refit and no extra fit).

Each is scored on the test side. Every row: accuracy, balanced accuracy, macro-F1, the majority baseline, ECE, the
negative log-likelihood, accuracy on the surest 50 %; the fit times and the temperatures fitted on each run (their
swing) are above each table.
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from deepterra.evaluation.protocol import Protocol

STUDIES = ("slip", "proprio", "terrain")
RUNS_ANY = 10  # the studies' ten splits, of which the first N run (a split does not depend on how many are drawn)


def _slip():
    from deepterra.studies.slip import SlipStudy

    study = SlipStudy(group="session", label="step", max_samples=None)
    ds = study.load("drive")
    inp = study.build(ds, "proprio")
    y = study.labels(inp, study.classes(ds))
    return (
        "DRIVE by session, GBM · proprio, --label step",
        "gbm",
        {},
        inp.X,
        y,
        study.groups(inp),
        study.protocol(RUNS_ANY, 0).splits,
    )


def _proprio():
    from deepterra.studies.proprio import MODEL_PARAMS, ProprioStudy

    study = ProprioStudy()
    ds = study.load("borealtc")
    inp = study.build(ds, "proprio")
    y = study.labels(inp, study.classes(ds))
    return (
        "BorealTC by experiment, GBM · proprio",
        "gbm",
        MODEL_PARAMS["gbm"],
        inp.X,
        y,
        study.groups(inp),
        study.protocol(RUNS_ANY, 0).splits,
    )


def _terrain():
    from deepterra.data.terrain11 import build_terrain11
    from deepterra.features.images import image_inputs
    from deepterra.paths import data_root
    from deepterra.studies.terrain import TerrainStudy

    root = data_root()
    with tempfile.TemporaryDirectory(prefix="deepterra-bench-") as tmp:
        folder = Path(tmp) / "t11-rgb"
        build_terrain11(
            root / "ai4mars", root / "deep-pavements", folder, per_class=100, seed=0, skip_bad=True, color="rgb"
        )
        study = TerrainStudy(color="rgb")
        ds = study.load(folder)
        X = image_inputs(ds.images, "embed", None)
    return (
        "colour terrain-11 by source image, LOGREG · embed",
        "logreg",
        {},
        X,
        np.asarray(ds.labels),
        np.asarray(ds.groups),
        Protocol(split="grouped").splits,
    )


class TopLabel:
    """Top-label isotonic calibration: the largest probability mapped monotonely to how often such answers were
    right, the others rescaled to the rest, never below the runner-up's rescaled share (the answer stays)."""

    def fit(self, proba: np.ndarray, y: np.ndarray) -> TopLabel:
        from sklearn.isotonic import IsotonicRegression

        top = proba.max(axis=1)
        self.map = IsotonicRegression(y_min=0, y_max=1, out_of_bounds="clip").fit(top, proba.argmax(1) == y)
        return self

    def transform(self, proba: np.ndarray) -> np.ndarray:
        order = np.sort(proba, axis=1)
        top, second = order[:, -1], order[:, -2]
        rest = np.maximum(1 - top, 1e-12)
        floor = second / (rest + second) + 1e-9  # just over the share at which the runner-up, rescaled, ties it
        new = np.clip(self.map.predict(top), floor, 1.0)
        out = proba * ((1 - new) / rest)[:, None]
        out[np.arange(len(proba)), proba.argmax(1)] = new
        return out


def _scores(y, proba, majority) -> dict:
    from deepterra.evaluation.protocol import class_metrics, expected_calibration_error, reliability, selective_scores

    m = class_metrics(y, proba.argmax(1))
    m["majority"] = majority
    m["ece"] = expected_calibration_error(reliability(proba, y))
    m["nll"] = float(-np.log(np.maximum(proba[np.arange(len(y)), y], 1e-12)).mean())
    m["surest_50"] = selective_scores(proba, y)[0]["selective_0.5"]
    return m


def measure(name: str, runs: int, folds: tuple[int, ...] = (3, 5)) -> dict:
    from deepterra.models.calibration import Isotonic, Temperature, out_of_fold_proba
    from deepterra.models.splits import CALIBRATION_FRACTION, grouped_folds, inner_split
    from deepterra.studies.common import make_factory
    from deepterra.studies.options import RunOptions

    title, model, params, X, y, groups, splits_of = {"slip": _slip, "proprio": _proprio, "terrain": _terrain}[name]()
    splits = splits_of(y, groups)[:runs]
    factory = make_factory(model, int(y.max()) + 1, 0, RunOptions(calibration="none", precision="fp32"), **params)
    schemes = ["inner split", *(f"{k} grouped folds" for k in folds)]
    rows = {"none": []} | {f"{m}, {s}": [] for s in schemes for m in ("temperature", "isotonic")}
    crossfit = [f"{m}, {s}, cross-fit" for s in schemes[1:] for m in ("temperature", "isotonic")]
    rows |= {label: [] for label in crossfit}
    rows |= {f"top-label isotonic, {s}": [] for s in schemes[1:]}
    seconds = {"refit": []} | {s: [] for s in schemes}
    temperatures = {s: [] for s in schemes}
    for i, (tr, te) in enumerate(splits):
        Xtr, ytr = X[tr], y[tr]
        t0 = time.perf_counter()
        final = factory(i).fit(Xtr, ytr)
        seconds["refit"].append(time.perf_counter() - t0)
        raw = final.raw_proba(X[te])
        majority = float(np.mean(y[te] == np.bincount(ytr).argmax()))
        rows["none"].append(_scores(y[te], raw, majority))
        for scheme in schemes:
            if scheme == "inner split":  # the studies' way before: one grouped fold of 20 %
                chosen = [inner_split(ytr, groups[tr], CALIBRATION_FRACTION, i)]
            else:
                chosen = grouped_folds(ytr, groups[tr], int(scheme.split()[0]), i)
            probes = []

            def probe(part):
                probes.append(factory(i).fit(Xtr[part], ytr[part]))
                return probes[-1]

            t0 = time.perf_counter()
            val, proba = out_of_fold_proba(probe, Xtr, ytr, chosen)
            seconds[scheme].append(time.perf_counter() - t0)
            temperature = Temperature().fit(proba, ytr[val])
            isotonic = Isotonic().fit(proba, ytr[val])
            temperatures[scheme].append(temperature.temperature)
            rows[f"temperature, {scheme}"].append(_scores(y[te], temperature.transform(raw), majority))
            rows[f"isotonic, {scheme}"].append(_scores(y[te], isotonic.transform(raw), majority))
            if scheme != "inner split":
                top = TopLabel().fit(proba, ytr[val])
                rows[f"top-label isotonic, {scheme}"].append(_scores(y[te], top.transform(raw), majority))
            if scheme != "inner split":  # the cross-fit ensemble: the probes' calibrated answers averaged, no refit
                answers = [m.raw_proba(X[te]) for m in probes]
                for method, cal in (("temperature", temperature), ("isotonic", isotonic)):
                    mean = np.mean([cal.transform(a) for a in answers], axis=0)
                    rows[f"{method}, {scheme}, cross-fit"].append(_scores(y[te], mean, majority))
        print(
            f"  {name} run {i + 1}/{len(splits)}: T = "
            + ", ".join(f"{t[-1]:.2f} ({s})" for s, t in temperatures.items()),
            file=sys.stderr,
            flush=True,
        )
    out = {
        "title": title,
        "n_samples": int(len(y)),
        "runs": len(splits),
        "seconds": {k: float(np.mean(v)) for k, v in seconds.items()},
        "temperatures": temperatures,
        "rows": {},
    }
    for label, per_run in rows.items():
        out["rows"][label] = {
            k: (float(np.mean([r[k] for r in per_run])), float(np.std([r[k] for r in per_run]))) for k in per_run[0]
        }
    return out


def _markdown(results: list[dict]) -> str:
    lines = []
    for res in results:
        probes = "; ".join(f"{k} {v:.1f} s" for k, v in res["seconds"].items() if k != "refit")
        swings = "; ".join(f"{k} {min(t):.2f}–{max(t):.2f}" for k, t in res["temperatures"].items())
        lines += [
            f"**{res['title']}** ({res['n_samples']:,} samples, {res['runs']} runs; the refit on the whole training "
            f"side {res['seconds']['refit']:.1f} s, the probes: {probes}; temperatures fitted: {swings})",
            "",
            "| calibration | accuracy % | balanced % | macro-F1 | majority % | ECE | NLL | surest 50 % |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for label, r in res["rows"].items():
            lines.append(
                f"| {label} | {100 * r['accuracy'][0]:.1f} ± {100 * r['accuracy'][1]:.1f} | "
                f"{100 * r['balanced_accuracy'][0]:.1f} | {r['macro_f1'][0]:.3f} | {100 * r['majority'][0]:.1f} | "
                f"{r['ece'][0]:.3f} ± {r['ece'][1]:.3f} | {r['nll'][0]:.3f} | {100 * r['surest_50'][0]:.1f} |"
            )
        lines.append("")
    return "\n".join(lines)


def run(as_json: bool = False, runs: int = 3, studies: tuple[str, ...] = STUDIES, folds: tuple[int, ...] = (3, 5)):
    unknown = [s for s in studies if s not in STUDIES]
    if unknown:
        raise SystemExit(f"--studies: unknown {', '.join(unknown)}; expected among {', '.join(STUDIES)}")
    results = []
    for name in studies:  # each study's table as it finishes: a long run that fails late keeps the others
        results.append(measure(name, runs, folds))
        print(json.dumps(results[-1]) if as_json else _markdown(results[-1:]), flush=True)
