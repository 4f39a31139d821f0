"""On the robot: a saved model, fed one sample at a time.

    est = OnlineSlipEstimator("models/slip-svm")  # or its export, "models/slip-svm.onnx" (ONNX Runtime)
    for t, sample in telemetry:                   # sample: {"torque": …, "accel_x": …, "gyro_y": …, "accel_z": …}
        label, proba = est.update(t, sample)      # O(1) per sample; same answer as 'deepterra slip predict'

Any input works, ``proprio`` included (then a sample holds the roles the model was trained with:
``wheel_speed_left``, ``gyro_z``, ``odom_speed``, …; ``est.meta["channels"]`` lists the input's channels).
A regression model (``--target slip``) answers the class its slip falls in and ``[slip]`` in place of the
probabilities. :class:`OnlineTerrainEstimator` does the same for a ``deepterra proprio`` model, per IMU
sample with the latest wheel-service values held (as the batch loader holds them).

Call :meth:`reset` at the start of each new recording (the causal features restart there).

:class:`OnlineImageEstimator` answers a camera frame at a time: a ``terrain`` model its class, probabilities and
unknown score, as ``terrain predict`` does; a ``dtseg`` map model the class of every pixel, as ``terrain map``.
"""

from __future__ import annotations

import warnings
from collections import deque
from contextlib import nullcontext
from functools import partial
from pathlib import Path

import numpy as np
from threadpoolctl import ThreadpoolController

from .errors import DeepterraError, DeepterraWarning
from .features.streaming import StreamingInputs
from .models.persist import load_model
from .studies.common import answers
from .studies.proprio import ProprioStudy, smoothing_span
from .studies.slip import load_slip_model


def one_thread(model):
    """What an answer runs under: one sample is too little work to share. A thread pool's wake-up (OpenMP in
    gradient boosting, BLAS) would cost more than the model itself, and the control loop owns the other cores. An
    ONNX model was opened on one thread already (it says so); limiting the pools again would cost it ~10 us."""
    return nullcontext if getattr(model, "threads_set", False) else partial(ThreadpoolController().limit, limits=1)


class _OnlineEstimator:
    """A model and its streaming inputs; subclasses say how a model folder is read and what it answers.

    ``compile``: a model folder answers on the ONNX graph its export would be, built in memory and checked against
    the folder on a probe batch (the folder's own model where it cannot be built or answers otherwise, said in one
    warning); an ``.onnx`` file is one already. :attr:`runtime` says which answers."""

    classes: list[str]
    min_confidence: float | None = None  # below it the answer is "abstain"

    def __init__(self, model, meta: dict, path: Path, compile: bool = False):
        self.runtime = "ONNX Runtime" if getattr(model, "threads_set", False) else "the model folder"
        if compile and path.suffix.lower() != ".onnx":
            from .app.export import compile_model

            compiled, why = compile_model(path, model)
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

    def _after(self, t: float, values: np.ndarray) -> tuple[str, np.ndarray]:
        """One sample's label and values from the model's answer, in order."""
        return self._label(values), values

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
        return [self._after(t, v) for (t, _), v in zip(samples, values)]


class OnlineSlipEstimator(_OnlineEstimator):
    """``min_confidence``: answer "abstain" where the top class probability is below it (classifiers)."""

    def __init__(self, model_dir: Path, min_confidence: float | None = None, compile: bool = False):
        model, meta, self.slip_classes = load_slip_model(Path(model_dir), threads=1)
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

    def _after(self, t, values):
        if not self.regressor:
            return super()._after(t, values)
        return self.classes[int(self.slip_classes.classify(np.clip(values, 0, 1))[0])], values


class OnlineTerrainEstimator(_OnlineEstimator):
    """Terrain from proprioception, per IMU sample: the answer for the window ending at this sample.

    With ``smooth`` (seconds, or "5s") it answers what ``proprio predict --smooth`` does: the mean probabilities of
    the windows ending every ``stride`` samples since at most ``smooth`` ago — the terrain the robot has been on.
    ``min_confidence``: answer "abstain" where the (smoothed) top probability is below it."""

    def __init__(
        self,
        model_dir: Path,
        smooth: float | str | None = None,
        min_confidence: float | None = None,
        compile: bool = False,
    ):
        model, meta = ProprioStudy().load_model(Path(model_dir), threads=1)
        self.classes, self.min_confidence = list(meta["classes"]), min_confidence
        span = smoothing_span(smooth)
        self.smooth = None if span is None else span.value
        super().__init__(model, meta, Path(model_dir), compile)

    def reset(self) -> None:
        super().reset()
        self._n, self._recent = 0, deque()  # samples since the reset; (time, proba) of the stride's windows

    def _after(self, t, proba):
        label = self._label(proba)
        self._n += 1
        if self.smooth is None:
            return label, proba
        window, stride = self.meta["window"], self.meta["stride"]
        if self._n >= window and (self._n - window) % stride == 0:
            self._recent.append((t, proba))
        while self._recent and self._recent[0][0] <= t - self.smooth:
            self._recent.popleft()
        if not self._recent:
            return label, proba
        mean = np.mean([p for _, p in self._recent], axis=0)
        return self._label(mean), mean


class OnlineImageEstimator:
    """A saved image model (folder or ``.onnx``), a frame at a time. ``frame``: float in [0, 1], (H, W) grey or
    (H, W, 3) RGB, any size (a classifier centre-crops and resizes it as ``terrain predict`` does)."""

    def __init__(self, model_dir: Path, min_confidence: float | None = None, unknown_above: float | str | None = None):
        from .models.novelty import unknown_threshold
        from .studies import terrain, terrain_map

        self.model, self.meta = load_model(Path(model_dir), threads=1)
        study = self.meta.get("study")
        if study not in (terrain.TerrainStudy.name, terrain_map.STUDY):
            raise DeepterraError(f"{model_dir}: a {study} model, not a terrain image model")
        self.is_map = study == terrain_map.STUDY
        self.classes, self.color = list(self.meta["classes"]), self.meta.get("color", "gray")
        self.min_confidence = min_confidence
        self.unknown_above = unknown_threshold(unknown_above, self.model, model_dir) if not self.is_map else None
        self._one_thread = one_thread(self.model)

    def update(self, frame: np.ndarray) -> tuple[str, np.ndarray, float]:
        """A classifier's answer (class, "abstain" or "unknown"), its probabilities and its unknown score."""
        from .data.images import square_resize
        from .features.images import image_inputs
        from .studies.terrain import SIZE, UNKNOWN

        x = image_inputs(
            square_resize(frame, SIZE).astype(np.float32)[None], self.meta["input"], self.meta.get("raw_size")
        )
        with self._one_thread():
            proba, score = self.model.predict_unknown(x)
        proba, unknown = proba[0], float(score[0])
        if self.unknown_above is not None and unknown > self.unknown_above:
            return UNKNOWN, proba, unknown
        return answers(proba[None], self.classes, self.min_confidence)[0], proba, unknown

    def label_map(self, frame: np.ndarray) -> np.ndarray:
        """A map model's class of every pixel (uint8, the frame's size)."""
        with self._one_thread():
            return self.model.predict(frame.astype(np.float32)[None])[0].astype(np.uint8)
