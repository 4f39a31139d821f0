"""A robot's logs as its authors publish them, read without editing: ';'-delimited, a header row of names, then a row
of units and a row of short names, time in ms, a constant set speed (constant-speed trials), 32 Hz, one folder per
surface, and one run too short for a window. fit, evaluate and predict take them with the defaults."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from cli_helpers import run_cli
from deepterra.data.mapping import LogMapping
from deepterra.data.sources import load_terrain_dataset
from deepterra.errors import DataError, DataWarning

HZ = 32.0
#: Each surface shakes the robot at its own frequency and loads the motors differently: (Hz, amplitude, amps).
SURFACES = {"carpet": (3.0, 0.4, 1.2), "gravel": (7.0, 1.5, 2.4)}
NAMES = ["Time", "Motor current left", "Motor current right", "Acceleration X", "Acceleration Z", "Set speed"]
UNITS = ["ms", "A", "A", "m/s^2", "m/s^2", "m/s"]
SHORT = ["t", "iL", "iR", "ax", "az", "v_set"]
#: The mapping the user writes once, at the root: the header's long names.
TOML = """
[log]
time = "Time"
delimiter = ";"

[channels]
current_left = "Motor current left"
current_right = "Motor current right"
accel_x = "Acceleration X"
accel_z = "Acceleration Z"
cmd_speed = "Set speed"
"""


def trial(surface: str, seconds: float, speed: float, seed: int) -> np.ndarray:
    shake_hz, amp, amps = SURFACES[surface]
    rng = np.random.default_rng(seed)
    t = np.arange(0, seconds, 1 / HZ)
    shake = amp * np.sin(2 * np.pi * shake_hz * t + rng.uniform(0, 6)) + 0.2 * rng.standard_normal(len(t))
    return np.column_stack(
        [
            np.round(1000 * t),  # whole milliseconds, as the logger writes them
            amps + 0.1 * rng.standard_normal(len(t)),
            amps + 0.1 * rng.standard_normal(len(t)),
            0.3 * shake,
            9.81 + shake,
            np.full(len(t), speed),  # the set point: constant through the trial
        ]
    )


def write_trial(path: Path, values: np.ndarray) -> None:
    rows = [NAMES, UNITS, SHORT] + [[f"{v:g}" for v in row] for row in values]
    path.write_text("\n".join(";".join(r) for r in rows) + "\n")


@pytest.fixture
def robot(tmp_path) -> Path:
    root = tmp_path / "robot"
    for k, surface in enumerate(SURFACES):
        (root / surface).mkdir(parents=True)
        for e, speed in enumerate((0.2, 0.35, 0.5)):
            write_trial(root / surface / f"trial{e}.csv", trial(surface, 6.0, speed, seed=10 * k + e))
    write_trial(root / "gravel" / "aborted.csv", trial("gravel", 1.0, 0.2, seed=99))  # 32 samples < 1.7 s
    (root / "deepterra.toml").write_text(TOML)
    return root


def test_units_and_short_names_under_the_header_are_skipped_and_the_time_unit_read(robot):
    with pytest.warns(DataWarning, match=r"2 row\(s\) under the header read as units or names.*time in ms"):
        ds = load_terrain_dataset(robot)
    run = next(r for r in ds.runs if r.run_id == "carpet/trial0.csv")
    assert len(run) == 192 and run.time[1] == pytest.approx(0.031)  # ms read as such: 1/32 s, whole ms
    assert run.channels["cmd_speed"][0] == 0.2 and run.channels["current_left"][0] > 0
    assert any("under the header" in n for n in ds.notes)


def test_a_time_unit_or_header_rows_in_the_mapping_override_the_detection(robot):
    mapping = LogMapping.from_toml(robot / "deepterra.toml")
    seconds = LogMapping(**{**mapping.__dict__, "time_unit": "s"})
    ds = load_terrain_dataset(robot, seconds)
    assert ds.runs[0].time[1] == pytest.approx(31.0)  # told seconds: the ms numbers taken as they are
    one_row = LogMapping(**{**mapping.__dict__, "header_rows": 1})  # the short names row is then data
    with pytest.raises(DataError, match=r"row 3, column 'Time': 't', expected a finite number"):
        load_terrain_dataset(robot, one_row)


def test_a_measured_sensor_constant_in_some_runs_warns_and_in_every_run_is_refused(robot):
    for surface in SURFACES:
        for f in (robot / surface).glob("trial0.csv"):
            values = trial(surface, 6.0, 0.2, seed=5)
            values[:, 3] = 0.0  # accel_x unplugged for this trial
            write_trial(f, values)
    with pytest.warns(DataWarning, match=r"'Acceleration X' \(accel_x\) is constant in 2 of 7 runs"):
        load_terrain_dataset(robot)
    for f in robot.glob("*/*.csv"):
        values = trial("carpet", 6.0, 0.2, seed=5)
        values[:, 3] = 0.0
        write_trial(f, values)
    with pytest.raises(DataError, match=r"'Acceleration X' \(accel_x\) is constant in every one of the 7 runs"):
        load_terrain_dataset(robot)


def test_fit_evaluate_and_predict_take_the_logs_as_recorded(robot, tmp_path, capsys, monkeypatch):
    out = tmp_path / "eval"
    code, _, err = run_cli(
        ["proprio", "evaluate", "--data", robot, "--out", out, "--models", "gbm", "--runs", "2", "--quiet"],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    assert "under the header" in err and "left out 1 of 7 runs shorter than one window" in err
    assert "gravel/aborted.csv (32 samples)" in err
    ds = json.loads((out / "results.json").read_text())["dataset"]
    window = round(1.7 * ds["rate_hz"])  # the default in seconds, at the logs' measured rate
    assert (ds["window"], ds["window_samples"], ds["stride_samples"]) == ("1.7s", window, round(0.1 * ds["rate_hz"]))
    assert ds["short_runs_left_out"] == {"gravel/aborted.csv": 32} and ds["n_experiments"] == 6

    model = tmp_path / "model"
    code, _, err = run_cli(["proprio", "fit", "--data", robot, "--out", model, "--quiet"], capsys, monkeypatch)
    assert code == 0, err
    predicted = tmp_path / "new.csv"
    code, _, err = run_cli(
        ["proprio", "predict", "--model", model, "--data", robot / "carpet", "--out", predicted],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    assert (
        err.count(f"no deepterra.toml beside the logs; read {(robot / 'deepterra.toml').absolute()}") == 1
    )  # the root's
    rows = pd.read_csv(predicted)
    assert set(rows["experiment"]) == {f"trial{e}.csv" for e in range(3)}
    fitted = json.loads((model / "model.json").read_text())["meta"]  # fit's default, auto, chose the window
    assert fitted["window"] == round(float(fitted["auto"]["choice"]["settings"]["window"][:-1]) * ds["rate_hz"])
    assert len(rows) == 3 * ((192 - fitted["window"]) // round(0.1 * ds["rate_hz"]) + 1)


def test_no_run_long_enough_for_a_window_is_refused_naming_the_longest(robot, tmp_path, capsys, monkeypatch):
    code, _, err = run_cli(
        ["proprio", "evaluate", "--data", robot, "--out", tmp_path / "o", "--window", "10s", "--quiet"],
        capsys,
        monkeypatch,
    )
    assert code == 2 and "no run holds one window of 32" in err and "192 samples" in err
    assert not (tmp_path / "o").exists()
