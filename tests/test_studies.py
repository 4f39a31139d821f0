"""Every study has one shape: registered by name, the same contract, a CLI group and a report section."""

import numpy as np
import pytest

from cli_helpers import run_cli
from deepterra.documents import StudyResults
from deepterra.errors import DeepterraError
from deepterra.models.registry import ALIASES, registered
from deepterra.studies.base import Study
from deepterra.studies.registry import get_study, load_studies


def test_every_study_is_registered_and_keeps_the_contract():
    studies = load_studies()
    assert list(studies)[:5] == ["slip", "terrain", "proprio", "terrain-map", "motion"]  # the report's order
    assert {n for n, cls in studies.items() if cls.paper_title} == {"slip", "terrain"}  # the paper's two
    for name, cls in studies.items():
        assert cls.name == name
        # a class study fills the template's hooks; one that owns its pipeline (motion: paths, not classes) its
        # run, fit, score and predict; the terrain mapper (reached through terrain) its fit and predict
        hooks = ("load", "build", "classes", "labels", "groups", "protocol", "model_meta", "score", "caption")
        if cls.run is not Study.run:
            hooks = ("load", "run", "fit", "score", "predict", "result_lines")
        for hook in hooks if cls.commands else ("fit", "predict"):
            assert getattr(cls, hook) is not getattr(Study, hook), (name, hook)
        assert set(cls.default_models) <= set(cls.models), name
        assert set(cls.registry_names()) <= set(registered()) | set(ALIASES), name
        assert set(cls.default_inputs) <= set(cls.inputs), name
        assert cls.input_builder, name  # what export records


@pytest.mark.parametrize("name", ["slip", "terrain", "proprio"])
def test_the_cli_has_a_group_for_every_study(name, capsys, monkeypatch):
    code, out, _ = run_cli([name, "--help"], capsys, monkeypatch)
    assert code == 0 and "evaluate" in out and "fit" in out and "score" in out and "predict" in out


def test_unknown_study_models_and_inputs_are_refused():
    with pytest.raises(DeepterraError, match="unknown study 'slp'"):
        get_study("slp")
    with pytest.raises(DeepterraError, match="models: unknown cnn1"):
        get_study("proprio").run("unused", models=["cnn1"])  # a 2-D image CNN cannot read signal logs
    with pytest.raises(DeepterraError, match="inputs: unknown hog"):
        get_study("slip").run("unused", inputs=["hog"])


def test_a_study_is_configured_where_its_samples_are_decided():
    with pytest.raises(DeepterraError, match="group 'day'"):
        get_study("slip", group="day")
    with pytest.raises(DeepterraError, match="protocol 'folds'"):
        get_study("proprio", protocol="folds")
    saved = get_study("proprio").for_model({"window": 50, "stride": 5})  # a saved model's windows, not the defaults
    assert (saved.window_span.samples(), saved.stride_span.samples()) == (50, 5)


def test_the_report_section_comes_from_the_study(tmp_path):
    from deepterra.report.figures import study_figures

    doc = StudyResults.from_json(
        {
            "study": "proprio",
            "protocol": {"split": "grouped", "runs": 1, "group": "experiment"},
            "inputs": {},
            "dataset": {
                "name": "b",
                "n_samples": 4,
                "window_samples": 10,
                "n_experiments": 2,
                "classes": ["a", "c"],
                "class_counts": {"a": 2, "c": 2},
                "published": {"CNN": 0.94},
            },
            "results": [
                {
                    "model": "gbm",
                    "input": "proprio",
                    "accuracy_mean": 0.5,
                    "accuracy_std": 0.0,
                    "accuracies": [0.5],
                    "balanced_accuracy_mean": 0.5,
                    "macro_f1_mean": 0.5,
                    "baseline": {"accuracy": 0.5},
                    "confusion": [[1, 1], [1, 1]],
                    "train_seconds": [1.0],
                    "test_seconds": [0.1],
                    "history": None,
                }
            ],
        }
    )
    study = get_study("proprio")
    assert "CNN 94.00 %" in study.caption(doc)
    figures = study.report_figures(doc, {p.name: p for p in study_figures(doc, tmp_path)})
    assert [cap.split(" — ")[0] for cap, _ in figures][:2] == [
        "Terrain from proprioception",
        "Terrain from proprioception: confusion matrix of GBM (proprio)",
    ]
    assert all(p.exists() for _, p in figures) and np.all([p.suffix == ".png" for _, p in figures])


def test_the_evaluation_bar_moves_with_each_epoch_of_a_net_and_ends_at_every_run():
    from deepterra.evaluation.protocol import Protocol
    from deepterra.studies.common import run_grid
    from deepterra.studies.options import RunOptions

    class Bar:  # records what a rich Progress would be told
        def __init__(self):
            self.completed = []

        def add_task(self, description, total):
            self.total = total

        def update(self, task, completed=None, description=None):
            if completed is not None:
                self.completed.append(completed)

    rng = np.random.default_rng(0)
    y = np.arange(60) % 3
    X = (rng.standard_normal((60, 4)) + y[:, None]).astype(np.float32)
    bar = Bar()
    run_grid(
        [("svm", "x"), ("dnn", "x")], {"x": X}, y, None, Protocol(runs=2, split="random"), 3, bar, RunOptions(epochs=4)
    )
    assert bar.total == 4
    assert bar.completed == sorted(bar.completed) and bar.completed[-1] == 4
    assert {1, 2} <= set(bar.completed) and 2.25 in bar.completed and 3.75 in bar.completed  # svm runs; dnn epochs


def test_a_log_that_is_not_a_terminal_gets_a_line_per_finished_run(log_folder, tmp_path, capsys, monkeypatch):
    """rich redraws its bar in place, which a file or a CI log never shows: there each finished run is a line."""
    from cli_helpers import run_cli

    code, _, err = run_cli(
        [
            "slip",
            "evaluate",
            "--data",
            log_folder,
            "--out",
            tmp_path / "ev",
            "--runs",
            "3",
            "--models",
            "svm,dnn",
            "--inputs",
            "raw",
            "--epochs",
            "2",
        ],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    runs = [line for line in err.splitlines() if " · run " in line and " done (" in line]
    assert [line.split(": ")[-1].split(" done")[0] for line in runs] == [f"{k}/6" for k in range(1, 7)], err
    assert runs[0].startswith("svm · raw · grouped · run 1/3") and "dnn · raw" in runs[-1]


def test_a_long_svm_is_announced_up_front_with_what_bounds_it(monkeypatch):
    import warnings

    from deepterra.errors import DeepterraWarning
    from deepterra.studies import common

    monkeypatch.setattr(common, "SVM_ESTIMATE_ABOVE", 200)
    monkeypatch.setattr(common, "SVM_PROBE", 100)
    rng = np.random.default_rng(0)
    X, y = rng.normal(size=(600, 4)), np.arange(600) % 3
    splits = [(np.arange(400), np.arange(400, 600))] * 2
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        minutes = common.warn_svm_cost([("svm", "raw"), ("gbm", "raw")], {"raw": X}, y, splits)
        assert common.warn_svm_cost([("gbm", "raw")], {"raw": X}, y, splits) is None
    assert minutes > 0 and len(caught) == 1 and issubclass(caught[0].category, DeepterraWarning)
    assert "up to 400 samples" in str(caught[0].message) and "max_samples bounds it" in str(caught[0].message)
