"""Terrain classification from proprioception (IMU, motor current, wheel odometry): the BorealTC benchmark.

Python API behind ``deepterra proprio …``. The signal-log model, the window inputs and the protocol are the
slip study's; what differs is the label — the terrain of the experiment a window was cut from — and which
windows are cut (every ``stride`` samples, each ``window`` samples long)::

    from deepterra.studies.proprio import ProprioStudy
    ProprioStudy().evaluate("borealtc", "out/borealtc", models=["gbm"])                       # by experiment
    ProprioStudy(protocol="borealtc").evaluate("borealtc", "out/b2", models=["gbm"])         # theirs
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
from ..paths import atomic_open
from .base import register_study
from .common import score_classes
from .signal_logs import SignalLogStudy

MODELS = ("svm", "mlp", "dnn", "cnn1d", "mcs_cnn", "gbm", "tcn")
INPUTS = ("proprio", "signals")
PROTOCOLS = ("experiment", "random", "borealtc")
PARTITION = 5.0  # s, BorealTC's partitions
#: What LaRocque et al. (IROS 2024) report on BorealTC under their protocol (window accuracy; their
#: repository's metrics/): the multi-channel-spectrogram CNN, Mamba, and an SVM.
PUBLISHED = {"CNN (spectrogram)": 0.9396, "Mamba": 0.9351, "SVM": 0.7804}
#: The project's settings for its models on this task (spectral band energies matter for terrain).
MODEL_PARAMS = {"gbm": {"spectral_bands": 8, "max_iter": 200}}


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


@register_study
class ProprioStudy(SignalLogStudy):
    """The terrain of the experiment each window was cut from, a window of ``window`` samples every ``stride``,
    under ``protocol`` "experiment" (the paper's ten hold-out runs, whole experiments on one side: the default),
    "random" (windows at random) or "borealtc" (the published protocol)."""

    name, kind = "proprio", "terrain-from-proprioception"
    models, inputs = MODELS, INPUTS
    default_models, default_inputs = ("svm", "mcs_cnn", "gbm"), ("proprio",)
    title = "Terrain from proprioception"
    model_params = MODEL_PARAMS

    def __init__(self, protocol: str = "experiment", window: int = 170, stride: int = 10,
                 max_samples: int | None = None):
        if protocol not in PROTOCOLS:
            raise DeepterraError(f"--protocol {protocol!r}: expected one of {', '.join(PROTOCOLS)}")
        if window < 2 or stride < 1:
            raise DeepterraError(f"--window {window} / --stride {stride}: expected a window of at least 2 samples "
                                 "and a stride of at least 1")
        self.protocol_name, self.window, self.stride, self.max_samples = protocol, window, stride, max_samples

    def load(self, data, everything: bool = False) -> SignalDataset:
        """``"borealtc"`` (under the data root) or a folder in the BorealTC layout."""
        return load_borealtc(resolve(str(data)))

    def build(self, ds, kind, everything: bool = False) -> SignalInputs:
        short = [r for r in ds.runs if len(r) < self.window]
        if short:
            raise DeepterraError(f"{short[0].meta.get('file', short[0].run_id)}: {len(short[0])} samples, shorter "
                                 f"than one window of {self.window}: expected every experiment to hold at least one window")
        partition = PARTITION if self.protocol_name == "borealtc" else None
        return build_inputs(ds, kind, width=self.window, select=_select(self.window, self.stride, partition))

    def classes(self, ds) -> list[str]:
        return sorted({r.meta["terrain"] for r in ds.runs})

    def labels(self, inp, classes) -> np.ndarray:
        """The class of each window: its experiment's terrain."""
        index = {c: i for i, c in enumerate(classes)}
        unknown = sorted(set(inp.terrains) - set(index))
        if unknown:
            raise DeepterraError(f"terrain {unknown[0]!r} is not one of the model's classes ({', '.join(classes)})")
        return np.array([index[t] for t in inp.terrains])

    def groups(self, inp) -> np.ndarray:
        if self.protocol_name == "borealtc":
            part = np.floor(inp.time / PARTITION).astype(int)
            return np.array([f"{r}#{p}" for r, p in zip(inp.runs, part)], dtype=object)
        return inp.runs

    def protocol(self, runs, seed) -> Protocol:
        split = {"experiment": "grouped", "random": "random", "borealtc": "stratified-folds"}[self.protocol_name]
        return Protocol(runs=runs, split=split, seed=seed)

    def describe_protocol(self, protocol) -> dict:
        return {**protocol.to_dict(), "protocol": self.protocol_name,
                "group": {"experiment": "experiment", "random": None, "borealtc": "5 s partition"}[self.protocol_name]}

    def describe_data(self, ds, inp, keep) -> dict:
        return {"n_experiments": len(ds.runs), "window_samples": self.window, "stride_samples": self.stride,
                "published": PUBLISHED}

    def model_meta(self, ds, inp) -> dict:
        return {"classes": self.classes(ds), "window": self.window, "stride": self.stride}

    def for_model(self, meta) -> "ProprioStudy":
        return ProprioStudy(window=meta["window"], stride=meta["stride"])

    def score(self, model_dir, data) -> dict:
        """Window accuracy and confusion matrix on a labelled folder; refuses terrains the model does not know."""
        est, meta, inp, study = self.model_inputs(model_dir, data)
        return score_classes(study.labels(inp, meta["classes"]), est.predict_proba(inp.X).argmax(axis=1),
                             meta["classes"])

    def predict(self, model_dir, data, out) -> Path:
        """Terrain and probabilities per window (experiment, end time), written atomically as CSV."""
        est, meta, inp, _ = self.model_inputs(model_dir, data)
        proba = est.predict_proba(inp.X)
        out = Path(out)
        with atomic_open(out, newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["experiment", "time", "terrain_true", "terrain", *[f"p_{c}" for c in meta["classes"]]])
            for i in range(len(proba)):
                w.writerow([inp.runs[i], f"{inp.time[i]:.3f}", inp.terrains[i], meta["classes"][int(proba[i].argmax())],
                            *[f"{p:.4f}" for p in proba[i]]])
        return out

    def caption(self, doc) -> str:
        ds, pr = doc["dataset"], doc["protocol"]
        published = ", ".join(f"{k} {100 * v:.2f} %" for k, v in ds["published"].items())
        return (f"Terrain from proprioception on {ds['name']} ({ds['n_samples']} windows of {ds['window_samples']} "
                f"samples from {ds['n_experiments']} experiments, {len(ds['classes'])} terrains), {pr['runs']} runs "
                f"split by {pr['group']} (no window of a test experiment seen in training). Published on this data "
                f"under its authors' own protocol (one drive on both sides of the split): {published}.")

    def report_figures(self, doc, paths):
        accuracy, *rest = super().report_figures(doc, paths)
        return [accuracy, self.best_confusion(doc, paths), *rest]
