"""The terrain-classification study (the paper's "Terrain classification based on images").

Python API behind ``deepterra terrain …``; the same protocol, registry and report code as the slip study.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..data.images import IMAGE_SUFFIXES, BadImage, ImageDataset, load_image_folder, read_image, square_resize
from ..errors import DeepterraError
from ..evaluation.protocol import Protocol, unknown_score
from ..features.images import INPUTS, image_inputs, input_params
from ..models.persist import save_model
from ..progress import progress_bar
from . import terrain_map
from .common import (EVALUATION_PARAMS, Timer, check_models, evaluate_study, fit_with_progress, load_study_model,
                     make_factory, run_grid, score_classes, study_document)

PAPER_MODELS = ("svm", "mlp30", "mlp15x15", "dnn", "cnn1", "cnn2")
MODELS = (*PAPER_MODELS, "dtnet")
#: The paper's pairs: SVM and DNN on both inputs, the MLPs on HOG, the CNNs on raw pixels.
PAPER_PAIRS = (("svm", "hog"), ("svm", "raw"), ("mlp30", "hog"), ("mlp15x15", "hog"), ("dnn", "hog"),
               ("dnn", "raw"), ("cnn1", "raw"), ("cnn2", "raw"))
#: Beyond the paper: its classical learners on the texture descriptor, the project's net on pixels.
PAIRS = (*PAPER_PAIRS, ("svm", "texture"), ("mlp30", "texture"), ("mlp15x15", "texture"), ("dnn", "texture"),
         ("dtnet", "raw"))
NETS = ("dnn", "cnn1", "cnn2", "dtnet")
#: The study's settings for a (model, input) beyond the paper's defaults: an RBF SVM on the 136-value texture
#: descriptor wants a looser margin than the paper's C = 1 (C = 10: 83 % against 78 % on terrain-11 in colour,
#: five grouped runs; the only other value tried).
PAIR_PARAMS = {("svm", "texture"): {"C": 10.0}}
SIZE = 128


def load(data, color: str = "gray", skip_bad: bool = False, classes: list[str] | None = None) -> ImageDataset:
    """A class-folder image set; without ``classes`` (a model's) it is for training, so it needs two classes."""
    ds = load_image_folder(Path(data), size=SIZE, color=color, skip_bad=skip_bad, classes=classes)
    if classes is None and len(ds.classes) < 2:
        raise DeepterraError(f"{data}: one class folder ({ds.classes[0]}): expected at least two classes to tell apart")
    return ds


def pairs_for(models: list[str], inputs: list[str], all_pairs: bool = False) -> list[tuple[str, str]]:
    """Every (model, input), or only the study's combinations (:data:`PAIRS`) among them."""
    grid = [(m, i) for m in models for i in inputs]
    return grid if all_pairs else [p for p in grid if p in PAIRS]


def evaluate(data, out, **kwargs) -> dict:
    """The paper's image comparison; writes ``out/results.json`` and figures."""
    return evaluate_study(run_study, data, out, **kwargs)


def run_study(data, models=MODELS, inputs=INPUTS, runs: int = 10, split: str = "grouped", seed: int = 0,
              epochs: int | None = None, raw_size: int | None = None, all_pairs: bool = False, color: str = "gray",
              skip_bad: bool = False, device: str = "cpu", show_progress: bool = True, name: str | None = None,
              store=None, batch_size: int | None = None, open_set: bool = False) -> dict:
    """The terrain study's results object (the slip study's schema with ``"study": "terrain"``); with ``open_set``
    each result also holds its leave-one-class-out runs (the unknown score's AUROC)."""
    models, inputs = list(models), list(inputs)
    check_models(models, MODELS)
    bad = [i for i in inputs if i not in INPUTS]
    if bad:
        raise DeepterraError(f"--inputs: unknown {', '.join(bad)}; expected one of {', '.join(INPUTS)}")
    pairs = pairs_for(models, inputs, all_pairs)
    if not pairs:
        raise DeepterraError("no (model, input) pair to run: the study pairs the MLPs with hog or texture and the "
                             "CNNs and dtnet with raw; pass --all-pairs to run every combination")
    protocol = Protocol(runs=runs, split=split, seed=seed)
    with Timer() as timer:
        ds = load(data, color, skip_bad)
        with progress_bar(show_progress) as bar:
            task = bar.add_task("computing inputs", total=len(inputs))
            X = {}
            for kind in dict.fromkeys(i for _, i in pairs):
                X[kind] = image_inputs(ds.images, kind, raw_size)
                bar.advance(task)
            params = {**EVALUATION_PARAMS, **PAIR_PARAMS}
            if batch_size:
                params.update({m: {"batch_size": batch_size} for m in NETS})
            results = run_grid(pairs, X, ds.labels, ds.groups, protocol, len(ds.classes), bar, epochs, device,
                               model_params=params, store=store, with_open_set=open_set)
    dataset = {"name": name or Path(data).name, "source": ds.source, "n_samples": int(len(ds.labels)),
               "n_groups": int(len(set(ds.groups))), "classes": ds.classes, "class_counts": ds.class_counts,
               "skipped_bad": ds.skipped, "image_size": SIZE, "color": color}
    protocol_used = {**protocol.to_dict(), "group": "source image" if split == "grouped" else None}
    study = study_document("terrain", dataset, protocol_used, {k: input_params(k, raw_size, SIZE) for k in X},
                           results, timer.seconds, epochs=epochs, batch_size=batch_size, device=device)
    return study


def fit(data, out, model: str = "svm", input: str = "hog", seed: int = 0, epochs: int | None = None,
        raw_size: int | None = None, color: str = "gray", skip_bad: bool = False, device: str = "cpu",
        show_progress: bool = True, batch_size: int | None = None) -> Path:
    """Train one model on every image of a class-folder set — or, for ``dtseg``, a terrain mapper on a folder in
    the AI4Mars layout (see :mod:`deepterra.studies.terrain_map`) — and save it."""
    check_models([model], (*MODELS, terrain_map.MODEL))
    if model == terrain_map.MODEL:
        return terrain_map.fit(data, out, seed=seed, epochs=epochs, color=color, device=device,
                               show_progress=show_progress, batch_size=batch_size)
    ds = load(data, color, skip_bad)
    X = image_inputs(ds.images, input, raw_size)
    est = make_factory(model, len(ds.classes), seed, epochs, device, **PAIR_PARAMS.get((model, input), {}),
                       **({"batch_size": batch_size} if batch_size and model in NETS else {}))(0)
    fit_with_progress(est, X, ds.labels, f"fitting {model} on {input}", show_progress, groups=ds.groups)
    meta = {"study": "terrain", "input": input, "classes": ds.classes, "color": color, "image_size": SIZE,
            "raw_size": raw_size, "input_params": input_params(input, raw_size, SIZE),
            "trained_on": {"source": ds.source, "n_samples": int(len(ds.labels)), "class_counts": ds.class_counts}}
    save_model(est, Path(out), meta)
    return Path(out)


def _load_terrain_model(model_dir):
    return load_study_model(model_dir, "terrain", "terrain")


def score(model_dir, data, skip_bad: bool = False) -> dict:
    """Accuracy on a labelled folder; refuses class folders the model does not know."""
    est, meta = _load_terrain_model(model_dir)
    ds = load(Path(data), meta["color"], skip_bad, classes=meta["classes"])
    pred = est.predict(image_inputs(ds.images, meta["input"], meta.get("raw_size")))
    return score_classes(ds.labels, pred, meta["classes"])


UNKNOWN = "unknown"


def predict(model_dir, paths: list[Path], unknown_above: float | None = None) -> list[dict]:
    """Class, probability and unknown score (1 − top probability) per image file (folders are expanded); with
    ``unknown_above`` the class is ``"unknown"`` where the unknown score exceeds it."""
    if unknown_above is not None and not 0 <= unknown_above < 1:
        raise DeepterraError(f"--unknown-above {unknown_above}: expected a number in [0, 1)")
    est, meta = _load_terrain_model(model_dir)
    files = []
    for p in map(Path, paths):
        files += sorted(q for q in p.rglob("*") if q.is_file() and q.suffix.lower() in IMAGE_SUFFIXES) \
            if p.is_dir() else [p]
    imgs, bad = [], []
    for f in files:
        try:
            imgs.append(square_resize(read_image(f, meta["color"]), SIZE).astype(np.float32))
        except BadImage as exc:
            bad.append(f"{f}: {exc}")
    if bad:
        raise DeepterraError("; ".join(bad))
    if not imgs:
        raise DeepterraError("no images given")
    proba = est.predict_proba(image_inputs(np.stack(imgs), meta["input"], meta.get("raw_size")))
    rows = []
    for f, p, u in zip(files, proba, unknown_score(proba)):
        novel = unknown_above is not None and u > unknown_above
        rows.append({"path": str(f), "class": UNKNOWN if novel else meta["classes"][int(p.argmax())],
                     "probability": float(p.max()), "unknown_score": float(u),
                     "probabilities": dict(zip(meta["classes"], map(float, p)))})
    return rows
