import numpy as np
import pytest

from deepterra.data.signals import Run, SignalDataset, SlipClasses
from deepterra.errors import DeepterraError
from deepterra.features.signals import build_inputs, choose_signals, sliding_variance, trailing_windows


def test_sliding_variance_matches_naive_trailing_variance():
    x = np.random.default_rng(1).standard_normal(500) * 3 + 1000  # offset tests conditioning
    for w in (1, 5, 37):
        naive = np.array([np.var(x[max(0, i - w + 1) : i + 1]) for i in range(len(x))])
        np.testing.assert_allclose(sliding_variance(x, w), naive, rtol=1e-7, atol=1e-9)


def test_features_are_causal():
    rng = np.random.default_rng(2)
    x = rng.standard_normal(200)
    y = x.copy()
    y[150:] = rng.standard_normal(50) * 10
    np.testing.assert_array_equal(sliding_variance(x, 10)[:150], sliding_variance(y, 10)[:150])
    np.testing.assert_array_equal(trailing_windows(x[:, None], 8)[:150], trailing_windows(y[:, None], 8)[:150])


def test_trailing_windows_end_at_each_sample_and_pad_with_first():
    x = np.arange(6, dtype=float)[:, None]
    w = trailing_windows(x, 3)
    assert w.shape == (6, 3, 1)
    assert w[0, :, 0].tolist() == [0, 0, 0]
    assert w[4, :, 0].tolist() == [2, 3, 4]


def test_slip_classes_boundaries_follow_the_paper():
    c = SlipClasses()
    assert c.classify(np.array([0.0, 0.3, 0.3001, 0.6, 0.6001, 1.0])).tolist() == [0, 0, 1, 1, 2, 2]
    assert SlipClasses((0.5,), ("low", "high")).classify(np.array([0.2, 0.7])).tolist() == [0, 1]
    with pytest.raises(ValueError):
        SlipClasses((0.6, 0.3))


def test_stand_ins_are_chosen_and_named():
    chosen = choose_signals({"current", "accel_x", "accel_z", "pitch"})
    assert chosen["torque"] == "current"
    assert chosen["gyro_y"].startswith("d(pitch)/dt")
    assert "accelerometer" in choose_signals({"torque", "accel_x", "accel_z"})["gyro_y"]
    with pytest.raises(DeepterraError, match="accel_z"):
        choose_signals({"torque", "accel_x", "gyro_y"})


def _dataset():
    n = 50
    t = np.arange(n) * 0.1
    ch = {"torque": -np.ones(n), "accel_x": np.arange(n, dtype=float), "gyro_y": np.zeros(n), "accel_z": np.ones(n)}
    slip = np.full(n, np.nan)
    slip[20:] = 0.5
    return SignalDataset("t", [Run("r", t, ch, slip)])


def test_filtered_inputs_use_history_of_unlabelled_samples():
    inp = build_inputs(_dataset(), "filtered", n_w=4, select=lambda run: run.has_slip)
    assert inp.X.shape == (30, 4)
    assert (inp.X[:, 0] == 1).all()  # |torque|
    np.testing.assert_allclose(inp.X[:, 1], np.var([0, 1, 2, 3]))  # full window already at sample 20
    assert (inp.slip == 0.5).all()  # only the selected samples, and no label in the input
    windows = build_inputs(_dataset(), "window", width=5, select=lambda run: run.has_slip)
    assert windows.X.shape == (30, 5, 4)
