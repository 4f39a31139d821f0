"""One shape for every study, and the registry the CLI, ``reproduce`` and the report loop over.

A study is configured at construction with what decides its samples — how they are labelled, grouped and
split — and then shares one contract (in the manner of torchgeo's tasks)::

    study = get_study("proprio", protocol="borealtc")
    doc = study.run(data, models=["gbm"], runs=5)             # the results document (results.json's schema)
    doc = study.evaluate(data, out, models=["gbm"], runs=5)   # the same, written to out with its figures
    study.fit(data, out, model="gbm", input="proprio")        # one model on every sample, saved
    study.score(model_dir, data)                              # {accuracy, confusion, classes, n}

A study's report section comes from its class too: whether it belongs to the paper's comparison
(:attr:`Study.paper_title`, the title of its accuracy figure there), its heading, its caption and which figures it shows. A new study is a subclass with
``@register_study``; nothing else needs to learn its name.
"""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar

from ..errors import DeepterraError
from ..models.calibration import DEFAULT as CALIBRATION
from ..models.persist import load_model
from ..paths import claim
from ..report.figures import best_result
from .common import write_study


class Study:
    """The contract every study keeps; subclasses fill :meth:`run`, :meth:`fit` and :meth:`score`."""

    name: ClassVar[str]  # the CLI group and results.json's "study"
    kind: ClassVar[str]  # what its saved models are called in errors: "a slip model"
    models: ClassVar[tuple[str, ...]]  # the models it runs
    inputs: ClassVar[tuple[str, ...]]  # the inputs it builds
    default_models: ClassVar[tuple[str, ...]]
    default_inputs: ClassVar[tuple[str, ...]]
    #: The title of its accuracy figure in the paper's comparison; None: not one of the paper's two studies.
    paper_title: ClassVar[str | None] = None
    title: ClassVar[str]  # heading of its "beyond the paper" section

    def run(
        self,
        data,
        models=None,
        inputs=None,
        runs: int = 10,
        seed: int = 0,
        epochs: int | None = None,
        device: str = "cpu",
        show_progress: bool = True,
        store=None,
        precision: str = "fp32",
        jobs: int = 1,
        scheduler: str | None = None,
        calibration: str = CALIBRATION,
    ) -> dict:
        """``jobs`` local processes or a Dask ``scheduler`` run the protocol's runs
        (see :mod:`deepterra.evaluation.runner`); classifiers calibrate as ``calibration`` says
        (:mod:`deepterra.models.calibration`)."""
        raise NotImplementedError

    def fit(
        self,
        data,
        out,
        model: str,
        input: str,
        seed: int = 0,
        epochs: int | None = None,
        device: str = "cpu",
        show_progress: bool = True,
        precision: str = "fp32",
        calibration: str = CALIBRATION,
    ) -> Path:
        raise NotImplementedError

    def score(self, model_dir, data) -> dict:
        raise NotImplementedError

    def evaluate(self, data, out, **run_options) -> dict:
        """Claim ``out`` (writable, no other run on it), run, then write results.json and the figures."""
        with claim(Path(out)):
            doc = self.run(data, **run_options)
            write_study(doc, Path(out))
        return doc

    def load_model(self, model_dir, threads: int | None = None) -> tuple[object, dict]:
        """A saved model (a folder, or its ONNX export) and its meta, refused unless this study made it."""
        return load_study_model(model_dir, self.name, self.kind, threads)

    def _choices(self, models, inputs) -> tuple[list[str], list[str]]:
        """The models and inputs asked for (the study's defaults when none), each one the study runs."""
        models = list(self.default_models if models is None else models)
        inputs = list(self.default_inputs if inputs is None else inputs)
        check_names("--models", models, self.models)
        check_names("--inputs", inputs, self.inputs)
        return models, inputs

    # -- the report ------------------------------------------------------------------------------------------

    def caption(self, doc: dict) -> str:
        """One paragraph saying what a "beyond the paper" run of this study compared, on what data."""
        raise NotImplementedError

    def report_figures(self, doc: dict, paths: dict[str, Path]) -> list[tuple[str, Path]]:
        """(caption, figure) of this study's "beyond the paper" section, from its figures by file name:
        accuracy, then reliability and selective prediction."""
        where = f"{doc['dataset']['name']}, grouped by {doc['protocol']['group']}"
        figs = [(f"{self.title} — {where}", paths["accuracy.png"])]
        if "reliability.png" in paths:
            figs.append(
                (
                    f"{self.title}: reliability of the class probabilities — {doc['dataset']['name']}",
                    paths["reliability.png"],
                )
            )
        if "selective.png" in paths:
            figs.append(
                (
                    f"{self.title}: accuracy on the answers each model is surest of — {doc['dataset']['name']}",
                    paths["selective.png"],
                )
            )
        return figs

    def best_confusion(self, doc: dict, paths: dict[str, Path]) -> tuple[str, Path]:
        best = best_result(doc["results"])
        return (
            f"{self.title}: confusion matrix of {best['model'].upper()} ({best['input']}) — {doc['dataset']['name']}",
            paths[f"confusion_{best['model']}_{best['input']}.png"],
        )


def load_study_model(model_dir, study: str, kind: str, threads: int | None = None) -> tuple[object, dict]:
    """A saved model and its meta, refused unless ``study`` made it (``kind`` names that kind in the error);
    ``threads`` caps an ONNX model's threads."""
    est, meta = load_model(Path(model_dir), threads)
    if meta.get("study") != study:
        raise DeepterraError(f"{model_dir}: a {meta.get('study')} model, not a {kind} model")
    return est, meta


def check_names(option: str, names: list[str], allowed: tuple[str, ...]) -> None:
    """Every name must be one the study runs (a 2-D image CNN cannot read signal logs), and one at least."""
    unknown = [n for n in names if n not in allowed]
    if unknown:
        raise DeepterraError(f"{option}: unknown {', '.join(unknown)}; expected one of {', '.join(allowed)}")
    if not names:
        raise DeepterraError(f"{option}: expected at least one")


STUDIES: dict[str, type[Study]] = {}


def register_study(cls: type[Study]) -> type[Study]:
    STUDIES[cls.name] = cls
    return cls


def get_study(name: str, **config) -> Study:
    """A registered study, configured."""
    from . import proprio, slip, terrain  # noqa: F401  (each module registers its study)

    if name not in STUDIES:
        raise DeepterraError(f"unknown study {name!r}; expected one of {', '.join(STUDIES)}")
    return STUDIES[name](**config)
