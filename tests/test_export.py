"""ONNX export: every registered model as one graph from its own input to its answer, giving the answers of the
model folder; the predict commands and the online estimator take the file in place of the folder; a file that is not
ours, or was edited, is refused."""

from __future__ import annotations

import json

import numpy as np
import onnx
import pandas as pd
import pytest

from cli_helpers import run_cli
from conftest import make_log
from deepterra.app.export import export_model
from deepterra.errors import DeepterraError
from deepterra.models import create, registered
from deepterra.models.onnx import META_KEY
from deepterra.models.persist import load_model, save_model
from deepterra.online import OnlineSlipEstimator
from test_borealtc import TERRAINS, write_experiment
from test_terrain import textures  # noqa: F401  (fixture)

#: (model, input shape, classes, parameters): every registered model on the inputs its studies give it.
CASES = [
    ("svm", (32, 4), 3, {}),
    ("svm", (4,), 2, {"probability": False}),
    ("mlp30", (32, 4), 3, {}),
    ("mlp15x15", (64,), 3, {}),
    ("gbm", (32, 4), 3, {}),
    ("gbm", (120, 6), 4, {"spectral_bands": 8, "max_iter": 30}),
    ("gbm", (4,), 2, {}),
    ("dnn", (4,), 3, {}),
    ("cnn1d", (32, 4), 3, {}),
    ("tcn", (32, 4), 3, {}),
    ("mcs_cnn", (120, 6), 4, {}),
    ("cnn1", (32, 32), 3, {}),
    ("cnn2", (32, 32), 3, {}),
    ("dtnet", (48, 48), 3, {}),
    ("dtseg", (32, 32), 4, {}),
    ("dtseg", (32, 32, 3), 4, {"encoder": "lite0"}),
    ("logreg", (16,), 3, {}),
    ("lite0", (32, 32), 3, {"crop_size": None}),
    ("lite0", (32, 32, 3), 3, {"image_size": 48}),
    ("lite0", (32, 32, 3), 3, {"crop_size": None, "flip_test": True}),
]
REGRESSORS = [("svm", (4,)), ("mlp30", (32, 4)), ("gbm", (32, 4)), ("cnn1d", (32, 4)), ("logreg", (16,))]


def _fitted(name, shape, k, params, task="classify", n=90, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, *shape)).astype(np.float32)
    flat = X.reshape(n, -1)
    if name == "dtseg":
        grey = X[..., 0] if X.ndim == 4 else X  # a mask per frame, also for colour frames
        y = (grey > 0).astype(int) + (grey > 1)
    elif task == "regress":
        y = flat[:, 0] + 0.5 * flat[:, 1]
    else:
        y = ((flat[:, 0] > 0).astype(int) + (flat[:, 1] > 0.3)) % k
    epochs = {"epochs": 2} if "epochs" in create(name).get_params() else {}
    return create(name, n_classes=k, task=task, **epochs, **params).fit(X, y), X


def _round_trip(est, tmp_path, meta=None):
    folder = tmp_path / "model"
    save_model(
        est,
        folder,
        meta or {"study": "slip", "classes": ["low", "moderate", "high"], "thresholds": [0.3, 0.6]},
    )
    path = export_model(folder, tmp_path / "model.onnx")
    return load_model(folder)[0], load_model(path)[0], path


def test_every_registered_model_has_a_case():
    # the ensemble's members' graphs side by side: tests/test_auto.py; motion models answer from their folder
    exported = {n for n, cls in registered().items() if getattr(cls, "task", "classify") != "motion"}
    assert {c[0] for c in CASES} == exported - {"auto"}


@pytest.mark.parametrize("name,shape,k,params", CASES, ids=[f"{c[0]}-{'x'.join(map(str, c[1]))}" for c in CASES])
def test_every_model_answers_as_its_folder_does(name, shape, k, params, tmp_path):
    est, X = _fitted(name, shape, k, params)
    folder, exported, _ = _round_trip(est, tmp_path)
    X_new = np.random.default_rng(1).normal(size=X.shape).astype(np.float32)
    p_folder, p_onnx = folder.predict_proba(X_new), exported.predict_proba(X_new)
    assert p_onnx.shape == p_folder.shape
    assert np.abs(p_onnx - p_folder).max() <= 1e-4
    np.testing.assert_array_equal(exported.predict(X_new), p_folder.argmax(axis=1))
    if name == "dtseg":  # fully convolutional: a frame of another size (odd sides for the padding Lite0 computes)
        for side in ((40, 56), (41, 57)) if params.get("encoder") == "lite0" else ((40, 56),):
            frame = np.random.default_rng(2).normal(size=(1, *side, *shape[2:])).astype(np.float32)
            assert np.abs(exported.predict_proba(frame) - folder.predict_proba(frame)).max() <= 1e-4


@pytest.mark.parametrize("name,shape", REGRESSORS)
def test_regressors_answer_the_value(name, shape, tmp_path):
    est, X = _fitted(name, shape, 3, {}, task="regress")
    folder, exported, _ = _round_trip(est, tmp_path)
    np.testing.assert_allclose(exported.predict(X), folder.predict(X), atol=1e-4)
    with pytest.raises(DeepterraError, match="regressor"):
        exported.predict_proba(X)


@pytest.mark.parametrize("shape,bands", [((32, 4), 0), ((120, 3), 8), ((7, 2), 3)])
def test_the_window_statistics_graph_gives_the_same_float32_values(shape, bands):
    """The trees compare these features with thresholds: one float32 step apart sends a sample down another branch."""
    import onnxruntime as ort

    from deepterra.models.classical import window_statistics
    from deepterra.models.onnx_graphs import window_statistics_graph

    rng = np.random.default_rng(0)
    X = rng.normal(size=(3000, *shape)) * rng.uniform(0.01, 100, shape[1]) + rng.normal(0, 10, shape[1])
    X = X.astype(np.float32)
    graph = ort.InferenceSession(window_statistics_graph(*shape, bands).SerializeToString())
    np.testing.assert_array_equal(graph.run(None, {"input": X})[0], window_statistics(X, bands))


@pytest.mark.parametrize("name", ["svm", "gbm", "cnn1d"])
def test_a_class_the_training_side_lacked_keeps_its_zero_column(name, tmp_path):
    est, X = _fitted(name, (32, 4), 3, {})
    y = (X[:, 0, 0] > 0).astype(int) * 2  # classes 0 and 2 only
    est = create(name, n_classes=3, **({"epochs": 1} if name == "cnn1d" else {})).fit(X, y)
    folder, exported, _ = _round_trip(est, tmp_path)
    p = exported.predict_proba(X)
    assert p.shape == (len(X), 3) and np.abs(p - folder.predict_proba(X)).max() <= 1e-4
    if name != "cnn1d":  # a net has a (small) probability for every class
        assert (p[:, 1] == 0).all()


def test_the_metadata_carries_what_rebuilds_the_input(log_folder, tmp_path, capsys, monkeypatch):
    code, _, err = run_cli(
        [
            "slip",
            "fit",
            "--data",
            log_folder,
            "--model",
            "svm",
            "--input",
            "window",
            "--window",
            "16",
            "--out",
            tmp_path / "m",
            "--quiet",
        ],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    code, out, err = run_cli(["export", tmp_path / "m", "--out", tmp_path / "m.onnx"], capsys, monkeypatch)
    assert code == 0 and "m.onnx" in out, err
    model = onnx.load(tmp_path / "m.onnx")
    doc = json.loads({p.key: p.value for p in model.metadata_props}[META_KEY])
    assert doc["meta"]["channels"] == json.loads((tmp_path / "m" / "model.json").read_text())["meta"]["channels"]
    assert doc["classes"] == ["low", "moderate", "high"] and doc["meta"]["thresholds"] == [0.3, 0.6]
    assert doc["input_shape"] == [16, 4] and "StreamingInputs" in doc["input_builder"]
    assert [o.name for o in model.graph.output] == ["probabilities", "label"]


def _predict_both(study: str, model, data, tmp_path, capsys, monkeypatch) -> tuple[pd.DataFrame, pd.DataFrame]:
    code, _, err = run_cli(["export", model, "--out", tmp_path / "m.onnx"], capsys, monkeypatch)
    assert code == 0, err
    frames = []
    for i, source in enumerate((model, tmp_path / "m.onnx")):
        code, _, err = run_cli(
            [study, "predict", "--model", source, "--data", data, "--out", tmp_path / f"p{i}.csv"], capsys, monkeypatch
        )
        assert code == 0, err
        frames.append(pd.read_csv(tmp_path / f"p{i}.csv"))
    return frames[0], frames[1]


def _same_answers(a: pd.DataFrame, b: pd.DataFrame, label: str) -> None:
    assert a[label].tolist() == b[label].tolist()
    p = [c for c in a if c.startswith("p_")]
    assert np.abs(a[p].to_numpy() - b[p].to_numpy()).max() <= 1e-4 + 1e-9  # both rounded to 4 decimals


@pytest.mark.parametrize("model,input", [("gbm", "proprio"), ("cnn1d", "window")])
def test_slip_predict_takes_the_onnx_file(model, input, log_folder, tmp_path, capsys, monkeypatch):
    code, _, err = run_cli(
        [
            "slip",
            "fit",
            "--data",
            log_folder,
            "--model",
            model,
            "--input",
            input,
            "--window",
            "16",
            "--epochs",
            "2",
            "--out",
            tmp_path / "m",
            "--quiet",
        ],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    a, b = _predict_both("slip", tmp_path / "m", log_folder, tmp_path, capsys, monkeypatch)
    _same_answers(a, b, "class")


def test_proprio_predict_takes_the_onnx_file(tmp_path, capsys, monkeypatch):
    data = tmp_path / "boreal"
    for k, terrain in enumerate(TERRAINS):
        for e in range(2):
            write_experiment(data, terrain, f"{e:02d}", seconds=6.0, seed=10 * k + e)
    code, _, err = run_cli(
        [
            "proprio",
            "fit",
            "--data",
            data,
            "--model",
            "gbm",
            "--window",
            "60",
            "--stride",
            "30",
            "--out",
            tmp_path / "m",
            "--quiet",
        ],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    a, b = _predict_both("proprio", tmp_path / "m", data, tmp_path, capsys, monkeypatch)
    _same_answers(a, b, "terrain")


def test_terrain_predict_takes_the_onnx_file(textures, tmp_path, capsys, monkeypatch):  # noqa: F811
    code, _, err = run_cli(
        ["terrain", "fit", "--data", textures, "--model", "svm", "--input", "hog", "--out", tmp_path / "m", "--quiet"],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    code, _, err = run_cli(["export", tmp_path / "m", "--out", tmp_path / "m.onnx"], capsys, monkeypatch)
    assert code == 0, err
    answers = []
    for source in (tmp_path / "m", tmp_path / "m.onnx"):
        code, out, err = run_cli(
            ["terrain", "predict", textures / "brick", "--model", source, "--json"], capsys, monkeypatch
        )
        assert code == 0, err
        answers.append(json.loads(out))
    assert [r["class"] for r in answers[0]] == [r["class"] for r in answers[1]]
    assert max(abs(a["probability"] - b["probability"]) for a, b in zip(*answers)) <= 1e-4
    code, _, err = run_cli(
        ["slip", "predict", "--model", tmp_path / "m.onnx", "--data", textures, "--out", tmp_path / "p.csv"],
        capsys,
        monkeypatch,
    )
    assert code == 2 and "a terrain model, not a slip model; expected 'deepterra terrain predict'" in err


def test_the_online_estimator_runs_the_onnx_file(log_folder, tmp_path, capsys, monkeypatch):
    code, _, err = run_cli(
        [
            "slip",
            "fit",
            "--data",
            log_folder,
            "--model",
            "mlp",
            "--input",
            "filtered",
            "--out",
            tmp_path / "m",
            "--quiet",
        ],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    export_model(tmp_path / "m", tmp_path / "m.onnx")
    folder, exported = OnlineSlipEstimator(tmp_path / "m"), OnlineSlipEstimator(tmp_path / "m.onnx")
    for row in make_log(120, seed=5).itertuples():
        sample = {k: getattr(row, k) for k in ("torque", "accel_x", "gyro_y", "accel_z")}
        (c1, p1), (c2, p2) = folder.update(row.time, sample), exported.update(row.time, sample)
        assert c1 == c2 and np.abs(p1 - p2).max() <= 1e-4


def _edit_metadata(path, change):
    model = onnx.load(path)
    for p in model.metadata_props:
        if p.key == META_KEY:
            p.value = change(p.value)
    onnx.save(model, path)


def _edit_graph(path):
    model = onnx.load(path)
    init = model.graph.initializer[0]
    array = onnx.numpy_helper.to_array(init).copy()
    array.flat[0] += 1
    init.CopyFrom(onnx.numpy_helper.from_array(array, init.name))
    onnx.save(model, path)


def _without_our_metadata(path):
    model = onnx.load(path)
    del model.metadata_props[:]
    onnx.save(model, path)


@pytest.mark.parametrize(
    "damage,message",
    [
        (lambda p: p.write_bytes(b"\x08\x07not a protobuf at all" * 5), "not an ONNX file"),
        (lambda p: p.write_bytes(p.read_bytes()[:200]), "not an ONNX file"),
        (_without_our_metadata, "without deepterra's metadata"),
        (lambda p: _edit_metadata(p, lambda v: v.replace('"low"', '"LOW"')), "edited after export"),
        (_edit_graph, "edited after export"),
    ],
)
def test_a_file_not_ours_or_edited_is_refused(damage, message, tmp_path, capsys, monkeypatch):
    est, _ = _fitted("svm", (4,), 3, {})
    _, _, path = _round_trip(est, tmp_path)
    damage(path)
    make_log(60).to_csv(tmp_path / "log.csv", index=False)
    code, _, err = run_cli(
        ["slip", "predict", "--model", path, "--data", tmp_path / "log.csv", "--out", tmp_path / "p.csv"],
        capsys,
        monkeypatch,
    )
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "p.csv").exists()


def test_export_refuses_what_it_cannot_write(tmp_path, capsys, monkeypatch):
    est, _ = _fitted("svm", (4,), 3, {})
    _, _, path = _round_trip(est, tmp_path)
    for args, message in [
        ([tmp_path / "model", "--out", tmp_path / "x.txt"], "ending in .onnx"),
        ([path, "--out", tmp_path / "y.onnx"], "already an ONNX file"),
        ([tmp_path, "--out", tmp_path / "z.onnx"], "not a model folder"),
    ]:
        code, _, err = run_cli(["export", *args], capsys, monkeypatch)
        assert code == 2 and message in err, err
    assert not list(tmp_path.glob("[xyz].*")) and not list(tmp_path.glob(".*.tmp"))


def test_the_robot_needs_only_onnxruntime_and_the_streaming_features(log_folder, tmp_path, capsys, monkeypatch):
    """README's robot-side code, against the online estimator; the features it imports pull in no training stack."""
    import subprocess
    import sys

    import onnxruntime as ort

    code, _, err = run_cli(
        [
            "slip",
            "fit",
            "--data",
            log_folder,
            "--model",
            "gbm",
            "--input",
            "proprio",
            "--window",
            "12",
            "--out",
            tmp_path / "m",
            "--quiet",
        ],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    export_model(tmp_path / "m", tmp_path / "slip.onnx")
    from deepterra.features.streaming import StreamingInputs

    session = ort.InferenceSession(str(tmp_path / "slip.onnx"))
    meta = json.loads(session.get_modelmeta().custom_metadata_map["deepterra"])["meta"]
    features = StreamingInputs(
        meta["input"], meta.get("signals"), meta.get("n_w", 1), meta["window"], channels=meta["channels"]
    )
    online = OnlineSlipEstimator(tmp_path / "m")
    for row in make_log(80, seed=3).itertuples():
        sample = {k: getattr(row, k) for k in ("torque", "accel_x", "gyro_y", "accel_z")}
        proba, label = session.run(["probabilities", "label"], {"input": features.push(row.time, sample)[None]})
        name, expected = online.update(row.time, sample)
        assert online.classes[int(label[0])] == name and np.abs(proba[0] - expected).max() <= 1e-4
    loaded = subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys, deepterra.features.streaming, deepterra.features.images, "
            "onnxruntime; "
            "print(sorted({'torch', 'sklearn', 'skl2onnx', 'pandas'} & set(sys.modules)))",
        ],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    assert loaded == "[]"


def test_terrain_map_takes_the_onnx_file(tmp_path, capsys, monkeypatch):
    from PIL import Image

    rng = np.random.default_rng(0)
    frames = rng.random((6, 48, 64)).astype(np.float32)
    est = create("dtseg", epochs=1).fit(frames, (frames > 0.5).astype(np.uint8) * 2)
    save_model(
        est,
        tmp_path / "seg",
        {"study": "terrain-map", "classes": ["soil", "bedrock", "sand", "big rock"], "color": "gray"},
    )
    code, _, err = run_cli(["export", tmp_path / "seg", "--out", tmp_path / "seg.onnx"], capsys, monkeypatch)
    assert code == 0, err
    (tmp_path / "in").mkdir()
    Image.fromarray((rng.random((40, 72)) * 255).astype(np.uint8)).save(tmp_path / "in" / "f.png")
    maps = []
    for i, source in enumerate((tmp_path / "seg", tmp_path / "seg.onnx")):
        code, _, err = run_cli(
            ["terrain", "map", tmp_path / "in", "--model", source, "--out", tmp_path / f"o{i}", "--quiet"],
            capsys,
            monkeypatch,
        )
        assert code == 0, err
        maps.append(np.asarray(Image.open(tmp_path / f"o{i}" / "f_labels.png")))
    np.testing.assert_array_equal(maps[0], maps[1])
