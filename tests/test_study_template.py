"""A new study is one file: a study registered here, and nowhere else, gets a working command group (evaluate, fit,
score, predict, with its declared option), a section of ``deepterra reproduce`` and an ONNX export."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from types import SimpleNamespace
from typing import Annotated

import numpy as np
import pytest

from cli_helpers import run_cli
from deepterra.evaluation.protocol import Protocol
from deepterra.models.onnx import read_onnx
from deepterra.paths import atomic_open
from deepterra.studies.base import STUDIES, Section, Study, register_study
from deepterra.studies.common import score_classes
from deepterra.studies.options import ANSWERING, TRAINING, Opt

CLASSES = ["inside", "outside"]


def _points(path: Path, n: int = 240, seed: int = 0) -> Path:
    """Points in the plane, labelled by whether they lie inside the unit circle, in 12 groups of 20."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1.5, 1.5, (n, 2)).astype(np.float32)
    y = (np.hypot(X[:, 0], X[:, 1]) > 1).astype(int)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, X=X, y=y, groups=np.arange(n) // 20)
    return path


class PointsStudy(Study):
    """The throwaway study: inside or outside the unit circle, from a point's (scaled) coordinates."""

    name, kind = "points", "points"
    summary = "Points inside or outside the unit circle (a test's study)."
    models, inputs = ("logreg", "gbm", "dnn"), ("xy",)
    default_models, default_inputs = ("logreg", "gbm"), ("xy",)
    default_fit = ("gbm", "xy")
    data_help = "an .npz file of X (n, 2), y and groups"
    predict_columns = "CSV: row, class, p_<class>…"
    input_builder = "the rows of X, multiplied by meta['scale']"
    title = "Points"

    def __init__(self, scale: Annotated[float, Opt("multiply the coordinates by this", (*TRAINING, *ANSWERING))] = 1.0):
        self.scale = scale

    def load(self, data, everything=False):
        with np.load(data) as f:
            return SimpleNamespace(name="points", source=str(data), X=f["X"], y=f["y"], groups=f["groups"])

    def build(self, ds, kind, everything=False):
        return SimpleNamespace(X=ds.X * self.scale, y=ds.y, groups=ds.groups, describe=lambda: {"scale": self.scale})

    def classes(self, ds):
        return list(CLASSES)

    def labels(self, inp, classes):
        return inp.y

    def groups(self, inp):
        return inp.groups

    def protocol(self, runs, seed):
        return Protocol(runs=runs, split="grouped", seed=seed)

    def model_meta(self, ds, inp):
        return {"classes": list(CLASSES), "scale": self.scale}

    def score(self, model_dir, data):
        est, meta = self.load_model(model_dir)
        ds = self.load(data)
        return score_classes(ds.y, est.predict(ds.X * meta["scale"]), meta["classes"])

    def predict(self, model_dir, data, out, min_confidence=None):
        est, meta = self.load_model(model_dir)
        proba = est.predict_proba(self.load(data).X * meta["scale"])
        with atomic_open(Path(out), newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["row", "class", *(f"p_{c}" for c in meta["classes"])])
            for i, p in enumerate(proba):
                w.writerow([i, meta["classes"][int(p.argmax())], *(f"{v:.4f}" for v in p)])
        return Path(out)

    def caption(self, doc):
        return f"Points inside or outside the unit circle: {doc.dataset['n_samples']} points."

    @classmethod
    def sections(cls, profile, data, out):
        return [Section("points", data=_points(out / "data" / "points.npz"), models=("logreg",), inputs=None, runs=2)]


@pytest.fixture
def points_study():
    """The study registered for one test, then gone (with its command group): other tests see the built-in ones."""
    from deepterra.cli import app
    from deepterra.cli.studies import GROUPS

    register_study(PointsStudy)
    yield PointsStudy
    STUDIES.pop(PointsStudy.name)
    group = GROUPS.pop(PointsStudy.name, None)
    app.registered_groups[:] = [g for g in app.registered_groups if g.typer_instance is not group]


def test_a_study_registered_in_one_file_gets_its_commands_and_export(points_study, tmp_path, capsys, monkeypatch):
    data = _points(tmp_path / "points.npz")
    code, out, _ = run_cli(["points", "evaluate", "--help"], capsys, monkeypatch)
    assert code == 0 and "--scale" in out and "--models" in out and "logreg,gbm" in out  # declared once, generated
    code, _, err = run_cli(
        ["points", "evaluate", "--data", data, "--out", tmp_path / "ev", "--runs", "2", "--scale", "2", "--quiet"],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    doc = json.loads((tmp_path / "ev" / "results.json").read_text())
    assert doc["study"] == "points" and [r["model"] for r in doc["results"]] == ["logreg", "gbm"]
    assert doc["inputs"] == {"xy": {"scale": 2.0}} and doc["protocol"]["runs"] == 2
    assert (tmp_path / "ev" / "accuracy.png").exists() and doc["dataset"]["baseline"]["accuracy"] > 0.5

    model = tmp_path / "model"
    code, out, err = run_cli(
        ["points", "fit", "--data", data, "--out", model, "--scale", "2", "--quiet"], capsys, monkeypatch
    )
    assert code == 0 and "saved gbm (xy)" in out, err
    code, out, err = run_cli(["points", "score", "--model", model, "--data", data, "--json"], capsys, monkeypatch)
    assert code == 0, err
    assert json.loads(out)["accuracy"] > 0.9 and json.loads(out)["classes"] == CLASSES

    onnx_file = tmp_path / "points.onnx"
    code, _, err = run_cli(["export", model, "--out", onnx_file], capsys, monkeypatch)
    assert code == 0, err
    assert read_onnx(onnx_file)[1]["input_builder"] == PointsStudy.input_builder
    rows = {}
    for name, given in (("folder", model), ("onnx", onnx_file)):
        code, _, err = run_cli(
            ["points", "predict", "--model", given, "--data", data, "--out", tmp_path / f"{name}.csv"],
            capsys,
            monkeypatch,
        )
        assert code == 0, err
        rows[name] = list(csv.DictReader((tmp_path / f"{name}.csv").open()))
    assert [r["class"] for r in rows["folder"]] == [r["class"] for r in rows["onnx"]]

    code, _, err = run_cli(
        ["points", "evaluate", "--data", data, "--out", tmp_path / "x", "--models", "svm"], capsys, monkeypatch
    )
    assert code == 2 and "--models: unknown svm; expected one of logreg, gbm, dnn" in err  # the parameter, as its flag
    code, _, err = run_cli(
        ["points", "fit", "--data", data, "--out", tmp_path / "y", "--model", "svm"], capsys, monkeypatch
    )
    assert code == 2 and "--model: unknown svm; expected one of logreg, gbm, dnn" in err  # fit's own option


def test_the_study_gets_a_reproduce_section(points_study, tmp_path, monkeypatch):
    from deepterra.app import reproduce as rp

    # only this study: the report is built from what the registry holds
    monkeypatch.setattr(rp, "load_studies", lambda: {"points": points_study})
    doc = rp.reproduce(profile="demo", out=tmp_path / "report", show_progress=False, warn=lambda m: None)
    assert [s.study for s in doc.beyond] == ["points"] and doc.studies == []
    html = (tmp_path / "report" / "report.html").read_text()
    assert "Points inside or outside the unit circle: 240 points." in html
    assert (tmp_path / "report" / "runs" / "points").is_dir()


PLUGIN = """
from deepterra.studies.base import Study, register_study


@register_study
class PluggedStudy(Study):
    name, kind, summary, commands = "plugged", "plugged", "A study an installed package adds.", ()
"""


def test_an_installed_package_adds_its_study_through_an_entry_point(tmp_path, monkeypatch):
    import importlib.metadata

    from deepterra.errors import DeepterraWarning
    from deepterra.studies import registry

    (tmp_path / "plugged_study.py").write_text(PLUGIN)
    monkeypatch.syspath_prepend(str(tmp_path))

    def entry_points(group):
        assert group == registry.ENTRY_POINTS
        return [importlib.metadata.EntryPoint("plugged", module, group) for module in modules]

    monkeypatch.setattr(importlib.metadata, "entry_points", entry_points)
    try:
        modules = ["plugged_study"]
        registry._load_plugins.cache_clear()
        studies = registry.load_studies()
        assert list(studies)[:4] == ["slip", "terrain", "proprio", "terrain-map"] and "plugged" in studies
        modules = ["no_such_study_module"]
        registry._load_plugins.cache_clear()
        with pytest.warns(DeepterraWarning, match=r"study plugin plugged \(no_such_study_module\) left out: cannot be"):
            assert "slip" in registry.load_studies()  # the built-in studies still there
    finally:
        STUDIES.pop("plugged", None)
        registry._load_plugins.cache_clear()
