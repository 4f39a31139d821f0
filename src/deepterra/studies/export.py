"""A saved model as the ONNX graph ``deepterra export`` writes, built with its own study's knowledge (its meta as this
version reads it, the input builder it names): the graph and its document, and the same graph in memory, checked
against the folder, for a folder that must answer at its export's speed (the robot's node).

``fit`` saves that graph in the folder (:data:`COMPILED`, written once it answers a probe batch as the folder does),
so that the robot's node starts on it at once instead of loading the folder and building the graph at every start:
:func:`saved_graph` takes it where it is the folder's own — made from this very model.json (not stale) and not edited
since (its digest) — and says in one line why not where it is missing, stale or edited (the caller then builds it in
memory, as for a folder saved before)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..errors import DeepterraError
from ..models.onnx import PARITY
from ..models.persist import MODEL_JSON, load_model, verify
from ..paths import atomic_open

#: The graph ``fit`` saves beside model.json for the robot's node.
COMPILED = "compiled.onnx"


def save_compiled(study, model_dir: Path, est) -> str | None:
    """Save the folder's model (``est``, fitted) as :data:`COMPILED`, once its graph answers a probe batch as ``est``
    does; None, or why it was not saved (a model with no graph, an exporter's failure, a parity miss)."""
    if not hasattr(est, "to_onnx"):
        return f"a {study.name} model of {type(est).__name__} has no ONNX graph"
    compiled, why = compile_model(study, model_dir, est, keep_bytes=True)
    if compiled is None:
        return why
    with atomic_open(Path(model_dir) / COMPILED, mode="wb") as fh:
        fh.write(compiled.bytes_)
    return None


def saved_graph(model_dir: Path) -> tuple[Path | None, str | None]:
    """(the folder's saved graph, None) where it is the folder's own, else (None, why: missing, stale, edited); a folder
    edited since it was saved is refused as :func:`.load_model` refuses it, whichever answers."""
    from ..models.onnx import read_onnx

    model_dir = Path(model_dir)
    path = model_dir / COMPILED
    if not path.is_file():
        return None, f"no saved ONNX graph ({COMPILED}; a folder fitted before it was saved)"
    try:
        _, doc = read_onnx(path)
        saved = json.loads((model_dir / MODEL_JSON).read_text())
    except (DeepterraError, OSError, json.JSONDecodeError) as exc:
        return None, f"its saved ONNX graph is refused ({str(exc).split(': ', 1)[-1]})"
    if not isinstance(saved, dict):
        return None, f"{MODEL_JSON} is not the object deepterra writes"  # the folder's own load says so in full
    verify(model_dir, saved)
    if doc.get("exported_from", {}).get("sha256") != saved.get("sha256"):
        return None, "its saved ONNX graph is stale (made from another model.json than the folder's)"
    return path, None


def runtime_of(model) -> str:
    """What answers: a folder's saved graph, an ONNX file, or the model folder itself."""
    if not getattr(model, "threads_set", False):
        return "the model folder"
    return "ONNX Runtime (the folder's saved graph)" if Path(model.path).name == COMPILED else "ONNX Runtime"


def compile_model(study, model_dir: Path, folder_model, threads: int = 1, probe_rows: int = 64, keep_bytes=False):
    """The folder's model (made by ``study``) as the graph its export would be, in memory on ONNX Runtime, checked against
    ``folder_model`` (the folder, loaded) on a probe batch: ``(model, None)``, or ``(None, why)`` where the graph
    cannot be built or answers otherwise (largest difference over 1e-4, as the export's own tests allow)."""
    from ..models.onnx import OnnxModel, onnx_bytes

    model_dir = Path(model_dir)
    try:
        graph, doc = onnx_graph(study, model_dir, folder_model)
        data = onnx_bytes(graph, doc)
        compiled = OnnxModel(data, threads, path=model_dir)
        if keep_bytes:
            compiled.bytes_ = data
    except Exception as exc:  # an exporter's failure is a reason to answer from the folder, not to stop
        return None, f"no ONNX graph ({type(exc).__name__}: {str(exc).splitlines()[0][:100] if str(exc) else ''})"
    probe = np.random.default_rng(0).normal(size=(probe_rows, *compiled.input_shape_)).astype(np.float32)
    answer = (lambda m: m.predict(probe)) if compiled.task == "regress" else (lambda m: m.predict_proba(probe))
    gap = float(np.abs(np.asarray(answer(compiled), float) - np.asarray(answer(folder_model), float)).max())
    if not gap <= PARITY:
        return None, f"its ONNX graph answers a probe batch {gap:.2g} away from the folder (allowed {PARITY:g})"
    return compiled, None


def onnx_graph(study, model_dir: Path, est=None):
    """``model_dir``'s model, made by ``study`` (its class), as an ONNX graph and deepterra's document for it (what
    ``deepterra export`` writes); ``est``: the folder's estimator where the caller has loaded it already."""
    model_dir = Path(model_dir)
    if model_dir.suffix.lower() == ".onnx":
        raise DeepterraError(f"{model_dir}: already an ONNX file; expected a model folder written by a 'fit' command")
    est = load_model(model_dir)[0] if est is None else est  # load_model verifies the folder against its hashes
    saved = json.loads((model_dir / MODEL_JSON).read_text())
    meta = study.upgrade_meta(saved["meta"])
    graph, answers = study.onnx_document(est, meta, model_dir)
    doc = {
        "model": est.registry_name,
        "params": est.get_params(),
        "task": est.task,
        "meta": meta,
        **answers,
        "exported_from": {"folder": str(model_dir), "sha256": saved["sha256"]},
    }
    return graph, json.loads(json.dumps(doc))


def estimator_document(study, est, meta: dict, model_dir: Path):
    """An estimator's graph (its ``to_onnx``) and what the document says it reads and answers: the input's shape and
    builder, the outputs, the classes, the calibration and the unknown score."""
    if not hasattr(est, "to_onnx"):
        raise DeepterraError(f"{model_dir}: a {study.name} model has no ONNX graph; it answers from its folder")
    if not hasattr(est, "input_shape_"):
        raise DeepterraError(f"{model_dir}: saved without its input shape (before export existed); refit it to export")
    regress, novelty = est.task == "regress", getattr(est, "novelty_", None)
    doc = {
        "classes": meta.get("classes"),
        "input_shape": list(est.input_shape_),
        "any_size": bool(getattr(est, "onnx_any_size", ())),
        "input_builder": study.input_builder,
        "outputs": ["value"] if regress else ["probabilities", "label", *(["unknown_score"] if novelty else [])],
    }
    if est.calibrator_ is not None:
        doc["calibration"] = est.calibrator_.to_dict()
    if novelty is not None:
        doc["novelty"] = novelty.to_dict()
    return est.to_onnx(), doc
