"""The DRIVE loader on the real logs in ../shared/data/drive."""

import numpy as np
import pandas as pd

from deepterra.data.drive import SLIP_SUFFIX, load_drive
from deepterra.data.signals import SlipClasses
from deepterra.features.signals import build_inputs


def test_drive_slip_is_longitudinal_steady_state_and_in_range(drive_dir):
    ds = load_drive(drive_dir)
    assert len({r.session for r in ds.runs}) == len(list(drive_dir.glob(f"*{SLIP_SUFFIX}")))
    slip = np.concatenate([r.slip[r.has_slip] for r in ds.runs])
    assert len(slip) > 1000 and slip.min() >= 0 and slip.max() <= 1
    assert ds.dropped["slip_outside_0_1"] > 0 and "outside [0, 1]" in ds.notes[0]

    # recompute one run's slip straight from the file: against the measured wheels' rim speed (the paper's)
    run = next(r for r in ds.runs if r.has_slip.any())
    df = pd.read_csv(drive_dir / f"{run.session}{SLIP_SUFFIX}")
    step = int(run.run_id.rsplit("step", 1)[1])
    rows = df[df["calib_step"] == step]
    block = lambda base: rows[[f"{base}_{k}" for k in range(40)]].to_numpy().ravel()  # noqa: E731
    rim = 0.30 * (block("left_wheel_vel") + block("right_wheel_vel")) / 2
    icp = block("icp_vel_x")
    steady = np.repeat(rows["steady_state_mask"].to_numpy() > 0.5, 40)
    i = np.flatnonzero(run.has_slip)[0]
    assert steady[i] and abs(rim[i]) > 0.3
    assert np.isclose(run.slip[i], 1 - icp[i] / rim[i])
    assert np.allclose(run.channels["odom_speed"], rim)  # the odometry is the label's reference
    assert not run.has_slip[~steady].any()
    assert "slip_reference wheels" in ds.notes[0]


def test_drive_slip_against_the_powertrain_is_drives_own_idd_vel_x(drive_dir):
    ds = load_drive(drive_dir, slip_reference="powertrain")
    run = next(r for r in ds.runs if r.has_slip.any())
    df = pd.read_csv(drive_dir / f"{run.session}{SLIP_SUFFIX}")
    rows = df[df["calib_step"] == int(run.run_id.rsplit("step", 1)[1])]
    idd = rows[[f"idd_vel_x_{k}" for k in range(40)]].to_numpy().ravel()
    icp = rows[[f"icp_vel_x_{k}" for k in range(40)]].to_numpy().ravel()
    i = np.flatnonzero(run.has_slip)[0]
    assert np.isclose(run.slip[i], 1 - icp[i] / idd[i]) and np.allclose(run.channels["odom_speed"], idd)
    assert ds.sources["odom_speed"] == ["idd_vel_x"] and "slip_reference powertrain" in ds.notes[0]


def test_drive_inputs_name_their_stand_ins_and_never_use_the_icp(drive_dir):
    ds = load_drive(drive_dir)
    inp = build_inputs(ds, "filtered", select=lambda run: run.has_slip)
    assert "cmd_speed - wheel_speed" in inp.signals["torque"]
    assert "accelerometer" in inp.signals["gyro_y"]  # IMU-derived: the ICP pitch is ground truth
    assert np.isfinite(inp.X).all() and len(np.unique(SlipClasses().classify(inp.slip))) == 3
    assert "icp_vel_x" in ds.label_sources and "icp_pitch" in ds.label_sources
    for kind in ("filtered", "raw", "window", "proprio"):
        used = build_inputs(ds, kind).sources
        assert used and not set(used) & ds.label_sources, kind
        assert not any(c.startswith("icp") for c in used), kind


def test_drive_proprio_has_every_channel_and_the_derived_ones(drive_dir):
    inp = build_inputs(load_drive(drive_dir), "proprio", width=16)
    for name in (
        "wheel_speed_left",
        "cmd_speed_right",
        "gyro_z",
        "odom_speed",
        "odom_yaw_rate",
        "accel_y",
        "tracking_error_left",
        "yaw_rate_ratio",
        "centripetal_speed_ratio",
        "dv_gap",
    ):
        assert name in inp.channels, name
    assert inp.X.shape[1:] == (16, len(inp.channels)) and np.isfinite(inp.X).all()
    assert set(inp.terrains) == {"asphalt", "grass", "gravel", "ice", "sand"}  # what --group terrain holds out


def test_drive_current_takes_motor_current_and_pitch_gyro_from_the_raw_logs(drive_dir):
    from deepterra.data.drive import RAW_SUFFIX

    ds = load_drive(drive_dir, with_current=True)
    assert ds.name == "drive-current" and {"current", "gyro_y"} <= ds.roles
    assert all((drive_dir / f"{r.session}{RAW_SUFFIX}").exists() for r in ds.runs)
    inp = build_inputs(ds, "raw")
    assert inp.signals["torque"] == "current" and inp.signals["gyro_y"] == "gyro_y"
    # a labelled sample's current is one of the raw log's current values at the same accelerometer reading
    run = next(r for r in ds.runs if r.has_slip.any())
    i = int(np.flatnonzero(run.has_slip)[0])
    raw = pd.read_csv(drive_dir / f"{run.session}{RAW_SUFFIX}").iloc[1:]
    match = np.isclose(raw["imu_acceleration_x"], run.channels["accel_x"][i], atol=1e-9)
    expected = ((raw["left_wheel_current"] + raw["right_wheel_current"]) / 2)[match]
    assert np.isclose(expected, run.channels["current"][i]).any()
