"""On the robot: a saved model, fed one sample (or camera frame) at a time.

    est = open_model("models/slip-svm").online()  # or its export, "models/slip-svm.onnx" (ONNX Runtime)
    for t, sample in telemetry:                   # sample: {"torque": …, "accel_x": …, "gyro_y": …, "accel_z": …}
        label, proba = est.update(t, sample)      # O(1) per sample; same answer as 'deepterra slip predict'

Each study declares its estimator beside it; they are named here too, for code that knows what it holds:

- :class:`OnlineSlipEstimator` (``slip``): any input, ``proprio`` included (a sample then holds the roles the model
  was trained with; ``est.meta["channels"]`` lists the input's channels). A regressor (``--target slip``) answers the
  class its slip falls in and ``[slip]`` in place of the probabilities;
- :class:`OnlineTerrainEstimator` (``proprio``): per IMU sample, the latest wheel-service values held (as the batch
  loader holds them), smoothed along the drive with ``smooth``;
- :class:`OnlineImageEstimator` (``terrain``): a frame's class, probabilities and unknown score, as ``terrain
  predict``; :class:`OnlineMapEstimator` (``dtseg``): the class of every pixel, as ``terrain map``.

A signal estimator's ``update_many`` answers a burst in one model call, with the answers one at a time would give;
``compile=True`` answers a model folder on the ONNX graph its export would be. Call ``reset()`` at the start of each
new recording (the causal features restart there).
"""

from __future__ import annotations

from .app.models import open_model
from .studies.proprio import OnlineTerrainEstimator
from .studies.slip import OnlineSlipEstimator
from .studies.terrain import OnlineImageEstimator
from .studies.terrain_map import OnlineMapEstimator

__all__ = ["open_model", "OnlineSlipEstimator", "OnlineTerrainEstimator", "OnlineImageEstimator", "OnlineMapEstimator"]
