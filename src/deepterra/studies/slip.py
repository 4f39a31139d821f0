"""The slip-estimation study (the paper's "Wheel slip estimation based on proprioceptive sensing").

Python API behind ``deepterra slip …``::

    from deepterra.studies import slip
    study = slip.evaluate("drive", models=["svm", "cnn1d"], inputs=["filtered", "raw"], out="out/slip")
    study = slip.evaluate("drive", models=["gbm", "tcn"], inputs=["proprio"], group="session", out="out/slip-proprio")

Inputs come from ``deepterra.features.signals`` without labels; this study's labeller turns the ground-truth
slip into classes (``target="class"``) or keeps it as the regression target (``target="slip"``).
"""

from __future__ import annotations

import csv
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..data.signals import SignalDataset, SlipClasses
from ..data.sources import load_signal_dataset
from ..data.tabular import LogMapping
from ..errors import DeepterraError
from ..evaluation.protocol import Protocol, regression_metrics
from ..features.signals import INPUTS, SignalInputs, build_inputs
from ..models.persist import save_model
from ..paths import atomic_open
from ..progress import progress_bar
from .common import (Timer, check_models, evaluate_study, fit_with_progress, load_study_model, make_factory, run_grid,
                     score_classes, study_document, subsample)

PAPER_MODELS = ("svm", "mlp", "dnn", "cnn1d")  # the paper's slip models; mlp30 and mlp15x15 also run
MODELS = PAPER_MODELS + ("gbm", "tcn")  # and the project's own
GROUPS = ("run", "session", "terrain")
TARGETS = ("class", "slip")


@dataclass(frozen=True)
class SlipSettings:
    """How slip samples become inputs: class thresholds, the variance window N_w and the CNN window W."""

    thresholds: tuple[float, ...] = (0.3, 0.6)
    n_w: int = 10
    window: int = 32

    def __post_init__(self):
        if self.n_w < 1 or self.window < 1:
            raise DeepterraError(f"window lengths must be >= 1 sample, got --n-w {self.n_w}, --window {self.window}")

    @property
    def classes(self) -> SlipClasses:
        try:
            return SlipClasses(tuple(self.thresholds), _names(len(self.thresholds)))
        except ValueError as exc:
            raise DeepterraError(str(exc)) from None


def _names(n_thresholds: int) -> tuple[str, ...]:
    if n_thresholds == 2:
        return ("low", "moderate", "high")
    return tuple(f"class{i}" for i in range(n_thresholds + 1))


SIMULATED = "sim"  # the embedded default: the simulated single-wheel testbed, ten runs, seed 0


def load(data, mapping: LogMapping | None = None, require_slip: bool = True) -> SignalDataset:
    """A data set by name or path; ``"sim"`` simulates the single-wheel testbed with its defaults."""
    if str(data) == SIMULATED:
        from ..sim.presets import SOILS, WHEELS
        from ..sim.testbed import simulate

        with tempfile.TemporaryDirectory(prefix="deepterra-sim-") as tmp:
            simulate(Path(tmp) / "single-wheel", SOILS["mars-drift"], WHEELS["msl"], runs=10, seed=0)
            ds = load_signal_dataset(Path(tmp) / "single-wheel")
        ds.name, ds.source = "single-wheel-sim", "simulated single-wheel testbed (mars-drift, msl wheel, 10 runs, seed 0)"
        return ds
    return load_signal_dataset(data, mapping, require_slip=require_slip)


def evaluate(data, out, **kwargs) -> dict:
    """Run the paper's protocol for every (model, input); write ``out/results.json`` and figures."""
    return evaluate_study(run_study, data, out, **kwargs)


def _groups(inp: SignalInputs, group: str) -> np.ndarray:
    if group == "terrain" and not all(inp.terrains):
        raise DeepterraError("--group terrain: the data does not say which terrain each run is on "
                             "(DRIVE does; for your own logs, split by session instead)")
    return {"run": inp.runs, "session": inp.sessions, "terrain": inp.terrains}[group]


def run_label_agreement(slip: np.ndarray, runs: np.ndarray, classes: SlipClasses) -> float:
    """Share of samples whose class is that of their run's median slip: how far per-sample labels agree with
    the run they belong to, an upper bound for an estimator that sees each run as one steady condition."""
    y = classes.classify(slip)
    agree = 0
    for run in np.unique(runs):
        m = runs == run
        agree += int((y[m] == classes.classify(np.median(slip[m]))).sum())
    return agree / len(slip)


def _check_choices(models, inputs, group, target) -> None:
    check_models(models, MODELS + ("mlp30", "mlp15x15"))
    bad = [i for i in inputs if i not in INPUTS]
    if bad:
        raise DeepterraError(f"--inputs: unknown {', '.join(bad)}; expected one of {', '.join(INPUTS)}")
    if group not in GROUPS:
        raise DeepterraError(f"--group {group!r}: expected one of {', '.join(GROUPS)}")
    if target not in TARGETS:
        raise DeepterraError(f"--target {target!r}: expected class (slip classes) or slip (regression)")


def run_study(data, models=PAPER_MODELS, inputs=("filtered", "raw"), runs: int = 10, split: str = "grouped",
              group: str = "run", seed: int = 0, epochs: int | None = None, max_samples: int | None = 15000,
              settings: SlipSettings = SlipSettings(), mapping: LogMapping | None = None, target: str = "class",
              device: str = "cpu", show_progress: bool = True, store=None) -> dict:
    """The slip study's results object (the ``results.json`` schema), written nowhere."""
    models, inputs = list(models), list(inputs)
    _check_choices(models, inputs, group, target)
    protocol = Protocol(runs=runs, split=split, seed=seed)
    with Timer() as timer:
        ds = load(data, mapping)
        classes = settings.classes
        built = {k: build_inputs(ds, k, settings.n_w, settings.window) for k in inputs}
        first = built[inputs[0]]
        keep = subsample(len(first.slip), max_samples, seed)
        slip_values = first.slip[keep]
        y = classes.classify(slip_values)
        present = np.unique(y)
        if len(present) < 2:
            raise DeepterraError(f"{ds.source}: only class {classes.names[present[0]]} present; need at least two slip classes")
        groups = _groups(first, group)[keep]
        with progress_bar(show_progress) as bar:
            results = run_grid([(m, k) for m in models for k in inputs], {k: b.X[keep] for k, b in built.items()},
                               y, groups, protocol, len(classes.names), bar, epochs, device, store=store,
                               target=slip_values if target == "slip" else None, classify=classes.classify)
    counts = np.bincount(y, minlength=len(classes.names))
    dataset = {
        "name": ds.name, "source": ds.source, "n_samples": int(len(y)),
        "n_labelled_total": int(len(first.slip)), "n_groups": int(len(np.unique(groups))),
        "classes": list(classes.names), "thresholds": list(classes.thresholds),
        "class_counts": {n: int(c) for n, c in zip(classes.names, counts)},
        "baseline": {"majority_class": classes.names[int(counts.argmax())],
                     "accuracy": float(counts.max() / counts.sum())},
        "run_label_agreement": run_label_agreement(slip_values, first.runs[keep], classes),
        "signals": next((b.signals for b in built.values() if b.signals), {}),
        "label_sources": sorted(ds.label_sources), "dropped": ds.dropped, "notes": ds.notes,
    }
    if group == "terrain" or ds.runs[0].meta.get("terrain"):
        terr, n = np.unique(first.terrains[keep], return_counts=True)
        dataset["terrain_counts"] = {str(t): int(c) for t, c in zip(terr, n)}
    protocol_used = {**protocol.to_dict(), "group": group if split != "random" else None, "max_samples": max_samples}
    study = study_document("slip", dataset, protocol_used, {k: b.describe() for k, b in built.items()}, results,
                           timer.seconds, target=target, epochs=epochs, device=device)
    return study


def fit(data, out, model: str = "svm", input: str = "filtered", seed: int = 0, epochs: int | None = None,
        max_samples: int | None = None, settings: SlipSettings = SlipSettings(),
        mapping: LogMapping | None = None, target: str = "class", device: str = "cpu",
        show_progress: bool = True) -> Path:
    """Train one model on all labelled samples and save it with its preprocessing, channels and thresholds."""
    _check_choices([model], [input], "run", target)
    ds = load(data, mapping)
    classes = settings.classes
    inp = build_inputs(ds, input, settings.n_w, settings.window)
    keep = subsample(len(inp.slip), max_samples, seed)
    y = classes.classify(inp.slip[keep])
    task = "regress" if target == "slip" else "classify"
    est = make_factory(model, len(classes.names), seed, epochs, device, task=task)(0)
    fit_with_progress(est, inp.X[keep], inp.slip[keep] if task == "regress" else y, f"fitting {model} on {input}",
                      show_progress)
    meta = {"study": "slip", "input": input, "target": target, "classes": classes.to_dict(), "n_w": settings.n_w,
            "window": settings.window, "signals": inp.signals, "channels": inp.channels,
            "trained_on": {"source": ds.source, "n_samples": int(len(keep)),
                           "class_counts": {n: int((y == i).sum()) for i, n in enumerate(classes.names)}}}
    save_model(est, Path(out), meta)
    return Path(out)


def load_slip_model(model_dir):
    """A saved slip model, its meta and its classes."""
    est, meta = load_study_model(model_dir, "slip", "slip")
    classes = SlipClasses(tuple(meta["classes"]["thresholds"]), tuple(meta["classes"]["names"]))
    return est, meta, classes


def _model_inputs(model_dir, data, mapping, labelled_only: bool):
    est, meta, classes = load_slip_model(model_dir)
    ds = load(data, mapping, require_slip=labelled_only)
    inp = build_inputs(ds, meta["input"], meta["n_w"], meta["window"], labelled_only=labelled_only)
    if inp.signals != meta["signals"]:
        diff = [f"{k}: model {meta['signals'][k]!r}, data {inp.signals.get(k)!r}" for k in meta["signals"]
                if inp.signals.get(k) != meta["signals"][k]]
        raise DeepterraError(f"{ds.source}: channels differ from the model's training data ({'; '.join(diff)})")
    if inp.channels != meta.get("channels", inp.channels):
        missing = sorted(set(meta["channels"]) - set(inp.channels))
        extra = sorted(set(inp.channels) - set(meta["channels"]))
        raise DeepterraError(f"{ds.source}: input {meta['input']} channels differ from the model's "
                             f"(missing {', '.join(missing) or 'none'}; not in the model {', '.join(extra) or 'none'})")
    return est, meta, classes, inp


def _predict_classes(est, meta, classes, X) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Classes, probabilities (classifiers) and slip values (regressors)."""
    if meta.get("target", "class") == "slip":
        values = est.predict(X)
        return classes.classify(np.clip(values, 0, 1)), None, values
    proba = est.predict_proba(X)
    return proba.argmax(axis=1), proba, None


def score(model_dir, data, mapping: LogMapping | None = None) -> dict:
    """Accuracy and confusion matrix of a saved model on labelled data (a regressor adds MAE, RMSE, R²)."""
    est, meta, classes, inp = _model_inputs(model_dir, data, mapping, labelled_only=True)
    y = classes.classify(inp.slip)
    pred, _, values = _predict_classes(est, meta, classes, inp.X)
    res = score_classes(y, pred, list(classes.names))
    if values is not None:
        res.update(regression_metrics(inp.slip, values))
    return res


def predict(model_dir, data, out, mapping: LogMapping | None = None) -> Path:
    """Per-sample class and probabilities (or predicted slip) for every sample of every run, written atomically."""
    est, meta, classes, inp = _model_inputs(model_dir, data, mapping, labelled_only=False)
    pred, proba, values = _predict_classes(est, meta, classes, inp.X)
    truth_class = np.where(np.isfinite(inp.slip), classes.classify(np.nan_to_num(inp.slip)), -1)
    out = Path(out)
    with atomic_open(out, newline="") as fh:
        w = csv.writer(fh)
        tail = ["slip"] if values is not None else [f"p_{n}" for n in classes.names]
        w.writerow(["run", "time", "slip_true", "class_true", "class", *tail])
        for i in range(len(pred)):
            truth = inp.slip[i]
            cells = [f"{values[i]:.4f}"] if values is not None else [f"{p:.4f}" for p in proba[i]]
            w.writerow([inp.runs[i], f"{inp.time[i]:.4f}", "" if not np.isfinite(truth) else f"{truth:.4f}",
                        classes.names[truth_class[i]] if truth_class[i] >= 0 else "", classes.names[int(pred[i])],
                        *cells])
    return out
