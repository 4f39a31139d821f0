"""The ImageNet-pretrained backbone: weights read from their package with a pinned hash, really ImageNet's (photos
that scikit-image ships land in a sensible top-5), the frozen embedding as an input, the fine-tuned ``lite0``,
and the feature-space unknown score."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch
from skimage import data as skdata
from skimage.transform import resize

from cli_helpers import run_cli
from deepterra.errors import DeepterraError
from deepterra.evaluation.protocol import Protocol, open_set
from deepterra.features import backbone
from deepterra.features.images import image_inputs
from deepterra.models import create
from deepterra.models.novelty import NeighbourDistance
from test_terrain import textures  # noqa: F401  (fixture)

#: ImageNet classes: the domestic cats (tabby, tiger cat, Persian, Siamese, Egyptian cat) and coffee.
CATS = {281, 282, 283, 284, 285}
COFFEE = {504, 967, 968}  # coffee mug, espresso, cup


def _centre_square(img, size=224):
    h, w = img.shape[:2]
    s = min(h, w)
    crop = img[(h - s) // 2 : (h - s) // 2 + s, (w - s) // 2 : (w - s) // 2 + s] / 255.0
    return resize(crop, (size, size), anti_aliasing=True).astype(np.float32)


@pytest.mark.parametrize("name", list(backbone.BACKBONES))
def test_the_weights_are_imagenets(name):
    if not backbone.weights_installed(name):  # lite1 and lite2: the optional extra deepterra[backbones]
        pytest.skip(f"{backbone.BACKBONES[name].package} is not installed")
    net = backbone.pretrained(name)
    x = torch.from_numpy(np.stack([_centre_square(skdata.chelsea()), _centre_square(skdata.coffee())]))
    with torch.no_grad():
        top5 = net(backbone.as_rgb_batch(x)).topk(5).indices.tolist()
    assert top5[0][0] in CATS and len(CATS & set(top5[0])) >= 2, top5[0]
    assert top5[1][0] in COFFEE, top5[1]


def test_a_missing_package_or_an_altered_file_is_refused(monkeypatch, tmp_path):
    spec = backbone.BACKBONES["lite0"]
    monkeypatch.setitem(backbone.BACKBONES, "lite0", dataclasses.replace(spec, module="no_such_weights_package"))
    with pytest.raises(DeepterraError, match=f"package {spec.package}.*pip install {spec.package}"):
        backbone.weights_file("lite0")
    monkeypatch.setitem(backbone.BACKBONES, "lite0", dataclasses.replace(spec, sha256="0" * 64))
    with pytest.raises(DeepterraError, match=f"expected {'0' * 64} \\(package {spec.package}\\)"):
        backbone.weights_file("lite0")
    with pytest.raises(DeepterraError, match="unknown backbone"):
        backbone.weights_file("resnet50")


def test_fitting_without_the_package_is_one_line_exit_2(textures, tmp_path, capsys, monkeypatch):  # noqa: F811
    spec = backbone.BACKBONES["lite0"]
    monkeypatch.setitem(backbone.BACKBONES, "lite0", dataclasses.replace(spec, module="no_such_weights_package"))
    for model, inp in (("lite0", "raw"), ("logreg", "embed")):
        backbone._frozen.cache_clear()
        code, _, err = run_cli(
            [
                "terrain",
                "fit",
                "--data",
                textures,
                "--model",
                model,
                "--input",
                inp,
                "--out",
                tmp_path / model,
                "--quiet",
            ],
            capsys,
            monkeypatch,
        )
        assert code == 2 and spec.package in err and "Traceback" not in err, err
        assert len(err.strip().splitlines()) == 1 and not (tmp_path / model).exists()
    backbone._frozen.cache_clear()


@pytest.mark.parametrize("name", ["lite1", "lite2"])
def test_the_larger_lites_take_their_weights_key_for_key(name):
    """Their packages are not dependencies; the architecture matches their key names and shapes all the same."""
    net = backbone.EfficientNetLite(backbone.BACKBONES[name])
    n_params = sum(p.numel() for p in net.parameters())
    assert n_params == {"lite1": 5_416_680, "lite2": 6_092_072}[name]  # the published sizes (5.4 M, 6.1 M)
    assert len(net._blocks) == {"lite1": 21, "lite2": 21}[name] and net.strides[32] == len(net._blocks) - 1


def test_the_embedding_reads_grey_as_three_equal_channels():
    grey = np.stack([_centre_square(skdata.camera(), 64), _centre_square(skdata.text(), 64)])
    rgb = np.repeat(grey[..., None], 3, axis=3)
    e_grey, e_rgb = image_inputs(grey, "embed"), image_inputs(rgb, "embed")
    assert e_grey.shape == (2, backbone.HEAD) and e_grey.dtype == np.float32
    np.testing.assert_allclose(e_grey, e_rgb, atol=1e-5)
    assert np.abs(e_grey[0] - e_grey[1]).max() > 0.1  # two different photos, two different embeddings


def test_the_feature_distance_finds_a_cluster_it_never_saw():
    rng = np.random.default_rng(0)
    centres = rng.normal(0, 4, size=(4, 20))
    X = np.concatenate([c + rng.normal(size=(60, 20)) for c in centres])
    y = np.repeat(np.arange(4), 60)
    known = y < 3
    d = NeighbourDistance(k=5).fit(X[known][::2]).score(X[1::2])
    held = ~known[1::2]
    assert d[held].min() > np.percentile(d[~held], 90)  # every unseen sample beyond 90 % of the known ones


def test_the_feature_distance_is_the_kth_neighbours_cosine_distance():
    train = np.array([[1.0, 0.0], [0.0, 2.0], [3.0, 3.0]])
    query = np.array([[2.0, 0.0]])  # cosine similarities 1, 0, 1/sqrt(2)
    for k, expected in ((1, 0.0), (2, 1 - 1 / np.sqrt(2)), (3, 1.0)):
        np.testing.assert_allclose(
            NeighbourDistance(k=k).fit(train).score(query), [expected], atol=1e-6
        )  # float32, as the ONNX graph computes it


def test_open_set_adds_the_feature_auroc_where_the_model_has_a_feature_space():
    rng = np.random.default_rng(1)
    y = np.repeat(np.arange(3), 40)
    X = rng.normal(0, 3, size=(3, 8))[y] + rng.normal(size=(120, 8))
    groups = np.arange(120)
    splits = Protocol(runs=3, split="grouped").splits(y, groups)
    res = open_set(lambda i: create("logreg", n_classes=3), X, y, splits, 3, groups=groups)
    assert len(res["feature_auroc"]) == 3 and res["feature_auroc_mean"] > 0.9
    assert all(0 <= d <= 1 for d in res["detected"] + res["false_alarm"])
    images = rng.random((120, 40, 40, 3)).astype(np.float32)  # 4,800 raw values: no feature space
    res = open_set(lambda i: create("svm", n_classes=3), images, y, splits, 3, groups=groups)
    assert "feature_auroc" not in res and len(res["auroc"]) == 3
    res = open_set(lambda i: create("dnn", n_classes=3, epochs=1), images, y, splits, 3, groups=groups)
    assert len(res["feature_auroc"]) == 3  # a net's own features


def test_lite0_learns_textures_it_has_not_seen(textures):  # noqa: F811
    from deepterra.data.images import load_image_folder

    ds = load_image_folder(textures, size=64)
    X, y = ds.images.astype(np.float32), np.asarray(ds.labels)
    test = np.arange(len(y)) % 4 == 0
    est = create("lite0", n_classes=3, epochs=4, batch_size=9, crop_size=None).fit(X[~test], y[~test])
    assert (est.predict(X[test]) == y[test]).mean() >= 0.8  # brick, grass, gravel; chance is 1/3


def test_lite0_fits_predicts_and_exports(textures, tmp_path, capsys, monkeypatch):  # noqa: F811
    model = tmp_path / "lite0"
    code, _, err = run_cli(
        [
            "terrain",
            "fit",
            "--data",
            textures,
            "--model",
            "lite0",
            "--input",
            "raw",
            "--epochs",
            "2",
            "--color",
            "rgb",
            "--quiet",
        ]
        + ["--out", model],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    meta = json.loads((model / "model.json").read_text())
    from deepterra.models.pretrained import Lite0Classifier

    recipe = Lite0Classifier()  # the model file records the recipe it was fitted with
    assert meta["model"] == "lite0" and meta["params"]["backbone_rate"] == recipe.backbone_rate
    assert meta["params"]["freeze_bn"] is recipe.freeze_bn is True
    code, stdout, err = run_cli(
        ["terrain", "predict", "--model", model, textures / "grass", "--json"], capsys, monkeypatch
    )
    assert code == 0, err
    rows = json.loads(stdout)
    assert len(rows) == 12 and all(abs(sum(r["probabilities"].values()) - 1) < 1e-5 for r in rows)
    code, _, err = run_cli(["export", model, "--out", tmp_path / "lite0.onnx"], capsys, monkeypatch)
    assert code == 0, err
    code, stdout_onnx, err = run_cli(
        ["terrain", "predict", "--model", tmp_path / "lite0.onnx", textures / "grass", "--json"], capsys, monkeypatch
    )
    assert code == 0, err
    for a, b in zip(rows, json.loads(stdout_onnx)):
        assert a["class"] == b["class"] and abs(a["probability"] - b["probability"]) < 1e-4


def test_flip_test_answers_an_image_and_its_mirror_alike():  # and so does its graph: tests/test_export.py
    rng = np.random.default_rng(0)
    X = rng.random((24, 32, 32, 3)).astype(np.float32)
    y = (X[:, :, :16].mean(axis=(1, 2, 3)) > X[:, :, 16:].mean(axis=(1, 2, 3))).astype(int)  # brighter on the left
    plain = create("lite0", n_classes=2, epochs=1, crop_size=None).fit(X, y)
    flipped = create("lite0", n_classes=2, epochs=1, crop_size=None, flip_test=True).fit(X, y)
    mirror = X[:, :, ::-1].copy()
    assert np.abs(plain.predict_proba(X) - plain.predict_proba(mirror)).max() > 1e-3  # no symmetry of its own
    np.testing.assert_allclose(flipped.predict_proba(X), flipped.predict_proba(mirror), atol=1e-5)


def test_weight_averaging_keeps_the_mean_of_the_last_epochs_where_the_inner_split_agrees():
    from deepterra.models.recipes import running_mean

    states = [{"w": torch.tensor([float(i), 2.0 * i]), "n": torch.tensor(i)} for i in range(1, 4)]
    mean = None
    for n, state in enumerate(states):
        mean = running_mean(mean, state, n)
    torch.testing.assert_close(mean["w"], torch.tensor([2.0, 4.0]))
    assert int(mean["n"]) == 3  # a batch count is not averaged
    rng = np.random.default_rng(1)
    X = rng.random((30, 32, 32, 3)).astype(np.float32)
    y = np.arange(30) % 2
    X[y == 1] *= 0.5
    est = create("lite0", n_classes=2, epochs=3, crop_size=None, average_epochs=2).fit(X, y)
    h = est.history_
    assert h["averaged"] == (h["averaged_val_loss"] <= min(h["val_loss"]))


def test_a_saved_lite0_loads_without_the_package(textures, tmp_path, capsys, monkeypatch):  # noqa: F811
    """Its folder holds every weight: only fitting reads the ImageNet file."""
    model = tmp_path / "lite0"
    code, _, err = run_cli(
        [
            "terrain",
            "fit",
            "--data",
            textures,
            "--model",
            "lite0",
            "--input",
            "raw",
            "--epochs",
            "1",
            "--quiet",
            "--out",
            model,
        ],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    spec = backbone.BACKBONES["lite0"]
    monkeypatch.setitem(backbone.BACKBONES, "lite0", dataclasses.replace(spec, module="no_such_weights_package"))
    code, stdout, err = run_cli(
        ["terrain", "score", "--model", model, "--data", textures, "--json"], capsys, monkeypatch
    )
    assert code == 0, err
    assert json.loads(stdout)["n"] == 36


def test_terrain_fit_takes_a_larger_backbone_and_refuses_an_unknown_one(textures, tmp_path, capsys, monkeypatch):  # noqa: F811
    args = ["terrain", "fit", "--data", textures, "--model", "lite0", "--epochs", "1", "--quiet"]
    code, _, err = run_cli([*args, "--backbone", "resnet50", "--out", tmp_path / "bad"], capsys, monkeypatch)
    assert code == 2 and "backbone 'resnet50'; expected one of lite0, lite1, lite2" in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "bad").exists()
    if not backbone.weights_installed("lite1"):
        pytest.skip(f"{backbone.BACKBONES['lite1'].package} is not installed")
    code, _, err = run_cli([*args, "--backbone", "lite1", "--out", tmp_path / "m"], capsys, monkeypatch)
    assert code == 0, err
    assert json.loads((tmp_path / "m" / "model.json").read_text())["params"]["backbone"] == "lite1"
