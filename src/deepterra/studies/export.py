"""``deepterra export``: a saved model of any study as one ONNX file that ONNX Runtime runs on the robot.

The file answers for the model's own input (see :mod:`deepterra.models.onnx`); its metadata holds the model's meta
(classes, slip thresholds, channel order, window lengths) and names what builds that input from a log or an image,
so ``slip|proprio|terrain predict --model FILE.onnx`` — or a robot with only ``onnxruntime`` and
``deepterra.features`` — gives what the model folder gives.
"""

from __future__ import annotations

import json
from pathlib import Path

from ..errors import DeepterraError
from ..models.onnx import write_onnx
from ..models.persist import MODEL_JSON, load_model

_SIGNAL_INPUT = (
    "deepterra.features.streaming.StreamingInputs(meta['input'], meta.get('signals'), meta.get('n_w', 1), "
    "meta['window'], channels=meta['channels']): push(t, sample) per sample gives one input row; "
    "deepterra.features.signals.build_inputs does whole logs"
)
#: What builds each study's model input from raw data; ONNX holds everything after it.
INPUT_BUILDERS = {
    "slip": _SIGNAL_INPUT,
    "proprio": _SIGNAL_INPUT,
    "terrain": (
        "deepterra.features.images.image_inputs(images, meta['input'], meta['raw_size']) on images read by "
        "deepterra.data.images.read_image(path, meta['color']) and square_resize(image, meta['image_size'])"
    ),
    "terrain-map": "frames as read by deepterra.data.ai4mars.read_frame(path, meta['color']): any size of 16 px a side or more",
}


def export_model(model_dir: Path, out: Path) -> Path:
    """Write ``model_dir``'s model as ``out`` (an ``.onnx`` file, written atomically)."""
    model_dir, out = Path(model_dir), Path(out)
    if out.suffix.lower() != ".onnx":
        raise DeepterraError(f"--out {out}: expected a file name ending in .onnx")
    if model_dir.suffix.lower() == ".onnx":
        raise DeepterraError(f"{model_dir}: already an ONNX file; expected a model folder written by a 'fit' command")
    est, meta = load_model(model_dir)
    if not hasattr(est, "input_shape_"):
        raise DeepterraError(f"{model_dir}: saved without its input shape (before export existed); refit it to export")
    study = meta.get("study")
    if study not in INPUT_BUILDERS:
        raise DeepterraError(f"{model_dir}: a model of study {study!r}; expected one of {', '.join(INPUT_BUILDERS)}")
    classes = meta["classes"]["names"] if isinstance(meta.get("classes"), dict) else meta.get("classes")
    regress = est.task == "regress"
    doc = {
        "model": est.registry_name,
        "params": est.get_params(),
        "task": est.task,
        "meta": meta,
        "classes": classes,
        "input_shape": list(est.input_shape_),
        "any_size": bool(getattr(est, "onnx_any_size", ())),
        "input_builder": INPUT_BUILDERS[study],
        "outputs": ["value"] if regress else ["probabilities", "label"],
        "exported_from": {
            "folder": str(model_dir),
            "sha256": json.loads((model_dir / MODEL_JSON).read_text())["sha256"],
        },
    }
    if est.calibrator_ is not None:
        doc["calibration"] = est.calibrator_.to_dict()
    return write_onnx(est.to_onnx(), json.loads(json.dumps(doc)), out)
