"""What the slip study and terrain from proprioception share beyond the study template: signal logs and their
column mapping, the channels a saved model was trained on (checked against new data), and what the results record
about what the loaders left out. A subclass differs only where its label differs — which samples it wants, how they
are labelled and grouped, what it records about the data."""

from __future__ import annotations

import warnings
from dataclasses import replace
from pathlib import Path
from typing import Annotated

import numpy as np

from ..data.bags import model_clock
from ..data.mapping import LogMapping
from ..data.signals import SignalDataset
from ..errors import DeepterraError, DeepterraWarning
from ..features.signals import SignalInputs
from ..features.streaming import StreamingInputs
from .base import Study
from .common import answers, one_thread
from .export import runtime_of
from .options import ANSWERING, TRAINING, Opt

#: The column mapping of a user's own logs, which every command of a signal-log study takes (on the command line,
#: ``--config`` and ``--map``); None: the loader's own (a deepterra.toml beside the logs, or the layout's).
LogMappingOption = Annotated[LogMapping | None, Opt("how log columns map to roles", (*TRAINING, *ANSWERING))]


class SignalLogStudy(Study):
    """A study of signal logs: what they share beyond the template — the channels a saved model was trained on,
    checked against new data, and what the results record about the logs the loaders left out."""

    input_builder = (
        "deepterra.features.streaming.StreamingInputs(meta['input'], meta.get('signals'), meta.get('n_w', 1), "
        "meta['window'], channels=meta['channels']): push(t, sample) per sample gives one input row; "
        "deepterra.features.signals.build_inputs does whole logs"
    )

    def describe_data(self, ds: SignalDataset, inp: SignalInputs, keep: np.ndarray) -> dict:
        return {"dropped": ds.dropped, "notes": ds.notes}

    def model_meta(self, ds: SignalDataset, inp: SignalInputs) -> dict:
        # Trained on bags: the topics a live node (deepterra.ros) subscribes to, without a --config on the robot.
        return {"channels": inp.channels, **({"topics": ds.topics} if ds.topics else {})}

    def for_model(self, meta: dict) -> SignalLogStudy:
        """This study configured as the saved model was (its window lengths, thresholds)."""
        raise NotImplementedError

    def model_inputs(self, model_dir, data, everything: bool = False):
        """(model, meta, input) for a saved model on new data, refused where the channels differ."""
        est, meta = self.load_model(model_dir)
        study = self.for_model(meta)
        if study.mapping is not None:  # a mapping of topics without a clock: the model's own, where it maps it
            topics = {str(field).partition(":")[0] for field in study.mapping.columns.values()}
            clock = model_clock(study.mapping.clock, (meta.get("topics") or {}).get("clock"), topics)
            study.mapping = replace(study.mapping, clock=clock)
        ds = study.load(data, everything)
        inp = study.build(ds, meta["input"], everything)
        if meta.get("signals") and inp.signals != meta["signals"]:
            diff = [
                f"{k}: model {v!r}, data {inp.signals.get(k)!r}"
                for k, v in meta["signals"].items()
                if inp.signals.get(k) != v
            ]
            raise DeepterraError(f"{ds.source}: channels differ from the model's training data ({'; '.join(diff)})")
        if inp.channels != meta["channels"]:
            missing = sorted(set(meta["channels"]) - set(inp.channels))
            extra = sorted(set(inp.channels) - set(meta["channels"]))
            raise DeepterraError(
                f"{ds.source}: input {meta['input']} channels differ from the model's "
                f"(missing {', '.join(missing) or 'none'}; not in the model {', '.join(extra) or 'none'})"
            )
        return est, meta, inp, study


class OnlineSignalEstimator:
    """A saved signal model (folder or ``.onnx``) and its streaming inputs, a sample at a time; each study's subclass
    says how its folder is read and what it answers.

    ``compile``: a model folder answers on the ONNX graph its export would be, built in memory and checked against
    the folder on a probe batch (the folder's own model where it cannot be built or answers otherwise, said in one
    warning); an ``.onnx`` file is one already. :attr:`runtime` says which answers."""

    classes: list[str]
    min_confidence: float | None = None  # below it the answer is "abstain"

    #: The study whose models this answers (its class; each subclass's own).
    study: type

    def __init__(self, model, meta: dict, path: Path, compile: bool = False):
        self.runtime = runtime_of(model)
        if compile and path.suffix.lower() != ".onnx" and not getattr(model, "threads_set", False):
            from .export import compile_model

            compiled, why = compile_model(self.study, path, model)
            if compiled is None:
                warnings.warn(DeepterraWarning(f"{path}: answers from the folder, at its own speed: {why}"))
            else:
                model, self.runtime = compiled, "ONNX Runtime (the folder's graph, built in memory)"
        self.model, self.meta = model, meta
        self._one_thread = one_thread(model)
        self.reset()

    def reset(self) -> None:
        """Start a new recording: the causal features restart here."""
        m = self.meta  # the paper's inputs name their signals (and N_w); channel inputs name their channels
        self.inputs = StreamingInputs(
            m["input"], m.get("signals"), m.get("n_w", 1), m["window"], channels=m.get("channels")
        )

    def _values(self, X: np.ndarray) -> np.ndarray:
        """The model's answer for each row: class probabilities (a regressor: its slip)."""
        return self.model.predict_proba(X)

    def _answers(self, times: list[float], values: np.ndarray) -> list[tuple[str, np.ndarray]]:
        """Each sample's label and values from the model's answers, in order (the labels in one go)."""
        return list(zip(answers(values, self.classes, self.min_confidence), values))

    def _label(self, proba: np.ndarray) -> str:
        return answers(proba[None], self.classes, self.min_confidence)[0]

    def update(self, t: float, sample: dict[str, float]) -> tuple[str, np.ndarray]:
        """The class and class probabilities after this sample."""
        return self.update_many([(t, sample)])[0]

    def update_many(self, samples: list[tuple[float, dict[str, float]]]) -> list[tuple[str, np.ndarray]]:
        """What :meth:`update` answers for each of these samples in turn, in one call of the model (a backlog, a
        burst): the same answers, at a fraction of the model's per-call cost."""
        X = np.stack([self.inputs.push(t, sample) for t, sample in samples])
        with self._one_thread():
            values = self._values(X)
        return self._answers([t for t, _ in samples], values)
