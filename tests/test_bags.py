"""ROS 2 bags read directly: real bags written with rosbags' own writer (SQLite3 and MCAP storage, standard
sensor_msgs/Imu, sensor_msgs/JointState and nav_msgs/Odometry at different rates), read back end to end."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from rosbags.rosbag2 import StoragePlugin

from bag_helpers import TOML, TS, T, drive, write_bag
from cli_helpers import run_cli
from deepterra.data.sources import load_signal_dataset
from deepterra.errors import DeepterraError


@pytest.fixture(scope="module")
def bags(tmp_path_factory) -> Path:
    """Three drives: a SQLite3 bag, an MCAP bag and a bare .mcap file, with the mapping beside them."""
    root = tmp_path_factory.mktemp("bags") / "drives"
    root.mkdir()
    write_bag(root / "drive_sqlite", drive(seed=0))
    write_bag(root / "drive_mcap", drive(seed=1), StoragePlugin.MCAP)
    loose = write_bag(root.parent / "loose", drive(seed=2), StoragePlugin.MCAP)
    shutil.copy(next(loose.glob("*.mcap")), root / "drive_bare.mcap")
    (root / "deepterra.toml").write_text(TOML)
    return root


def test_both_storage_formats_and_a_bare_file_read_on_one_clock(bags):
    ds = load_signal_dataset(bags)
    assert [r.run_id for r in ds.runs] == ["drive_bare.mcap", "drive_mcap", "drive_sqlite"]
    written = drive(seed=0)
    run = ds.runs[2]
    assert set(run.channels) == {"torque", "wheel_speed", "accel_x", "accel_z", "gyro_y", "ground_speed"}
    assert run.meta["clock"] == "/imu/data" and run.meta["time"] == "header"
    assert np.allclose(np.diff(run.time), 1 / 200, atol=1e-6)  # the IMU's samples
    # every IMU sample carries the latest joint state at or before it: never a later one
    imu_t = np.array([t for t, _ in written["/imu/data"]])
    joint_t = np.array([t for t, _ in written["/wheel/state"]])
    effort = np.array([m.effort[0] for _, m in written["/wheel/state"]])
    odom_t = np.array([t for t, _ in written["/odom"]])
    first = int(np.searchsorted(imu_t, max(joint_t[0], odom_t[0])))  # samples before every topic spoke are dropped
    assert first == 1 and len(run) == len(imu_t) - first
    kept = imu_t[first : first + len(run)]
    held = effort[np.searchsorted(joint_t, kept, side="right") - 1]
    np.testing.assert_allclose(run.channels["torque"], held)
    assert run.has_slip.mean() > 0.9 and np.nanmax(run.slip) > 0.6 and np.nanmin(run.slip) < 0.3
    assert "header stamps" in ds.notes[0] and "/imu/data (200-200 Hz)" in ds.notes[0]
    assert ds.label_sources >= {"/odom:twist.twist.linear.x"}


def test_receive_time_is_the_bags_clock(bags, tmp_path):
    folder = tmp_path / "b"
    shutil.copytree(bags / "drive_mcap", folder / "drive_mcap")
    (folder / "deepterra.toml").write_text(TOML.replace('time = "header"', 'time = "receive"\nclock = "/wheel/state"'))
    run = load_signal_dataset(folder).runs[0]
    assert run.meta == {**run.meta, "time": "receive", "clock": "/wheel/state"}
    assert np.allclose(np.diff(run.time), 1 / 50, atol=1e-6)


def test_fit_on_bags_then_predict_a_bag_with_the_folder_and_its_onnx_export(bags, tmp_path, capsys, monkeypatch):
    model = tmp_path / "m"
    code, _, err = run_cli(
        [
            "slip",
            "fit",
            "--data",
            bags,
            "--model",
            "gbm",
            "--input",
            "proprio",
            "--window",
            "16",
            "--out",
            model,
            "--quiet",
        ],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    code, out, err = run_cli(
        ["slip", "score", "--model", model, "--data", bags / "drive_mcap", "--json"], capsys, monkeypatch
    )
    assert code == 0, err
    code, _, err = run_cli(["export", model, "--out", tmp_path / "m.onnx"], capsys, monkeypatch)
    assert code == 0, err
    answers = []
    for source in (model, tmp_path / "m.onnx"):
        code, _, err = run_cli(
            [
                "slip",
                "predict",
                "--model",
                source,
                "--data",
                bags / "drive_sqlite",
                "--config",
                bags / "deepterra.toml",
                "--out",
                tmp_path / "p.csv",
            ],
            capsys,
            monkeypatch,
        )
        assert code == 0, err
        answers.append(pd.read_csv(tmp_path / "p.csv"))
    assert answers[0]["class"].tolist() == answers[1]["class"].tolist()
    assert len(answers[0]) == len(load_signal_dataset(bags / "drive_sqlite", require_slip=False).runs[0])


def _one_bag(tmp_path: Path, toml: str = TOML, topics=None, storage=StoragePlugin.MCAP, raw=None) -> Path:
    folder = tmp_path / "one"
    folder.mkdir()
    write_bag(folder / "drive", topics or drive(seconds=2.0), storage, raw)
    (folder / "deepterra.toml").write_text(toml)
    return folder


def _truncate(folder: Path, suffix: str) -> None:
    storage = next((folder / "drive").glob(f"*{suffix}"))
    storage.write_bytes(storage.read_bytes()[: storage.stat().st_size // 3])


@pytest.mark.parametrize(
    "case,message",
    [
        ("missing topic", "no topic /wheel/status (for torque); the bag has /imu/data (sensor_msgs/msg/Imu)"),
        ("missing field", "has no field 'linear_accel' (for accel_x); fields are header, orientation"),
        ("index out of range", "effort has 1 values, expected index 3"),
        ("not a number", "header.frame_id is 'base_link', expected a finite number"),
        ("bad spec", "expected TOPIC:FIELD"),
        ("no header", 'has no header stamp: set time = "receive"'),
        ("undecodable", "cannot decode a sensor_msgs/msg/JointState message"),
        ("truncated mcap", "cannot read as a ROS 2 bag"),
        ("truncated sqlite", "cannot read as a ROS 2 bag"),
        ("time source", "expected header (message stamps) or receive"),
    ],
)
def test_bad_bags_get_one_line_naming_what_was_expected(case, message, tmp_path, capsys, monkeypatch):
    toml, topics, storage, raw = TOML, None, StoragePlugin.MCAP, None
    if case == "missing topic":
        toml = TOML.replace("/wheel/state:effort[0]", "/wheel/status:effort[0]")
    elif case == "missing field":
        toml = TOML.replace("linear_acceleration.x", "linear_accel.x")
    elif case == "index out of range":
        toml = TOML.replace("effort[0]", "effort[3]")
    elif case == "not a number":
        toml = TOML.replace("angular_velocity.y", "header.frame_id")
    elif case == "bad spec":
        toml = TOML.replace('"/imu/data:linear_acceleration.z"', '"imu linear_acceleration z"')
    elif case == "no header":
        topics = drive(seconds=2.0)
        topics["/wheel/torque"] = [
            (t, T["std_msgs/msg/Float64"](data=float(m.effort[0]))) for t, m in topics["/wheel/state"]
        ]
        toml = TOML.replace("/wheel/state:effort[0]", "/wheel/torque:data")
    elif case == "undecodable":
        raw = {"/wheel/state": lambda msg: TS.serialize_cdr(msg, msg.__msgtype__)[:10]}
    elif case == "truncated sqlite":
        storage = StoragePlugin.SQLITE3
    elif case == "time source":
        toml = TOML.replace('time = "header"', 'time = "stamp"')
    folder = _one_bag(tmp_path, toml, topics, storage, raw)
    if case.startswith("truncated"):
        _truncate(folder, ".mcap" if "mcap" in case else ".db3")
    out = tmp_path / "o"
    code, _, err = run_cli(
        ["slip", "evaluate", "--data", folder, "--models", "svm", "--out", out, "--no-learning-curve", "--quiet"],
        capsys,
        monkeypatch,
    )
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1, err
    assert not out.exists()


def test_a_bag_without_a_mapping_or_with_a_table_key_says_so(tmp_path):
    folder = _one_bag(tmp_path)
    (folder / "deepterra.toml").unlink()
    with pytest.raises(DeepterraError, match="needs a mapping of topics to roles"):
        load_signal_dataset(folder)
    log = tmp_path / "log.csv"
    pd.DataFrame({"time": [0, 1, 2], "torque": [1, 2, 3], "slip": [0.1, 0.2, 0.3]}).to_csv(log, index=False)
    (tmp_path / "deepterra.toml").write_text('[log]\nclock = "/imu/data"\n')
    with pytest.raises(DeepterraError, match="clock = '/imu/data' is for ROS 2 bags"):
        load_signal_dataset(log)
