"""The documents deepterra writes — a study's results (``results.json`` of an ``evaluate``) and the report's
(``results.json`` of ``reproduce``) — as dataclasses, with their JSON in one place and a schema version.

A study's run returns a :class:`StudyResults`; the figures, the report, the command line's table and ``reproduce``
read its fields. Each per-(model, input) entry of ``results`` stays the protocol's record
(:meth:`deepterra.evaluation.protocol.Evaluation.to_dict`). A saved model's ``model.json`` has its own format number
(:mod:`deepterra.models.persist`).

Reading a file (:meth:`StudyResults.read`) takes a document of this schema or of an earlier one (written before the
schema was recorded: the same layout), and refuses in one line one from a later deepterra or one that is not a
results document at all::

    doc = StudyResults.read("out/slip/results.json")
    doc.result("svm", "filtered")["accuracy_mean"], doc.majority

The motion study answers paths, not classes: its run is a :class:`MotionResults` (a row per model and terrain of
DRIVE's errors), read back through :func:`read_study_document` as the report reads its sections.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from .errors import DataError

#: The layout of a study's results.json; 0: documents written before the layout had a number (the same as 1).
RESULTS_SCHEMA = 1
#: The layout of reproduce's results.json.
REPORT_SCHEMA = 1


def _checked_schema(doc: dict, where, newest: int, what: str) -> int:
    schema = doc.get("schema", 0)
    if not isinstance(schema, int) or isinstance(schema, bool) or not 0 <= schema <= newest:
        raise DataError(where, f"{what} schema {schema!r}; this deepterra reads 0 to {newest}: update deepterra")
    return schema


def _required(doc, where, keys: tuple[str, ...], what: str) -> None:
    if not isinstance(doc, dict):
        raise DataError(where, f"a JSON {type(doc).__name__}; expected {what}")
    missing = [k for k in keys if k not in doc]
    if missing:
        raise DataError(where, f"no {missing[0]!r}: expected {what}")


def _read_json(path: Path):
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise DataError(path, "no such file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DataError(path, f"invalid JSON ({exc})") from None


@dataclass
class StudyResults:
    """What one study's run compared: the data (``dataset``: name, source, classes and their counts, the majority
    baseline, and what the study adds), the protocol, the inputs, one entry per (model, input), the run's settings
    (epochs, device, precision, calibration, and the study's own: a slip target, a batch size) and where it ran."""

    study: str
    dataset: dict
    protocol: dict
    inputs: dict
    results: list[dict]
    settings: dict = field(default_factory=dict)
    wall_seconds: float = 0.0
    environment: dict = field(default_factory=dict)
    #: The best model's accuracy against the share of the data it trains on (:mod:`deepterra.evaluation.curve`).
    learning_curve: dict = field(default_factory=dict)
    schema: int = RESULTS_SCHEMA

    @property
    def classes(self) -> list[str]:
        return list(self.dataset["classes"])

    @property
    def majority(self) -> float:
        """Accuracy of always answering the most common class."""
        counts = list(self.dataset["class_counts"].values())
        return max(counts) / sum(counts)

    def result(self, model: str, input: str) -> dict | None:
        """The entry of one (model, input), or None where the run did not compare it."""
        return next((r for r in self.results if r["model"] == model and r["input"] == input), None)

    def to_json(self) -> dict:
        """The results.json object: the settings at its top level, beside the fields."""
        return {
            "schema": self.schema,
            "study": self.study,
            "dataset": self.dataset,
            "protocol": self.protocol,
            "inputs": self.inputs,
            **self.settings,
            "results": self.results,
            **({"learning_curve": self.learning_curve} if self.learning_curve else {}),
            "wall_seconds": self.wall_seconds,
            "environment": self.environment,
        }

    @classmethod
    def from_json(cls, doc: dict, where="results document") -> StudyResults:
        """The document a results.json object holds (its unknown top-level keys are its settings)."""
        what = "a deepterra results document (study, dataset, protocol, inputs, results)"
        _required(doc, where, ("study", "dataset", "protocol", "inputs", "results"), what)
        _checked_schema(doc, where, RESULTS_SCHEMA, "results")
        known = {f.name for f in fields(cls)} - {"settings", "schema"}
        return cls(
            **{k: doc[k] for k in known if k in doc},
            settings={k: v for k, v in doc.items() if k not in known | {"schema"}},
        )

    def write(self, path: Path) -> Path:
        from .paths import write_json_atomic

        write_json_atomic(Path(path), self.to_json())
        return Path(path)

    @classmethod
    def read(cls, path: Path) -> StudyResults:
        return cls.from_json(_read_json(path), path)


@dataclass
class MotionResults:
    """What one motion run compared: the data, the protocol and its folds, a row per (model, terrain) of DRIVE's
    median errors, their reduction against the naive model and the 90 % interval's coverage, the fit times, and a few
    windows' paths (``examples``: ``true``, ``terrain`` and one per model, each (windows, steps, 3)) for the figure."""

    dataset: dict
    protocol: dict
    results: list[dict]
    timings: dict
    wall_seconds: float = 0.0
    examples: dict = field(default_factory=dict, repr=False)
    #: GBM's median errors against the minutes of windows it trains on (deepterra.studies.motion.motion_curve).
    learning_curve: dict = field(default_factory=dict)
    study: str = "motion"
    schema: int = RESULTS_SCHEMA

    def to_json(self) -> dict:
        examples = {k: v if k == "terrain" else np.asarray(v).round(4).tolist() for k, v in self.examples.items()}
        return {
            "schema": self.schema,
            "study": self.study,
            "dataset": self.dataset,
            "protocol": self.protocol,
            "results": self.results,
            "timings": self.timings,
            **({"learning_curve": self.learning_curve} if self.learning_curve else {}),
            "wall_seconds": self.wall_seconds,
            "examples": examples,
        }

    @classmethod
    def from_json(cls, doc: dict, where="motion results document") -> MotionResults:
        _required(doc, where, ("study", "dataset", "protocol", "results"), "a motion results document")
        _checked_schema(doc, where, RESULTS_SCHEMA, "results")
        examples = {k: v if k == "terrain" else np.asarray(v, float) for k, v in doc.get("examples", {}).items()}
        known = {f.name for f in fields(cls)} - {"examples"}
        return cls(**{k: doc[k] for k in known if k in doc}, examples=examples)


#: The document each study's run writes, where not :class:`StudyResults`.
DOCUMENTS = {"motion": MotionResults}


def read_study_document(doc: dict, where="results document") -> StudyResults | MotionResults:
    """A study's results.json object as the document its study writes."""
    study = doc.get("study") if isinstance(doc, dict) else None
    return DOCUMENTS.get(study, StudyResults).from_json(doc, where)


@dataclass
class Report:
    """What ``deepterra reproduce`` ran: the paper's comparison (``studies``, a document per study and split) and the
    sections beyond it, the profile, the machine, the versions, the data sets' provenance and the settings."""

    studies: list[StudyResults]
    beyond: list[StudyResults | MotionResults]
    profile: dict
    machine: dict
    versions: dict
    data: dict
    device: str
    seed: int
    wall_seconds: float
    precision: str = "fp32"  # reports written before it was recorded trained in fp32
    schema: int = REPORT_SCHEMA

    def to_json(self) -> dict:
        doc = {f.name: getattr(self, f.name) for f in fields(self)}
        return {**doc, "studies": [s.to_json() for s in self.studies], "beyond": [s.to_json() for s in self.beyond]}

    @classmethod
    def from_json(cls, doc: dict, where="report document") -> Report:
        what = "the results document of deepterra reproduce (studies, beyond, profile, …)"
        _required(doc, where, tuple(f.name for f in fields(cls) if f.name not in ("precision", "schema")), what)
        _checked_schema(doc, where, REPORT_SCHEMA, "report")
        parts = {
            "studies": [StudyResults.from_json(s, where) for s in doc["studies"]],
            "beyond": [read_study_document(s, where) for s in doc["beyond"]],
        }
        return cls(**{**{f.name: doc[f.name] for f in fields(cls) if f.name in doc}, **parts})

    @classmethod
    def read(cls, path: Path) -> Report:
        return cls.from_json(_read_json(path), path)
