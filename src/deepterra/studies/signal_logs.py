"""The signal-log pipeline that the slip study and terrain from proprioception share: the same loaders, window
inputs, models and protocol. A subclass differs only where its label differs — which samples it wants, how they
are labelled and grouped, what it records about the data."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..data.signals import SignalDataset
from ..errors import DeepterraError
from ..evaluation.protocol import Protocol
from ..evaluation.runner import Runner
from ..features.signals import SignalInputs
from ..models.calibration import DEFAULT as CALIBRATION
from ..models.persist import save_model
from ..progress import progress_bar
from .base import Study
from .common import (
    Timer,
    check_fit_options,
    fit_with_progress,
    make_factory,
    run_grid,
    study_document,
    subsample,
    warn_svm_cost,
)


class SignalLogStudy(Study):
    """Hooks: :meth:`load`, :meth:`build` (inputs, no label), :meth:`classes`, :meth:`labels`, :meth:`groups`,
    :meth:`protocol`, :meth:`describe_data`; the protocol, fitting and channel checks are shared."""

    max_samples: int | None = None
    #: Settings for a model in this study's protocol beyond the model's defaults, by model name.
    model_params: dict = {}
    #: What the models do with the label: "classify", or "regress" (the slip study's ``target="slip"``).
    task = "classify"

    # -- hooks ---------------------------------------------------------------------------------------------------

    def load(self, data, everything: bool = False) -> SignalDataset:
        """The data set; ``everything``: for prediction (no label needed)."""
        raise NotImplementedError

    def build(self, ds: SignalDataset, kind: str, everything: bool = False) -> SignalInputs:
        """One input over the samples this study uses (``everything``: every sample, for prediction)."""
        raise NotImplementedError

    def classes(self, ds: SignalDataset) -> list[str]:
        raise NotImplementedError

    def labels(self, inp: SignalInputs, classes: list[str]) -> np.ndarray:
        raise NotImplementedError

    def groups(self, inp: SignalInputs) -> np.ndarray:
        """The group of each sample: what the grouped split keeps on one side (a random split ignores it)."""
        raise NotImplementedError

    def protocol(self, runs: int, seed: int) -> Protocol:
        raise NotImplementedError

    def describe_data(self, ds: SignalDataset, inp: SignalInputs, keep: np.ndarray) -> dict:
        """What results.json says about the data beyond what every study says."""
        return {}

    def describe_protocol(self, protocol: Protocol) -> dict:
        return protocol.to_dict()

    def model_meta(self, ds: SignalDataset, inp: SignalInputs) -> dict:
        """What a saved model needs to rebuild its input and name its classes."""
        raise NotImplementedError

    def run_options(self, inp: SignalInputs, keep: np.ndarray) -> dict:
        """Extra arguments of :func:`run_grid` (a regression target, say)."""
        return {}

    def training_target(self, inp: SignalInputs, keep: np.ndarray, y: np.ndarray) -> np.ndarray:
        """What the models are fitted on: the classes, unless the study regresses a value."""
        return y

    # -- the shared pipeline -------------------------------------------------------------------------------------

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
        """The results document: every (model, input) under this study's protocol, on the same splits."""
        models, inputs = self._choices(models, inputs)
        check_fit_options(precision, device, calibration)
        proto = self.protocol(runs, seed)
        with Timer() as timer, Runner(jobs, scheduler) as runner:
            ds = self.load(data)
            classes = self.classes(ds)
            built = {k: self.build(ds, k) for k in inputs}
            first = built[inputs[0]]
            keep = subsample(len(first.time), self.max_samples, seed)
            y = self.labels(first, classes)[keep]
            present = np.unique(y)
            if len(present) < 2:
                raise DeepterraError(f"{ds.source}: only class {classes[present[0]]} present; expected at least two")
            groups = self.groups(first)[keep]
            pairs, X = [(m, k) for m in models for k in inputs], {k: b.X[keep] for k, b in built.items()}
            warn_svm_cost(pairs, X, y, proto.splits(y, groups), calibration=calibration)
            with progress_bar(show_progress) as bar:
                results = run_grid(
                    pairs,
                    X,
                    y,
                    groups,
                    proto,
                    len(classes),
                    bar,
                    epochs,
                    device,
                    model_params=self.model_params,
                    store=store,
                    precision=precision,
                    runner=runner,
                    calibration=calibration,
                    **self.run_options(first, keep),
                )
        counts = np.bincount(y, minlength=len(classes))
        dataset = {
            "name": ds.name,
            "source": ds.source,
            "n_samples": int(len(y)),
            "n_groups": int(len(np.unique(groups))),
            "classes": list(classes),
            "class_counts": {c: int(n) for c, n in zip(classes, counts)},
            "baseline": {
                "majority_class": classes[int(counts.argmax())],
                "accuracy": float(counts.max() / counts.sum()),
            },
            "dropped": ds.dropped,
            "notes": ds.notes,
            **self.describe_data(ds, first, keep),
        }
        return study_document(
            self.name,
            dataset,
            {**self.describe_protocol(proto), "max_samples": self.max_samples},
            {k: b.describe() for k, b in built.items()},
            results,
            timer.seconds,
            **self.document_settings(),
            epochs=epochs,
            device=device,
            precision=precision,
            calibration=calibration,
        )

    def document_settings(self) -> dict:
        """Top-level settings of the results document beyond epochs and device."""
        return {}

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
        """Train one model on every sample this study uses and save it with what rebuilds its input."""
        self._choices([model], [input])
        check_fit_options(precision, device, calibration)
        ds = self.load(data)
        classes = self.classes(ds)
        inp = self.build(ds, input)
        keep = subsample(len(inp.time), self.max_samples, seed)
        y = self.labels(inp, classes)[keep]
        est = make_factory(
            model,
            len(classes),
            seed,
            epochs,
            device,
            task=self.task,
            precision=precision,
            calibration=calibration,
            **self.model_params.get(model, {}),
        )(0)
        fit_with_progress(
            est,
            inp.X[keep],
            self.training_target(inp, keep, y),
            f"fitting {model} on {input}",
            show_progress,
            groups=self.groups(inp)[keep],
        )  # a net's inner validation split: leak-free
        meta = {
            "study": self.name,
            "input": input,
            "channels": inp.channels,
            **self.model_meta(ds, inp),
            "trained_on": {
                "source": ds.source,
                "n_samples": int(len(keep)),
                "class_counts": {c: int((y == i).sum()) for i, c in enumerate(classes)},
            },
        }
        save_model(est, Path(out), meta)
        return Path(out)

    def for_model(self, meta: dict) -> SignalLogStudy:
        """This study configured as the saved model was (its window lengths, thresholds)."""
        raise NotImplementedError

    def model_inputs(self, model_dir, data, everything: bool = False):
        """(model, meta, input) for a saved model on new data, refused where the channels differ."""
        est, meta = self.load_model(model_dir)
        study = self.for_model(meta)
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
