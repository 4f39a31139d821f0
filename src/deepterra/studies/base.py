"""The study template: one shape for every study, and the registry the CLI, ``reproduce`` and ``export`` loop over.

:class:`Study` owns the pipeline — run (the protocol over every (model, input) pair), evaluate (run, then
results.json and figures), fit (one model on every sample, saved) — and a study supplies its hooks: how data loads,
how an input is built, the classes, labels and groups of the samples, its protocol, what the results document and a
saved model record, ``score`` and ``predict``, its report section and its part of ``reproduce``. Its settings are
its constructor's parameters, each declared once with its help (:mod:`.options`); the CLI group is generated from
them. A new study is one file: a subclass with ``@register_study``::

    study = get_study("proprio", protocol="borealtc")
    doc = study.run(data, models=["gbm"], runs=5)             # the results document (deepterra.documents)
    doc = study.evaluate(data, out, models=["gbm"], runs=5)   # the same, written to out with its figures
    study.fit(data, out, model="gbm", input="proprio")        # one model on every sample, saved
    study.score(model_dir, data)                              # {accuracy, confusion, classes, n}
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from ..documents import StudyResults
from ..errors import DeepterraError, DeepterraWarning
from ..evaluation.protocol import Protocol, model_choice
from ..evaluation.runner import Runner
from ..models.novelty import attach_novelty
from ..models.persist import load_model, save_model
from ..paths import claim
from ..progress import progress_bar
from .choice import AUTO, AUTO_HELP, Candidate, choose, report_lines
from .common import (
    EVALUATION_PARAMS,
    Timer,
    check_fit_options,
    fit_with_progress,
    make_factory,
    run_grid,
    study_document,
    subsample,
    warn_svm_cost,
    write_study,
)
from .export import estimator_document, save_compiled, saved_graph
from .options import EVALUATE, FIT, PREDICT, SCORE, RunOptions, run_options
from .profiles import Profile

#: The paper's two splits, in the order its comparison shows them.
PAPER_SPLITS = ("random", "grouped")
#: The paper's comparison runs its models as the paper did, on uncalibrated probabilities; the sections beyond it
#: calibrate (the run options' default).
PAPER_CALIBRATION = "none"


@dataclass
class Section:
    """One run of a study in ``deepterra reproduce``: in the paper's comparison (``paper``: one per split) or beyond
    it; its settings, data and what it compares; ``store`` names the folder its finished runs are kept in;
    ``provenance`` the data sets it reads (name: source and SHA-256)."""

    store: str
    data: Any
    models: tuple[str, ...]
    inputs: tuple[str, ...] | None
    runs: int
    paper: bool = False
    config: dict = field(default_factory=dict)
    epochs: int | None = None
    calibration: str | None = None  # None: the run options' (the studies' default)
    provenance: dict = field(default_factory=dict)


def paper_sections(store: str, models, inputs, config: dict, **section) -> list[Section]:
    """A study's part of the paper's comparison: one section per split, as the paper ran it (uncalibrated)."""
    return [
        Section(
            f"{store}-{split}",
            models=models,
            inputs=inputs,
            paper=True,
            config={**config, "split": split},
            calibration=PAPER_CALIBRATION,
            **section,
        )
        for split in PAPER_SPLITS
    ]


class Study:
    """The contract every study keeps. Hooks a study fills: :meth:`load`, :meth:`build`, :meth:`classes`,
    :meth:`labels`, :meth:`groups`, :meth:`protocol`, :meth:`model_meta`, :meth:`score`, :meth:`predict`,
    :meth:`caption`; the others have defaults."""

    name: ClassVar[str]  # the CLI group and results.json's "study"
    kind: ClassVar[str]  # what its saved models are called in errors: "a slip model"
    summary: ClassVar[str]  # the CLI group's help
    models: ClassVar[tuple[str, ...]]  # the models it runs
    inputs: ClassVar[tuple[str, ...]]  # the inputs it builds
    default_models: ClassVar[tuple[str, ...]]
    default_inputs: ClassVar[tuple[str, ...]]
    #: A few words on the models and inputs for ``--help`` (which are the paper's, which the project's).
    about_models: ClassVar[str] = ""
    about_inputs: ClassVar[str] = ""
    #: The (model, input) ``fit`` trains unless told, and the models it trains (the study's unless said).
    default_fit: ClassVar[tuple[str, str]]
    fit_models: ClassVar[tuple[str, ...] | None] = None
    #: What ``--data`` names for this study, and what one sample is called ("windows", "images").
    data_help: ClassVar[str]
    sample_unit: ClassVar[str] = "samples"
    #: The commands of its CLI group that are generated; a study may add its own beside them.
    commands: ClassVar[tuple[str, ...]] = (EVALUATE, FIT, SCORE, PREDICT)
    #: Help of a generated command where the study says more than the template's.
    command_help: ClassVar[dict[str, str]] = {}
    #: What ``score --json`` prints, for its help; whether the study answers classes (``predict --min-confidence``
    #: abstains below a class probability; a study answering paths or values has no such option).
    score_json: ClassVar[str] = "{accuracy, confusion, classes, n}"
    answers_classes: ClassVar[bool] = True
    #: The columns ``predict`` writes, for its ``--out`` help.
    predict_columns: ClassVar[str] = ""
    #: The command that answers with its saved models, where not ``<name> predict``.
    predict_command: ClassVar[str | None] = None
    #: The run options its commands take (:class:`.options.RunOptions`' names; None: all of them).
    run_options: ClassVar[tuple[str, ...] | None] = None
    #: What builds a saved model's input from raw data (``deepterra export`` records it; ONNX holds the rest).
    input_builder: ClassVar[str]
    #: What its saved models read on the robot ("signals" on topics, "images" from a camera), and the estimator that
    #: answers one a sample or frame at a time (its module declares it beside the study; None: none).
    reads: ClassVar[str] = "signals"
    online_estimator: ClassVar[type | None] = None
    #: The title of its accuracy figure in the paper's comparison; None: not one of the paper's two studies.
    paper_title: ClassVar[str | None] = None
    #: The paper's confusion matrices and accuracy-vs-epochs curve of this study: (model, input), random split.
    paper_confusions: ClassVar[tuple[tuple[str, str], ...]] = ()
    paper_curve: ClassVar[tuple[str, str] | None] = None
    title: ClassVar[str]  # heading of its "beyond the paper" section

    #: A seeded random subset of the samples the runs and fits use (None: all).
    max_samples: int | None = None
    #: Settings for a model in this study beyond the model's defaults, by model name and by (model, input).
    model_params: ClassVar[dict] = {}
    #: What the models do with the label: "classify", or "regress" (the slip study's ``target="slip"``).
    task = "classify"
    #: Whether its saved classifiers keep the feature-space unknown score (:func:`deepterra.models.novelty.attach_novelty`).
    keeps_novelty: ClassVar[bool] = False

    # -- hooks ---------------------------------------------------------------------------------------------------

    def load(self, data, everything: bool = False):
        """The data set; ``everything``: for prediction (no label needed)."""
        raise NotImplementedError

    def build(self, ds, kind: str, everything: bool = False):
        """One input over the samples this study uses: an object with ``X`` (one row a sample) and
        ``describe()`` (what results.json records about it)."""
        raise NotImplementedError

    def classes(self, ds) -> list[str]:
        raise NotImplementedError

    def labels(self, inp, classes: list[str]) -> np.ndarray:
        raise NotImplementedError

    def groups(self, inp) -> np.ndarray:
        """The group of each sample: what the grouped split keeps on one side (a random split ignores it)."""
        raise NotImplementedError

    def protocol(self, runs: int, seed: int) -> Protocol:
        raise NotImplementedError

    def pairs(self, models: list[str], inputs: list[str]) -> list[tuple[str, str]]:
        """The (model, input) pairs a run compares: every combination unless the study says otherwise."""
        return [(m, k) for m in models for k in inputs]

    def grid_options(self, inp, keep: np.ndarray) -> dict:
        """Extra arguments of :func:`.common.run_grid` (a regression target, per-drive scores, open-set runs)."""
        return {}

    def training_target(self, inp, keep: np.ndarray, y: np.ndarray) -> np.ndarray:
        """What the models are fitted on: the classes, unless the study regresses a value."""
        return y

    def dataset_name(self, ds, data) -> str:
        return ds.name

    def describe_data(self, ds, inp, keep: np.ndarray) -> dict:
        """What results.json says about the data beyond what every study says."""
        return {}

    def describe_protocol(self, protocol: Protocol) -> dict:
        return protocol.to_dict()

    def document_settings(self) -> dict:
        """Top-level settings of the results document beyond the run options."""
        return {}

    def model_meta(self, ds, inp) -> dict:
        """What a saved model needs to rebuild its input and name its classes."""
        raise NotImplementedError

    def fit_input(self, model: str) -> str | None:
        """The input ``fit`` trains ``model`` on where none is given: the study's default input (``auto``: None, every
        candidate's own)."""
        return None if model == AUTO else self.default_fit[1]

    def auto_candidates(self, ds) -> list[Candidate]:
        """What ``fit --model auto`` compares on the user's data (:mod:`.choice`); none: the study has no auto."""
        return []

    def variant(self, **settings) -> Study:
        """This study with the settings a candidate changes (its window); itself where there are none."""
        if settings:
            raise DeepterraError(f"{self.name}: no setting {', '.join(settings)} for a candidate")
        return self

    #: What ``--model auto`` does, for ``fit --help`` (where the study offers it).
    auto_help: ClassVar[str] = AUTO_HELP

    def auto_lines(self, report: dict) -> list[str]:
        """``auto``'s table, its choice and what to expect, as ``fit`` prints them."""
        return report_lines(report, self.sample_unit)

    def thinned(self, every: int) -> Study | None:
        """This study keeping every ``every``-th of its samples where it cuts them (a longer stride), so that the inner
        fits' share is cut rather than built whole; None: the samples are thinned once built."""
        return None

    @classmethod
    def fit_choices(cls) -> tuple[str, ...]:
        """The models ``fit`` takes: the study's, and ``auto`` where it has candidates."""
        offers_auto = cls.auto_candidates is not Study.auto_candidates
        return (*(cls.fit_models or cls.models), *((AUTO,) if offers_auto and AUTO not in cls.models else ()))

    def _params(self, model: str, input: str) -> dict:
        return {**self.model_params.get(model, {}), **self.model_params.get((model, input), {})}

    def score(self, model_dir, data) -> dict:
        raise NotImplementedError

    def predict(self, model_dir, data, out, min_confidence: float | None = None) -> Path:
        raise NotImplementedError

    @classmethod
    def registry_names(cls) -> tuple[str, ...]:
        """The model registry's entries behind its models (its model names, unless it names them otherwise)."""
        return cls.models

    def result_lines(self, doc) -> list[str] | None:
        """``evaluate``'s results as the CLI prints them; None: the table of class results every class study has."""
        return None

    def score_lines(self, res: dict) -> list[str]:
        """``score``'s answer as the CLI prints it."""
        return [f"accuracy {100 * res['accuracy']:.1f} % on {res['n']} {self.sample_unit}"]

    # -- the pipeline --------------------------------------------------------------------------------------------

    def run(self, data, models=None, inputs=None, options: RunOptions | None = None, **settings) -> StudyResults:
        """The results document: every (model, input) pair under this study's protocol, on the same splits. The run
        options come as one value, or as keywords (``runs=5``) beside or instead of it."""
        opts = run_options(options, settings)
        models, inputs = self._choices(models, inputs)
        pairs = self.pairs(models, inputs)
        check_fit_options(opts.precision, opts.device, opts.calibration)
        proto = self.protocol(opts.runs, opts.seed)
        kinds = list(dict.fromkeys(k for _, k in pairs))
        with Timer() as timer, Runner(opts.jobs, opts.scheduler) as runner:
            ds = self.load(data)
            classes = self.classes(ds)
            with progress_bar(opts.show_progress) as bar:
                task = bar.add_task("computing inputs", total=len(kinds))
                built = {}
                for kind in kinds:
                    built[kind] = self.build(ds, kind)
                    bar.advance(task)
                first = built[kinds[0]]
                keep = subsample(len(first.X), self.max_samples, opts.seed)
                y = self.labels(first, classes)[keep]
                present = np.unique(y)
                if len(present) < 2:
                    raise DeepterraError(
                        f"{ds.source}: only class {classes[present[0]]} present; expected at least two"
                    )
                groups = self.groups(first)[keep]
                X = {k: b.X[keep] for k, b in built.items()}
                splits = proto.splits(y, groups)
                warn_svm_cost(pairs, X, y, splits, calibration=opts.calibration)
                grid = run_grid(
                    pairs,
                    X,
                    y,
                    groups,
                    proto,
                    len(classes),
                    bar,
                    opts,
                    splits=splits,
                    model_params=self.model_params,
                    runner=runner,
                    **self.grid_options(first, keep),
                )
                curve = self.learning_curve(grid, X, y, first, keep, len(classes), opts, bar)
        counts = np.bincount(y, minlength=len(classes))
        dataset = {
            "name": self.dataset_name(ds, data),
            "source": ds.source,
            "n_samples": int(len(y)),
            "n_groups": int(len(np.unique(groups))),
            "classes": list(classes),
            "class_counts": {c: int(n) for c, n in zip(classes, counts)},
            "baseline": {
                "majority_class": classes[int(counts.argmax())],
                "accuracy": float(counts.max() / counts.sum()),
            },
            **self.describe_data(ds, first, keep),
        }
        doc = study_document(
            self.name,
            dataset,
            {**self.describe_protocol(proto), "max_samples": self.max_samples},
            {k: b.describe() for k, b in built.items()},
            grid,
            timer.seconds,
            **self.document_settings(),
            epochs=opts.epochs,
            device=opts.device,
            precision=opts.precision,
            calibration=opts.calibration,
        )
        doc.learning_curve = curve
        return doc

    def curve_groups(self, inp) -> tuple[np.ndarray, str]:
        """The groups a learning curve holds whole, and what they are called: the study's leak-free ones."""
        return self.groups(inp), "groups"

    def learning_curve(self, results, X, y, inp, keep, n_classes: int, opts: RunOptions, bar) -> dict:
        """The learning curve (:mod:`deepterra.evaluation.curve`) of the best (model, input) that is not a net (a
        net's dozen more trainings would cost more than the run), fitted uncalibrated (calibration moves no class);
        none for a regressor, where every model is a net, or where the options say so."""
        from ..evaluation.curve import learning_curve
        from ..models import create

        if not opts.learning_curve or self.task != "classify":
            return {}
        cheap = [r for r in results if "epochs" not in create(r["model"]).get_params()]
        if not cheap:
            return {}
        best = max(cheap, key=lambda r: r["accuracy_mean"])
        model, kind = best["model"], best["input"]
        plain = replace(opts, calibration="none")
        params = {**EVALUATION_PARAMS.get(model, {}), **self._params(model, kind)}  # as the protocol runs it
        make = make_factory(model, n_classes, opts.seed, plain, task=self.task, **params)
        task = bar.add_task(f"learning curve of {model} on {kind}", total=None)
        groups, unit = self.curve_groups(inp)
        time = getattr(inp, "time", None)
        curve = learning_curve(
            lambda: make(0), X[kind], y, groups[keep], n_classes, None if time is None else time[keep], opts.seed
        )
        bar.update(task, total=1, completed=1)
        return {"model": model, "input": kind, "unit": unit, **curve}

    def evaluate(
        self, data, out, models=None, inputs=None, options: RunOptions | None = None, **settings
    ) -> StudyResults:
        """Claim ``out`` (writable, no other run on it), run, then write results.json and the figures."""
        with claim(Path(out)):
            doc = self.run(data, models, inputs, options, **settings)
            write_study(doc, Path(out))
        return doc

    def fit(self, data, out, model: str, input: str | None, options: RunOptions | None = None, **settings) -> Path:
        """Train one model on every sample this study uses and save it with what rebuilds its input; ``auto``: the
        candidates compared first on grouped inner folds of the same data (:mod:`.choice`), the best one trained."""
        opts = run_options(options, settings)
        check_names("model", [model], self.fit_choices())
        if input is not None or model != AUTO:
            check_names("input", [input], self.inputs)
        check_fit_options(opts.precision, opts.device, opts.calibration)
        ds = self.load(data)
        classes = self.classes(ds)
        study, report = self, None
        if (
            model == AUTO and AUTO not in self.models
        ):  # the choice on the user's own data (the image study's is a model)
            if self.task != "classify":
                raise DeepterraError("model auto compares classifiers; name a model for a regressor", parameter="model")
            candidates = [c for c in self.auto_candidates(ds) if input is None or c.input == input]
            if not candidates:
                reads = ", ".join(sorted({c.input for c in self.auto_candidates(ds)}))
                raise DeepterraError(f"auto: no candidate reads input {input}; they read {reads}", parameter="input")
            inner = replace(opts, calibration="none", show_progress=False)  # ranked by accuracy: no calibration fits

            def make(name, kind):
                return make_factory(name, len(classes), opts.seed, inner, task=self.task, **self._params(name, kind))(0)

            chosen, report = choose(self, ds, classes, candidates, make, opts.seed, opts.show_progress)
            study, model, input = self.variant(**chosen.settings), chosen.model, chosen.input
        inp = study.build(ds, input)
        keep = subsample(len(inp.X), study.max_samples, opts.seed)
        y = study.labels(inp, classes)[keep]
        est = make_factory(model, len(classes), opts.seed, opts, task=study.task, **study._params(model, input))(0)
        target = study.training_target(inp, keep, y)
        # a net's inner validation split stays leak-free: grouped as the protocol groups
        groups = study.groups(inp)[keep]
        fit_with_progress(est, inp.X[keep], target, f"fitting {model} on {input}", opts.show_progress, groups=groups)
        if study.keeps_novelty:
            attach_novelty(est, inp.X[keep], y, groups, opts.seed)
        choice = model_choice(est)
        meta = {
            "study": self.name,
            "model": model,
            "input": input,
            **study.model_meta(ds, inp),
            **({"choice": choice} if choice else {}),
            **({"auto": report} if report else {}),
            "trained_on": {
                "source": ds.source,
                "n_samples": int(len(keep)),
                "class_counts": {c: int((y == i).sum()) for i, c in enumerate(classes)},
            },
        }
        save_model(est, Path(out), meta)
        save_graph(self, Path(out), est)
        return Path(out)

    @classmethod
    def upgrade_meta(cls, meta: dict) -> dict:
        """A saved model's meta as this version reads it (a model saved by an earlier version may hold another
        shape); unchanged by default."""
        return meta

    @classmethod
    def onnx_document(cls, est, meta: dict, model_dir: Path) -> tuple[object, dict]:
        """Its fitted model ``est`` as the ONNX graph ``deepterra export`` writes, and what the file's document says
        it reads and answers (beside the model's name, parameters and meta): by default the estimator's own graph of
        the contract in :mod:`deepterra.models.onnx`."""
        return estimator_document(cls, est, meta, model_dir)

    def load_model(self, model_dir, threads: int | None = None, compiled: bool = False) -> tuple[object, dict]:
        """A saved model (a folder, or its ONNX export) and its meta, refused unless this study made it;
        ``compiled``: a folder's saved ONNX graph where it holds its own (:func:`.export.saved_graph`), else the
        folder, said in one line."""
        if compiled and Path(model_dir).suffix.lower() != ".onnx":
            graph, why = saved_graph(Path(model_dir))
            if graph is not None:
                model_dir = graph
            else:
                warnings.warn(DeepterraWarning(f"{model_dir}: {why}: its graph is built at start"))
        est, meta = load_study_model(model_dir, self.name, self.kind, threads)
        return est, self.upgrade_meta(meta)

    def _choices(self, models, inputs) -> tuple[list[str], list[str]]:
        """The models and inputs asked for (the study's defaults when none), each one the study runs."""
        models = list(self.default_models if models is None else models)
        inputs = list(self.default_inputs if inputs is None else inputs)
        check_names("models", models, self.models)
        check_names("inputs", inputs, self.inputs)
        return models, inputs

    # -- reproduce and the report ----------------------------------------------------------------------------------

    @classmethod
    def sections(cls, profile: Profile, data: Path | None, out: Path) -> list[Section]:
        """This study's runs in ``deepterra reproduce`` under ``profile``: on the public data sets under ``data``,
        or, without, on an embedded default it may prepare under ``out``; none by default."""
        return []

    def caption(self, doc: StudyResults) -> str:
        """One paragraph saying what a "beyond the paper" run of this study compared, on what data."""
        raise NotImplementedError

    def report_figures(self, doc: StudyResults, paths: dict[str, Path]) -> list[tuple[str, Path]]:
        """(caption, figure) of this study's "beyond the paper" section, from its figures by file name:
        accuracy, then reliability and selective prediction."""
        group = doc.protocol.get("group")
        where = doc.dataset["name"] + (f", grouped by {group}" if group else "")
        figs = [(f"{self.title} — {where}", paths["accuracy.png"])]
        if "reliability.png" in paths:
            figs.append(
                (
                    f"{self.title}: reliability of the class probabilities — {doc.dataset['name']}",
                    paths["reliability.png"],
                )
            )
        if "selective.png" in paths:
            figs.append(
                (
                    f"{self.title}: accuracy on the answers each model is surest of — {doc.dataset['name']}",
                    paths["selective.png"],
                )
            )
        if "learning_curve.png" in paths:
            figs.append((f"{self.title}: what more data buys — {doc.dataset['name']}", paths["learning_curve.png"]))
        return figs

    def best_confusion(self, doc: StudyResults, paths: dict[str, Path]) -> tuple[str, Path]:
        from ..report.figures import best_result

        best = best_result(doc.results)
        return (
            f"{self.title}: confusion matrix of {best['model'].upper()} ({best['input']}) — {doc.dataset['name']}",
            paths[f"confusion_{best['model']}_{best['input']}.png"],
        )


def save_graph(study: Study, out: Path, est) -> None:
    """The folder's ONNX graph saved beside it for the robot's node (:func:`.export.save_compiled`); where it cannot be,
    one warning line (the node then builds it at start)."""
    if hasattr(est, "to_onnx"):
        why = save_compiled(study, out, est)
        if why:
            warnings.warn(DeepterraWarning(f"{out}: no ONNX graph saved for the robot ({why}); it is built at start"))


def load_study_model(model_dir, study: str, kind: str, threads: int | None = None) -> tuple[object, dict]:
    """A saved model and its meta, refused unless ``study`` made it (``kind`` names that kind in the error);
    ``threads`` caps an ONNX model's threads."""
    est, meta = load_model(Path(model_dir), threads)
    if meta.get("study") != study:
        raise DeepterraError(f"{model_dir}: a {meta.get('study')} model, not a {kind} model")
    return est, meta


def check_names(parameter: str, names: list[str], allowed: tuple[str, ...]) -> None:
    """Every name must be one the study runs (a 2-D image CNN cannot read signal logs), and one at least."""
    unknown = [n for n in names if n not in allowed]
    if unknown:
        raise DeepterraError(
            f"{parameter}: unknown {', '.join(unknown)}; expected one of {', '.join(allowed)}", parameter=parameter
        )
    if not names:
        raise DeepterraError(f"{parameter}: expected at least one", parameter=parameter)


STUDIES: dict[str, type[Study]] = {}


def register_study(cls: type[Study]) -> type[Study]:
    STUDIES[cls.name] = cls
    return cls
