"""``auto``: the terrain model chosen on the folder's own inner split — it picks and records, leaves out what cannot
run with a line, and its ensemble answers the same from its folder and its ONNX export."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cli_helpers import run_cli
from deepterra.models import create
from deepterra.models.auto import AUTO_FILE, CANDIDATES
from deepterra.models.novelty import attach_novelty
from deepterra.models.persist import load_model, save_model
from test_terrain import textures  # noqa: F401  (fixture)


def test_fit_auto_picks_by_the_inner_split_and_records_it(textures, tmp_path, capsys, monkeypatch):  # noqa: F811
    model = tmp_path / "auto"
    code, out, err = run_cli(
        ["terrain", "fit", "--data", textures, "--model", "auto", "--epochs", "1", "--out", model, "--quiet"],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    assert "saved auto (raw)" in out  # its own input without --input
    doc = json.loads((model / "model.json").read_text())
    choice = doc["meta"]["choice"]
    assert set(choice["scores"]) == set(CANDIDATES) and AUTO_FILE in doc["files"]
    best = max(s["accuracy"] for s in choice["scores"].values())
    assert choice["scores"][choice["choice"]]["accuracy"] == best and choice["left_out"] == {}
    assert choice["n_validation"] > 0
    est, _ = load_model(model)
    assert est.choice_ == choice["choice"]
    code, out, err = run_cli(["terrain", "score", "--model", model, "--data", textures, "--json"], capsys, monkeypatch)
    assert code == 0 and json.loads(out)["n"] == 36, err


def test_a_candidate_that_cannot_run_is_left_out_with_a_line(textures, tmp_path, capsys, monkeypatch):  # noqa: F811
    from deepterra.features import backbone

    monkeypatch.setattr(backbone, "weights_installed", lambda name="lite0": False)
    model = tmp_path / "auto"
    code, _, err = run_cli(
        ["terrain", "fit", "--data", textures, "--model", "auto", "--out", model, "--quiet"], capsys, monkeypatch
    )
    assert code == 0, err
    line = next(x for x in err.splitlines() if "left out" in x)
    assert "lite0" in line and "ensemble" in line and "logreg.embed" in line and "weights" in line
    choice = json.loads((model / "model.json").read_text())["meta"]["choice"]
    assert choice["choice"] == "svm.texture" and set(choice["left_out"]) == set(CANDIDATES) - {"svm.texture"}


def test_evaluate_reports_each_runs_pick(textures, tmp_path, capsys, monkeypatch):  # noqa: F811
    from deepterra.features import backbone

    monkeypatch.setattr(backbone, "weights_installed", lambda name="lite0": False)  # the texture head alone: fast
    out = tmp_path / "ev"
    args = ["terrain", "evaluate", "--data", textures, "--out", out, "--models", "auto", "--inputs", "raw"]
    code, _, err = run_cli([*args, "--runs", "2", "--quiet"], capsys, monkeypatch)
    assert code == 0, err
    (res,) = json.loads((out / "results.json").read_text())["results"]
    assert [c["choice"] for c in res["choices"]] == ["svm.texture"] * 2 and res["chosen"] == {"svm.texture": 2}


@pytest.fixture(scope="module")
def patches():
    from skimage import data as skdata

    images, labels = [], []
    for k, name in enumerate(("brick", "grass", "gravel")):
        img = getattr(skdata, name)().astype(np.float32) / 255
        images += [img[r * 96 : r * 96 + 64, c * 96 : c * 96 + 64] for r in range(4) for c in range(4)]
        labels += [k] * 16
    return np.stack(images), np.array(labels)


def test_the_ensemble_answers_the_same_from_its_folder_and_its_onnx(patches, tmp_path):
    from deepterra.app.export import export_model
    from deepterra.features.backbone import embed_features
    from deepterra.models.onnx import OnnxModel

    X, y = patches
    groups = np.arange(len(y))
    est = create("auto", n_classes=3, epochs=1, candidates=("ensemble",))
    est.calibration = "temperature"
    attach_novelty(est.fit(X, y, groups=groups), X, y, groups)
    head = est.inner_["scores"]["ensemble"]["head"]  # the best head on the embedding
    assert est.choice_ == "ensemble" and [(m.name, m.input) for m in est.members_] == [
        ("lite0", "raw"),
        tuple(head.split(".")),
    ]
    save_model(est, tmp_path / "m", {"study": "terrain", "classes": ["brick", "grass", "gravel"], "input": "raw"})
    loaded, _ = load_model(tmp_path / "m")
    onnx = OnnxModel(export_model(tmp_path / "m", tmp_path / "m.onnx"))
    proba, unknown = est.predict_unknown(X)
    for other in (loaded, onnx):
        p, u = other.predict_unknown(X)
        np.testing.assert_allclose(p, proba, atol=1e-5)
        np.testing.assert_allclose(u, unknown, atol=1e-5)
    members = [est.members_[0].model.predict_proba(X), est.members_[1].model.predict_proba(embed_features(X))]
    np.testing.assert_allclose(proba, np.mean(members, axis=0), atol=1e-9)  # the mean of its members


def test_a_larger_backbone_reaches_lite0_or_leaves_it_out_with_a_line(patches, monkeypatch):
    from deepterra.features import backbone

    X, y = patches
    est = create("auto", n_classes=3, epochs=1, candidates=("lite0",), backbone="lite1")
    if backbone.weights_installed("lite1"):
        est.fit(X, y)
        assert est.members_[0].model.backbone == "lite1" and est.left_out_ == {}
    monkeypatch.setattr(backbone, "weights_installed", lambda name="lite0": name == "lite0")
    est = create("auto", n_classes=3, candidates=("logreg.embed", "lite0", "ensemble"), backbone="lite1")
    with pytest.warns(
        UserWarning, match=r"lite0, ensemble left out: the lite1 backbone's weights .*deepterra\[backbones\]"
    ):
        est.fit(X, y)
    assert est.choice_ == "logreg.embed" and set(est.left_out_) == {"lite0", "ensemble"}
