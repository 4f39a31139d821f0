"""``deepterra export``: a saved model of any study as one ONNX file that ONNX Runtime runs on the robot.

The file answers for the model's own input (see :mod:`deepterra.models.onnx`); its metadata holds the model's meta
(classes, slip thresholds, channel order, window lengths) and names what builds that input from a log or an image,
so ``slip|proprio|terrain predict --model FILE.onnx`` — or a robot with only ``onnxruntime`` and
``deepterra.features`` — gives what the model folder gives. A motion model's graph takes K command windows and
answers their paths (:mod:`deepterra.models.onnx_motion`). The graph is built by the model's study
(:mod:`deepterra.studies.export`), opened through :func:`deepterra.app.models.open_model`.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import DeepterraError
from .models import open_model


def export_model(model_dir: Path, out: Path) -> Path:
    """Write ``model_dir``'s model as ``out`` (an ``.onnx`` file, written atomically)."""
    model_dir, out = Path(model_dir), Path(out)
    if out.suffix.lower() != ".onnx":
        raise DeepterraError(f"out {out}: expected a file name ending in .onnx", parameter="out")
    if model_dir.suffix.lower() == ".onnx":
        raise DeepterraError(f"{model_dir}: already an ONNX file; expected a model folder written by a 'fit' command")
    return open_model(model_dir).export(out)
