"""The single-wheel simulator: physical sanity of the terramechanics, the testbed's files, bad parameters."""

import hashlib

import numpy as np
import pytest
from scipy import integrate

from cli_helpers import run_cli
from deepterra.data.tabular import load_logs
from deepterra.errors import DeepterraError
from deepterra.sim import terramechanics as tm
from deepterra.sim.presets import SOILS, WHEELS
from deepterra.sim.terramechanics import WheelTable, contact_forces, replace, solve_sinkage
from deepterra.sim.testbed import Testbed, simulate

SLIPS = np.linspace(0.0, 0.9, 10)
# The soil sim calibrate fits to the CMU rig: every 3-D term switched on.
RIG_FIT = SOILS["cmu-rig"]


#: Each soil on the wheel and load it describes: the rig's fit is of a 58 mm wheel under about 20 N.
ON = {"cmu-rig": ("k10-mini-grouser", 20.0)}


@pytest.mark.parametrize("soil", sorted(SOILS))
def test_drawbar_pull_rises_with_slip_and_traction_falls_with_load(soil):
    wheel, load = ON.get(soil, ("msl", 550.0))
    s, w = SOILS[soil], WHEELS[wheel]
    _, dp, _, torque, _ = solve_sinkage(np.full_like(SLIPS, load), SLIPS, s, w)
    assert (np.diff(dp) > 0).all() and (np.diff(torque) > 0).all()
    loads = load * np.array([0.4, 0.7, 1.4])
    z, dp_l, *_ = solve_sinkage(loads, np.full(3, 0.3), s, w)
    assert (np.diff(z) > 0).all(), "sinkage rises with load"
    assert (np.diff(dp_l / loads) < 0).all(), "drawbar-pull coefficient falls with load"
    dp0 = solve_sinkage(loads, np.zeros(3), s, w).drawbar_pull
    assert (np.diff(dp0) < 0).all(), "at zero slip, more load means more motion resistance"


@pytest.mark.parametrize("soil", sorted(SOILS))
def test_vertical_force_balance_holds(soil):
    loads = np.array([100.0, 550.0, 900.0])
    z, *_, W = solve_sinkage(loads, np.array([0.1, 0.5, 0.9]), SOILS[soil], WHEELS["msl"])
    np.testing.assert_allclose(W, loads, rtol=1e-4)
    assert (z > 0).all() and (z < WHEELS["msl"].radius).all()


@pytest.mark.parametrize("slip, slip_angle", [(0.4, 0.0), (-0.6, 0.0), (0.3, 0.8), (-1.0, 1.5)])
def test_contact_integral_has_converged(monkeypatch, slip, slip_angle):
    s, w = RIG_FIT, WHEELS["k10-mini-grouser"]
    coarse = np.array(contact_forces(0.03, slip, s, w, slip_angle))
    monkeypatch.setattr(tm, "N_GAUSS", 400)
    fine = np.array(contact_forces(0.03, slip, s, w, slip_angle))
    np.testing.assert_allclose(coarse, fine, rtol=1e-3, atol=1e-3 * np.abs(fine).max())


def _wong_reece(z, s, soil, wheel):
    """Straight running after Wong & Reece (1967), by adaptive quadrature: the reference for beta = 0."""
    r, b, rs = wheel.radius, wheel.width, wheel.shear_radius
    t1 = np.arccos(1 - z / r)
    t2 = -soil.rebound * t1
    tm_ = (soil.a0 + (soil.a1 if s >= 0 else soil.a2) * abs(s)) * t1
    n = soil.n + (soil.n1 if s >= 0 else soil.skid_n1) * abs(s)
    k = (soil.k_c / b + soil.k_phi) * r**n
    q = 1 / (1 - s) if s >= 0 else 1 + s  # r omega / v

    def sigma(t):
        e = t if t >= tm_ else t1 - (t - t2) / (tm_ - t2) * (t1 - tm_)
        return k * max(np.cos(e) - np.cos(t1), 0.0) ** n

    def tau(t):
        # the slip velocity r omega - v cos(u) over the time the rim took to turn from t1 to t, dt = du / omega
        j = rs * integrate.quad(lambda u: 1 - np.cos(u) / q, t, t1)[0]
        return np.sign(j) * (soil.c + sigma(t) * np.tan(np.radians(soil.phi_deg))) * (1 - np.exp(-abs(j) / soil.K))

    quad = lambda f: integrate.quad(f, t2, t1, points=[tm_], limit=200)[0]  # noqa: E731
    return (
        r * b * quad(lambda t: sigma(t) * np.cos(t) + tau(t) * np.sin(t)),
        r * b * quad(lambda t: tau(t) * np.cos(t) - sigma(t) * np.sin(t)),
        rs * rs * b * quad(tau),
    )


@pytest.mark.parametrize("slip", [0.0, 0.3, 0.8, -0.4])
def test_zero_slip_angle_is_the_longitudinal_model(slip):
    c = contact_forces(0.025, slip, RIG_FIT, WHEELS["k10-mini-grouser"], 0.0)
    assert c.lateral_force == 0.0
    ref = _wong_reece(0.025, slip, RIG_FIT, WHEELS["k10-mini-grouser"])
    np.testing.assert_allclose([c.load, c.drawbar_pull, c.torque], ref, rtol=2e-3, atol=1e-3 * abs(ref[0]))


def test_lateral_force_turns_with_the_slip_angle_and_braking_pulls_back():
    w = WHEELS["k10-mini-grouser"]
    beta = np.radians([-60.0, -30.0, 30.0, 60.0])
    st = solve_sinkage(20.0, 0.3, RIG_FIT, w, beta)
    np.testing.assert_allclose(st.lateral_force[:2], -st.lateral_force[:1:-1], rtol=1e-6)
    assert (st.lateral_force[2:] > 0).all() and st.lateral_force[3] > st.lateral_force[2]
    np.testing.assert_allclose(st.sinkage[:2], st.sinkage[:1:-1], rtol=1e-6)  # the side does not matter
    braked = solve_sinkage(20.0, np.array([-0.9, -0.5, -0.2]), RIG_FIT, w, np.radians([0.0, 30.0, 60.0])[:, None])
    assert (braked.drawbar_pull < 0).all(), "a braked wheel is pushed back, steered or not"
    for angle in (0.0, 45.0, 90.0):
        z = solve_sinkage(np.array([10.0, 20.0, 30.0]), 0.2, RIG_FIT, w, np.radians(angle)).sinkage
        assert (np.diff(z) > 0).all(), f"more load, more sinkage at {angle} deg"


def test_table_look_up_error_is_negligible():
    s, w = SOILS["mars-drift"], WHEELS["msl"]
    table = WheelTable.build(s, w, load=(110.0, 1650.0), slip=(-0.05, 0.99))
    rng = np.random.default_rng(0)
    slip, load = rng.uniform(0.0, 0.95, 200), rng.uniform(300.0, 1200.0, 200)
    z, dp, _, t, _ = solve_sinkage(load, slip, s, w)
    zt, dpt, _, tt, _ = table(slip, load)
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
        (lambda: Testbed(slip_angles=(0.0, 120.0)), "slip angles"),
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
    code, _, err = run_cli(
        ["data", "simulate", "single-wheel", "--out", tmp_path / "o", "--slip-angle", "0,fifteen"], capsys, monkeypatch
    )
    assert code == 2 and "--slip-angle" in err and len(err.strip().splitlines()) == 1
    code, _, err = run_cli(
        ["data", "simulate", "single-wheel", "--out", tmp_path / "o", "--slip-angle", "100"], capsys, monkeypatch
    )
    assert code == 2 and "slip angles" in err and not (tmp_path / "o").exists()


def test_calibrate_refuses_impossible_folds_before_fitting(tmp_path, capsys, monkeypatch):
    from conftest import _shared

    args = ["sim", "calibrate", "--data", _shared("cmu-single-wheel"), "--out", tmp_path / "cal", "--quiet"]
    code, _, err = run_cli([*args, "--folds", "1"], capsys, monkeypatch)
    assert code == 2 and "folds 1" in err and "63" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "cal").exists()


def test_calibration_holds_out_conditions_and_writes_the_table_and_figures(tmp_path):
    from conftest import _shared
    from deepterra.sim.calibrate import MODELS, calibrate, condition_folds

    folder = _shared("cmu-single-wheel")
    rep = calibrate(folder, tmp_path / "cal", folds=2, max_nfev=4)  # a few steps: the files, not the fit
    for wheel in ("smooth", "grouser"):
        assert (tmp_path / "cal" / f"calibration_{wheel}.png").stat().st_size > 20_000
        r = rep["wheels"][wheel]
        assert r["n_trials"] == 189 and r["n_conditions"] == 63
        held = r["held_out"]
        assert held["longitudinal"]["lateral_force"]["r2"] < 0, "no lateral force is worse than the mean"
        assert held["3-D"]["lateral_force"]["r2"] > held["longitudinal"]["lateral_force"]["r2"]
        assert set(r["held_out_by_slip_angle"]["3-D"]) == {"0", "15", "30", "45", "60", "75", "90"}
    table = (tmp_path / "cal" / "holdout.md").read_text()
    assert all(f"| {w} | {m} |" in table for w in ("smooth", "grouser") for m in MODELS)
    # Whole conditions are held out: no (slip, slip angle) cell lands in two folds.
    from deepterra.data.cmu import load_cmu_trials

    trials = load_cmu_trials(folder)
    trials["fold"] = condition_folds(trials, 5, 0)
    assert (trials.groupby(["wheel", "vry", "slip_angle"])["fold"].nunique() == 1).all()
    assert trials["fold"].nunique() == 5


def test_simulated_runs_are_steered_and_braked(tmp_path):
    tb = Testbed(seconds=20.0, load=20.0, skid=True, slip_angles=(0.0, 45.0))
    out = simulate(tmp_path / "s", RIG_FIT, WHEELS["k10-mini-grouser"], tb, runs=2)
    import pandas as pd

    straight, steered = (pd.read_csv(out / f"run_0{i}.csv") for i in range(2))
    assert (straight["slip_angle"] == 0).all() and (steered["slip_angle"] == 45).all()
    assert np.abs(straight["lateral_force"]).max() == 0 and (steered["lateral_force"] > 0).all()
    assert steered["sinkage"].mean() > straight["sinkage"].mean()
    braked = straight["slip"] < -0.2
    assert braked.any() and (straight.loc[braked, "drawbar_pull"] < 0).all()
