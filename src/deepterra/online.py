"""On the robot: a saved slip model, fed one sample at a time.

    est = OnlineSlipEstimator("models/slip-svm")
    for t, sample in telemetry:                   # sample: {"torque": …, "accel_x": …, "gyro_y": …, "accel_z": …}
        label, proba = est.update(t, sample)      # O(1) per sample; same answer as 'deepterra slip predict'

Any input works, ``proprio`` included (then a sample holds the roles the model was trained with:
``wheel_speed_left``, ``gyro_z``, ``odom_speed``, …; ``est.roles`` lists them). A regression model
(``--target slip``) answers the class its slip falls in and ``[slip]`` in place of the probabilities.

Call :meth:`reset` at the start of each new recording (the causal features restart there).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from threadpoolctl import ThreadpoolController

from .features.streaming import StreamingInputs
from .studies.slip import load_slip_model


class OnlineSlipEstimator:
    def __init__(self, model_dir: Path):
        self.model, self.meta, self.slip_classes = load_slip_model(Path(model_dir))
        self.classes = list(self.slip_classes.names)
        self.regressor = self.meta.get("target", "class") == "slip"
        # One sample is too little work to share: a thread pool's wake-up (OpenMP in gradient boosting, BLAS)
        # would cost more than the model itself, and the control loop owns the other cores.
        self._threads = ThreadpoolController()
        self.reset()

    def reset(self) -> None:
        """Start a new recording: the causal features restart here."""
        m = self.meta
        self.inputs = StreamingInputs(m["input"], m["signals"], m["n_w"], m["window"], channels=m.get("channels"))

    def update(self, t: float, sample: dict[str, float]) -> tuple[str, np.ndarray]:
        """The slip class and class probabilities (a regressor: ``[slip]``) after this sample."""
        x = self.inputs.push(t, sample)[None]
        with self._threads.limit(limits=1):
            if self.regressor:
                value = self.model.predict(x)
                return self.classes[int(self.slip_classes.classify(np.clip(value, 0, 1))[0])], value
            proba = self.model.predict_proba(x)[0]
        return self.classes[int(proba.argmax())], proba
