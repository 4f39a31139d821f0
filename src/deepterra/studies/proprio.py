"""Terrain classification from proprioception (IMU, motor current, wheel odometry): any robot's terrain logs,
and the BorealTC benchmark.

Python API behind ``deepterra proprio …``. The signal-log model, the window inputs and the protocol are the
slip study's; what differs is the label — the terrain a window was driven on (its folder's, or its samples' in a
label column) — and which windows are cut (every ``stride``, each ``window`` long, in samples or seconds)::

    from deepterra.studies.proprio import ProprioStudy
    ProprioStudy().evaluate("borealtc", "out/borealtc", models=["gbm"])                       # by experiment
    ProprioStudy(protocol="borealtc").evaluate("borealtc", "out/b2", models=["gbm"])         # theirs
    ProprioStudy(window="2s", smooth="5s").evaluate("my_logs", "out/mine")  # <terrain>/<run>.csv
"""

from __future__ import annotations

import copy
import csv
import warnings
from collections import deque
from dataclasses import replace
from pathlib import Path
from typing import Annotated

import numpy as np

from ..data.signals import SignalDataset
from ..data.timebase import RATE_TOLERANCE, Span, common_rate
from ..errors import DataWarning, DeepterraError
from ..evaluation.drives import DriveScores, smooth_proba
from ..evaluation.protocol import Protocol
from ..features.signals import SignalInputs, build_inputs
from ..paths import atomic_open, sha256_file
from .base import Section, register_study
from .choice import Candidate
from .common import answers, score_classes
from .options import EVALUATE, PREDICT, SCORE, Opt
from .profiles import Profile
from .signal_logs import LogMappingOption, OnlineSignalEstimator, SignalLogStudy

MODELS = ("svm", "mlp", "dnn", "cnn1d", "mcs_cnn", "gbm", "tcn")
INPUTS = ("proprio", "signals")
PROTOCOLS = ("experiment", "random", "borealtc")
PARTITION = 5.0  # s, BorealTC's partitions
#: What LaRocque et al. (IROS 2024) report on BorealTC under their protocol (window accuracy; their
#: repository's metrics/): the multi-channel-spectrogram CNN, Mamba, and an SVM.
PUBLISHED = {"CNN (spectrogram)": 0.9396, "Mamba": 0.9351, "SVM": 0.7804}
#: The project's settings for its models on this task (spectral band energies matter for terrain).
MODEL_PARAMS = {"gbm": {"spectral_bands": 8, "max_iter": 200}}
DEFAULT_WINDOW = "1.7s"  # BorealTC's
#: The windows ``fit --model auto`` compares where none is given (the issue's 1 to 5 s).
AUTO_WINDOWS = ("1s", "1.7s", "3s", "5s")
#: The report's terrain-from-proprioception section also shows the answer smoothed along each drive over this span.
REPORT_SMOOTH = "5s"


def smoothing_span(smooth: str | float | Span | None) -> Span | None:
    """How far back a drive's answers are averaged: seconds ("5s", or a number of seconds), or None."""
    if smooth is None:
        return None
    span = Span(float(smooth), seconds=True) if isinstance(smooth, (int, float)) else Span.parse(smooth, "smooth")
    if not span.seconds:
        raise DeepterraError(f"smooth {smooth!r}: expected seconds (5s): how far back a drive's answers are averaged")
    return span


class WindowSelection:
    """Window ends every ``stride`` samples once a whole window exists, on one terrain throughout (windows that
    straddle a change of the label are dropped and counted in ``straddling``); with ``partition`` only windows
    inside one partition of that many seconds (BorealTC cuts windows within its partitions)."""

    def __init__(self, window: int, stride: int, partition: float | None):
        self.window, self.stride, self.partition = window, stride, partition
        self._straddling: dict[str, int] = {}  # by run: a run may be asked twice

    @property
    def straddling(self) -> int:
        return sum(self._straddling.values())

    def __call__(self, run) -> np.ndarray:
        keep = np.zeros(len(run), bool)
        keep[self.window - 1 :: self.stride] = True
        start = np.maximum(np.arange(len(run)) - self.window + 1, 0)
        if self.partition:
            part = np.floor(run.time / self.partition)
            keep &= part == part[start]
        terrain = run.terrain
        changes = np.concatenate([[0], np.cumsum(terrain[1:] != terrain[:-1])])
        one = changes == changes[start]
        self._straddling[run.run_id] = int((keep & ~one).sum())
        return keep & one


@register_study
class ProprioStudy(SignalLogStudy):
    """The terrain of the experiment each window was cut from, a window of ``window`` samples every ``stride``,
    under ``protocol`` "experiment" (the paper's ten hold-out runs, whole experiments on one side: the default),
    "random" (windows at random) or "borealtc" (the published protocol)."""

    name, kind = "proprio", "terrain-from-proprioception"
    summary = "Terrain classification from proprioception: IMU, motor current, wheel odometry, from any robot's logs."
    models, inputs = MODELS, INPUTS
    #: The paper's SVM, BorealTC's CNN and the project's GBM (the report's section too).
    default_models, default_inputs = ("svm", "mcs_cnn", "gbm"), ("proprio",)
    about_models = "svm, mlp, dnn, cnn1d: the paper's; mcs_cnn: BorealTC's spectrogram CNN; gbm, tcn: the project's"
    about_inputs = "proprio: every channel and derived ones; signals: the measured channels"
    default_fit = ("auto", "proprio")
    data_help = (
        "'borealtc' (under $DEEPTERRA_DATA), a folder per terrain (<terrain>/<run>.csv|.parquet|.mcap, the "
        "folder name the label), logs with a label column ([log] terrain = ...), or BorealTC's layout "
        "(<TERRAIN>/imu_NN.csv + pro_NN.csv)"
    )
    sample_unit = "windows"
    predict_columns = "CSV: experiment, time, terrain_true, terrain, p_<class>…"
    command_help = {
        "evaluate": "Compare models under a protocol; writes OUT/results.json and figures.",
        "fit": "Train one model on every window and save it with its channels, terrain classes and sample rate.",
        "score": "Window accuracy and confusion matrix of a saved model on labelled logs.",
        "predict": "Terrain and class probabilities per window (terrain labels optional).",
    }
    title = "Terrain from proprioception"
    model_params = MODEL_PARAMS

    def __init__(
        self,
        protocol: Annotated[
            str,
            Opt(
                "experiment (ten hold-out runs, whole experiments on one side: leak-free), random (windows at random) "
                "or borealtc (the published protocol: 5 s partitions in 5 stratified folds)",
                (EVALUATE,),
            ),
        ] = "experiment",
        window: Annotated[
            int | str | Span | None,
            Opt(
                "window length: seconds (1.7s, BorealTC's, the default), at the logs' measured rate, or samples (170); "
                f"with --model auto and no window, chosen among {', '.join(AUTO_WINDOWS)} on your data"
            ),
        ] = None,
        stride: Annotated[int | str | Span, Opt("between window ends: seconds (0.1s) or samples (10)")] = "0.1s",
        max_samples: Annotated[int | None, Opt("random subset of windows; 0 = all", (EVALUATE,))] = None,
        mapping: LogMappingOption = None,
        smooth: Annotated[
            str | Span | None,
            Opt(
                "also the answer smoothed along each drive: the mean of its window probabilities since at most this "
                "long ago (5s), reported as its own row",
                (EVALUATE, SCORE, PREDICT),
            ),
        ] = None,
        rate_hz: float | None = None,
    ):
        if protocol not in PROTOCOLS:
            raise DeepterraError(f"protocol {protocol!r}: expected one of {', '.join(PROTOCOLS)}", parameter="protocol")
        self.window_given = window is not None  # else auto may choose it
        self.window_span = Span.parse(DEFAULT_WINDOW if window is None else window, "window")
        self.stride_span = Span.parse(stride, "stride")
        self.smooth = smoothing_span(smooth)
        self.protocol_name, self.max_samples, self.mapping = protocol, max_samples or None, mapping
        self.rate_hz = rate_hz  # a saved model's: new data must be on the same clock
        self.short_runs: dict[str, int] = {}  # runs shorter than a window, left out by build

    def auto_candidates(self, ds) -> list[Candidate]:
        """GBM on the proprio input at each of :data:`AUTO_WINDOWS` (or at the window given), the shortest first (it
        sets the thinning, see :mod:`.choice`); the measured channels alone (``signals``) measured no better on
        BorealTC (79.2 % against 80.4 % at 1.7 s) and are left out of the budget."""
        windows = [str(self.window_span)] if self.window_given else list(AUTO_WINDOWS)
        return [Candidate("gbm", "proprio", {"window": w}) for w in windows]

    def variant(self, window=None) -> ProprioStudy:
        """This study with another window."""
        out = copy.copy(self)
        if window is not None:
            out.window_span, out.window_given = Span.parse(window, "window"), True
        return out

    def thinned(self, every: int) -> ProprioStudy:
        """This study cutting a window every ``every`` strides: the inner fits' share, cut rather than built whole."""
        out = copy.copy(self)
        out.stride_span = Span(self.stride_span.value * every, self.stride_span.seconds)
        return out

    def load(self, data, everything: bool = False) -> SignalDataset:
        """``"borealtc"`` (under the data root), a folder per terrain, a folder in the BorealTC layout, or logs with
        a label column (see :func:`deepterra.data.sources.load_terrain_dataset`)."""
        from ..data.sources import load_terrain_dataset  # the loaders (pandas): once there is data to read

        return load_terrain_dataset(data, self.mapping, require_label=not everything)

    def spans(self, ds) -> tuple[int, int, float]:
        """(window, stride) in samples and the data's one sample rate [Hz] (refused where runs differ)."""
        rate = common_rate(ds.runs)
        if self.rate_hz and abs(rate / self.rate_hz - 1) > RATE_TOLERANCE:
            raise DeepterraError(
                f"{ds.source}: samples at {rate:.1f} Hz, the model was trained at {self.rate_hz:.1f} Hz: "
                "expected the same clock (set rate in [log] of the mapping to resample)"
            )
        window, stride = self.window_span.samples(rate), self.stride_span.samples(rate)
        if window < 2 or stride < 1:
            raise DeepterraError(
                f"window {self.window_span} / stride {self.stride_span}: at {rate:g} Hz, {window} and "
                f"{stride} samples; expected a window of at least 2 samples and a stride of at least 1"
            )
        return window, stride, rate

    def build(self, ds, kind, everything: bool = False) -> SignalInputs:
        """The windows of every run that holds one; shorter runs are left out, counted and named in one line
        (refused where no run holds a window)."""
        window, stride, rate = self.spans(ds)
        short = [r for r in ds.runs if len(r) < window]
        at = f"{window} samples ({window / rate:.2f} s at {rate:.1f} Hz)"
        if len(short) == len(ds.runs):
            longest = max(ds.runs, key=len)
            raise DeepterraError(
                f"{ds.source}: no run holds one window of {at}; the longest, {longest.run_id}, has {len(longest)} "
                "samples: expected runs of at least one window (a shorter --window?)"
            )
        self.short_runs = {r.run_id: len(r) for r in short}
        if short:
            named = ", ".join(f"{r.run_id} ({len(r)} samples)" for r in short[:3])
            more = f" and {len(short) - 3} more" if len(short) > 3 else ""
            warnings.warn(
                DataWarning(
                    f"{ds.source}: left out {len(short)} of {len(ds.runs)} runs shorter than one window of {at}: "
                    f"{named}{more}"
                )
            )
            ds = replace(ds, runs=[r for r in ds.runs if len(r) >= window])
        partition = PARTITION if self.protocol_name == "borealtc" else None
        self.selection = WindowSelection(window, stride, partition)
        return build_inputs(ds, kind, width=window, select=self.selection)

    def classes(self, ds) -> list[str]:
        found = sorted({str(t) for r in ds.runs for t in np.unique(r.terrain) if t})
        if len(found) < 2:
            raise DeepterraError(
                f"{ds.source}: only terrain {found[0] if found else 'none'!r} labelled: expected at least two terrains"
            )
        return found

    def labels(self, inp, classes) -> np.ndarray:
        """The class of each window: the terrain it was driven on."""
        index = {c: i for i, c in enumerate(classes)}
        unknown = np.flatnonzero([t not in index for t in inp.terrains])
        if len(unknown):
            i = unknown[0]
            raise DeepterraError(
                f"{inp.runs[i]} at {inp.time[i]:.2f} s: terrain {inp.terrains[i]!r} is not one of the "
                f"model's classes ({', '.join(classes)})"
            )
        return np.array([index[t] for t in inp.terrains])

    def groups(self, inp) -> np.ndarray:
        if self.protocol_name == "borealtc":
            part = np.floor(inp.time / PARTITION).astype(int)
            return np.array([f"{r}#{p}" for r, p in zip(inp.runs, part)], dtype=object)
        return inp.runs

    def curve_groups(self, inp) -> tuple[np.ndarray, str]:
        return inp.runs, "experiments"

    def protocol(self, runs, seed) -> Protocol:
        split = {"experiment": "grouped", "random": "random", "borealtc": "stratified-folds"}[self.protocol_name]
        return Protocol(runs=runs, split=split, seed=seed)

    def describe_protocol(self, protocol) -> dict:
        return {
            **protocol.to_dict(),
            "protocol": self.protocol_name,
            "group": {"experiment": "experiment", "random": None, "borealtc": "5 s partition"}[self.protocol_name],
        }

    def grid_options(self, inp, keep) -> dict:
        return {
            "drives": DriveScores(
                inp.runs[keep], inp.time[keep], self.smooth.value if self.smooth is not None else None
            )
        }

    def describe_data(self, ds, inp, keep) -> dict:
        window, stride, rate = self.spans(ds)
        d = {
            **super().describe_data(ds, inp, keep),
            "n_experiments": len(ds.runs) - len(self.short_runs),
            "short_runs_left_out": self.short_runs,
            "window_samples": window,
            "stride_samples": stride,
            "rate_hz": rate,
            "window_seconds": window / rate,
            "stride_seconds": stride / rate,
            "window": str(self.window_span),
            "stride": str(self.stride_span),
            "straddling_windows_dropped": self.selection.straddling,
            "signals": inp.signals,
            "label_sources": sorted(ds.label_sources),
        }
        if ds.layout == "borealtc":
            d["published"] = PUBLISHED
        return d

    def model_meta(self, ds, inp) -> dict:
        window, stride, rate = self.spans(ds)
        return {
            **super().model_meta(ds, inp),
            "classes": self.classes(ds),
            "window": window,
            "stride": stride,
            "rate_hz": rate,
        }

    def for_model(self, meta) -> ProprioStudy:
        return ProprioStudy(
            window=meta["window"],
            stride=meta["stride"],
            mapping=self.mapping,
            smooth=self.smooth,
            rate_hz=meta.get("rate_hz"),
        )

    def score(self, model_dir, data) -> dict:
        """Window accuracy and confusion matrix on a labelled folder (``smooth``: and the smoothed answer's);
        refuses a terrain the model does not know, naming both class sets."""
        est, meta, inp, study = self.model_inputs(model_dir, data)
        model_classes = meta["classes"]
        found = sorted({str(t) for t in np.unique(inp.terrains) if t})
        if not set(found) <= set(model_classes):
            raise DeepterraError(
                f"{data}: terrains {', '.join(found)}; the model knows {', '.join(model_classes)}: "
                "expected the model's classes (or some of them)"
            )
        proba = est.predict_proba(inp.X)
        y = study.labels(inp, model_classes)
        res = score_classes(y, proba.argmax(axis=1), model_classes)
        if study.smooth is not None:
            smoothed = smooth_proba(proba, inp.runs, inp.time, study.smooth.value).argmax(axis=1)
            res["smoothed"] = {"seconds": study.smooth.value, **score_classes(y, smoothed, model_classes)}
        return res

    def predict(self, model_dir, data, out, min_confidence: float | None = None) -> Path:
        """Terrain and probabilities per window (run, end time), written atomically as CSV; ``smooth`` adds the
        smoothed answer; below ``min_confidence`` the terrain is "abstain"."""
        est, meta, inp, study = self.model_inputs(model_dir, data, everything=True)
        classes = meta["classes"]
        proba = est.predict_proba(inp.X)
        terrain = answers(proba, classes, min_confidence)
        smoothed = None if study.smooth is None else smooth_proba(proba, inp.runs, inp.time, study.smooth.value)
        smoothed_terrain = None if smoothed is None else answers(smoothed, classes, min_confidence)
        out = Path(out)
        with atomic_open(out, newline="") as fh:
            w = csv.writer(fh)
            w.writerow(
                [
                    "experiment",
                    "time",
                    "terrain_true",
                    "terrain",
                    *[f"p_{c}" for c in classes],
                    *([f"terrain_smoothed_{study.smooth}"] if smoothed is not None else []),
                ]
            )
            for i in range(len(proba)):
                w.writerow(
                    [
                        inp.runs[i],
                        f"{inp.time[i]:.3f}",
                        inp.terrains[i],
                        terrain[i],
                        *[f"{p:.4f}" for p in proba[i]],
                        *([smoothed_terrain[i]] if smoothed is not None else []),
                    ]
                )
        return out

    def score_lines(self, res) -> list[str]:
        smoothed = res.get("smoothed")
        tail = (
            [f"smoothed over {smoothed['seconds']:g} s: accuracy {100 * smoothed['accuracy']:.1f} %"]
            if smoothed
            else []
        )
        return [*super().score_lines(res), *tail]

    @classmethod
    def sections(cls, profile: Profile, data: Path | None, out: Path) -> list[Section]:
        """Beyond the paper, where the data folder holds BorealTC: the paper's SVM, BorealTC's CNN and the project's
        GBM, split by experiment, with the answer smoothed along each drive over 5 s."""
        if data is None or not (Path(data) / "borealtc").exists():
            return []
        boreal = Path(data) / "borealtc"
        return [
            Section(
                "proprio",
                data=boreal,
                models=cls.default_models,
                inputs=None,
                runs=profile.proprio_runs,
                config={"max_samples": profile.proprio_max_samples, "smooth": REPORT_SMOOTH},
                provenance={"borealtc": {"source": str(boreal), "sha256": sha256_file(boreal / "manifest.csv")}},
            )
        ]

    def caption(self, doc) -> str:
        ds, pr = doc.dataset, doc.protocol
        text = (
            f"Terrain from proprioception on {ds['name']} ({ds['n_samples']} windows of {ds['window_samples']} "
            f"samples ({ds.get('window_seconds', float('nan')):.2f} s) from {ds['n_experiments']} runs, "
            f"{len(ds['classes'])} terrains), {pr['runs']} runs split by {pr['group']}"
            + (" (no window of a test drive seen in training)." if pr["group"] == "experiment" else ".")
        )
        if ds.get("published"):
            published = ", ".join(f"{k} {100 * v:.2f} %" for k, v in ds["published"].items())
            text += (
                " Published on this data under its authors' own protocol (one drive on both sides of the "
                f"split): {published}."
            )
        return text

    def report_figures(self, doc, paths):
        accuracy, *rest = super().report_figures(doc, paths)
        drives = (
            [
                (
                    f"{self.title}: the best model's answer along each held-out drive — {doc.dataset['name']}",
                    paths["drives.png"],
                )
            ]
            if "drives.png" in paths
            else []
        )
        return [accuracy, self.best_confusion(doc, paths), *drives, *rest]


class OnlineTerrainEstimator(OnlineSignalEstimator):
    """Terrain from proprioception, per IMU sample: the answer for the window ending at this sample.

    With ``smooth`` (seconds, or "5s") it answers what ``proprio predict --smooth`` does: the mean probabilities of
    the windows ending every ``stride`` samples since at most ``smooth`` ago — the terrain the robot has been on.
    ``min_confidence``: answer "abstain" where the (smoothed) top probability is below it."""

    study = ProprioStudy

    def __init__(
        self,
        model_dir: Path,
        smooth: float | str | None = None,
        min_confidence: float | None = None,
        compile: bool = False,
    ):
        model, meta = ProprioStudy().load_model(Path(model_dir), threads=1, compiled=compile)
        self.classes, self.min_confidence = list(meta["classes"]), min_confidence
        span = smoothing_span(smooth)
        self.smooth = None if span is None else span.value
        super().__init__(model, meta, Path(model_dir), compile)

    def reset(self) -> None:
        super().reset()
        self._n, self._recent = 0, deque()  # samples since the reset; (time, proba) of the stride's windows

    def _answers(self, times, values):
        if self.smooth is None:
            self._n += len(values)
            return super()._answers(times, values)
        return [self._smoothed(t, proba) for t, proba in zip(times, values)]

    def _smoothed(self, t, proba):
        """One window's answer smoothed over the windows since ``smooth`` ago, in order."""
        label = self._label(proba)
        self._n += 1
        window, stride = self.meta["window"], self.meta["stride"]
        if self._n >= window and (self._n - window) % stride == 0:
            self._recent.append((t, proba))
        while self._recent and self._recent[0][0] <= t - self.smooth:
            self._recent.popleft()
        if not self._recent:
            return label, proba
        mean = np.mean([p for _, p in self._recent], axis=0)
        return self._label(mean), mean


ProprioStudy.online_estimator = OnlineTerrainEstimator
