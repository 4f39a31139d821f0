"""The terrain study on real texture photos that scikit-image ships, and the terrain-11 builder."""

import hashlib
import json

import numpy as np
import pandas as pd
import pytest
from PIL import Image
from skimage import data as skdata

from cli_helpers import run_cli
from conftest import _shared
from deepterra.data.images import load_image_folder, read_image
from deepterra.data.terrain11 import CLASSES, build_terrain11


def _patches(img, size=64, n=12):
    step = (img.shape[0] - size) // 3
    return [img[r * step : r * step + size, c * step : c * step + size] for r in range(4) for c in range(4)][:n]


@pytest.fixture(scope="module")
def textures(tmp_path_factory):
    """brick / grass / gravel patches in the formats cameras write: 8-bit PNG, JPEG, 16-bit TIFF, RGBA PNG."""
    root = tmp_path_factory.mktemp("textures")
    for name in ("brick", "grass", "gravel"):
        (root / name).mkdir()
        for i, p in enumerate(_patches(getattr(skdata, name)())):
            if i % 4 == 0:
                Image.fromarray(p).save(root / name / f"{i}.jpg", quality=95)
            elif i % 4 == 1:
                Image.fromarray(p.astype(np.uint16) * 257).save(root / name / f"{i}.tif")
            elif i % 4 == 2:
                rgba = np.dstack([p, p, p, np.full_like(p, 255)])
                Image.fromarray(rgba, "RGBA").save(root / name / f"{i}.png")
            else:
                Image.fromarray(p).save(root / name / f"{i}.png")
    return root


def test_every_format_reads_as_the_same_gray_image(tmp_path):
    p = skdata.brick()[:64, :64]
    Image.fromarray(p).save(tmp_path / "a.png")
    Image.fromarray(p.astype(np.uint16) * 257).save(tmp_path / "b.tif")
    Image.fromarray(np.dstack([p, p, p, np.full_like(p, 255)]), "RGBA").save(tmp_path / "c.png")
    Image.fromarray(np.dstack([p, p, p])).save(tmp_path / "d.png")
    ref = read_image(tmp_path / "a.png")
    for f in ("b.tif", "c.png", "d.png"):
        np.testing.assert_allclose(read_image(tmp_path / f), ref, atol=1 / 255)
    assert read_image(tmp_path / "d.png", color="rgb").shape == (64, 64, 3)


def test_color_auto_reads_colour_photos_in_colour_and_grey_ones_grey(textures, tmp_path, capsys, monkeypatch):
    """Grey textures (saved as grey, 16-bit and RGB(A) copies) stay grey; one class of real colour photos (the
    coffee cup, the cat, the astronaut) makes the folder colour, and a model fitted on it answers in colour."""
    assert load_image_folder(textures, color="auto").color == "gray"
    mixed = tmp_path / "mixed"
    for name in ("brick", "grass"):
        (mixed / name).mkdir(parents=True)
        for i, p in enumerate(_patches(getattr(skdata, name)(), n=6)):
            Image.fromarray(np.dstack([p, p, p])).save(mixed / name / f"{i}.jpg", quality=80)  # grey as RGB JPEG
    assert load_image_folder(mixed, color="auto").color == "gray"  # JPEG's chroma noise is no colour
    (mixed / "photo").mkdir()
    for i, photo in enumerate((skdata.coffee(), skdata.chelsea(), skdata.astronaut()) * 2):
        Image.fromarray(photo[::4, ::4]).save(mixed / "photo" / f"{i}.jpg")
    with pytest.warns(UserWarning, match="colour photos, so read in colour"):
        ds = load_image_folder(mixed, color="auto")
    assert ds.color == "rgb" and ds.images.shape[1:] == (128, 128, 3)
    model = tmp_path / "m"
    code, _, err = run_cli(
        ["terrain", "fit", "--data", mixed, "--out", model, "--model", "logreg", "--input", "texture"],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    assert "--color rgb, chosen by auto" in err  # said on the terminal, as its option
    assert json.loads((model / "model.json").read_text())["meta"]["color"] == "rgb"
    code, _, err = run_cli(
        ["terrain", "fit", "--data", mixed, "--out", tmp_path / "g", "--model", "logreg", "--input", "texture"]
        + ["--color", "gray"],
        capsys,
        monkeypatch,
    )
    assert code == 0 and "chosen by auto" not in err
    assert json.loads((tmp_path / "g" / "model.json").read_text())["meta"]["color"] == "gray"


def test_evaluate_fit_score_predict(textures, tmp_path, capsys, monkeypatch):
    out = tmp_path / "ev"
    code, _, err = run_cli(
        [
            "terrain",
            "evaluate",
            "--data",
            textures,
            "--out",
            out,
            "--runs",
            "3",
            "--epochs",
            "2",
            "--models",
            "svm,mlp30,dnn,cnn2,dtnet",
            "--raw-size",
            "32",
            "--quiet",
        ],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    res = json.loads((out / "results.json").read_text())
    assert res["study"] == "terrain" and res["dataset"]["classes"] == ["brick", "grass", "gravel"]
    assert {(r["model"], r["input"]) for r in res["results"]} == {
        ("svm", "hog"),
        ("svm", "raw"),
        ("mlp30", "hog"),
        ("dnn", "hog"),
        ("dnn", "raw"),
        ("cnn2", "raw"),
        ("svm", "texture"),
        ("mlp30", "texture"),
        ("dnn", "texture"),
        ("dtnet", "raw"),
        ("svm", "embed"),
    }
    dtnet = next(r for r in res["results"] if r["model"] == "dtnet")
    assert "val_loss" in dtnet["history"] and 0 <= dtnet["ece_mean"] <= 1
    assert (out / "accuracy_vs_training_time.png").exists() and (out / "reliability.png").exists()
    assert res["inputs"]["hog"]["pixels_per_cell"] == [16, 16] and res["inputs"]["raw"]["size"] == 32
    assert res["inputs"]["texture"]["lbp"] == [[8, 1], [16, 2], [24, 3]]
    svm_texture = next(r for r in res["results"] if r["model"] == "svm" and r["input"] == "texture")
    assert svm_texture["accuracy_mean"] > 0.6 and svm_texture["settings"] == {"probability": False, "C": 10.0}
    assert (out / "accuracy.png").exists() and (out / "confusion_cnn2_raw.png").exists()
    svm_hog = next(r for r in res["results"] if r["model"] == "svm" and r["input"] == "hog")
    assert svm_hog["accuracy_mean"] > 0.6  # three very different textures; chance is 1/3
    assert svm_hog["settings"] == {"probability": False}  # the paper's C = 1

    model = tmp_path / "m"
    code, _, err = run_cli(
        ["terrain", "fit", "--data", textures, "--model", "svm", "--input", "hog", "--out", model, "--quiet"],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    code, stdout, err = run_cli(
        ["terrain", "score", "--model", model, "--data", textures, "--json"], capsys, monkeypatch
    )
    assert code == 0, err
    score = json.loads(stdout)
    assert score["n"] == 36 and np.array(score["confusion"]).sum() == 36
    code, stdout, err = run_cli(
        ["terrain", "predict", "--model", model, textures / "grass" / "3.png", textures / "brick", "--json"],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    rows = json.loads(stdout)
    assert len(rows) == 13 and all(0 < r["probability"] <= 1 for r in rows)
    assert all(r["unknown_score"] >= 0 and r["class"] != "unknown" for r in rows)  # HOG's distance (test_novelty)
    cut = sorted(r["unknown_score"] for r in rows)[6]
    code, stdout, err = run_cli(
        [
            "terrain",
            "predict",
            "--model",
            model,
            textures / "grass" / "3.png",
            textures / "brick",
            "--unknown-above",
            str(cut),
            "--json",
        ],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    answered = json.loads(stdout)
    assert [a["class"] == "unknown" for a in answered] == [r["unknown_score"] > cut for r in rows]
    code, _, err = run_cli(
        ["terrain", "predict", "--model", model, textures / "brick", "--unknown-above", "-1"], capsys, monkeypatch
    )
    assert code == 2 and "--unknown-above" in err

    other = tmp_path / "other"
    (other / "sand").mkdir(parents=True)
    Image.fromarray(skdata.grass()[:64, :64]).save(other / "sand" / "x.png")
    code, _, err = run_cli(["terrain", "score", "--model", model, "--data", other], capsys, monkeypatch)
    assert code == 2 and "sand" in err and "unknown to the model" in err


def test_open_set_runs_leave_one_class_out(textures, tmp_path, capsys, monkeypatch):
    out = tmp_path / "open"
    code, _, err = run_cli(
        [
            "terrain",
            "evaluate",
            "--data",
            textures,
            "--out",
            out,
            "--runs",
            "3",
            "--models",
            "svm",
            "--inputs",
            "texture",
            "--open-set",
        ],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    res = json.loads((out / "results.json").read_text())["results"][0]
    assert res["open_set"]["held_out_class"] == [0, 1, 2] and len(res["open_set"]["auroc"]) == 3
    assert all(a is None or 0 <= a <= 1 for a in res["open_set"]["auroc"])
    assert all(k is None or 0 <= k <= 1 for k in res["open_set"]["known_accuracy"])


def test_an_empty_class_folder_or_a_single_class_is_refused(textures, tmp_path, capsys, monkeypatch):
    root = tmp_path / "imgs"
    for name in ("brick", "grass"):
        (root / name).mkdir(parents=True)
        for f in sorted((textures / name).iterdir())[:3]:
            (root / name / f.name).write_bytes(f.read_bytes())
    (root / "sand").mkdir()
    args = [
        "terrain",
        "evaluate",
        "--data",
        root,
        "--out",
        tmp_path / "out",
        "--models",
        "svm",
        "--inputs",
        "hog",
        "--runs",
        "1",
        "--quiet",
    ]
    code, _, err = run_cli(args, capsys, monkeypatch)
    assert code == 2 and "sand" in err and "without images" in err and not (tmp_path / "out").exists()
    (root / "sand").rmdir()
    for f in (root / "grass").iterdir():
        f.unlink()
    (root / "grass").rmdir()
    code, _, err = run_cli(args, capsys, monkeypatch)
    assert code == 2 and "one class folder" in err and "Traceback" not in err


def test_bad_images_are_all_listed_or_skipped(textures, tmp_path, capsys, monkeypatch):
    root = tmp_path / "imgs"
    for cls in ("brick", "grass"):
        (root / cls).mkdir(parents=True)
        for f in list((textures / cls).iterdir())[:6]:
            (root / cls / f.name).write_bytes(f.read_bytes())
    (root / "brick" / "empty.png").write_bytes(b"")
    good = (textures / "grass" / "3.png").read_bytes()
    (root / "grass" / "cut.png").write_bytes(good[: len(good) // 2])
    Image.fromarray(np.zeros((8, 8), np.uint8)).save(root / "grass" / "tiny.png")
    out = tmp_path / "o"
    args = [
        "terrain",
        "evaluate",
        "--data",
        root,
        "--out",
        out,
        "--runs",
        "1",
        "--models",
        "svm",
        "--inputs",
        "hog",
        "--quiet",
    ]
    code, _, err = run_cli(args, capsys, monkeypatch)
    assert code == 2 and not out.exists()
    for name, why in (("empty.png", "zero-byte"), ("cut.png", "unreadable"), ("tiny.png", "tiny")):
        assert any(name in line and why in line for line in err.splitlines()), err
    code, _, err = run_cli(args + ["--skip-bad"], capsys, monkeypatch)
    assert code == 0, err
    assert json.loads((out / "results.json").read_text())["dataset"]["skipped_bad"] == 3


def _fake_sources(root):
    """An AI4Mars-like folder (known masks) and a deep-pavements-like one."""
    mars = root / "ai4mars"
    (mars / "images").mkdir(parents=True)
    (mars / "masks").mkdir()
    rows = []
    for k in range(4):
        img_id = f"NLA_3976815{k:02d}EDR"
        mask = np.full((64, 64), 255, np.uint8)
        mask[:32, :32] = 2  # quadrant 0: sand
        mask[:32, 32:] = 0  # quadrant 1: soil
        mask[32:, :32] = [1, 3][k % 2]  # quadrant 2: bedrock or big rock
        mask[32:, 32:48] = 0  # quadrant 3: half labelled -> dropped
        Image.fromarray(mask).save(mars / "masks" / f"{img_id}.png")
        Image.fromarray(skdata.gravel()[:64, k * 64 : (k + 1) * 64]).convert("RGB").save(
            mars / "images" / f"{img_id}.jpg"
        )
        rows.append({"id": img_id, "image": f"images/{img_id}.jpg", "mask": f"masks/{img_id}.png", "split": "train"})
    pd.DataFrame(rows).to_csv(mars / "manifest.csv", index=False)
    pav = root / "pavements"
    tex = skdata.brick()
    for c, folder in enumerate(
        ("asphalt", "cobblestone", "compacted", "grass", "gravel", "ground", "paving stones", "sett")
    ):
        (pav / folder).mkdir(parents=True)
        for i in range(3):
            patch = tex[i * 40 : i * 40 + 80, c * 40 : c * 40 + 100]
            if folder == "grass":  # a colour photo: green
                patch = np.dstack([patch // 3, patch, patch // 2])
            Image.fromarray(patch).save(pav / folder / f"{i}.png")
    return mars, pav


def test_terrain11_rules_manifest_and_determinism(tmp_path):
    mars, pav = _fake_sources(tmp_path)
    info = build_terrain11(mars, pav, tmp_path / "a", per_class=None, seed=1)
    assert info["class_counts"]["mars-sand"] == 4 and info["class_counts"]["mars-bedrock"] == 4
    assert all(info["class_counts"][c] == 3 for c in CLASSES[3:])
    m = pd.read_csv(tmp_path / "a" / "manifest.csv")
    assert set(m.columns) >= {"file", "class", "source", "crop_box", "group", "sand", "soil", "bedrock", "big_rock"}
    sand = m[m["class"] == "mars-sand"]
    assert (sand["sand"] >= 0.9).all() and (sand["crop_box"] == "0 0 32 32").all()
    assert not m["file"].str.contains("_q3").any()
    ds = load_image_folder(tmp_path / "a")
    assert ds.images.shape[1:] == (128, 128) and len(set(ds.groups)) < len(ds.groups)  # quadrants share groups
    build_terrain11(mars, pav, tmp_path / "b", per_class=None, seed=1)

    def digest(d):
        return {str(p.relative_to(d)): hashlib.sha256(p.read_bytes()).hexdigest() for p in d.rglob("*") if p.is_file()}

    assert digest(tmp_path / "a") == digest(tmp_path / "b")
    small = build_terrain11(mars, pav, tmp_path / "c", per_class=2, seed=1)
    assert set(small["class_counts"].values()) == {2}


def test_terrain11_in_colour_keeps_the_earth_photos_colour_and_the_draw(tmp_path):
    mars, pav = _fake_sources(tmp_path)
    build_terrain11(mars, pav, tmp_path / "grey", per_class=None, seed=1)
    info = build_terrain11(mars, pav, tmp_path / "rgb", per_class=None, seed=1, color="rgb")
    assert info["color"] == "rgb"
    assert (
        pd.read_csv(tmp_path / "rgb" / "manifest.csv")["file"].tolist()
        == pd.read_csv(tmp_path / "grey" / "manifest.csv")["file"].tolist()
    )
    grass = np.asarray(Image.open(next((tmp_path / "rgb" / "grass").iterdir())))
    assert grass.shape == (128, 128, 3) and grass[..., 1].mean() > grass[..., 0].mean() + 20
    sand = np.asarray(Image.open(next((tmp_path / "rgb" / "mars-sand").iterdir())).convert("RGB")).astype(int)
    assert np.abs(sand[..., 0] - sand[..., 1]).max() <= 1  # NAVCAM frames stay grey
    assert load_image_folder(tmp_path / "rgb", color="rgb").images.shape[1:] == (128, 128, 3)
    with pytest.raises(Exception, match="expected one of gray, rgb"):
        build_terrain11(mars, pav, tmp_path / "x", color="sepia")
    assert not (tmp_path / "x").exists()


def test_terrain11_from_the_public_data(tmp_path):
    root = _shared("ai4mars").parent
    _shared("deep-pavements")
    info = build_terrain11(
        root / "ai4mars", root / "deep-pavements", tmp_path / "t", per_class=3, seed=0, skip_bad=True
    )
    assert info["class_counts"] == {c: 3 for c in CLASSES}
    assert (tmp_path / "t" / "contact_sheet.png").stat().st_size > 10_000
