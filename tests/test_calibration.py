"""Calibrated probabilities: fitted on a grouped inner split of the training side, better calibrated on data the model
never saw, saved with the model, inside its ONNX graph, and recorded (before and after) by the protocol."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cli_helpers import run_cli
from deepterra.evaluation.protocol import Protocol, evaluate, expected_calibration_error, reliability
from deepterra.models import create
from deepterra.models.calibration import (
    CALIBRATION_FOLDS,
    Isotonic,
    Temperature,
    calibrator_from_dict,
    out_of_fold_proba,
)
from deepterra.models.persist import load_model
from deepterra.models.splits import CALIBRATION_FRACTION, grouped_folds, inner_split
from deepterra.studies.common import make_factory
from deepterra.studies.options import RunOptions
from test_export import _fitted, _round_trip


def _noisy(n=1500, seed=0, groups_of=25):
    """Three classes from two informative features, a third of the labels drawn at random: an unpruned model is
    sure of answers that are often wrong."""
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, 6)).astype(np.float32)
    y = (X[:, 0] > 0).astype(int) + (X[:, 1] > 0.5)
    flip = rng.random(n) < 1 / 3
    y[flip] = rng.integers(0, 3, flip.sum())
    return X, y, np.arange(n) // groups_of


def _ece(proba, y):
    return expected_calibration_error(reliability(proba, y))


@pytest.mark.parametrize("method", ["temperature", "isotonic"])
def test_an_overconfident_model_is_better_calibrated_on_held_out_data(method):
    X, y, groups = _noisy()
    train, test = np.arange(1000), np.arange(1000, 1500)
    raw = create("gbm", n_classes=3, max_iter=300, max_leaf_nodes=63, l2_regularization=0.0)
    raw.fit(X[train], y[train], groups=groups[train])
    calibrated = create("gbm", n_classes=3, max_iter=300, max_leaf_nodes=63, l2_regularization=0.0)
    calibrated.calibration = method
    calibrated.fit(X[train], y[train], groups=groups[train])
    before, after = _ece(raw.predict_proba(X[test]), y[test]), _ece(calibrated.predict_proba(X[test]), y[test])
    assert before > 0.1  # the case is overconfident to begin with
    assert after < 0.6 * before  # a temperature shrinks how sure it is; it cannot undo the random third
    if method == "temperature":  # the same model, refitted: the same answers, only surer or less sure
        assert calibrated.calibrator_.temperature > 1
        np.testing.assert_array_equal(calibrated.predict(X[test]), raw.predict(X[test]))


def test_temperature_recovers_a_known_sharpening():
    rng = np.random.default_rng(0)
    logits = rng.normal(size=(4000, 4)) * 2
    true = np.exp(logits) / np.exp(logits).sum(1, keepdims=True)
    y = np.array([rng.choice(4, p=p) for p in true])
    sharp = np.exp(3 * logits) / np.exp(3 * logits).sum(1, keepdims=True)  # the model: three times too sure
    t = Temperature().fit(sharp, y)
    assert t.temperature == pytest.approx(3.0, rel=0.1)
    np.testing.assert_allclose(t.transform(sharp), true, atol=0.03)


def test_a_class_the_model_never_gives_keeps_probability_zero():
    proba = np.array([[0.7, 0.0, 0.3], [0.2, 0.0, 0.8]])
    for cal in (Temperature(2.0), Isotonic().fit(np.tile(proba, (20, 1)), np.tile([0, 2], 20))):
        out = cal.transform(proba)
        np.testing.assert_allclose(out.sum(1), 1)
        assert out[:, 1].max() < 1e-6


def test_isotonic_is_monotone_per_class_and_leaves_a_class_missing_from_validation_alone():
    rng = np.random.default_rng(0)
    p = rng.dirichlet([1, 1, 1], size=600)
    y = np.where(rng.random(600) < p[:, 0], 0, 1)  # class 2 never in the validation labels
    iso = Isotonic().fit(p, y)
    grid = np.linspace(0, 1, 101)
    for k in (0, 1):
        mapped = iso.base[k] + (np.clip(grid[:, None], iso.lower[k], iso.upper[k]) - iso.lower[k]) @ iso.slope[k]
        assert np.all(np.diff(mapped) >= -1e-12)
    identity = iso.base[2] + (np.clip(grid[:, None], iso.lower[2], iso.upper[2]) - iso.lower[2]) @ iso.slope[2]
    np.testing.assert_allclose(identity, grid)
    assert calibrator_from_dict(json.loads(json.dumps(iso.to_dict()))).transform(p) == pytest.approx(iso.transform(p))


def test_the_inner_split_keeps_each_group_on_one_side():
    X, y, groups = _noisy(groups_of=40)
    train, val = inner_split(y, groups, CALIBRATION_FRACTION, seed=3)
    assert not set(groups[train]) & set(groups[val])
    assert 0.1 < len(val) / len(y) < 0.35
    assert set(y[val]) == {0, 1, 2}


def test_grouped_folds_answer_every_sample_once_by_a_probe_that_never_saw_its_group():
    X, y, groups = _noisy(groups_of=40)
    folds = grouped_folds(y, groups, CALIBRATION_FOLDS, seed=3)
    assert len(folds) == CALIBRATION_FOLDS
    assert sorted(np.concatenate([v for _, v in folds]).tolist()) == list(range(len(y)))
    for train, val in folds:
        assert not set(groups[train]) & set(groups[val]) and set(y[val]) == {0, 1, 2}
    few = np.repeat([0, 1, 2], len(y) // 3 + 1)[: len(y)]  # three groups: three folds, each one group
    assert [len(set(few[v])) for _, v in grouped_folds(y, few, CALIBRATION_FOLDS, seed=0)] == [1, 1, 1]


def test_a_sample_whose_class_its_probe_never_saw_is_left_out_of_the_map():
    y = np.array([0, 0, 1, 1, 2, 2])
    folds = [(np.array([0, 1, 2, 3]), np.array([4, 5])), (np.array([2, 3, 4, 5]), np.array([0, 1]))]
    fitted = []

    class Probe:
        def raw_proba(self, X):
            return np.full((len(X), 3), 1 / 3)

    val, proba = out_of_fold_proba(lambda tr: fitted.append(tr) or Probe(), np.zeros((6, 1)), y, folds)
    assert val.tolist() == [] and proba.shape == (0, 0) and not fitted  # class 2, then 0, unseen: no probe needed
    folds[0] = (np.array([0, 2, 4, 5]), np.array([1, 3]))
    val, proba = out_of_fold_proba(lambda tr: Probe(), np.zeros((6, 1)), y, folds)
    assert val.tolist() == [1, 3] and proba.shape == (2, 3)


def test_a_model_without_a_split_of_its_own_is_probed_on_each_fold_then_refitted(monkeypatch):
    X, y, groups = _noisy(600)
    est = create("logreg", n_classes=3)
    est.calibration = "temperature"
    sizes = []
    original = type(est)._fit_model

    def counting(self, X, y, eval_set=None, groups=None):
        sizes.append(len(y))
        return original(self, X, y, eval_set, groups)

    monkeypatch.setattr(type(est), "_fit_model", counting)
    est.fit(X, y, groups=groups)
    assert len(sizes) == CALIBRATION_FOLDS + 1 and sizes[-1] == len(y)
    assert sum(len(y) - s for s in sizes[:-1]) == len(y)  # the probes leave out every sample once


@pytest.mark.parametrize("name,share", [("dtnet", 0.15), ("cnn1", CALIBRATION_FRACTION)])
def test_a_net_calibrates_on_the_split_it_holds_out_without_a_second_fit(name, share, monkeypatch):
    """dtnet's own early-stopping split; a paper net, which has none, holds one out only when it calibrates."""
    rng = np.random.default_rng(0)
    X = rng.normal(size=(120, 24, 24)).astype(np.float32)
    y = (X[:, :12].mean((1, 2)) > 0).astype(int)
    groups = np.arange(120) // 6
    if name == "cnn1":  # uncalibrated, it trains on everything, as the paper's
        assert not len(create(name, n_classes=2, epochs=1).fit(X, y, groups=groups).validation_)
    est = create(name, n_classes=2, epochs=2)
    est.calibration = "temperature"
    calls = []
    original = type(est)._fit_model
    monkeypatch.setattr(type(est), "_fit_model", lambda self, *a, **k: calls.append(1) or original(self, *a, **k))
    est.fit(X, y, groups=groups)
    assert len(calls) == 1 and est.calibrator_ is not None
    assert len(est.validation_) == pytest.approx(share * len(y), abs=12)
    assert not set(groups[est.validation_]) & set(np.delete(groups, est.validation_))
    assert est.temperature_ == 1.0  # the calibration holds the temperature, not the net


@pytest.mark.parametrize(
    "name,shape,params,method",
    [
        ("gbm", (32, 4), {}, "temperature"),
        ("gbm", (32, 4), {}, "isotonic"),
        ("svm", (4,), {"probability": False}, "isotonic"),
        ("logreg", (16,), {}, "temperature"),
        ("dnn", (4,), {}, "isotonic"),
        ("dtnet", (48, 48), {}, "temperature"),
    ],
)
def test_a_calibrated_model_answers_the_same_saved_and_exported(name, shape, params, method, tmp_path, monkeypatch):
    from deepterra.models.calibration import CalibratedProbabilities

    monkeypatch.setattr(CalibratedProbabilities, "calibration", method)  # as a study sets it on the models it makes
    est, X = _fitted(name, shape, 3, params, n=120)
    assert est.calibrator_ is not None and est.calibrator_.method == method
    folder, exported, path = _round_trip(est, tmp_path)
    X_new = np.random.default_rng(1).normal(size=X.shape).astype(np.float32)
    p = est.predict_proba(X_new)
    np.testing.assert_allclose(folder.predict_proba(X_new), p, atol=1e-9)
    assert np.abs(exported.predict_proba(X_new) - p).max() <= 1e-4
    top = np.sort(p, axis=1)
    clear = top[:, -1] - top[:, -2] > 1e-4  # isotonic plateaus tie classes: float32 breaks a tie its own way
    np.testing.assert_array_equal(exported.predict(X_new)[clear], p.argmax(1)[clear])
    assert json.loads((tmp_path / "model" / "model.json").read_text())["calibration"]["method"] == method
    assert load_model(path)[0].doc["calibration"]["method"] == method


def test_the_protocol_records_the_calibration_before_and_after():
    X, y, groups = _noisy(900)
    splits = Protocol(runs=2).splits(y, groups)
    doc = evaluate(
        make_factory("gbm", 3, 0, RunOptions(calibration="temperature"), max_leaf_nodes=63),
        X,
        y,
        splits,
        3,
        "gbm",
        "features",
        groups=groups,
    ).to_dict()
    assert doc["ece_uncalibrated_mean"] > doc["ece_mean"]
    assert (
        sum(doc["uncalibrated_reliability"]["count"])
        == sum(doc["reliability"]["count"])
        == sum(len(te) for _, te in splits)
    )
    plain = evaluate(
        make_factory("gbm", 3, 0, RunOptions(calibration="none")), X, y, splits, 3, "gbm", "features", groups=groups
    ).to_dict()
    assert "ece_uncalibrated_mean" not in plain and "uncalibrated_reliability" not in plain


def test_an_unknown_calibration_is_refused_in_one_line(tmp_path, capsys, monkeypatch):
    code, _, err = run_cli(
        [
            "slip",
            "evaluate",
            "--data",
            "sim",
            "--out",
            tmp_path / "o",
            "--models",
            "gbm",
            "--runs",
            "1",
            "--calibration",
            "platt",
            "--no-learning-curve",
            "--quiet",
        ],
        capsys,
        monkeypatch,
    )
    assert code == 2
    assert "calibration 'platt': expected one of none, temperature, isotonic" in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "o").exists()
