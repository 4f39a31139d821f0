"""Terrain classification from proprioception (IMU, motor current, wheel odometry): the BorealTC benchmark.

Python API behind ``deepterra proprio …``. The signal-log model, the window inputs and the protocol are the
slip study's; what differs is the label — the terrain of the experiment a window was cut from — and which
windows are cut (every ``stride`` samples, each ``window`` samples long)::

    from deepterra.studies import proprio
    study = proprio.evaluate("borealtc", models=["gbm"], out="out/borealtc")                 # by experiment
    study = proprio.evaluate("borealtc", models=["gbm"], protocol="borealtc", out="out/b2")   # theirs
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from ..data.borealtc import load_borealtc
from ..data.sources import resolve
from ..data.signals import SignalDataset
from ..errors import DeepterraError
from ..evaluation.protocol import Protocol
from ..features.signals import SignalInputs, build_inputs
from ..models.persist import save_model
from ..paths import atomic_open
from ..progress import progress_bar
from .common import (Timer, check_models, evaluate_study, fit_with_progress, load_study_model, make_factory, run_grid,
                     score_classes, study_document, subsample)

MODELS = ("svm", "mlp", "dnn", "cnn1d", "mcs_cnn", "gbm", "tcn")
INPUTS = ("proprio", "signals")
PROTOCOLS = ("experiment", "random", "borealtc")
PARTITION = 5.0  # s, BorealTC's partitions
#: What LaRocque et al. (IROS 2024) report on BorealTC under their protocol (window accuracy; their
#: repository's metrics/): the multi-channel-spectrogram CNN, Mamba, and an SVM.
PUBLISHED = {"CNN (spectrogram)": 0.9396, "Mamba": 0.9351, "SVM": 0.7804}
#: The project's settings for its models on this task (spectral band energies matter for terrain).
MODEL_PARAMS = {"gbm": {"spectral_bands": 8, "max_iter": 200}, "svm": {"probability": False}}


def load(data) -> SignalDataset:
    """``"borealtc"`` (under the data root) or a folder in the BorealTC layout."""
    return load_borealtc(resolve(str(data)))


def _select(window: int, stride: int, partition: float | None):
    """Window ends every ``stride`` samples once a whole window exists; with ``partition`` only windows that
    lie inside one partition of that many seconds (BorealTC cuts windows within its partitions)."""
    def select(run):
        keep = np.zeros(len(run), bool)
        keep[window - 1::stride] = True
        if partition:
            part = np.floor(run.time / partition)
            start = np.maximum(np.arange(len(run)) - window + 1, 0)
            keep &= part == part[start]
        return keep
    return select


def windows(ds: SignalDataset, kind: str, window: int, stride: int, partition: float | None = None) -> SignalInputs:
    if window < 2 or stride < 1:
        raise DeepterraError(f"--window {window} / --stride {stride}: expected a window of at least 2 samples "
                             "and a stride of at least 1")
    short = [r for r in ds.runs if len(r) < window]
    if short:
        raise DeepterraError(f"{short[0].meta.get('file', short[0].run_id)}: {len(short[0])} samples, shorter than one "
                             f"window of {window}: expected every experiment to hold at least one window")
    return build_inputs(ds, kind, width=window, select=_select(window, stride, partition))


def labels(inp: SignalInputs, classes: list[str]) -> np.ndarray:
    """The class of each window: its experiment's terrain."""
    index = {c: i for i, c in enumerate(classes)}
    unknown = sorted(set(inp.terrains) - set(index))
    if unknown:
        raise DeepterraError(f"terrain {unknown[0]!r} is not one of the model's classes ({', '.join(classes)})")
    return np.array([index[t] for t in inp.terrains])


def _groups(inp: SignalInputs, protocol: str) -> np.ndarray | None:
    if protocol == "borealtc":
        part = np.floor(inp.time / PARTITION).astype(int)
        return np.array([f"{r}#{p}" for r, p in zip(inp.runs, part)], dtype=object)
    return inp.runs


def evaluate(data, out, **kwargs) -> dict:
    return evaluate_study(run_study, data, out, **kwargs)


def run_study(data, models=("svm", "mcs_cnn", "gbm"), inputs=("proprio",), protocol: str = "experiment",
              runs: int = 10, seed: int = 0, epochs: int | None = None, window: int = 170, stride: int = 10,
              max_samples: int | None = None, device: str = "cpu", show_progress: bool = True, store=None) -> dict:
    """The study's results object: ``protocol`` "experiment" (the paper's ten hold-out runs, whole experiments on
    one side: the default), "random" (windows at random) or "borealtc" (the published protocol)."""
    models, inputs = list(models), list(inputs)
    check_models(models, MODELS)
    bad = [i for i in inputs if i not in INPUTS]
    if bad:
        raise DeepterraError(f"--inputs: unknown {', '.join(bad)}; expected one of {', '.join(INPUTS)}")
    if protocol not in PROTOCOLS:
        raise DeepterraError(f"--protocol {protocol!r}: expected one of {', '.join(PROTOCOLS)}")
    split = {"experiment": "grouped", "random": "random", "borealtc": "stratified-folds"}[protocol]
    proto = Protocol(runs=runs, split=split, seed=seed)
    with Timer() as timer:
        ds = load(data)
        classes = sorted({r.meta["terrain"] for r in ds.runs})
        partition = PARTITION if protocol == "borealtc" else None
        built = {k: windows(ds, k, window, stride, partition) for k in inputs}
        first = built[inputs[0]]
        keep = subsample(len(first.time), max_samples, seed)
        y = labels(first, classes)[keep]
        groups = _groups(first, protocol)[keep]
        with progress_bar(show_progress) as bar:
            results = run_grid([(m, k) for m in models for k in inputs], {k: b.X[keep] for k, b in built.items()},
                               y, groups, proto, len(classes), bar, epochs, device, model_params=MODEL_PARAMS,
                               store=store)
    counts = np.bincount(y, minlength=len(classes))
    dataset = {"name": ds.name, "source": ds.source, "n_samples": int(len(y)), "n_groups": int(len(np.unique(groups))),
               "n_experiments": len(ds.runs), "classes": classes,
               "class_counts": {c: int(n) for c, n in zip(classes, counts)},
               "baseline": {"majority_class": classes[int(counts.argmax())], "accuracy": float(counts.max() / counts.sum())},
               "window_samples": window, "stride_samples": stride, "dropped": ds.dropped, "notes": ds.notes,
               "published": PUBLISHED}
    protocol_used = {**proto.to_dict(), "protocol": protocol,
                     "group": {"experiment": "experiment", "random": None, "borealtc": "5 s partition"}[protocol],
                     "max_samples": max_samples}
    return study_document("proprio", dataset, protocol_used, {k: b.describe() for k, b in built.items()}, results,
                          timer.seconds, epochs=epochs, device=device)


def fit(data, out, model: str = "gbm", input: str = "proprio", seed: int = 0, epochs: int | None = None,
        window: int = 170, stride: int = 10, device: str = "cpu", show_progress: bool = True) -> Path:
    """Train one model on every window of every experiment and save it with its channels and classes."""
    check_models([model], MODELS)
    if input not in INPUTS:
        raise DeepterraError(f"--input {input!r}: expected one of {', '.join(INPUTS)}")
    ds = load(data)
    classes = sorted({r.meta["terrain"] for r in ds.runs})
    inp = windows(ds, input, window, stride)
    est = make_factory(model, len(classes), seed, epochs, device, **{k: v for k, v in MODEL_PARAMS.get(model, {}).items()
                                                                       if k != "probability"})(0)
    fit_with_progress(est, inp.X, labels(inp, classes), f"fitting {model} on {input}", show_progress)
    meta = {"study": "proprio", "input": input, "classes": classes, "window": window, "stride": stride,
            "channels": inp.channels,
            "trained_on": {"source": ds.source, "n_samples": int(len(inp.time)), "experiments": len(ds.runs)}}
    save_model(est, Path(out), meta)
    return Path(out)


def load_proprio_model(model_dir):
    return load_study_model(model_dir, "proprio", "terrain-from-proprioception")


def _model_windows(model_dir, data):
    est, meta = load_proprio_model(model_dir)
    ds = load(data)
    inp = windows(ds, meta["input"], meta["window"], meta["stride"])
    if inp.channels != meta["channels"]:
        missing = sorted(set(meta["channels"]) - set(inp.channels))
        raise DeepterraError(f"{ds.source}: channels differ from the model's (missing {', '.join(missing) or 'none'})")
    return est, meta, inp


def score(model_dir, data) -> dict:
    """Window accuracy and confusion matrix on a labelled folder; refuses terrains the model does not know."""
    est, meta, inp = _model_windows(model_dir, data)
    return score_classes(labels(inp, meta["classes"]), est.predict_proba(inp.X).argmax(axis=1), meta["classes"])


def predict(model_dir, data, out) -> Path:
    """Terrain and probabilities per window (experiment, end time), written atomically as CSV."""
    est, meta, inp = _model_windows(model_dir, data)
    proba = est.predict_proba(inp.X)
    out = Path(out)
    with atomic_open(out, newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["experiment", "time", "terrain_true", "terrain", *[f"p_{c}" for c in meta["classes"]]])
        for i in range(len(proba)):
            w.writerow([inp.runs[i], f"{inp.time[i]:.3f}", inp.terrains[i], meta["classes"][int(proba[i].argmax())],
                        *[f"{p:.4f}" for p in proba[i]]])
    return out
