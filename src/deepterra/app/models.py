"""One door to a saved model, as timm's ``create_model`` is one door to a net: :func:`open_model` takes a folder a
``fit`` command wrote, or its ``.onnx`` export, reads its identity once (the study that made it, its SHA-256), and
returns a :class:`SavedModel` that answers in batch (``predict``, ``score``), a sample or frame at a time
(``online``), exports itself and says what it reads. The study knows the rest (its estimator, its input builder, its graph's document); nothing outside it asks which study
a model is of."""

from __future__ import annotations

import functools
import inspect
from pathlib import Path

from ..errors import DeepterraError
from ..models.persist import model_identity
from ..studies.registry import load_studies


class SavedModel:
    """A saved model of any study (see :func:`open_model`): ``study`` its study's class, ``sha256`` the hash of its
    model.json or ONNX file, ``meta`` what its study stored (classes, channels, window lengths, topics)."""

    def __init__(self, path: Path):
        self.path = Path(path)
        name, self.sha256 = model_identity(self.path)
        studies = load_studies()
        if name not in studies:
            raise DeepterraError(f"{self.path}: a model of study {name!r}; expected one of {', '.join(studies)}")
        self.study = studies[name]

    def expect(self, study, command: str) -> SavedModel:
        """This model, where ``study`` (a study class) made it; else refused in one line naming the command that
        reads it (``deepterra slip predict`` given a proprio model)."""
        if self.study is not study:
            answers = self.study.predict_command or f"{self.study.name} {command}"
            raise DeepterraError(
                f"{self.path}: a {self.study.name} model, not a {study.kind} model; expected 'deepterra {answers}' "
                "for it",
                parameter="model",
            )
        return self

    def predict(self, data, *args, configured=None, **options):
        """Its study's batch answers on ``data``, the rest as the study's ``predict`` takes them: a CSV written for
        signals, a row an image, label maps for frames. ``configured``: an instance of its study set up as its
        commands were told (a log mapping, smoothing); its defaults unless given."""
        return (configured or self.study()).predict(self.path, data, *args, **options)

    def score(self, data, configured=None) -> dict:
        """Its study's accuracy and confusion matrix on labelled ``data`` (``configured``: as for ``predict``)."""
        return (configured or self.study()).score(self.path, data)

    @functools.cached_property
    def meta(self) -> dict:
        return self.study().load_model(self.path)[1]

    def online(self, compile: bool = False, **options):
        """The study's online estimator for this model (``compile``: a folder answers on its ONNX graph, built in
        memory); ``options`` given (not None) that the estimator does not take are refused in one line naming them."""
        cls = self.study.online_estimator
        if cls is None:
            raise DeepterraError(f"{self.path}: a {self.study.name} model has no online estimator")
        takes = [p for p in inspect.signature(cls).parameters if p not in ("model_dir", "compile")]
        for option, value in options.items():
            if value is not None and option not in takes:
                raise DeepterraError(
                    f"{option}: not for a {self.study.name} model (its online answers take {', '.join(takes)})",
                    parameter=option,
                )
        return cls(self.path, compile=compile, **{k: v for k, v in options.items() if k in takes})

    def export(self, out: Path) -> Path:
        """This model folder as one ONNX file (``deepterra export``), written atomically."""
        from ..models.onnx import write_onnx
        from ..studies.export import onnx_graph

        return write_onnx(*onnx_graph(self.study, self.path), Path(out))

    def describe(self) -> dict:
        """What it reads and answers: the study, ``reads`` ("signals" or "images"), and where its study stored them
        the classes, the input's channels, the window and sample rate, the bag topics, the image size and colour, the
        motion horizon and terrains; what it was trained on, and ``auto``'s choice, table and expected scores."""
        keys = ("input", "classes", "channels", "window", "stride", "rate_hz", "topics", "raw_size", "color")
        keys += ("horizon", "dt", "terrains", "slip_label", "trained_on", "auto")
        keys = ("model", *keys)
        return {
            "study": self.study.name,
            "reads": self.study.reads,
            **{k: self.meta[k] for k in keys if k in self.meta},
        }


def open_model(path: Path | str) -> SavedModel:
    """A saved model (a folder ``fit`` wrote, or its ``.onnx``), its identity read once; refused in one line where it
    is neither, or was made by a study this deepterra does not have."""
    return SavedModel(Path(path))
