"""The slip-estimation study (the paper's "Wheel slip estimation based on proprioceptive sensing").

Python API behind ``deepterra slip …``::

    from deepterra.studies.slip import SlipStudy
    SlipStudy().evaluate("drive", "out/slip", models=["svm", "cnn1d"], inputs=["filtered", "raw"])
    SlipStudy(group="session").evaluate("drive", "out/slip-proprio", models=["gbm", "tcn"], inputs=["proprio"])

Inputs come from ``deepterra.features.signals`` without labels; this study's labeller turns the ground-truth
slip into classes (``target="class"``) or keeps it as the regression target (``target="slip"``).
"""

from __future__ import annotations

import copy
import csv
import functools
import hashlib
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import numpy as np

from .. import __version__
from ..data.signals import SignalDataset, SlipClasses
from ..data.timebase import Span, common_rate
from ..errors import DeepterraError
from ..evaluation.protocol import Protocol, regression_metrics
from ..features.signals import INPUTS, SignalInputs, build_inputs
from ..paths import atomic_open, sha256_file
from .base import Section, paper_sections, register_study
from .choice import Candidate
from .common import answers, score_classes
from .options import EVALUATE, FIT, Opt
from .profiles import Profile
from .signal_logs import LogMappingOption, OnlineSignalEstimator, SignalLogStudy

PAPER_MODELS = ("svm", "mlp", "dnn", "cnn1d")  # the paper's slip models; mlp30 and mlp15x15 also run
MODELS = PAPER_MODELS + ("gbm", "tcn")  # and the project's own
GROUPS = ("run", "session", "terrain")
TARGETS = ("class", "slip")
#: What labels a sample: its own slip, its steady command step's median slip, or its input window's median slip.
LABELS = ("sample", "step", "window")
#: Commanded-speed roles whose change starts a new steady step within a run.
COMMANDS = ("cmd_speed", "cmd_speed_left", "cmd_speed_right")


def steps(run) -> np.ndarray:
    """The steady command step of each sample: a new one wherever a commanded speed changes (the whole run where
    the log has none: a DRIVE calib step, or a log's ``[log] run``)."""
    change = np.zeros(len(run), bool)
    for role in COMMANDS:
        if role in run.channels:
            change[1:] |= np.diff(run.channels[role]) != 0
    return np.cumsum(change)


def _median_by(slip: np.ndarray, segment: np.ndarray) -> np.ndarray:
    out = np.full(len(slip), np.nan)
    for k in np.unique(segment):
        at = segment == k
        if np.isfinite(slip[at]).any():
            out[at] = np.nanmedian(slip[at])
    return out


def relabel(slip: np.ndarray, run, label: str, width: int) -> np.ndarray:
    """The slip a study labels each sample of ``run`` with (see :data:`LABELS`); NaN where none is known."""
    if label == "step":
        return _median_by(slip, steps(run))
    if label == "window":  # the last ``width`` samples, fewer at the start
        padded = np.concatenate([np.full(width - 1, np.nan), slip])
        windows = padded[np.arange(len(slip))[:, None] + np.arange(width)[None, :]]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # a window with no valid slip is NaN: that is the answer
            return np.nanmedian(windows, axis=1)
    return slip


@dataclass(frozen=True)
class SlipSettings:
    """How slip samples become inputs: class thresholds, the variance window N_w (samples) and the window W of the
    windowed inputs (samples, or seconds such as "1.6s": samples at the data's one sample rate)."""

    thresholds: tuple[float, ...] = (0.3, 0.6)
    n_w: int = 10
    window: int | str = 32

    def __post_init__(self):
        span = Span.parse(self.window, "window")
        if self.n_w < 1 or span.value <= 0:
            raise DeepterraError(f"window lengths must be >= 1 sample, got n_w {self.n_w}, window {self.window}")

    def width(self, ds: SignalDataset) -> int:
        """W in samples for this data (a span in seconds at its runs' one sample rate)."""
        span = Span.parse(self.window, "window")
        return span.samples(common_rate(ds.runs) if span.seconds else None)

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


@functools.cache
def _simulated() -> SignalDataset:
    """The embedded default, simulated once a process (``reproduce`` loads it for three sections)."""
    from ..data.sources import load_signal_dataset
    from ..sim.presets import SOILS, WHEELS
    from ..sim.testbed import simulate

    with tempfile.TemporaryDirectory(prefix="deepterra-sim-") as tmp:
        simulate(Path(tmp) / "single-wheel", SOILS["mars-drift"], WHEELS["msl"], runs=10, seed=0)
        ds = load_signal_dataset(Path(tmp) / "single-wheel")
    ds.name = "single-wheel-sim"
    ds.source = "simulated single-wheel testbed (mars-drift, msl wheel, 10 runs, seed 0)"
    return ds


def run_label_agreement(slip: np.ndarray, runs: np.ndarray, classes: SlipClasses) -> float:
    """Share of samples whose class is that of their run's median slip: how far per-sample labels agree with
    the run they belong to, an upper bound for an estimator that sees each run as one steady condition."""
    return float((classes.classify(slip) == classes.classify(_median_by(slip, runs))).mean())


@register_study
class SlipStudy(SignalLogStudy):
    """Slip classes (or the slip fraction, ``target="slip"``) of every sample with ground-truth slip, split by
    ``group`` (run, session or terrain) under ``split`` (grouped, random, leave-one-out)."""

    name, kind = "slip", "slip"
    summary = "Wheel-slip classification (low <= 30 % < moderate <= 60 % < high) from torque/current and IMU logs."
    models, inputs = MODELS + ("mlp30", "mlp15x15"), INPUTS
    default_models, default_inputs = PAPER_MODELS, ("filtered", "raw")
    about_models = "svm, mlp, dnn, cnn1d: the paper's; gbm, tcn: the project's; mlp30, mlp15x15: the terrain MLPs"
    about_inputs = (
        "filtered: the paper's 4 features; raw: its 4 raw signals; window: the last W samples of them; proprio: the "
        "last W samples of every proprioceptive channel and derived ones; signals: of the measured channels only"
    )
    default_fit = ("auto", "filtered")
    data_help = (
        "A data set name ('sim': the simulated single-wheel testbed; 'drive' or 'drive-current': the DRIVE "
        "field logs under $DEEPTERRA_DATA), a DRIVE folder, or a CSV/Parquet log file or folder of them"
    )
    predict_columns = "CSV file: run, time, slip_true, class_true, class, p_<class>… (or slip, for a regressor)"
    command_help = {
        "evaluate": "Compare models and inputs under the paper's protocol; writes OUT/results.json and PNG figures.",
        "fit": "Train one model on all labelled samples and save it with its preprocessing and class thresholds.",
        "score": "Accuracy and confusion matrix of a saved model on labelled data.",
        "predict": "Per-sample slip class and class probabilities.",
    }
    paper_title = "Slip accuracy, filtered vs raw"
    paper_confusions = (("svm", "filtered"), ("cnn1d", "raw"))
    paper_curve = ("cnn1d", "raw")
    title = "Slip: paper inputs vs proprio, every model"

    def __init__(
        self,
        thresholds: Annotated[tuple[float, ...], Opt("slip class boundaries as fractions")] = (0.3, 0.6),
        n_w: Annotated[int, Opt("samples in the sliding-variance window N_w (filtered input)")] = 10,
        window: Annotated[
            int | str,
            Opt(
                "history W of the 'window' and 'proprio' inputs: samples (32) or seconds (1.6s, at the logs' one rate)"
            ),
        ] = 32,
        mapping: LogMappingOption = None,
        target: Annotated[str, Opt("class (slip classes) or slip (regression of the slip fraction)")] = "class",
        split: Annotated[
            str,
            Opt(
                "grouped (leak-free, default), random (the paper's), or leave-one-out (each group held out in turn, "
                "e.g. with --group terrain)",
                (EVALUATE,),
            ),
        ] = "grouped",
        group: Annotated[
            str,
            Opt("grouping unit of the grouped split: run, session (headline for field logs) or terrain", (EVALUATE,)),
        ] = "run",
        max_samples: Annotated[
            int | None,
            Opt("random subset of labelled samples (the paper had 15,000); 0 = all", defaults={FIT: 0}),
        ] = 15000,
        label: Annotated[
            str,
            Opt(
                "what labels a sample: sample (its own slip), step (the median slip of its steady command step: a "
                "DRIVE calib step, a log's run, or a stretch of constant commanded speed) or window (the median slip "
                "of its input window)"
            ),
        ] = "sample",
        slip_reference: Annotated[
            str,
            Opt(
                "DRIVE's logs: what the slip label's speed is measured against: wheels (the measured wheel speeds' rim "
                "speed, the paper's 1 - v / (r omega)) or powertrain (DRIVE's idd_vel_x, its powertrain model's answer "
                "to the commands)"
            ),
        ] = "wheels",
    ):
        if group not in GROUPS:
            raise DeepterraError(f"group {group!r}: expected one of {', '.join(GROUPS)}", parameter="group")
        if target not in TARGETS:
            raise DeepterraError(
                f"target {target!r}: expected class (slip classes) or slip (regression)", parameter="target"
            )
        if label not in LABELS:
            raise DeepterraError(f"label {label!r}: expected one of {', '.join(LABELS)}", parameter="label")
        self.settings = SlipSettings(tuple(thresholds), n_w, window)
        self.mapping, self.target, self.split, self.group = mapping, target, split, group
        self.label, self.slip_reference = label, slip_reference
        self.max_samples = max_samples or None
        self.slip_classes = self.settings.classes
        self.task = "regress" if target == "slip" else "classify"

    def auto_candidates(self, ds) -> list[Candidate]:
        """The project's GBM on every proprioceptive channel and on the paper's four features, and the paper's MLP
        on them (the RBF SVM is left out: its cost grows with the square of the samples, past the budget)."""
        return [Candidate("gbm", "proprio"), Candidate("gbm", "filtered"), Candidate("mlp", "filtered")]

    def load(self, data, everything: bool = False) -> SignalDataset:
        """A data set by name or path; ``"sim"`` simulates the single-wheel testbed with its defaults."""
        if str(data) == SIMULATED:
            return copy.deepcopy(_simulated())
        from ..data.sources import load_signal_dataset  # the loaders (pandas): once there is data to read

        return load_signal_dataset(data, self.mapping, require_slip=not everything, slip_reference=self.slip_reference)

    def build(self, ds, kind, everything: bool = False) -> SignalInputs:
        """The input over every sample with ground-truth slip (``everything``: every sample), its slip the label
        ``label`` asks for (the samples stay those with a slip of their own, whatever labels them)."""
        width = self.settings.width(ds)
        inp = build_inputs(ds, kind, self.settings.n_w, width, select=None if everything else lambda run: run.has_slip)
        if self.label != "sample":
            keep = [np.ones(len(r), bool) if everything else r.has_slip for r in ds.runs]
            inp.slip = np.concatenate(
                [relabel(r.slip, r, self.label, width)[k] for r, k in zip(ds.runs, keep) if k.any()]
            )
            inp.params["label"] = self.label
        return inp

    def classes(self, ds) -> list[str]:
        return list(self.slip_classes.names)

    def labels(self, inp, classes) -> np.ndarray:
        return self.slip_classes.classify(inp.slip)

    def groups(self, inp) -> np.ndarray:
        if self.group == "terrain" and not all(inp.terrains):
            raise DeepterraError(
                "group terrain: the data does not say which terrain each run is on "
                "(DRIVE does; for your own logs, split by session instead)",
                parameter="group",
            )
        return {"run": inp.runs, "session": inp.sessions, "terrain": inp.terrains}[self.group]

    def curve_groups(self, inp) -> tuple[np.ndarray, str]:
        return self.groups(inp), f"{self.group}s"

    def protocol(self, runs, seed) -> Protocol:
        return Protocol(runs=runs, split=self.split, seed=seed)

    def describe_protocol(self, protocol) -> dict:
        return {**protocol.to_dict(), "group": self.group if self.split != "random" else None}

    def grid_options(self, inp, keep) -> dict:
        return {"target": inp.slip[keep] if self.target == "slip" else None, "classify": self.slip_classes.classify}

    def training_target(self, inp, keep, y) -> np.ndarray:
        return inp.slip[keep] if self.target == "slip" else y

    def describe_data(self, ds, inp, keep) -> dict:
        classes = self.slip_classes
        d = {
            **super().describe_data(ds, inp, keep),
            "n_labelled_total": int(len(inp.slip)),
            "thresholds": list(classes.thresholds),
            "run_label_agreement": run_label_agreement(inp.slip[keep], inp.runs[keep], classes),
            "signals": inp.signals,
            "label_sources": sorted(ds.label_sources),
            "slip_label": slip_label(ds, self.slip_reference),
        }
        if Span.parse(self.settings.window, "window").seconds:
            d.update(
                window=str(self.settings.window), window_samples=self.settings.width(ds), rate_hz=common_rate(ds.runs)
            )
        if self.group == "terrain" or ds.runs[0].meta.get("terrain"):
            terr, n = np.unique(inp.terrains[keep], return_counts=True)
            d["terrain_counts"] = {str(t): int(c) for t, c in zip(terr, n)}
        return d

    def document_settings(self) -> dict:
        return {"target": self.target, "label": self.label}

    def model_meta(self, ds, inp) -> dict:
        return {
            **super().model_meta(ds, inp),
            "target": self.target,
            "label": self.label,
            "classes": list(self.slip_classes.names),
            "thresholds": list(self.slip_classes.thresholds),
            "slip_label": slip_label(ds, self.slip_reference),
            "slip_reference": self.slip_reference,
            "n_w": self.settings.n_w,
            "window": self.settings.width(ds),
            "signals": inp.signals,
        }

    @classmethod
    def upgrade_meta(cls, meta) -> dict:
        """Models saved before the classes were a list everywhere held {names, thresholds}."""
        old = meta.get("classes")
        if isinstance(old, dict):
            return {**meta, "classes": list(old["names"]), "thresholds": list(old["thresholds"])}
        return meta

    def for_model(self, meta) -> SlipStudy:
        return SlipStudy(
            tuple(meta["thresholds"]),
            meta["n_w"],
            meta["window"],
            self.mapping,
            meta.get("target", "class"),
            slip_reference=meta.get("slip_reference", "powertrain"),  # saved before the choice: DRIVE's own
        )

    def _predict(self, est, X) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """Classes, probabilities (classifiers) and slip values (regressors)."""
        if self.target == "slip":
            values = est.predict(X)
            return self.slip_classes.classify(np.clip(values, 0, 1)), None, values
        proba = est.predict_proba(X)
        return proba.argmax(axis=1), proba, None

    def score(self, model_dir, data) -> dict:
        """Accuracy and confusion matrix of a saved model on labelled data (a regressor adds MAE, RMSE, R²)."""
        est, meta, inp, study = self.model_inputs(model_dir, data)
        pred, _, values = study._predict(est, inp.X)
        res = score_classes(study.slip_classes.classify(inp.slip), pred, list(study.slip_classes.names))
        if values is not None:
            res.update(regression_metrics(inp.slip, values))
        return res

    def predict(self, model_dir, data, out, min_confidence: float | None = None) -> Path:
        """Per-sample class and probabilities (or predicted slip) for every sample of every run, written atomically;
        below ``min_confidence`` the class is "abstain" (classifiers)."""
        est, meta, inp, study = self.model_inputs(model_dir, data, everything=True)
        names = study.slip_classes.names
        pred, proba, values = study._predict(est, inp.X)
        if min_confidence is not None and proba is None:
            raise DeepterraError(
                f"{model_dir}: a slip regressor gives no class probabilities; min_confidence is for classifiers"
            )
        classes = answers(proba, names, min_confidence) if proba is not None else [names[int(k)] for k in pred]
        truth_class = np.where(np.isfinite(inp.slip), study.slip_classes.classify(np.nan_to_num(inp.slip)), -1)
        out = Path(out)
        with atomic_open(out, newline="") as fh:
            w = csv.writer(fh)
            tail = ["slip"] if values is not None else [f"p_{n}" for n in names]
            w.writerow(["run", "time", "slip_true", "class_true", "class", *tail])
            for i in range(len(pred)):
                truth = inp.slip[i]
                cells = [f"{values[i]:.4f}"] if values is not None else [f"{p:.4f}" for p in proba[i]]
                w.writerow(
                    [
                        inp.runs[i],
                        f"{inp.time[i]:.4f}",
                        "" if not np.isfinite(truth) else f"{truth:.4f}",
                        names[truth_class[i]] if truth_class[i] >= 0 else "",
                        classes[i],
                        *cells,
                    ]
                )
        return out

    def score_lines(self, res) -> list[str]:
        head = f"accuracy {100 * res['accuracy']:.1f} % on {res['n']} samples; classes {', '.join(res['classes'])}"
        return [head, *(f"  {name:>10}: {row}" for name, row in zip(res["classes"], res["confusion"]))]

    @classmethod
    def sections(cls, profile: Profile, data: Path | None, out: Path) -> list[Section]:
        """The paper's comparison on DRIVE (or the simulated testbed), split by run under both splits, as the paper
        ran it (uncalibrated); beyond it, every model on the paper's inputs and proprio, split by session."""
        if data is None:
            drive = SIMULATED
            where = {  # the testbed is this version's code: its version names what it simulates
                "single-wheel-sim": {
                    "source": "deepterra data simulate single-wheel (mars-drift, msl, 10 runs, seed 0)",
                    "sha256": hashlib.sha256(__version__.encode()).hexdigest(),
                }
            }
        else:
            drive = Path(data) / "drive"
            if not drive.exists():
                raise DeepterraError(
                    f"{data}: missing drive/ (expected the layout of the public data folder; see docs/data.md)"
                )
            where = {"drive": {"source": str(drive), "sha256": sha256_file(drive / "manifest.csv")}}
        common = dict(data=drive, runs=profile.slip_runs, epochs=profile.slip_epochs, provenance=where)
        config = {"group": "run", "max_samples": profile.slip_max_samples}
        paper = paper_sections("slip", PAPER_MODELS, ("filtered", "raw"), config, **common)
        beyond = Section(
            "slip-beyond",
            models=MODELS,
            inputs=(*profile.slip_beyond_inputs, "proprio"),
            config={"split": "grouped", "group": "session", "max_samples": profile.slip_max_samples},
            **common,
        )
        return [*paper, beyond]

    def caption(self, doc) -> str:
        ds, pr = doc.dataset, doc.protocol
        label = f" Slip label: {ds['slip_label']}." if ds.get("slip_label") else ""
        return (
            f"Slip on {ds['name']} ({ds['n_samples']} samples, {ds['n_groups']} sessions), {pr['runs']} hold-out "
            f"runs split by {pr['group']}: the paper's inputs (filtered, raw) against proprio (every "
            f"proprioceptive channel and the derived ones, last {doc.inputs.get('proprio', {}).get('window', '?')} "
            f"samples), with the paper's models and the project's (GBM, TCN).{label}"
        )


def slip_label(ds: SignalDataset, reference: str) -> str:
    """What the slip label is, as the tables say it: DRIVE's reference speed, or the log's own slip."""
    from ..data.drive import SLIP_REFERENCES

    if ds.layout == "drive":
        return f"{SLIP_REFERENCES[reference]} (slip_reference {reference})"
    return "the log's slip" if "slip" in ds.label_sources else "1 - ground_speed / (wheel_speed x wheel_radius)"


def load_slip_model(model_dir, threads: int | None = None, compiled: bool = False):
    """A saved slip model (or its ONNX export; ``compiled``: a folder's saved graph), its meta and its classes (what
    the online estimator needs)."""
    study = SlipStudy()
    est, meta = study.load_model(model_dir, threads, compiled)
    return est, meta, study.for_model(meta).slip_classes


class OnlineSlipEstimator(OnlineSignalEstimator):
    """A slip model, a sample at a time, as ``slip predict`` answers it. ``min_confidence``: answer "abstain" where the
    top class probability is below it (classifiers). A regressor (``--target slip``) answers the class its slip falls
    in and ``[slip]`` in place of the probabilities."""

    study = SlipStudy

    def __init__(self, model_dir: Path, min_confidence: float | None = None, compile: bool = False):
        model, meta, self.slip_classes = load_slip_model(Path(model_dir), threads=1, compiled=compile)
        self.classes = list(self.slip_classes.names)
        self.regressor = meta.get("target", "class") == "slip"
        if min_confidence is not None and self.regressor:
            raise DeepterraError(
                f"{model_dir}: a slip regressor gives no class probabilities; min_confidence is for classifiers"
            )
        self.min_confidence = min_confidence
        super().__init__(model, meta, Path(model_dir), compile)

    def _values(self, X):
        return super()._values(X) if not self.regressor else np.asarray(self.model.predict(X), float)[:, None]

    def _answers(self, times, values):
        if not self.regressor:
            return super()._answers(times, values)
        return [
            (self.classes[int(c)], v) for c, v in zip(self.slip_classes.classify(np.clip(values[:, 0], 0, 1)), values)
        ]


SlipStudy.online_estimator = OnlineSlipEstimator
