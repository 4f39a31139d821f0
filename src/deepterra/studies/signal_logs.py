"""What the slip study and terrain from proprioception share beyond the study template: signal logs and their
column mapping, the channels a saved model was trained on (checked against new data), and what the results record
about what the loaders left out. A subclass differs only where its label differs — which samples it wants, how they
are labelled and grouped, what it records about the data."""

from __future__ import annotations

from dataclasses import replace
from typing import Annotated

import numpy as np

from ..data.bags import model_clock
from ..data.mapping import LogMapping
from ..data.signals import SignalDataset
from ..errors import DeepterraError
from ..features.signals import SignalInputs
from .base import Study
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
            topics = {str(field).partition(":")[0] for field in study.mapping.channels.values()}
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
