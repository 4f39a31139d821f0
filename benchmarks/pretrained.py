"""The pretrained backbone's defaults, measured:

    python benchmarks/bench.py pretrained [embed|recipe|latency|openset|maps] [--runs N] [--encoders dtnet,lite0]
                                          [--variants cross-entropy,focal,...] [--epochs N]
                                          [--recipes defaults,bn,...] [--folders terrain-11,...] [--json]

(embed, recipe and latency by default) on colour terrain-11 built from the public data ($DEEPTERRA_DATA or
../shared/data), split by source image as the study's headline is.

embed: the frozen Lite0's pooled features at the images' own 128 px against 224 px (the size it was trained at),
read by logistic regression (two penalties) and the RBF SVM; seconds to embed the set.
recipe: ``lite0`` fine-tuned with its defaults against one change at a time (:data:`RECIPES`: batch norms, crops,
layer-wise rates, augmentation strength, epochs with early stopping, the input size, weight averaging, the larger
Lites), on colour terrain-11 and on deep-pavements' ten classes alone (:data:`FOLDERS`); accuracy and fit seconds
per run, on the same splits within a folder, and each fit's accuracy again with flip test-time augmentation (the
same weights answering for the mean of each image and its mirror image).
latency: one 128 px colour frame through ``lite0`` and through ``auto``'s ensemble (with the unknown score), PyTorch
against ONNX Runtime, one core and one thread.
openset: the unknown scores on the frozen embedding and on texture, each left-out class of the protocol's runs
(its --open-set): logistic regression's 1 - max probability, the Mahalanobis distance to the nearest class, and the
cosine distance to the k-th nearest training image for several k.
maps: ``terrain fit --model dtseg --encoder E [--epochs N]`` on the AI4Mars ``train`` rows for each encoder and
each of :data:`MAP_VARIANTS` asked (dtseg's losses and crops for the rare class; wall time), then
``terrain map`` of the ``val`` frames against their masks: all of them, and the leak-free ones (those whose
camera-clock hour has no ``train`` frame).
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from deepterra.paths import data_root

#: Fine-tuning recipes against lite0's defaults, one change each: name -> (what it changes, the size the images are
#: read at (None: the folder's default), lite0's parameters).
RECIPES = {
    "defaults": ("defaults", None, {}),
    "bn": ("batch norms learning their statistics", None, {"freeze_bn": False}),
    "whole": ("trained on whole images, no crops", None, {"crop_size": None}),
    "head-rate": ("backbone at the head's rate", None, {"backbone_rate": 1.0}),
    "quarter-backbone": ("backbone at 0.25x the head's rate (the default before 0.1x)", None, {"backbone_rate": 0.25}),
    "light-aug": ("lighter augmentation (crops of >= 60 %, jitter 0.05)", None, {"crop_scale": 0.6, "jitter": 0.05}),
    "long": ("24 epochs, stopping 4 epochs after the inner split's best", None, {"epochs": 24, "patience": 4}),
    "read-224": ("images read at 224 px (Lite0's training size), 160 px crops", 224, {"crop_size": 160}),
    "average": (
        "weights averaged over the last 4 epochs (where the inner split's loss agrees)",
        None,
        {"average_epochs": 4},
    ),
    "lite1": ("EfficientNet-Lite1's ImageNet weights", None, {"backbone": "lite1"}),
    "lite2": ("EfficientNet-Lite2's ImageNet weights", None, {"backbone": "lite2"}),
}
#: dtseg against its rare class (AI4Mars' big rocks): name -> dtseg's parameters.
MAP_VARIANTS = {
    "cross-entropy": {},
    "focal": {"loss": "focal"},
    "lovasz": {"loss": "lovasz"},
    "rare-crops": {"rare_crops": 0.5},
}
DEFAULT_RECIPES = ("defaults", "bn", "whole", "head-rate")
#: The folders the recipes are measured on: terrain-11 in colour, and deep-pavements' ten classes alone (real road
#: photos, 150 a class, larger than terrain-11's crops), each split as the terrain study splits it.
FOLDERS = ("terrain-11", "deep-pavements")


def _data_root() -> Path:
    root = data_root()
    if root is None or not (root / "ai4mars").exists():
        sys.exit("benchmarks/pretrained.py: needs the public data (set DEEPTERRA_DATA or place it in ../shared/data)")
    return root


def _terrain11(tmp: Path, size: int = 128):
    from deepterra.data.terrain11 import build_terrain11

    root = _data_root()
    build_terrain11(
        root / "ai4mars", root / "deep-pavements", tmp / "t11", per_class=100, seed=0, skip_bad=True, color="rgb"
    )
    return _read(tmp / "t11", size)


def _read(folder: Path, size: int):
    from deepterra.data.images import load_image_folder

    ds = load_image_folder(folder, size=size, color="rgb", skip_bad=True)
    return ds.images.astype(np.float32), np.asarray(ds.labels), np.asarray(ds.groups)


def _folder(name: str, tmp: Path, size: int | None):
    """(X, y, groups) of one of :data:`FOLDERS`, read at ``size`` px (None: 128)."""
    if name == "terrain-11":
        return _terrain11(tmp, size or 128)
    return _read(_data_root() / "deep-pavements", size or 128)


def _splits(y, groups, runs):
    from deepterra.evaluation.protocol import Protocol

    return Protocol(runs=runs, split="grouped").splits(y, groups)


def _accuracy(make, X, y, splits, groups=None, flipped=False):
    accs, fits, flips = [], [], []
    for i, (tr, te) in enumerate(splits):
        est = make(i)
        t0 = time.perf_counter()
        est.fit(X[tr], y[tr], groups=None if groups is None else groups[tr])
        fits.append(time.perf_counter() - t0)
        accs.append(float((est.predict(X[te]) == y[te]).mean()))
        if flipped:  # the same weights, answering as lite0's flip_test does
            est.net_.flip_test = True
            flips.append(float((est.predict(X[te]) == y[te]).mean()))
    extra = {"flip_accuracy_mean": float(np.mean(flips)), "flip_accuracies": flips} if flipped else {}
    return {
        **extra,
        "accuracy_mean": float(np.mean(accs)),
        "accuracy_std": float(np.std(accs)),
        "accuracies": accs,
        "fit_seconds_mean": float(np.mean(fits)),
        "majority": float(np.mean([np.mean(y[te] == np.bincount(y[tr]).argmax()) for tr, te in splits])),
    }


def embed_rows(X, y, groups, runs):
    from deepterra.features.backbone import embed_features
    from deepterra.models import create

    splits, rows = _splits(y, groups, runs), []
    for size in (128, 224):
        t0 = time.perf_counter()
        E = embed_features(X, size=size)
        seconds = time.perf_counter() - t0
        for name, params in (("logreg", {"C": 0.1}), ("logreg", {"C": 1.0}), ("svm", {"probability": False})):
            res = _accuracy(lambda i: create(name, n_classes=11, random_state=i, **params), E, y, splits)
            rows.append(
                {"stage": "embed", "size": size, "embed_seconds": seconds, "model": name, "params": params, **res}
            )
            print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    return rows


def recipe_rows(tmp: Path, runs: int, recipes=DEFAULT_RECIPES, folders=FOLDERS):
    """lite0 under each recipe on each folder, on the same splits within a folder."""
    from deepterra.models import create

    rows = []
    for folder in folders:
        cache = {}
        for key in recipes:
            label, size, params = RECIPES[key]
            if size not in cache:
                cache[size] = _folder(folder, tmp, size)
            X, y, groups = cache[size]
            n_classes = int(y.max()) + 1
            splits = _splits(y, groups, runs)
            res = _accuracy(
                lambda i: create("lite0", n_classes=n_classes, random_state=i, **params),
                X,
                y,
                splits,
                groups,
                flipped=True,
            )
            rows.append({"stage": "recipe", "folder": folder, "recipe": label, "size": size, "params": params, **res})
            print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    return rows


def _mahalanobis(Xtr, ytr, Xte):
    """Squared Mahalanobis distance to the nearest class mean, shared Ledoit-Wolf covariance of standardised
    features (Lee et al. 2018): the feature-space score tried before the nearest neighbours."""
    from sklearn.covariance import LedoitWolf

    mean, scale = Xtr.mean(0), Xtr.std(0) + 1e-8
    Z, Q = (Xtr - mean) / scale, (Xte - mean) / scale
    classes = np.unique(ytr)
    centres = np.stack([Z[ytr == c].mean(0) for c in classes])
    precision = LedoitWolf(assume_centered=True).fit(Z - centres[np.searchsorted(classes, ytr)]).precision_
    d = Q[:, None, :] - centres[None]
    return np.einsum("nkf,fg,nkg->nk", d, precision, d, optimize=True).min(axis=1)


def openset_rows(X, y, groups, runs):
    """Leave class i mod K out of run i's training side (the study's --open-set); AUROC of each unknown score."""
    from sklearn.metrics import roc_auc_score

    from deepterra.features.backbone import embed_features
    from deepterra.features.images import texture_features
    from deepterra.models import create
    from deepterra.models.novelty import NeighbourDistance, unknown_score

    splits, rows = _splits(y, groups, runs), []
    for name, F in (("embed", embed_features(X)), ("texture", texture_features(X))):
        scores = {
            "logreg: 1 - max probability": lambda tr, te: unknown_score(
                create("logreg", n_classes=11).fit(F[tr], y[tr]).predict_proba(F[te])
            ),
            "Mahalanobis, nearest class": lambda tr, te: _mahalanobis(F[tr], y[tr], F[te]),
        }
        for k in (1, 5, 10, 20, 50):
            scores[f"cosine distance to neighbour k = {k}"] = lambda tr, te, k=k: (
                NeighbourDistance(k).fit(F[tr]).score(F[te])
            )
        for label, score in scores.items():
            aurocs = []
            for i, (tr, te) in enumerate(splits):
                tr = tr[y[tr] != i % 11]
                novel = y[te] == i % 11
                if 0 < novel.sum() < len(novel):
                    aurocs.append(float(roc_auc_score(novel, score(tr, te))))
            rows.append(
                {
                    "stage": "openset",
                    "input": name,
                    "score": label,
                    "auroc_mean": float(np.mean(aurocs)),
                    "auroc_std": float(np.std(aurocs)),
                    "aurocs": aurocs,
                }
            )
            print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    return rows


def latency_rows(X, y):
    """One frame through lite0 and through auto's ensemble (lite0 beside a head on the frozen embedding, with the
    unknown score), PyTorch against ONNX Runtime, one thread."""
    import torch

    from deepterra.app.export import export_model
    from deepterra.models import create
    from deepterra.models.novelty import attach_novelty
    from deepterra.models.persist import load_model, save_model

    torch.set_num_threads(1)
    auto = create("auto", n_classes=11, epochs=1, candidates=("ensemble",))
    auto.calibration = "temperature"
    some = np.linspace(0, len(y) - 1, 96).astype(int)  # every class (the set is in class order)
    fitted = {
        "lite0": create("lite0", n_classes=11, epochs=1).fit(X[some], y[some]),
        "auto (ensemble, unknown score)": attach_novelty(auto.fit(X[some], y[some]), X[some], y[some]),
    }
    one, rows = X[:1], []
    for label, est in fitted.items():
        with tempfile.TemporaryDirectory() as tmp:
            save_model(est, Path(tmp) / "m", {"study": "terrain", "classes": [str(i) for i in range(11)]})
            onnx_model = load_model(export_model(Path(tmp) / "m", Path(tmp) / "m.onnx"), threads=1)[0]
            times = {}
            for name, model in (("pytorch", est), ("onnxruntime", onnx_model)):
                model.predict_unknown(one)
                laps = []
                for _ in range(50):
                    t0 = time.perf_counter()
                    model.predict_unknown(one)
                    laps.append(time.perf_counter() - t0)
                times[name] = float(np.median(laps))
        row = {
            "stage": "latency",
            "model": label,
            "frame": "128 px colour",
            "pytorch_ms": times["pytorch"] * 1e3,
            "onnxruntime_ms": times["onnxruntime"] * 1e3,
        }
        print(json.dumps(row), file=sys.stderr, flush=True)
        rows.append(row)
    return rows


def map_rows(encoders, epochs=None, variants=("cross-entropy",)):
    import pandas as pd

    from deepterra.app.models import open_model
    from deepterra.data.ai4mars import load_ai4mars
    from deepterra.studies.terrain_map import TerrainMapStudy

    root, rows = data_root() / "ai4mars", []
    train_hours = set(load_ai4mars(root, "train").groups)
    val = load_ai4mars(root, "val")
    manifest = pd.read_csv(root / "manifest.csv").set_index("id")
    leak_free = [i for i, g in zip(val.ids, val.groups) if g not in train_hours]
    with tempfile.TemporaryDirectory() as tmp:
        for encoder, variant in ((e, v) for e in encoders for v in variants):
            model = Path(tmp) / f"{encoder}-{variant}"
            t0 = time.perf_counter()
            study = TerrainMapStudy(encoder=encoder, params=MAP_VARIANTS[variant])
            study.fit(root, model, epochs=epochs, show_progress=False)
            fit_seconds = time.perf_counter() - t0
            for frames, ids in (("all val", val.ids), ("leak-free val", leak_free)):
                t0 = time.perf_counter()
                m = open_model(model).predict(
                    [root / manifest.loc[i, "image"] for i in ids],
                    Path(tmp) / f"maps-{encoder}-{variant}",
                    masks=root / "masks",
                    show_progress=False,
                )
                rows.append(
                    {
                        "stage": "maps",
                        "encoder": encoder,
                        "variant": variant,
                        "epochs": epochs,
                        "frames": frames,
                        "n_frames": m["n_frames"],
                        "fit_seconds": fit_seconds,
                        "map_seconds": time.perf_counter() - t0,
                        "pixel_accuracy": m["pixel_accuracy"],
                        "iou": m["iou"],
                        "miou": m["miou"],
                    }
                )
                print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    return rows


def run(
    as_json: bool = False,
    stages=("embed", "recipe", "latency"),
    runs: int = 3,
    encoders=("dtnet", "lite0"),
    epochs: int | None = None,
    variants=("cross-entropy",),
    recipes=DEFAULT_RECIPES,
    folders=FOLDERS,
):
    rows = []
    if "maps" in stages:
        rows += map_rows(encoders, epochs, variants)
    if "recipe" in stages:
        with tempfile.TemporaryDirectory() as tmp:
            rows += recipe_rows(Path(tmp), runs, recipes, folders)
    if {"embed", "latency", "openset"} & set(stages):
        with tempfile.TemporaryDirectory() as tmp:
            X, y, groups = _terrain11(Path(tmp))
        if "embed" in stages:
            rows += embed_rows(X, y, groups, runs)
        if "latency" in stages:
            rows += latency_rows(X, y)
        if "openset" in stages:
            rows += openset_rows(X, y, groups, runs)
    if as_json:
        print(json.dumps(rows, indent=1))
        return
    print("| stage | setting | accuracy % (majority %) | seconds |\n|---|---|---|---|")
    for r in rows:
        if r["stage"] == "openset":
            print(f"| open set | {r['input']}: {r['score']} | AUROC {r['auroc_mean']:.3f} ± {r['auroc_std']:.3f} | — |")
            continue
        if r["stage"] == "maps":
            iou = ", ".join(f"{k} {'—' if v is None else f'{v:.3f}'}" for k, v in r["iou"].items())
            print(
                f"| maps | dtseg on {r['encoder']}, {r['variant']}, {r['frames']} ({r['n_frames']} frames) | pixels "
                f"{100 * r['pixel_accuracy']:.1f}, mIoU {r['miou']:.3f} ({iou}) | fit {r['fit_seconds']:.0f}, "
                f"map {r['map_seconds']:.1f} |"
            )
            continue
        if r["stage"] == "latency":
            print(
                f"| latency | {r['model']}, {r['frame']}, one thread | — | PyTorch {r['pytorch_ms']:.1f} ms, "
                f"ONNX Runtime {r['onnxruntime_ms']:.1f} ms |"
            )
            continue
        setting = f"{r['folder']}: {r['recipe']}" if "recipe" in r else f"{r['size']} px, {r['model']} {r['params']}"
        if "flip_accuracy_mean" in r:
            setting += f" (flip test-time augmentation: {100 * r['flip_accuracy_mean']:.1f})"
        seconds = f"fit {r['fit_seconds_mean']:.1f}" + (
            f", embed {r['embed_seconds']:.1f}" if "embed_seconds" in r else ""
        )
        print(
            f"| {r['stage']} | {setting} | {100 * r['accuracy_mean']:.1f} ± {100 * r['accuracy_std']:.1f} "
            f"({100 * r['majority']:.1f}) | {seconds} |"
        )
