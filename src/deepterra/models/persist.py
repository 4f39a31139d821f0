"""Saved models: a folder with ``model.json`` (name, parameters, preprocessing, classes, calibration, unknown-score
threshold) and the estimator's own files (safetensors weights or a skops file; the unknown score's training features
in safetensors). Nothing in it runs code on load.

``model.json`` records the SHA-256 of every estimator file and of its own content, so a folder whose weights or
description were edited, truncated or swapped for another model's is refused on load."""

from __future__ import annotations

import hashlib
import json
import shutil
import tempfile
from pathlib import Path

from .. import __version__
from ..errors import DeepterraError
from ..paths import sha256_file
from ..provenance import versions
from .calibration import calibrator_from_dict
from .novelty import NeighbourDistance
from .registry import create

MODEL_JSON = "model.json"
FORMAT = 2  # 2: content hashes


def _doc_hash(doc: dict) -> str:
    """The hash of model.json's content, its own hash field left out."""
    body = {k: v for k, v in doc.items() if k != "sha256"}
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


def estimator_record(model) -> dict:
    """What rebuilds a fitted estimator from its own files (:func:`estimator_from_record`): its name, task,
    parameters, input shape and calibration."""
    return {
        "model": model.registry_name,
        "task": model.task,
        "params": model.get_params(),
        "input_shape": list(model.input_shape_),
        "calibration": None if model.calibrator_ is None else model.calibrator_.to_dict(),
    }


def estimator_from_record(record: dict, folder: Path):
    """The estimator :func:`estimator_record` described, its files read from ``folder``."""
    params = {k: tuple(v) if isinstance(v, list) else v for k, v in record["params"].items()}
    # the task: its own field, or (saved before regressors were classes of their own) a parameter
    legacy = params.pop("task", "classify")
    model = create(record["model"], task=record.get("task", legacy), **params)
    if "input_shape" in record:  # a net also reads it from its weights file
        model.input_shape_ = tuple(record["input_shape"])
    model.load_files(Path(folder))
    if record.get("calibration") is not None:
        model.calibrator_ = calibrator_from_dict(record["calibration"])
    return model


def save_model(model, folder: Path, meta: dict) -> None:
    """Write atomically: the folder appears whole or not at all (an old one is replaced)."""
    folder = Path(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(dir=folder.parent, prefix=f".{folder.name}.staging."))
    try:
        model.save_files(stage)
        novelty = getattr(model, "novelty_", None)
        if novelty is not None:
            novelty.save(stage)
        doc = {
            "format": FORMAT,
            "deepterra": __version__,
            **estimator_record(model),
            "meta": meta,
            "novelty": None if novelty is None else novelty.to_dict(),
            "files": {p.name: sha256_file(p) for p in sorted(stage.iterdir()) if p.is_file()},
            "versions": versions(),
        }
        doc = json.loads(json.dumps(doc))  # as it will read back (tuples become lists), so the hash matches
        doc["sha256"] = _doc_hash(doc)
        (stage / MODEL_JSON).write_text(json.dumps(doc, indent=2) + "\n")
        if folder.exists():
            if not (folder / MODEL_JSON).exists():
                raise DeepterraError(f"{folder}: exists and is not a deepterra model folder; not overwriting it")
            shutil.rmtree(folder)
        stage.rename(folder)
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def verify(folder: Path, doc: dict) -> None:
    """Refuse a model folder whose description or files are not the ones saved."""
    if doc.get("sha256") != _doc_hash(doc):
        raise DeepterraError(
            f"{folder / MODEL_JSON}: edited after saving (its content hash differs); "
            "expected the file as deepterra wrote it: refit or restore the folder"
        )
    files = doc.get("files")
    if not isinstance(files, dict) or not all(
        isinstance(n, str) and Path(n).name == n and n not in ("", ".", "..") for n in files
    ):
        raise DeepterraError(f"{folder / MODEL_JSON}: 'files' must map plain file names in the folder to hashes")
    for name, digest in files.items():
        path = folder / name
        if not path.is_file():
            raise DeepterraError(f"{path}: missing; expected the file model.json records")
        if sha256_file(path) != digest:
            raise DeepterraError(
                f"{path}: content differs from the hash in model.json (edited, truncated or swapped "
                "for another model's): refit or restore the folder"
            )


def model_identity(path: Path) -> tuple[str | None, str]:
    """The study that made a saved model (a folder or its ``.onnx``) and the SHA-256 of its model.json or ONNX file,
    as ``sha256sum`` gives it; read without loading the model (:func:`load_model` checks it whole)."""
    path = Path(path)
    onnx = path.suffix.lower() == ".onnx"
    if onnx:
        from .onnx import read_onnx

        data, doc = read_onnx(path)
    else:
        try:
            data = (path / MODEL_JSON).read_bytes()
            doc = json.loads(data)
        except FileNotFoundError:
            raise DeepterraError(f"{path}: not a model folder (no {MODEL_JSON}) nor an .onnx export") from None
        except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise DeepterraError(f"{path / MODEL_JSON}: unreadable ({exc})") from None
    meta = doc.get("meta") if isinstance(doc, dict) else None
    return (meta.get("study") if isinstance(meta, dict) else None), hashlib.sha256(data).hexdigest()


def load_model(folder: Path, threads: int | None = None):
    """The fitted estimator and its ``meta`` (whatever the study stored: inputs, classes, thresholds). An ``.onnx``
    file written by ``deepterra export`` loads as an ONNX Runtime model with the same contract, on at most
    ``threads`` threads."""
    if Path(folder).suffix.lower() == ".onnx":
        from .onnx import OnnxModel, read_onnx

        data, doc = read_onnx(Path(folder))
        if doc.get("task") == "motion":  # a motion model's graph (its own contract: deepterra.models.onnx_motion)
            from .onnx_motion import MotionGraphModel

            model = MotionGraphModel(data, doc, threads, Path(folder))
        else:
            model = OnnxModel(data, threads, path=Path(folder))
        return model, model.meta
    path = Path(folder) / MODEL_JSON
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise DeepterraError(f"{folder}: not a model folder (no {MODEL_JSON})") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DeepterraError(f"{path}: invalid JSON ({exc})") from None
    except OSError as exc:
        raise DeepterraError(f"{path}: cannot read ({exc.strerror})") from None
    if not isinstance(doc, dict):
        raise DeepterraError(f"{path}: a JSON {type(doc).__name__}; expected the object deepterra writes")
    if doc.get("format") != FORMAT:
        raise DeepterraError(
            f"{path}: model format {doc.get('format')!r}, this deepterra reads {FORMAT}; refit the model"
        )
    verify(Path(folder), doc)
    model = estimator_from_record(doc, Path(folder))
    if doc.get("novelty") is not None:
        model.novelty_ = NeighbourDistance.load(Path(folder), doc["novelty"])
    return model, doc["meta"]
