"""The single-wheel simulator: physical sanity of the terramechanics, the testbed's files, bad parameters."""

import hashlib

import numpy as np
import pytest

from cli_helpers import run_cli
from deepterra.data.tabular import load_logs
from deepterra.errors import DeepterraError
from deepterra.sim import terramechanics as tm
from deepterra.sim.presets import SOILS, WHEELS
from deepterra.sim.terramechanics import WheelTable, contact_forces, replace, solve_sinkage
from deepterra.sim.testbed import Testbed, simulate

SLIPS = np.linspace(0.0, 0.9, 10)


@pytest.mark.parametrize("soil", sorted(SOILS))
def test_drawbar_pull_rises_with_slip_and_traction_falls_with_load(soil):
    s, w = SOILS[soil], WHEELS["msl"]
    _, dp, torque, _ = solve_sinkage(np.full_like(SLIPS, 550.0), SLIPS, s, w)
    assert (np.diff(dp) > 0).all() and (np.diff(torque) > 0).all()
    loads = np.array([200.0, 400.0, 800.0])
    z, dp_l, _, _ = solve_sinkage(loads, np.full(3, 0.3), s, w)
    assert (np.diff(z) > 0).all(), "sinkage rises with load"
    assert (np.diff(dp_l / loads) < 0).all(), "drawbar-pull coefficient falls with load"
    if soil != "cmu-rig":  # the fitted soil's high cohesion gives Wong-Reece traction even at zero slip
        _, dp0, _, _ = solve_sinkage(loads, np.zeros(3), s, w)
        assert (np.diff(dp0) < 0).all(), "at zero slip, more load means more motion resistance"


@pytest.mark.parametrize("soil", sorted(SOILS))
def test_vertical_force_balance_holds(soil):
    loads = np.array([100.0, 550.0, 900.0])
    z, _, _, W = solve_sinkage(loads, np.array([0.1, 0.5, 0.9]), SOILS[soil], WHEELS["msl"])
    np.testing.assert_allclose(W, loads, rtol=1e-4)
    assert (z > 0).all() and (z < WHEELS["msl"].radius).all()


def test_contact_integral_has_converged(monkeypatch):
    s, w = SOILS["dry-sand"], WHEELS["msl"]
    coarse = np.array(contact_forces(0.03, 0.4, s, w))
    monkeypatch.setattr(tm, "N_THETA", 4001)
    fine = np.array(contact_forces(0.03, 0.4, s, w))
    np.testing.assert_allclose(coarse, fine, rtol=1e-3)


def test_table_look_up_error_is_negligible():
    s, w = SOILS["mars-drift"], WHEELS["msl"]
    table = WheelTable.build(s, w, load=(110.0, 1650.0), slip=(-0.05, 0.99))
    rng = np.random.default_rng(0)
    slip, load = rng.uniform(0.0, 0.95, 200), rng.uniform(300.0, 1200.0, 200)
    z, dp, t, _ = solve_sinkage(load, slip, s, w)
    zt, dpt, tt = table(slip, load)
    assert np.abs(tt - t).max() < 0.01 * np.abs(t).max()
    assert np.abs(dpt - dp).max() < 0.01 * np.abs(dp).max()
    assert np.abs(zt - z).max() < 0.01 * z.max()


def test_same_seed_same_bytes_and_loads_without_flags(tmp_path):
    tb = Testbed(seconds=20.0)
    a = simulate(tmp_path / "a", SOILS["mars-drift"], WHEELS["msl"], tb, runs=2, seed=3)
    b = simulate(tmp_path / "b", SOILS["mars-drift"], WHEELS["msl"], tb, runs=2, seed=3)
    c = simulate(tmp_path / "c", SOILS["mars-drift"], WHEELS["msl"], tb, runs=2, seed=4)
    digest = lambda d: {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(d.iterdir())}  # noqa: E731
    assert digest(a) == digest(b)
    assert digest(a)["run_00.csv"] != digest(c)["run_00.csv"]
    ds = load_logs(a)
    assert len(ds.runs) == 2 and {"torque", "accel_x", "accel_z", "gyro_y"} <= ds.roles
    slip = np.concatenate([r.slip[r.has_slip] for r in ds.runs])
    assert len(slip) > 0.8 * 2 * 2000 and slip.min() >= 0 and slip.max() <= 1


def test_vibration_and_torque_grow_with_slip(tmp_path):
    ds = load_logs(simulate(tmp_path / "s", SOILS["mars-drift"], WHEELS["msl"], Testbed(seconds=60.0), runs=2))
    slip = np.concatenate([r.slip for r in ds.runs])
    az = np.concatenate([r.channels["accel_z"] - r.channels["accel_z"].mean() for r in ds.runs])
    tq = np.concatenate([r.channels["torque"] for r in ds.runs])
    low, high = slip < 0.3, slip > 0.6
    assert az[high].std() > 1.5 * az[low].std()
    assert tq[high].mean() > tq[low].mean()


@pytest.mark.parametrize(
    "make, name",
    [
        (lambda: replace(SOILS["dry-sand"], k_phi=-1.0), "k_phi"),
        (lambda: replace(SOILS["dry-sand"], phi_deg=95.0), "phi_deg"),
        (lambda: replace(WHEELS["msl"], width=0.0), "width"),
        (lambda: replace(WHEELS["msl"], spokes=3), "spokes"),
        (lambda: Testbed(slip_max=1.2), "slip sweep"),
        (lambda: Testbed(slip_min=-0.3), "slip sweep"),
    ],
)
def test_impossible_parameters_are_named(make, name):
    with pytest.raises(DeepterraError, match=name):
        make()


def test_cli_rejects_bad_preset_and_config(tmp_path, capsys, monkeypatch):
    code, _, err = run_cli(
        ["data", "simulate", "single-wheel", "--out", tmp_path / "o", "--soil", "cheese"], capsys, monkeypatch
    )
    assert code == 2 and "cheese" in err and "dry-sand" in err
    cfg = tmp_path / "c.toml"
    cfg.write_text("[soil]\nK = -0.01\n")
    code, _, err = run_cli(
        ["data", "simulate", "single-wheel", "--out", tmp_path / "o", "--config", cfg], capsys, monkeypatch
    )
    assert code == 2 and "K" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_calibration_on_the_cmu_rig_beats_the_uncalibrated_preset(tmp_path):
    from conftest import _shared
    from deepterra.data.cmu import load_cmu_trials
    from deepterra.sim.calibrate import calibrate, predict

    folder = _shared("cmu-single-wheel")
    rep = calibrate(folder, tmp_path / "cal")
    assert (tmp_path / "cal" / "calibration.png").stat().st_size > 10_000
    trials = load_cmu_trials(folder)
    trials = trials[(trials["beta"] == 0) & (trials["slip"] >= 0) & (trials["wheel"] == "grouser")]
    dp0, _ = predict(SOILS["dry-sand"], WHEELS["k10-mini-grouser"], trials)
    before = np.sqrt(((dp0 - trials["drawbar_pull"]) ** 2).mean())
    after = rep["wheels"]["grouser"]["train"]["drawbar_pull"]["rmse"]
    assert after < before
    assert rep["wheels"]["grouser"]["n_test"] > 0 and np.isfinite(rep["wheels"]["grouser"]["test"]["sinkage"]["rmse"])
