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
"""

from __future__ import annotations

from contextlib import nullcontext
from functools import partial
from pathlib import Path

import numpy as np
from threadpoolctl import ThreadpoolController

from .features.streaming import StreamingInputs
from .studies.proprio import ProprioStudy
from .studies.slip import load_slip_model


class _OnlineEstimator:
    """A model and its streaming inputs; subclasses say how a model folder is read and what it answers."""

    classes: list[str]

    def __init__(self, model, meta: dict):
        self.model, self.meta = model, meta
        # One sample is too little work to share: a thread pool's wake-up (OpenMP in gradient boosting, BLAS)
        # would cost more than the model itself, and the control loop owns the other cores. An ONNX model was
        # opened on one thread already (it says so); limiting the pools again would cost it ~10 us per sample.
        self._one_thread = nullcontext if getattr(model, "threads_set", False) else partial(
            ThreadpoolController().limit, limits=1)
        self.reset()

    def reset(self) -> None:
        """Start a new recording: the causal features restart here."""
        m = self.meta  # the paper's inputs name their signals (and N_w); channel inputs name their channels
        self.inputs = StreamingInputs(m["input"], m.get("signals"), m.get("n_w", 1), m["window"],
                                      channels=m.get("channels"))

    def _answer(self, x: np.ndarray) -> tuple[str, np.ndarray]:
        proba = self.model.predict_proba(x)[0]
        return self.classes[int(proba.argmax())], proba

    def update(self, t: float, sample: dict[str, float]) -> tuple[str, np.ndarray]:
        """The class and class probabilities after this sample."""
        x = self.inputs.push(t, sample)[None]
        with self._one_thread():
            return self._answer(x)


class OnlineSlipEstimator(_OnlineEstimator):
    def __init__(self, model_dir: Path):
        model, meta, self.slip_classes = load_slip_model(Path(model_dir), threads=1)
        self.classes = list(self.slip_classes.names)
        self.regressor = meta.get("target", "class") == "slip"
        super().__init__(model, meta)

    def _answer(self, x):
        if not self.regressor:
            return super()._answer(x)
        value = self.model.predict(x)
        return self.classes[int(self.slip_classes.classify(np.clip(value, 0, 1))[0])], value


class OnlineTerrainEstimator(_OnlineEstimator):
    """Terrain from proprioception, per IMU sample: the answer for the window ending at this sample."""

    def __init__(self, model_dir: Path):
        model, meta = ProprioStudy().load_model(Path(model_dir), threads=1)
        self.classes = list(meta["classes"])
        super().__init__(model, meta)
