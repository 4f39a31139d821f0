"""The terrain-classification study (the paper's "Terrain classification based on images").

Python API behind ``deepterra terrain …``; the same protocol, registry and report code as the slip study::

    from deepterra.studies.terrain import TerrainStudy
    TerrainStudy(color="rgb").evaluate("t11-rgb", "out/terrain", models=["logreg", "lite0"], inputs=["embed", "raw"])
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..data.images import IMAGE_SUFFIXES, BadImage, ImageDataset, load_image_folder, read_image, square_resize
from ..errors import DeepterraError
from ..evaluation.novelty import unknown_score
from ..evaluation.protocol import Protocol
from ..evaluation.runner import Runner
from ..features.images import INPUTS, image_inputs, input_params
from ..models.calibration import DEFAULT as CALIBRATION
from ..models.persist import save_model
from ..progress import progress_bar
from . import terrain_map
from .base import Study, check_names, register_study
from .common import Timer, check_fit_options, fit_with_progress, make_factory, run_grid, score_classes, study_document

PAPER_MODELS = ("svm", "mlp30", "mlp15x15", "dnn", "cnn1", "cnn2")
MODELS = (*PAPER_MODELS, "dtnet", "logreg", "lite0")
#: The paper's pairs: SVM and DNN on both inputs, the MLPs on HOG, the CNNs on raw pixels.
PAPER_PAIRS = (
    ("svm", "hog"),
    ("svm", "raw"),
    ("mlp30", "hog"),
    ("mlp15x15", "hog"),
    ("dnn", "hog"),
    ("dnn", "raw"),
    ("cnn1", "raw"),
    ("cnn2", "raw"),
)
#: Beyond the paper: its classical learners on the texture descriptor, the project's net on pixels, the SVM and a
#: linear probe on the frozen pretrained embedding, and the pretrained net fine-tuned on pixels.
PAIRS = (
    *PAPER_PAIRS,
    ("svm", "texture"),
    ("mlp30", "texture"),
    ("mlp15x15", "texture"),
    ("dnn", "texture"),
    ("dtnet", "raw"),
    ("svm", "embed"),
    ("logreg", "embed"),
    ("lite0", "raw"),
)
NETS = ("dnn", "cnn1", "cnn2", "dtnet", "lite0")
#: The study's settings for a (model, input) beyond the paper's defaults: an RBF SVM on the 136-value texture
#: descriptor wants a looser margin than the paper's C = 1 (C = 10: 83 % against 78 % on terrain-11 in colour,
#: five grouped runs; the only other value tried).
PAIR_PARAMS = {("svm", "texture"): {"C": 10.0}}
SIZE = 128


UNKNOWN = "unknown"


@register_study
class TerrainStudy(Study):
    """The class folder of each image, split by source image (``split="grouped"``) or at random (the paper's)."""

    name, kind = "terrain", "terrain"
    models, inputs = MODELS, INPUTS
    default_models, default_inputs = MODELS, INPUTS
    paper_title = "Terrain accuracy, HOG vs raw"
    title = "Terrain from images: the paper's models vs texture and dtnet"

    def __init__(
        self,
        split: str = "grouped",
        color: str = "gray",
        raw_size: int | None = None,
        skip_bad: bool = False,
        all_pairs: bool = False,
        batch_size: int | None = None,
        open_set: bool = False,
        name: str | None = None,
        encoder: str = "dtnet",
    ):
        self.split, self.color, self.raw_size, self.skip_bad, self.encoder = split, color, raw_size, skip_bad, encoder
        self.all_pairs, self.batch_size, self.open_set, self.data_name = all_pairs, batch_size, open_set, name

    def load(self, data, classes: list[str] | None = None) -> ImageDataset:
        """A class-folder image set; without ``classes`` (a model's) it is for training, so it needs two classes."""
        ds = load_image_folder(Path(data), size=SIZE, color=self.color, skip_bad=self.skip_bad, classes=classes)
        if classes is None and len(ds.classes) < 2:
            raise DeepterraError(
                f"{data}: one class folder ({ds.classes[0]}): expected at least two classes to tell apart"
            )
        return ds

    def pairs(self, models: list[str], inputs: list[str]) -> list[tuple[str, str]]:
        """Every (model, input), or only the study's combinations (:data:`PAIRS`) among them."""
        grid = [(m, i) for m in models for i in inputs]
        return grid if self.all_pairs else [p for p in grid if p in PAIRS]

    def _model_params(self) -> dict:
        return {**PAIR_PARAMS, **({m: {"batch_size": self.batch_size} for m in NETS} if self.batch_size else {})}

    def run(
        self,
        data,
        models=None,
        inputs=None,
        runs: int = 10,
        seed: int = 0,
        epochs: int | None = None,
        device: str = "cpu",
        show_progress: bool = True,
        store=None,
        precision: str = "fp32",
        jobs: int = 1,
        scheduler: str | None = None,
        calibration: str = CALIBRATION,
    ) -> dict:
        """The results document (the slip study's schema with ``"study": "terrain"``); with ``open_set`` each
        result also holds its leave-one-class-out runs (the unknown score's AUROC)."""
        models, inputs = self._choices(models, inputs)
        check_fit_options(precision, device, calibration)
        pairs = self.pairs(models, inputs)
        if not pairs:
            raise DeepterraError(
                "no (model, input) pair to run: the study pairs the MLPs with hog or texture and the "
                "CNNs and dtnet with raw; pass --all-pairs to run every combination"
            )
        protocol = Protocol(runs=runs, split=self.split, seed=seed)
        with Timer() as timer, Runner(jobs, scheduler) as runner:
            ds = self.load(data)
            with progress_bar(show_progress) as bar:
                task = bar.add_task("computing inputs", total=len(inputs))
                X = {}
                for kind in dict.fromkeys(i for _, i in pairs):
                    X[kind] = image_inputs(ds.images, kind, self.raw_size)
                    bar.advance(task)
                results = run_grid(
                    pairs,
                    X,
                    ds.labels,
                    ds.groups,
                    protocol,
                    len(ds.classes),
                    bar,
                    epochs,
                    device,
                    model_params=self._model_params(),
                    store=store,
                    with_open_set=self.open_set,
                    precision=precision,
                    runner=runner,
                    calibration=calibration,
                )
        dataset = {
            "name": self.data_name or Path(data).name,
            "source": ds.source,
            "n_samples": int(len(ds.labels)),
            "n_groups": int(len(set(ds.groups))),
            "classes": ds.classes,
            "class_counts": ds.class_counts,
            "skipped_bad": ds.skipped,
            "image_size": SIZE,
            "color": self.color,
        }
        protocol_used = {**protocol.to_dict(), "group": "source image" if self.split == "grouped" else None}
        return study_document(
            "terrain",
            dataset,
            protocol_used,
            {k: input_params(k, self.raw_size, SIZE) for k in X},
            results,
            timer.seconds,
            epochs=epochs,
            batch_size=self.batch_size,
            device=device,
            precision=precision,
            calibration=calibration,
        )

    def fit(
        self,
        data,
        out,
        model: str,
        input: str,
        seed: int = 0,
        epochs: int | None = None,
        device: str = "cpu",
        show_progress: bool = True,
        precision: str = "fp32",
        calibration: str = CALIBRATION,
    ) -> Path:
        """Train one model on every image of a class-folder set — or, for ``dtseg``, a terrain mapper on a folder
        in the AI4Mars layout (see :mod:`deepterra.studies.terrain_map`) — and save it."""
        check_names("--model", [model], (*MODELS, terrain_map.MODEL))
        check_fit_options(precision, device, calibration)
        if model == terrain_map.MODEL:
            return terrain_map.fit(
                data,
                out,
                seed=seed,
                epochs=epochs,
                color=self.color,
                device=device,
                show_progress=show_progress,
                batch_size=self.batch_size,
                precision=precision,
                encoder=self.encoder,
            )
        check_names("--input", [input], INPUTS)
        ds = self.load(data)
        X = image_inputs(ds.images, input, self.raw_size)
        params = self._model_params()
        est = make_factory(
            model,
            len(ds.classes),
            seed,
            epochs,
            device,
            precision=precision,
            calibration=calibration,
            **params.get(model, {}),
            **params.get((model, input), {}),
        )(0)
        fit_with_progress(est, X, ds.labels, f"fitting {model} on {input}", show_progress, groups=ds.groups)
        meta = {
            "study": "terrain",
            "input": input,
            "classes": ds.classes,
            "color": self.color,
            "image_size": SIZE,
            "raw_size": self.raw_size,
            "input_params": input_params(input, self.raw_size, SIZE),
            "trained_on": {"source": ds.source, "n_samples": int(len(ds.labels)), "class_counts": ds.class_counts},
        }
        save_model(est, Path(out), meta)
        return Path(out)

    def score(self, model_dir, data) -> dict:
        """Accuracy on a labelled folder; refuses class folders the model does not know."""
        est, meta = self.load_model(model_dir)
        study = TerrainStudy(color=meta["color"], skip_bad=self.skip_bad)
        ds = study.load(Path(data), classes=meta["classes"])
        pred = est.predict(image_inputs(ds.images, meta["input"], meta.get("raw_size")))
        return score_classes(ds.labels, pred, meta["classes"])

    def predict(self, model_dir, paths: list[Path], unknown_above: float | None = None) -> list[dict]:
        """Class, probability and unknown score (1 − top probability) per image file (folders are expanded); with
        ``unknown_above`` the class is ``"unknown"`` where the unknown score exceeds it."""
        if unknown_above is not None and not 0 <= unknown_above < 1:
            raise DeepterraError(f"--unknown-above {unknown_above}: expected a number in [0, 1)")
        est, meta = self.load_model(model_dir)
        files = []
        for p in map(Path, paths):
            files += (
                sorted(q for q in p.rglob("*") if q.is_file() and q.suffix.lower() in IMAGE_SUFFIXES)
                if p.is_dir()
                else [p]
            )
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
            rows.append(
                {
                    "path": str(f),
                    "class": UNKNOWN if novel else meta["classes"][int(p.argmax())],
                    "probability": float(p.max()),
                    "unknown_score": float(u),
                    "probabilities": dict(zip(meta["classes"], map(float, p))),
                }
            )
        return rows

    def caption(self, doc) -> str:
        ds, pr = doc["dataset"], doc["protocol"]
        return (
            f"Terrain from images on {ds['name']} ({ds['n_samples']} images, {len(ds['classes'])} classes, "
            f"{ds['color']}), {pr['runs']} hold-out runs split by {pr['group']}: the paper's models on HOG and raw "
            "pixels (the runs of the grouped paper comparison above) against its classical learners on the "
            "texture descriptor (local binary patterns, co-occurrence, grey-level and colour statistics) and on "
            "the pooled features of a frozen ImageNet-pretrained EfficientNet-Lite0 (embed; also read by "
            "logistic regression), deepterra's dtnet on raw pixels (inverted residuals, under 1/20 of CNN1's "
            "multiply-adds, augmented, early-stopped, temperature-calibrated), and lite0, the ImageNet "
            "EfficientNet-Lite0 fine-tuned on raw pixels."
        )

    def report_figures(self, doc, paths):
        accuracy, *rest = super().report_figures(doc, paths)
        timing = (
            f"{self.title}: accuracy against training time — {doc['dataset']['name']}",
            paths["accuracy_vs_training_time.png"],
        )
        return [accuracy, timing, self.best_confusion(doc, paths), *rest]
