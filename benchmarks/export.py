"""ONNX export on real data: parity with the model folder, and latency on the robot. ``python benchmarks/bench.py
onnx [parity|latency] [--json]`` (both by default; the public data under $DEEPTERRA_DATA or ../shared/data, the
simulated testbed where DRIVE is absent). Each parity row is printed as it is measured.

Parity: each model is fitted through its study's public ``fit`` on a real data set (a few epochs for the nets: the
weights are real, convergence does not matter here), exported, and both answer every sample of that set; the figure
is the largest difference of any class probability, and the share of samples with the same class.

Latency, on one core and one thread each: a slip update (one sample in through the streaming features, class and
probabilities out) with the folder's model in-process against its ONNX file in ONNX Runtime; the model call alone;
a 128 px colour frame through dtnet and a 256 x 256 frame through dtseg, PyTorch against ONNX Runtime.
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import numpy as np

from deepterra.paths import data_root

SLIP = (
    ("svm", "filtered"),
    ("mlp", "filtered"),
    ("dnn", "filtered"),
    ("cnn1d", "window"),
    ("gbm", "proprio"),
    ("tcn", "proprio"),
)
PROPRIO = ("gbm", "mcs_cnn")
#: Image nets train one epoch (a CNN1 epoch on the 1,350 photos takes minutes on two cores).
TERRAIN = (
    ("svm", "hog"),
    ("mlp30", "hog"),
    ("mlp15x15", "texture"),
    ("dnn", "raw"),
    ("cnn1", "raw"),
    ("cnn2", "raw"),
    ("dtnet", "raw"),
)
EPOCHS = 2


def _compare(folder_model, onnx_model, X, batch: int = 256) -> dict:
    """The largest difference of a class probability (a regressor: of its value) and the share of equal classes
    (a classifier's)."""
    diff, same, over, n = 0.0, 0, 0, len(X)
    regress = folder_model.task == "regress"
    for i in range(0, n, batch):
        answer = (lambda m: m.predict(X[i : i + batch])) if regress else (lambda m: m.predict_proba(X[i : i + batch]))
        a, b = answer(folder_model), answer(onnx_model)
        gap = np.abs(a - b).reshape(len(a), -1).max(axis=1)
        diff, over = max(diff, float(gap.max())), over + int((gap > 1e-4).sum())
        same += 0 if regress else int((a.argmax(1) == b.argmax(1)).sum())
    if regress:
        return {"max_value_difference": diff, "over_1e-4": over, "n": n}
    return {"max_probability_difference": diff, "same_class": same / n, "over_1e-4": over, "n": n}


def _fit_and_export(study, data, model: str, kind: str, tmp: Path, epochs: int = EPOCHS) -> tuple[Path, Path]:
    """The study's model folder, fitted through its public ``fit``, and its ONNX export."""
    from deepterra.app.export import export_model

    folder = tmp / f"{study.name}-{model}-{kind}"
    study.fit(data, folder, model=model, input=kind, epochs=epochs, precision="fp32", show_progress=False)
    return folder, export_model(folder, folder.with_suffix(".onnx"))


def _signal_parity(study, data, cases, tmp: Path, data_name: str) -> list[dict]:
    from deepterra.models.persist import load_model

    rows = []
    for model, kind in cases:
        folder, path = _fit_and_export(study, data, model, kind, tmp)
        est, _, inp, _ = study.model_inputs(folder, data)
        rows.append(
            {
                "study": study.name,
                "data": data_name,
                "model": model,
                "input": kind,
                **_compare(est, load_model(path)[0], inp.X),
            }
        )
    return rows


def _terrain_parity(data: Path, tmp: Path) -> list[dict]:
    from deepterra.features.images import image_inputs
    from deepterra.models.persist import load_model
    from deepterra.studies.terrain import TerrainStudy

    study = TerrainStudy(color="rgb", skip_bad=True)
    images = study.load(data)
    rows = []
    for model, kind in TERRAIN:
        folder, path = _fit_and_export(study, data, model, kind, tmp, epochs=1)
        X = image_inputs(images.images, kind)
        rows.append(
            {
                "study": "terrain",
                "data": data.name,
                "model": model,
                "input": kind,
                **_compare(load_model(folder)[0], load_model(path)[0], X, batch=64),
            }
        )
    return rows


def _map_parity(data: Path, tmp: Path) -> dict:
    """dtseg fitted for one epoch on 200 training frames (the whole training set needs 13 minutes), answering 24
    validation frames."""
    from deepterra.app.export import export_model
    from deepterra.data.ai4mars import CLASSES, load_ai4mars
    from deepterra.models import create
    from deepterra.models.persist import load_model, save_model

    train = load_ai4mars(data, split="train")
    folder = tmp / "dtseg"
    est = create("dtseg", epochs=1).fit(train.images[:200], train.masks[:200], groups=train.groups[:200])
    save_model(est, folder, {"study": "terrain-map", "classes": list(CLASSES), "color": "gray"})
    del train
    path = export_model(folder, folder.with_suffix(".onnx"))
    frames = load_ai4mars(data, split="val").images[:24]
    a, b = load_model(folder)[0], load_model(path)[0]
    answers = [(a.predict_proba(f[None]), b.predict_proba(f[None])) for f in frames]  # (1, classes, H, W) each
    gaps = [float(np.abs(pa - pb).max()) for pa, pb in answers]
    same = float(np.mean([(pa.argmax(1) == pb.argmax(1)).mean() for pa, pb in answers]))
    return {
        "study": "terrain-map",
        "data": data.name,
        "model": "dtseg",
        "input": "frame",
        "max_probability_difference": max(gaps),
        "same_class": same,
        "over_1e-4": sum(g > 1e-4 for g in gaps),
        "n": len(frames),
    }  # frames: same_class is the share of pixels


def _median_seconds(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def _slip_latency(tmp: Path, data, study) -> list[dict]:
    """Per sample, through the online estimator: the folder's model in-process against its ONNX file."""
    from deepterra.models.persist import load_model
    from deepterra.online import OnlineSlipEstimator

    ds = study.load(data)
    rows = []
    for model, kind in SLIP:
        folder = tmp / f"{study.name}-{model}-{kind}"
        row = {"model": model, "input": kind}
        for what, source in (("in_process", folder), ("onnx", folder.with_suffix(".onnx"))):
            est = OnlineSlipEstimator(source)
            times = []
            for run in ds.runs:  # DRIVE's runs are short: each recording from its start, the first 48 untimed
                est.reset()
                for i in range(len(run)):
                    sample = {r: float(v[i]) for r, v in run.channels.items()}
                    t0 = time.perf_counter()
                    est.update(float(run.time[i]), sample)
                    if i >= 48:
                        times.append(time.perf_counter() - t0)
                if len(times) >= 3000:
                    break
            row[f"update_{what}_us"] = 1e6 * float(np.median(times))
            row["timed_updates"] = len(times)
        onnx_model = load_model(folder.with_suffix(".onnx"), threads=1)[0]
        x = np.zeros((1, *onnx_model.input_shape_), np.float32)
        row["onnx_model_call_us"] = 1e6 * _median_seconds(lambda: onnx_model.predict_proba(x), 2000)
        rows.append(row)
    return rows


def _frame_latency() -> list[dict]:
    import torch

    from deepterra.app.export import export_model
    from deepterra.models import create
    from deepterra.models.onnx import OnnxModel
    from deepterra.models.persist import save_model

    rng = np.random.default_rng(0)
    rows = []
    cases = (
        ("dtnet", (128, 128, 3), 11, {"study": "terrain", "classes": [f"c{i}" for i in range(11)]}),
        ("cnn1", (128, 128, 3), 11, {"study": "terrain", "classes": [f"c{i}" for i in range(11)]}),
        ("dtseg", (256, 256), 4, {"study": "terrain-map", "classes": ["soil", "bedrock", "sand", "big rock"]}),
    )
    with tempfile.TemporaryDirectory() as tmp:
        for name, shape, k, meta in cases:
            X = rng.random((16, *shape)).astype(np.float32)
            y = rng.integers(0, k, (16, *shape[:2])) if name == "dtseg" else np.arange(16) % k
            est = create(name, n_classes=k, epochs=1, batch_size=8).fit(X, y)
            save_model(est, Path(tmp) / name, meta)
            onnx_model = OnnxModel(export_model(Path(tmp) / name, Path(tmp) / f"{name}.onnx"), threads=1)
            one = X[:1]
            torch.set_num_threads(1)
            est.predict_proba(one), onnx_model.predict_proba(one)
            rows.append(
                {
                    "model": name,
                    "frame": "x".join(map(str, shape)),
                    "pytorch_ms": 1e3 * _median_seconds(lambda: est.predict_proba(one), 30),
                    "onnx_ms": 1e3 * _median_seconds(lambda: onnx_model.predict_proba(one), 30),
                }
            )
    return rows


def _parity_row(r: dict) -> str:
    diff = r.get("max_probability_difference", r.get("max_value_difference"))
    same, what = (f"{100 * r['same_class']:.2f} %", "") if "same_class" in r else ("—", " (regressor: slip value)")
    return (
        f"| {r['study']} | {r['data']} | {r['model']}{what} | {r['input']} | {diff:.1e} | {r['over_1e-4']:,} | {same} "
        f"| {r['n']:,} |"
    )


def run(as_json: bool = False, stages: tuple[str, ...] = ("parity", "latency")) -> dict:
    import sys

    import torch

    from deepterra.studies.proprio import ProprioStudy
    from deepterra.studies.slip import SlipStudy

    root = data_root()

    def have(name):
        return root is not None and (root / name).exists()

    result = {"parity": [], "slip_latency": [], "frame_latency": []}
    show = (lambda line: None) if as_json else print
    slip_data = "drive" if have("drive") else "sim"
    slip = SlipStudy(max_samples=15000)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if "parity" in stages:
            show(
                "| study | data | model | input | largest probability difference | samples over 1e-4 | same class | "
                "samples |\n|---|---|---|---|---|---|---|---|"
            )
            jobs = [
                lambda: _signal_parity(slip, slip_data, SLIP, tmp, slip_data),
                lambda: _signal_parity(
                    SlipStudy(target="slip", max_samples=15000),
                    slip_data,
                    [("gbm", "proprio")],
                    tmp / "regress",
                    slip_data,
                ),
            ]
            if have("borealtc"):
                jobs.append(
                    lambda: _signal_parity(
                        ProprioStudy(max_samples=4000), "borealtc", [(m, "proprio") for m in PROPRIO], tmp, "borealtc"
                    )
                )
            if have("deep-pavements"):
                jobs.append(lambda: _terrain_parity(root / "deep-pavements", tmp))
            if have("ai4mars"):
                jobs.append(lambda: [_map_parity(root / "ai4mars", tmp)])
            for job in jobs:
                for row in job():
                    result["parity"].append(row)
                    show(_parity_row(row))
                    sys.stdout.flush()
        if "latency" in stages:
            if "parity" not in stages:  # the slip models to time
                for model, kind in SLIP:
                    _fit_and_export(slip, slip_data, model, kind, tmp)
            torch.set_num_threads(1)
            result["slip_latency"] = _slip_latency(tmp, slip_data, slip)
            result["frame_latency"] = _frame_latency()
            show(
                "\n| slip model | input | update, in-process | update, ONNX Runtime | ONNX model call alone |\n"
                "|---|---|---|---|---|"
            )
            for r in result["slip_latency"]:
                show(
                    f"| {r['model']} | {r['input']} | {r['update_in_process_us']:.0f} µs | {r['update_onnx_us']:.0f} µs "
                    f"| {r['onnx_model_call_us']:.0f} µs |"
                )
            show("\n| net | frame | PyTorch | ONNX Runtime | ratio |\n|---|---|---|---|---|")
            for r in result["frame_latency"]:
                show(
                    f"| {r['model']} | {r['frame']} | {r['pytorch_ms']:.2f} ms | {r['onnx_ms']:.2f} ms | "
                    f"{r['pytorch_ms'] / r['onnx_ms']:.1f}x |"
                )
    if as_json:
        print(json.dumps(result, indent=1))
    return result
