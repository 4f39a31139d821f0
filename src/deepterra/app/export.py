"""``deepterra export``: a saved model of any study as one ONNX file that ONNX Runtime runs on the robot.

The file answers for the model's own input (see :mod:`deepterra.models.onnx`); its metadata holds the model's meta
(classes, slip thresholds, channel order, window lengths) and names what builds that input from a log or an image,
so ``slip|proprio|terrain predict --model FILE.onnx`` — or a robot with only ``onnxruntime`` and
``deepterra.features`` — gives what the model folder gives.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..errors import DeepterraError
from ..models.onnx import write_onnx
from ..models.persist import MODEL_JSON, load_model
from ..studies.registry import load_studies


def export_model(model_dir: Path, out: Path) -> Path:
    """Write ``model_dir``'s model as ``out`` (an ``.onnx`` file, written atomically)."""
    model_dir, out = Path(model_dir), Path(out)
    if out.suffix.lower() != ".onnx":
        raise DeepterraError(f"out {out}: expected a file name ending in .onnx", parameter="out")
    return write_onnx(*onnx_graph(model_dir), out)


def compile_model(model_dir: Path, folder_model, threads: int = 1, probe_rows: int = 64):
    """The folder's model as the graph its export would be, in memory on ONNX Runtime, checked against
    ``folder_model`` (the folder, loaded) on a probe batch: ``(model, None)``, or ``(None, why)`` where the graph
    cannot be built or answers otherwise (largest difference over 1e-4, as the export's own tests allow)."""
    from ..models.onnx import OnnxModel, onnx_bytes

    model_dir = Path(model_dir)
    try:
        graph, doc = onnx_graph(model_dir)
        compiled = OnnxModel(onnx_bytes(graph, doc), threads, path=model_dir)
    except Exception as exc:  # an exporter's failure is a reason to answer from the folder, not to stop
        return None, f"no ONNX graph ({type(exc).__name__}: {str(exc).splitlines()[0][:100] if str(exc) else ''})"
    probe = np.random.default_rng(0).normal(size=(probe_rows, *compiled.input_shape_)).astype(np.float32)
    answer = (lambda m: m.predict(probe)) if compiled.task == "regress" else (lambda m: m.predict_proba(probe))
    gap = float(np.abs(np.asarray(answer(compiled), float) - np.asarray(answer(folder_model), float)).max())
    if not gap <= PARITY:
        return None, f"its ONNX graph answers a probe batch {gap:.2g} away from the folder (allowed {PARITY:g})"
    return compiled, None


#: The largest difference of a probability (a regressor's value) between a folder and its graph taken as the same.
PARITY = 1e-4


def onnx_graph(model_dir: Path):
    """``model_dir``'s model as an ONNX graph and deepterra's document for it (what :func:`export_model` writes)."""
    model_dir = Path(model_dir)
    if model_dir.suffix.lower() == ".onnx":
        raise DeepterraError(f"{model_dir}: already an ONNX file; expected a model folder written by a 'fit' command")
    est, meta = load_model(model_dir)
    if not hasattr(est, "input_shape_"):
        raise DeepterraError(f"{model_dir}: saved without its input shape (before export existed); refit it to export")
    studies = load_studies()
    if meta.get("study") not in studies:
        raise DeepterraError(
            f"{model_dir}: a model of study {meta.get('study')!r}; expected one of {', '.join(studies)}"
        )
    study = studies[meta["study"]]
    meta = study.upgrade_meta(meta)
    regress, novelty = est.task == "regress", getattr(est, "novelty_", None)
    doc = {
        "model": est.registry_name,
        "params": est.get_params(),
        "task": est.task,
        "meta": meta,
        "classes": meta.get("classes"),
        "input_shape": list(est.input_shape_),
        "any_size": bool(getattr(est, "onnx_any_size", ())),
        "input_builder": study.input_builder,
        "outputs": ["value"] if regress else ["probabilities", "label", *(["unknown_score"] if novelty else [])],
        "exported_from": {
            "folder": str(model_dir),
            "sha256": json.loads((model_dir / MODEL_JSON).read_text())["sha256"],
        },
    }
    if est.calibrator_ is not None:
        doc["calibration"] = est.calibrator_.to_dict()
    if novelty is not None:
        doc["novelty"] = novelty.to_dict()
    return est.to_onnx(), json.loads(json.dumps(doc))
