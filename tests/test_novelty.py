"""The unknown score a saved terrain model answers with: the distance to the nearest training samples in its feature
space, its threshold from the inner split, saved and hashed, inside the ONNX export, the same online and in batch."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from cli_helpers import run_cli
from deepterra.errors import DeepterraError
from deepterra.models import create
from deepterra.models.novelty import FALSE_ALARM, NOVELTY_FILE, attach_novelty, unknown_score
from deepterra.models.persist import load_model
from test_terrain import textures  # noqa: F401  (fixture)


def _blobs(n_per_class: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    centres = np.random.default_rng(99).normal(0, 4, size=(3, 12))
    y = np.repeat(np.arange(3), n_per_class)
    return (centres[y] + rng.normal(size=(len(y), 12))).astype(np.float32), y


def test_the_threshold_calls_about_its_share_of_known_samples_unknown_and_far_ones_unknown():
    X, y = _blobs(200)
    model = create("logreg", n_classes=3).fit(X, y)
    attach_novelty(model, X, y, groups=np.arange(len(y)), seed=0)
    assert model.novelty_.threshold is not None and model.novelty_.false_alarm == FALSE_ALARM
    fresh, _ = _blobs(300, seed=1)
    _, score = model.predict_unknown(fresh)
    assert 0.0 < (score > model.novelty_.threshold).mean() < 3 * FALSE_ALARM
    far = np.random.default_rng(2).normal(0, 4, size=(50, 12)).astype(np.float32)  # other directions than the blobs
    _, far_score = model.predict_unknown(far)
    assert np.median(far_score) > model.novelty_.threshold


def test_a_net_measures_in_its_own_features_and_a_long_input_gets_no_feature_score():
    X, y = _blobs(40)
    net = create("dnn", n_classes=3, epochs=2).fit(X, y)
    attach_novelty(net, X, y)
    assert net.novelty_.train_.shape == (len(y), net.embedding(X).shape[1]) != X.shape  # its hidden layer, not X
    svm = create("svm", n_classes=3).fit(np.repeat(X, 400, axis=1), y)  # 4,800 values a sample: no feature space
    attach_novelty(svm, np.repeat(X, 400, axis=1), y)
    proba, score = svm.predict_unknown(np.repeat(X[:5], 400, axis=1))
    assert svm.novelty_ is None and np.allclose(score, unknown_score(proba))


def _predict(args, capsys, monkeypatch):
    code, out, err = run_cli(["terrain", "predict", *map(str, args), "--json"], capsys, monkeypatch)
    return code, (json.loads(out) if code == 0 else None), err


def test_a_terrain_model_keeps_its_unknown_score_saved_exported_and_online(textures, tmp_path, capsys, monkeypatch):  # noqa: F811
    from deepterra.online import OnlineImageEstimator

    model = tmp_path / "m"
    fit = ["terrain", "fit", "--data", textures, "--model", "svm", "--input", "texture", "--out", model, "--quiet"]
    code, _, err = run_cli(fit, capsys, monkeypatch)
    assert code == 0, err
    doc = json.loads((model / "model.json").read_text())
    assert NOVELTY_FILE in doc["files"] and doc["novelty"]["n_stored"] == 36
    threshold = doc["novelty"]["threshold"]
    noise = tmp_path / "noise.png"  # no terrain the model knows
    Image.fromarray(np.random.default_rng(0).integers(0, 256, (96, 96), dtype=np.uint8)).save(noise)
    images = [textures / "grass", noise]

    code, rows, err = _predict([*images, "--model", model], capsys, monkeypatch)
    assert code == 0, err
    assert not any(abs(r["unknown_score"] - (1 - r["probability"])) < 1e-9 for r in rows)  # not the answer's score
    assert rows[-1]["path"] == str(noise) and rows[-1]["unknown_score"] > threshold
    code, auto, err = _predict([*images, "--model", model, "--unknown-above", "auto"], capsys, monkeypatch)
    assert code == 0, err
    assert [a["class"] == "unknown" for a in auto] == [r["unknown_score"] > threshold for r in rows]
    assert auto[-1]["class"] == "unknown" and sum(a["class"] == "unknown" for a in auto) < len(auto) / 2

    code, _, err = run_cli(["export", model, "--out", tmp_path / "m.onnx"], capsys, monkeypatch)
    assert code == 0, err
    code, exported, err = _predict([*images, "--model", tmp_path / "m.onnx"], capsys, monkeypatch)
    assert code == 0, err
    assert all(abs(e["unknown_score"] - r["unknown_score"]) < 1e-5 for e, r in zip(exported, rows))
    for path in (model, tmp_path / "m.onnx"):
        online = OnlineImageEstimator(path, unknown_above="auto")
        frame = np.asarray(Image.open(noise), np.float32) / 255
        label, _, score = online.update(frame)
        assert label == "unknown" and abs(score - rows[-1]["unknown_score"]) < 1e-5

    (model / NOVELTY_FILE).write_bytes((model / NOVELTY_FILE).read_bytes()[:-8])
    with pytest.raises(DeepterraError, match=NOVELTY_FILE):
        load_model(model)


def test_auto_is_refused_in_one_line_without_a_threshold(textures, tmp_path, capsys, monkeypatch):  # noqa: F811
    model = tmp_path / "raw"
    fit = ["terrain", "fit", "--data", textures, "--model", "svm", "--input", "raw", "--out", model, "--quiet"]
    code, _, err = run_cli([*fit, "--calibration", "none"], capsys, monkeypatch)
    assert code == 0, err
    assert json.loads((model / "model.json").read_text())["novelty"] is None  # 128 x 128 pixels: no feature space
    code, rows, err = _predict([textures / "brick", "--model", model], capsys, monkeypatch)
    assert code == 0 and all(abs(r["unknown_score"] - (1 - r["probability"])) < 1e-9 for r in rows)
    code, _, err = _predict([textures / "brick", "--model", model, "--unknown-above", "auto"], capsys, monkeypatch)
    assert code == 2 and "keeps no unknown-score threshold" in err and len(err.strip().splitlines()) == 1
    code, _, err = _predict([textures / "brick", "--model", model, "--unknown-above", "lots"], capsys, monkeypatch)
    assert code == 2 and "--unknown-above" in err
