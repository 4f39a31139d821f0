"""ONNX: every model as one graph from its own input to its answer, run by ONNX Runtime without the training stack.

The graph's contract, the same for every model:

- input ``input``: float32 ``(n, *input shape)``, the model's own input (a signal window, a feature vector, an image);
- a classifier answers ``probabilities`` (float32 ``(n, K)``; ``(n, K, H, W)`` for a segmentation net) and ``label``
  (int64, the most probable class); a regressor answers ``value`` (float32 ``(n,)``).

What belongs to the model is inside the graph: the standardisation, the calibration of its probabilities, a tree
model's window statistics, the zero column of a class the training side lacked. What builds the input from a log or an image (the
streaming slip features, HOG) is named in the metadata and lives in ``deepterra.features``, which needs neither
PyTorch nor scikit-learn.

The metadata entry ``deepterra`` holds JSON: the model's name, parameters and meta (classes, thresholds, channel
order); ``deepterra.sha256`` is the hash of that JSON and of the graph, so a file whose graph or metadata was
edited is refused, as a model folder is.

This module names the contract's input and opsets, writes and reads the files and answers from them
(:class:`OnnxModel`); the graphs are built in :mod:`.onnx_graphs` (classical models), :mod:`.onnx_nets` (nets) and
:mod:`.onnx_wrappers` (calibration, unknown score, ensembles).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from ..errors import DeepterraError
from ..paths import atomic_open

FORMAT = 1
OPSET = 18  # the default domain; ai.onnx.ml 3 for the tree and SVM operators
ML_OPSET = 3
INPUT = "input"
META_KEY, HASH_KEY = "deepterra", "deepterra.sha256"
#: The largest difference of an answer (a probability, a regressor's value, a slip) between a model and its graph
#: taken as the same.
PARITY = 1e-4


def _digest(model, doc_text: str) -> str:
    return hashlib.sha256(doc_text.encode() + model.graph.SerializeToString(deterministic=True)).hexdigest()


def onnx_bytes(model, doc: dict) -> bytes:
    """The graph with deepterra's metadata and its hash: the bytes of the file ``deepterra export`` writes."""
    import onnx

    from .. import __version__

    doc = {"format": FORMAT, "deepterra": __version__, **doc}
    text = json.dumps(doc, sort_keys=True)
    model.producer_name, model.producer_version = "deepterra", __version__
    del model.metadata_props[:]
    onnx.helper.set_model_props(model, {META_KEY: text, HASH_KEY: _digest(model, text)})
    onnx.checker.check_model(model)
    return model.SerializeToString()


def write_onnx(model, doc: dict, out: Path) -> Path:
    """The graph with deepterra's metadata and its hash, written atomically."""
    data = onnx_bytes(model, doc)
    out = Path(out)
    with atomic_open(out, mode="wb") as fh:
        fh.write(data)
    return out


def read_onnx(path: Path) -> tuple[bytes, dict]:
    """The file's bytes and its deepterra document, refused unless deepterra wrote both as they are."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise DeepterraError(f"{path}: no such file") from None
    except OSError as exc:
        raise DeepterraError(f"{path}: cannot read ({exc.strerror})") from None
    return data, parse_onnx(data, path)


#: ModelProto's fields read without the onnx package: the graph, the metadata's key/value entries.
GRAPH_FIELD, METADATA_FIELD, KEY_FIELD, VALUE_FIELD = 7, 14, 1, 2


def _wire_fields(data: bytes) -> dict[int, list[bytes]] | None:
    """A protobuf message's length-delimited fields by number (their bytes as written), None where the bytes are not
    a message of varint, fixed and length-delimited fields."""
    fields: dict[int, list[bytes]] = {}
    at, end = 0, len(data)

    def varint() -> int:
        nonlocal at
        value = shift = 0
        while at < end and shift < 64:
            byte = data[at]
            at += 1
            value |= (byte & 0x7F) << shift
            if byte < 0x80:
                return value
            shift += 7
        raise ValueError("truncated varint")

    try:
        while at < end:
            key = varint()
            number, kind = key >> 3, key & 7
            if kind == 0:
                varint()
            elif kind in (1, 5):
                at += 8 if kind == 1 else 4
            elif kind == 2:
                size = varint()
                fields.setdefault(number, []).append(data[at : at + size])
                at += size
            else:
                return None
        return fields if at == end else None
    except ValueError:
        return None


def _quick_props(data: bytes) -> dict | None:
    """The file's metadata where its hash holds, read off the bytes without the onnx package (whose import takes
    about a second at a node's start): the file as :func:`onnx_bytes` writes it holds one graph, serialised as its
    digest reads it (ONNX's messages have no maps, so any serialisation is the deterministic one). None: read it with
    onnx, which says what is wrong."""
    fields = _wire_fields(data)
    if fields is None or len(fields.get(GRAPH_FIELD, ())) != 1:
        return None
    props = {}
    for entry in fields.get(METADATA_FIELD, ()):
        parts = _wire_fields(entry)
        if parts is None:
            return None
        try:
            key, value = (b"".join(parts.get(n, ())).decode() for n in (KEY_FIELD, VALUE_FIELD))
        except UnicodeDecodeError:
            return None
        props[key] = value
    if META_KEY not in props or HASH_KEY not in props:
        return None
    digest = hashlib.sha256(props[META_KEY].encode() + fields[GRAPH_FIELD][0]).hexdigest()
    return props if digest == props[HASH_KEY] else None


def parse_onnx(data: bytes, path) -> dict:
    """The deepterra document of an ONNX file's bytes (``path`` names them in errors), refused unless deepterra wrote
    graph and document as they are."""
    props = _quick_props(data) or _checked_props(data, path)
    try:
        doc = json.loads(props[META_KEY])
    except json.JSONDecodeError:
        raise DeepterraError(f"{path}: deepterra metadata is not JSON; export the model again") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT or not isinstance(doc.get("meta"), dict):
        raise DeepterraError(
            f"{path}: deepterra ONNX format {doc.get('format') if isinstance(doc, dict) else None!r}, "
            f"this deepterra reads {FORMAT}; export the model again"
        )
    return doc


def _checked_props(data: bytes, path) -> dict:
    """The metadata of an ONNX file's bytes parsed by onnx, refused unless deepterra wrote graph and metadata as
    they are."""
    import onnx
    from google.protobuf.message import DecodeError

    try:
        model = onnx.load_from_string(data)
    except (DecodeError, RuntimeError, ValueError):
        raise DeepterraError(
            f"{path}: not an ONNX file (cannot parse it); expected a file written by 'deepterra export'"
        ) from None
    props = {p.key: p.value for p in model.metadata_props}
    if META_KEY not in props or HASH_KEY not in props:
        raise DeepterraError(
            f"{path}: an ONNX file without deepterra's metadata; expected a file written by 'deepterra export'"
        )
    if _digest(model, props[META_KEY]) != props[HASH_KEY]:
        raise DeepterraError(f"{path}: graph or metadata edited after export (hash differs); export the model again")
    return props


def runtime_session(data: bytes, threads: int | None, where: Path):
    """An ONNX Runtime session (CPU) of a serialised graph on at most ``threads`` threads, its warnings quiet; a graph
    it cannot load is refused in one line naming ``where``."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    if threads:
        options.intra_op_num_threads = options.inter_op_num_threads = threads
    options.log_severity_level = 3
    try:
        return ort.InferenceSession(data, options, providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own unexported types
        raise DeepterraError(f"{where}: ONNX Runtime cannot load it ({str(exc).splitlines()[0][:160]})") from None


class OnnxModel:
    """An exported model run by ONNX Runtime, behind the estimator contract's ``predict`` and ``predict_proba``.
    ``threads`` caps ONNX Runtime's intra-op threads (1 on the robot: one sample is too little to share).
    ``source``: the file, or its bytes built in memory (``path`` then names where they came from)."""

    #: The session's thread pools are set when it opens: callers need not limit them (see deepterra.online).
    threads_set = True

    def __init__(self, source: Path | bytes, threads: int | None = None, path: Path | None = None):
        if isinstance(source, bytes):
            data, path = source, Path(path or "<in memory>")
            self.doc = parse_onnx(data, path)
        else:
            path = Path(source)
            data, self.doc = read_onnx(path)
        self.path, self.meta = path, self.doc["meta"]
        self.registry_name, self.task = self.doc["model"], self.doc.get("task", "classify")
        self.session = runtime_session(data, threads, path)
        self.input_shape_ = tuple(self.doc["input_shape"])

    def _run(self, X, *names: str) -> list[np.ndarray]:
        X = np.ascontiguousarray(X, dtype=np.float32)
        if X.shape[1:] != self.input_shape_ and not self.doc.get("any_size"):
            raise DeepterraError(f"{self.path}: input of shape {X.shape[1:]}, the model takes {self.input_shape_}")
        return self.session.run(list(names), {INPUT: X})

    def predict_proba(self, X) -> np.ndarray:
        if self.task == "regress":
            raise DeepterraError(f"{self.path}: a regressor has no class probabilities")
        return self._run(X, "probabilities")[0].astype(float)

    @property
    def unknown_threshold(self) -> float | None:
        return (self.doc.get("novelty") or {}).get("threshold")

    def predict_unknown(self, X) -> tuple[np.ndarray, np.ndarray]:
        """(probabilities, unknown score), as the model folder's ``predict_unknown`` gives them."""
        from .novelty import unknown_score

        if "unknown_score" not in self.doc.get("outputs", ()):
            proba = self.predict_proba(X)
            return proba, unknown_score(proba)
        proba, score = self._run(X, "probabilities", "unknown_score")
        return proba.astype(float), score.astype(float)

    def predict(self, X) -> np.ndarray:
        if self.task == "regress":
            return self._run(X, "value")[0].astype(float)
        return self._run(X, "label")[0]
