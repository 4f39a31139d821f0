"""The proprio input, the project's models (gbm, tcn), regression of slip, and the no-ground-truth rule,
on generated skid-steer logs."""

import json

import numpy as np
import pandas as pd
import pytest

from cli_helpers import run_cli
from deepterra.data.signals import Run, SignalDataset
from deepterra.data.tabular import load_logs
from deepterra.errors import DeepterraError
from deepterra.features.signals import INPUTS, build_inputs, proprio_channels
from deepterra.features.streaming import StreamingInputs
from deepterra.online import OnlineSlipEstimator

R, B = 0.3, 0.8  # wheel radius and track width [m]


def skid_steer_log(n: int = 200, seed: int = 0, hz: float = 20.0) -> pd.DataFrame:
    """A skid-steer drive whose slip shows where the physics says it should: the body turns and moves less
    than the wheels claim (IMU yaw rate and centripetal acceleration below the odometry's)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / hz
    slip = np.clip(0.45 + 0.4 * np.sin(2 * np.pi * t / (n / hz / 1.5) + seed), 0.0, 1.0)
    wl = 3.0 + 0.5 * np.sin(t) + 0.05 * rng.standard_normal(n)
    wr = 4.0 + 0.5 * np.cos(t) + 0.05 * rng.standard_normal(n)
    v_odom, w_odom = R * (wl + wr) / 2, R * (wr - wl) / B
    v, w = (1 - slip) * v_odom, (1 - 0.8 * slip) * w_odom
    return pd.DataFrame(
        {
            "time": t,
            "cmd_l": wl + 0.3 * slip,
            "cmd_r": wr + 0.3 * slip,
            "wl": wl,
            "wr": wr,
            "ax": np.gradient(v, t) + 0.05 * rng.standard_normal(n),
            "ay": v * w + 0.05 * rng.standard_normal(n),
            "az": 9.81 + 0.2 * slip * rng.standard_normal(n),
            "yaw": np.cumsum(w) / hz,
            "il": 10 + 20 * slip + rng.standard_normal(n),
            "ir": 11 + 20 * slip + rng.standard_normal(n),
            "gps_speed": v,
            "slip": slip,
        }
    )


TOML = f"""[log]
wheel_radius = {R}
track_width = {B}
[channels]
cmd_speed_left = "cmd_l"
cmd_speed_right = "cmd_r"
wheel_speed_left = "wl"
wheel_speed_right = "wr"
accel_x = "ax"
accel_y = "ay"
accel_z = "az"
yaw = "yaw"
current_left = "il"
current_right = "ir"
ground_speed = "gps_speed"
"""


@pytest.fixture
def skid_folder(tmp_path):
    folder = tmp_path / "husky"
    folder.mkdir()
    for k in range(4):
        skid_steer_log(seed=k).to_csv(folder / f"drive{k}.csv", index=False)
    (folder / "deepterra.toml").write_text(TOML)
    return folder


def test_proprio_channels_come_from_the_log_and_its_physics(skid_folder):
    ds = load_logs(skid_folder)
    inp = build_inputs(ds, "proprio", width=8)
    assert {
        "wheel_speed_left",
        "odom_speed",
        "odom_yaw_rate",
        "yaw_rate_from_yaw",
        "tracking_error_left",
        "yaw_rate_ratio",
        "centripetal_speed_ratio",
        "current_difference",
        "dv_gap",
    } <= set(inp.channels)
    assert "ground_speed" not in inp.channels and "yaw" not in inp.channels
    assert inp.X.shape[1:] == (8, len(inp.channels)) and np.isfinite(inp.X).all()
    # the odometry the loader derived is ideal differential drive
    run, log = ds.runs[0], skid_steer_log(seed=0)
    np.testing.assert_allclose(run.channels["odom_speed"], R * (log.wl + log.wr) / 2)
    np.testing.assert_allclose(run.channels["odom_yaw_rate"], R * (log.wr - log.wl) / B)


def test_no_input_uses_a_label_source(skid_folder):
    ds = load_logs(skid_folder)
    assert {"gps_speed", "slip"} <= ds.label_sources
    for kind in INPUTS:
        try:
            inp = build_inputs(ds, kind)
        except DeepterraError:  # the paper's inputs need signals this log may lack; the rule is about what runs
            continue
        assert inp.sources and not set(inp.sources) & ds.label_sources, kind


def test_a_ground_truth_channel_is_refused_where_a_loader_marks_it():
    n = 50
    ch = {"accel_x": np.random.default_rng(0).standard_normal(n), "odom_speed": np.ones(n)}
    ds = SignalDataset(
        "t",
        [Run("r", np.arange(n) * 0.1, ch, np.full(n, 0.2))],
        sources={"accel_x": ["ax"], "odom_speed": ["icp_vel_x"]},
        label_sources=frozenset({"icp_vel_x"}),
    )
    with pytest.raises(DeepterraError, match="ground truth.*icp_vel_x"):
        build_inputs(ds, "proprio")


@pytest.mark.parametrize(
    "roles",
    [
        (
            "wheel_speed_left",
            "wheel_speed_right",
            "cmd_speed_left",
            "cmd_speed_right",
            "accel_x",
            "accel_y",
            "gyro_z",
            "odom_speed",
            "odom_yaw_rate",
        ),
        (
            "wheel_speed",
            "cmd_speed",
            "accel_x",
            "accel_y",
            "yaw",
            "odom_speed",
            "odom_yaw_rate",
            "current_left",
            "current_right",
            "voltage_left",
            "voltage_right",
        ),
    ],
)
def test_streaming_proprio_equals_batch(roles):
    rng = np.random.default_rng(1)
    n = 90
    t = np.cumsum(rng.uniform(0.04, 0.06, n))
    ch = {r: rng.standard_normal(n) + 2 for r in roles}
    if "yaw" in ch:
        ch["yaw"] = np.angle(np.exp(1j * np.cumsum(rng.uniform(0, 0.8, n))))  # wraps at ±pi
    ds = SignalDataset("t", [Run("r", t, ch, np.full(n, 0.5))])
    batch = build_inputs(ds, "proprio", width=7)
    stream = StreamingInputs("proprio", width=7, channels=proprio_channels(set(roles)))
    online = np.stack([stream.push(t[i], {r: ch[r][i] for r in roles}) for i in range(n)])
    np.testing.assert_allclose(online, batch.X, rtol=1e-4, atol=1e-4)


def test_proprio_bad_input_names_what_is_missing(tmp_path, capsys, monkeypatch):
    df = pd.DataFrame({"time": np.arange(40) * 0.1, "torque": np.linspace(1, 2, 40), "slip": np.linspace(0, 1, 40)})
    only_ground = tmp_path / "nothing.csv"
    df.assign(ground_speed=np.linspace(0, 1, 40)).drop(columns="torque").to_csv(only_ground, index=False)
    code, _, err = run_cli(
        [
            "slip",
            "evaluate",
            "--data",
            only_ground,
            "--out",
            tmp_path / "o",
            "--models",
            "gbm",
            "--inputs",
            "proprio",
            "--no-learning-curve",
            "--quiet",
        ],
        capsys,
        monkeypatch,
    )
    assert code == 2 and "input proprio" in err and "no proprioceptive channel" in err
    short = tmp_path / "short.csv"
    df.assign(accel_x=np.sin(np.arange(40))).to_csv(short, index=False)
    code, _, err = run_cli(
        [
            "slip",
            "evaluate",
            "--data",
            short,
            "--out",
            tmp_path / "o",
            "--models",
            "gbm",
            "--inputs",
            "proprio",
            "--window",
            "64",
            "--no-learning-curve",
            "--quiet",
        ],
        capsys,
        monkeypatch,
    )
    assert code == 2 and "--window 64 is longer than every run" in err
    constant = tmp_path / "constant.csv"
    df.assign(accel_x=0.0).to_csv(constant, index=False)
    code, _, err = run_cli(
        ["slip", "evaluate", "--data", constant, "--out", tmp_path / "o", "--no-learning-curve", "--quiet"],
        capsys,
        monkeypatch,
    )
    assert code == 2 and "constant.csv" in err and "'accel_x'" in err and "constant" in err
    assert not (tmp_path / "o").exists()


def test_evaluate_proprio_gbm_tcn_session_split_with_metrics(skid_folder, tmp_path, capsys, monkeypatch):
    out = tmp_path / "ev"
    code, _, err = run_cli(
        [
            "slip",
            "evaluate",
            "--data",
            skid_folder,
            "--out",
            out,
            "--models",
            "gbm,tcn,svm",
            "--inputs",
            "proprio,filtered",
            "--group",
            "session",
            "--runs",
            "1",
            "--epochs",
            "2",
            "--no-learning-curve",
            "--quiet",
        ],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    res = json.loads((out / "results.json").read_text())
    assert res["protocol"]["group"] == "session" and res["target"] == "class"
    assert res["inputs"]["proprio"]["window"] == 32 and "odom_speed" in res["inputs"]["proprio"]["channels"]
    assert "gps_speed" not in res["inputs"]["proprio"]["sources"]
    counts = np.array(list(res["dataset"]["class_counts"].values()))
    assert np.isclose(res["dataset"]["baseline"]["accuracy"], counts.max() / counts.sum())
    for r in res["results"]:
        assert 0 <= r["balanced_accuracy_mean"] <= 1 and 0 <= r["macro_f1_mean"] <= 1
        assert 0 <= r["ece_mean"] <= 1 and sum(r["reliability"]["count"]) == sum(r["n_test"])
        assert set(r["baseline"]) == {"accuracy", "balanced_accuracy", "macro_f1"}
    assert (out / "reliability.png").stat().st_size > 1000


def test_regression_target_reports_errors_and_derived_classes(skid_folder, tmp_path, capsys, monkeypatch):
    out = tmp_path / "reg"
    code, _, err = run_cli(
        [
            "slip",
            "evaluate",
            "--data",
            skid_folder,
            "--out",
            out,
            "--models",
            "gbm,svm,tcn",
            "--inputs",
            "proprio",
            "--target",
            "slip",
            "--runs",
            "2",
            "--epochs",
            "2",
            "--no-learning-curve",
            "--quiet",
        ],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    res = json.loads((out / "results.json").read_text())
    assert res["target"] == "slip"
    for r in res["results"]:
        assert r["mae_mean"] >= 0 and r["rmse_mean"] >= r["mae_mean"] and r["r2_mean"] <= 1
        assert np.array(r["confusion"]).sum() == sum(r["n_test"])  # classes of the predicted slip
    gbm = next(r for r in res["results"] if r["model"] == "gbm")
    assert gbm["mae_mean"] < 0.15  # the generated slip is visible in the channels; a constant guess errs ~0.25


def test_leave_one_out_holds_out_each_group(skid_folder, tmp_path, capsys, monkeypatch):
    out = tmp_path / "loo"
    code, _, err = run_cli(
        [
            "slip",
            "evaluate",
            "--data",
            skid_folder,
            "--out",
            out,
            "--models",
            "gbm",
            "--inputs",
            "proprio",
            "--split",
            "leave-one-out",
            "--group",
            "session",
            "--calibration",
            "none",  # the splits are what is tested: a calibrated fit is 4 fits
            "--no-learning-curve",
            "--quiet",
        ],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    res = json.loads((out / "results.json").read_text())
    r = res["results"][0]
    assert r["held_out"] == [f"drive{k}.csv" for k in range(4)] and len(r["accuracies"]) == 4
    assert res["protocol"]["runs"] == 4  # the runs made, not --runs
    code, _, err = run_cli(
        [
            "slip",
            "evaluate",
            "--data",
            skid_folder,
            "--out",
            out,
            "--models",
            "gbm",
            "--inputs",
            "proprio",
            "--group",
            "terrain",
            "--no-learning-curve",
            "--quiet",
        ],
        capsys,
        monkeypatch,
    )
    assert code == 2 and "terrain" in err


@pytest.mark.parametrize("model,target", [("gbm", "class"), ("tcn", "class"), ("gbm", "slip")])
def test_online_proprio_model_matches_predict(skid_folder, tmp_path, capsys, monkeypatch, model, target):
    folder = tmp_path / "m"
    code, _, err = run_cli(
        [
            "slip",
            "fit",
            "--data",
            skid_folder,
            "--model",
            model,
            "--input",
            "proprio",
            "--window",
            "12",
            "--epochs",
            "2",
            "--target",
            target,
            "--out",
            folder,
            *(["--calibration", "none"] if model == "gbm" else []),  # tcn's calibration is answered online too
            "--quiet",
        ],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    assert not list(folder.glob("*.pkl"))
    new = tmp_path / "new"
    new.mkdir()
    log = skid_steer_log(80, seed=7)
    log.to_csv(new / "drive.csv", index=False)
    (new / "deepterra.toml").write_text(TOML)
    code, _, err = run_cli(
        ["slip", "predict", "--model", folder, "--data", new, "--out", tmp_path / "p.csv"], capsys, monkeypatch
    )
    assert code == 0, err
    batch = pd.read_csv(tmp_path / "p.csv")
    run = load_logs(new).runs[0]
    est = OnlineSlipEstimator(folder)
    online = [est.update(run.time[i], {r: v[i] for r, v in run.channels.items()}) for i in range(len(run))]
    assert [c for c, _ in online] == batch["class"].tolist()
    column = "slip" if target == "slip" else "p_low"
    np.testing.assert_allclose([p[0] for _, p in online], batch[column], atol=2e-3)
    code, out, err = run_cli(["slip", "score", "--model", folder, "--data", new, "--json"], capsys, monkeypatch)
    assert code == 0, err
    assert ("mae" in json.loads(out)) == (target == "slip")


def test_run_label_agreement_counts_samples_in_their_runs_median_class():
    from deepterra.data.signals import SlipClasses
    from deepterra.studies.slip import run_label_agreement

    slip = np.array([0.1, 0.2, 0.7, 0.5, 0.5, 0.9])
    runs = np.array(["a", "a", "a", "b", "b", "b"])  # a: median 0.2 (low), b: median 0.5 (moderate)
    assert run_label_agreement(slip, runs, SlipClasses()) == 4 / 6
