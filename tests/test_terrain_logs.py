"""Terrain from any robot's proprioception: a folder per terrain (CSV, Parquet, ROS 2 bags) or a label column, its
own column names through deepterra.toml, windows in seconds on one checked clock, per-drive scores, the answer
smoothed along a drive, and the refusals — on logs generated here in layouts that are not BorealTC's."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from cli_helpers import run_cli
from deepterra.data.signals import Run
from deepterra.data.sources import load_terrain_dataset
from deepterra.data.timebase import Span, common_rate, resample
from deepterra.errors import DeepterraError
from deepterra.evaluation.drives import smooth_proba
from deepterra.studies.proprio import ProprioStudy, WindowSelection

#: Each terrain shakes the robot at its own frequency and loads the motors differently: (Hz, amplitude, amps).
TERRAINS = {"grass": (9.0, 1.5, 20.0), "gravel": (4.0, 0.8, 30.0), "tiles": (2.0, 0.3, 8.0)}
#: This robot's own column names (time in ms), mapped in the folder's deepterra.toml.
TOML = """
[log]
time = "t_ms"
time_unit = "ms"

[channels]
accel_x = "imu_ax"
accel_z = "imu_az"
gyro_y = "imu_gy"
current_left = "motor_l"
current_right = "motor_r"
"""


def drive(terrain: str, seconds: float = 8.0, hz: float = 100.0, seed: int = 0) -> pd.DataFrame:
    shake_hz, amp, amps = TERRAINS[terrain]
    rng = np.random.default_rng(seed)
    t = np.arange(0, seconds, 1 / hz)
    shake = amp * np.sin(2 * np.pi * shake_hz * t + rng.uniform(0, 6)) + 0.2 * rng.standard_normal(len(t))
    return pd.DataFrame(
        {
            "t_ms": np.round(1000 * t, 3),
            "imu_ax": 0.3 * shake,
            "imu_az": 9.81 + shake,
            "imu_gy": 0.1 * rng.standard_normal(len(t)),
            "motor_l": amps + rng.standard_normal(len(t)),
            "motor_r": amps + rng.standard_normal(len(t)),
        }
    )


def terrain_folders(root: Path, fmt: str = "csv", runs: int = 3, seed: int = 0) -> Path:
    for k, terrain in enumerate(TERRAINS):
        (root / terrain).mkdir(parents=True)
        for e in range(runs):
            df = drive(terrain, seed=seed + 10 * k + e)
            if fmt == "parquet":
                df.to_parquet(root / terrain / f"run{e}.parquet")
            else:
                df.to_csv(root / terrain / f"run{e}.csv", index=False)
    (root / "deepterra.toml").write_text(TOML)
    return root


@pytest.fixture
def folders(tmp_path) -> Path:
    return terrain_folders(tmp_path / "robot")


def test_a_folder_per_terrain_reads_csv_and_parquet_alike(folders, tmp_path):
    csv = load_terrain_dataset(folders)
    pq = load_terrain_dataset(terrain_folders(tmp_path / "pq", "parquet"))
    assert [r.run_id for r in csv.runs] == [f"{t}/run{e}.csv" for t in TERRAINS for e in range(3)]
    assert [r.meta["terrain"] for r in pq.runs] == [t for t in TERRAINS for _ in range(3)]
    np.testing.assert_allclose(csv.runs[4].channels["current_left"], pq.runs[4].channels["current_left"])
    assert set(csv.runs[0].channels) == {"accel_x", "accel_z", "gyro_y", "current_left", "current_right"}
    assert abs(common_rate(csv.runs) - 100) < 1e-6


def test_evaluate_in_seconds_smoothed_with_a_strip_per_drive(folders, tmp_path, capsys, monkeypatch):
    out = tmp_path / "out"
    monkeypatch.setenv("COLUMNS", "220")  # the table on one line a row
    code, _, err = run_cli(
        [
            "proprio",
            "evaluate",
            "--data",
            folders,
            "--out",
            out,
            "--models",
            "gbm",
            "--runs",
            "2",
            "--window",
            "1s",
            "--stride",
            "0.25s",
            "--smooth",
            "2s",
            "--quiet",
        ],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    doc = json.loads((out / "results.json").read_text())
    ds = doc["dataset"]
    assert (ds["window_samples"], ds["stride_samples"], ds["window"], ds["stride"]) == (100, 25, "1s", "0.25s")
    assert ds["classes"] == sorted(TERRAINS) and "published" not in ds
    drives = doc["results"][0]["drives"]
    held = set(drives["per_group"])
    assert held <= {f"{t}/run{e}.csv" for t in TERRAINS for e in range(3)} and len(held) >= 3
    for g, d in drives["per_group"].items():
        assert len(d["pred"]) == (800 - 100) // 25 + 1 and d["class"] == sorted(TERRAINS).index(g.split("/")[0])
    assert drives["smoothed"]["seconds"] == 2.0 and len(drives["smoothed"]["runs"]) == 2
    assert "smoothed" in err and (out / "drives.png").stat().st_size > 0


def test_bags_in_terrain_folders(tmp_path):
    from rosbags.rosbag2 import StoragePlugin

    from test_bags import TOML as BAG_TOML
    from test_bags import drive as bag_drive
    from test_bags import write_bag

    root = tmp_path / "bags"
    for k, terrain in enumerate(("sand", "rock")):
        (root / terrain).mkdir(parents=True)
        write_bag(root / terrain / "drive0", bag_drive(seconds=3.0, seed=k), StoragePlugin.MCAP)
    (root / "deepterra.toml").write_text(BAG_TOML)
    ds = load_terrain_dataset(root)
    assert [(r.run_id, r.meta["terrain"]) for r in ds.runs] == [("rock/drive0", "rock"), ("sand/drive0", "sand")]
    assert ProprioStudy().classes(ds) == ["rock", "sand"]


def labelled_log(path: Path, change_at: int, n: int = 1000, seed: int = 0) -> None:
    """One drive that goes from grass onto gravel at sample ``change_at``, labelled in a 'surface' column."""
    a, b = drive("grass", n / 100, seed=seed), drive("gravel", n / 100, seed=seed + 1)
    df = pd.concat([a.iloc[:change_at], b.iloc[change_at:]])
    df["surface"] = ["grass"] * change_at + ["gravel"] * (n - change_at)
    df.to_csv(path, index=False)


def test_a_label_column_labels_each_sample_and_windows_across_a_change_are_dropped(tmp_path):
    folder = tmp_path / "labelled"
    folder.mkdir()
    for k in range(3):
        labelled_log(folder / f"drive{k}.csv", change_at=500, seed=k)
    (folder / "deepterra.toml").write_text(TOML.replace('time_unit = "ms"', 'time_unit = "ms"\nterrain = "surface"'))
    ds = load_terrain_dataset(folder)
    assert list(np.unique(ds.runs[0].terrain)) == ["grass", "gravel"] and "surface" in ds.label_sources
    study = ProprioStudy(window=100, stride=50)
    inp = study.build(ds, "signals")
    # windows end at 99, 149, …, 999: 19 a drive; only the one ending at 549 (from 450) spans the change
    assert study.selection.straddling == 3 and len(inp.time) == 3 * 18
    assert "surface" not in inp.sources and list(inp.terrains[:10]) == ["grass"] * 9 + ["gravel"]


def test_window_selection_by_hand():
    n = 1000
    run = Run(
        "r",
        np.arange(n) / 100.0,
        {"accel_x": np.random.default_rng(0).normal(size=n)},
        np.full(n, np.nan),
        labels={"terrain": np.array(["a"] * 500 + ["b"] * 500, dtype=object)},
    )
    sel = WindowSelection(100, 50, None)
    keep = sel(run)
    assert sel.straddling == 1 and keep.sum() == 18 and not keep[549] and keep[499] and keep[599]


def test_spans_parse_samples_and_seconds():
    assert Span.parse("1.7s", "window").samples(100.0) == 170
    assert Span.parse("1.7s", "window").samples(20.0) == 34
    assert Span.parse("250ms", "window").samples(400.0) == 100
    assert Span.parse(170, "window").samples() == 170 and Span.parse("32", "window").samples(7.0) == 32
    for bad in ("1.5", "fast", "-2s", ""):
        with pytest.raises(DeepterraError, match="expected a number of samples|whole"):
            Span.parse(bad, "window")


def test_smoothing_is_causal_and_per_drive_by_hand():
    proba = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 1.0], [1.0, 0.0]])
    groups = np.array(["a", "a", "a", "b"])
    time = np.array([0.0, 1.0, 2.0, 0.0])
    out = smooth_proba(proba, groups, time, 1.5)
    # each window: the mean of its drive's windows in (t - 1.5, t]: t=1 takes 0 and 1, t=2 takes 1 and 2
    np.testing.assert_allclose(out, [[1, 0], [0.5, 0.5], [0, 1], [1, 0]])


def test_mixed_sample_rates_are_refused_or_resampled(folders, tmp_path, capsys, monkeypatch):
    slow = drive("grass", hz=50.0, seed=99)
    slow.to_csv(folders / "grass" / "slow.csv", index=False)
    code, _, err = run_cli(
        [
            "proprio",
            "evaluate",
            "--data",
            folders,
            "--out",
            tmp_path / "o",
            "--models",
            "gbm",
            "--runs",
            "1",
            "--quiet",
        ],
        capsys,
        monkeypatch,
    )
    assert code == 2 and "slow.csv" in err and "50.0 Hz" in err and "rate = 100" in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "o").exists()
    (folders / "deepterra.toml").write_text(TOML.replace('time_unit = "ms"', 'time_unit = "ms"\nrate = 100'))
    ds = load_terrain_dataset(folders)
    run = next(r for r in ds.runs if r.run_id == "grass/slow.csv")
    assert abs(common_rate(ds.runs) - 100) < 1e-6 and len(run) == 799
    np.testing.assert_array_equal(run.channels["accel_x"][::2], slow.imu_ax.to_numpy()[:400])  # held, never ahead
    np.testing.assert_array_equal(run.channels["accel_x"][1::2], slow.imu_ax.to_numpy()[:399])


def test_resample_holds_the_latest_sample():
    t = np.array([0.0, 0.03, 0.05, 0.1])
    run = Run("r", t, {"accel_x": np.array([1.0, 2.0, 3.0, 4.0])}, np.full(4, np.nan))
    out = resample(run, 50.0)
    np.testing.assert_allclose(out.time, [0, 0.02, 0.04, 0.06, 0.08, 0.1])
    np.testing.assert_array_equal(out.channels["accel_x"], [1, 1, 2, 3, 3, 4])


@pytest.mark.parametrize(
    "damage, message",
    [
        ("empty_label", "row 7, column 'surface': empty, expected the sample's terrain name"),
        ("empty_folder", "holds no log"),
        ("loose_log", "has no terrain: put each log in a folder named after its terrain"),
        ("one_terrain", "only terrain 'grass' labelled"),
    ],
)
def test_bad_terrain_logs_are_one_line(tmp_path, capsys, monkeypatch, damage, message):
    root = tmp_path / "bad"
    if damage == "empty_label":
        root.mkdir()
        for k in range(2):
            labelled_log(root / f"d{k}.csv", change_at=500, seed=k)
        df = pd.read_csv(root / "d1.csv")
        df.loc[5, "surface"] = ""
        df.to_csv(root / "d1.csv", index=False)
        (root / "deepterra.toml").write_text(TOML.replace('time_unit = "ms"', 'time_unit = "ms"\nterrain = "surface"'))
    else:
        terrain_folders(root, runs=2)
        if damage == "empty_folder":
            (root / "snow").mkdir()
        elif damage == "loose_log":
            drive("grass").to_csv(root / "stray.csv", index=False)
        else:
            for t in ("gravel", "tiles"):
                for f in (root / t).iterdir():
                    f.unlink()
                (root / t).rmdir()
    out = tmp_path / "o"
    code, _, err = run_cli(
        ["proprio", "evaluate", "--data", root, "--out", out, "--models", "gbm", "--runs", "1", "--quiet"],
        capsys,
        monkeypatch,
    )
    assert code == 2 and message in err, err
    assert len(err.strip().splitlines()) == 1 and not out.exists()


def test_fit_on_one_folder_score_and_predict_on_another(folders, tmp_path, capsys, monkeypatch):
    model = tmp_path / "m"
    # uncalibrated: on these separable drives a temperature would make every answer certain, leaving no confidence
    # above them to abstain at
    code, _, err = run_cli(
        [
            "proprio",
            "fit",
            "--data",
            folders,
            "--model",
            "gbm",
            "--window",
            "0.6s",
            "--stride",
            "0.3s",
            "--out",
            model,
            "--calibration",
            "none",
            "--quiet",
        ],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    assert json.loads((model / "model.json").read_text())["meta"]["window"] == 60
    other = terrain_folders(tmp_path / "other", runs=2, seed=500)
    code, out, err = run_cli(
        ["proprio", "score", "--model", model, "--data", other, "--smooth", "1s", "--json"], capsys, monkeypatch
    )
    res = json.loads(out)
    assert code == 0 and res["classes"] == sorted(TERRAINS) and res["smoothed"]["seconds"] == 1.0, err
    code, _, err = run_cli(
        ["proprio", "predict", "--model", model, "--data", other, "--smooth", "1s", "--out", tmp_path / "p.csv"],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    pred = pd.read_csv(tmp_path / "p.csv")
    from deepterra.online import OnlineTerrainEstimator

    est = OnlineTerrainEstimator(model, smooth="1s")
    run = load_terrain_dataset(other).runs[2]
    answers = [est.update(run.time[i], {k: v[i] for k, v in run.channels.items()})[0] for i in range(len(run))]
    mine = pred[pred.experiment == run.run_id]
    assert [answers[i] for i in range(59, len(run), 30)] == mine["terrain_smoothed_1s"].tolist()
    # abstaining: below the asked confidence the answer is "abstain", at or above it the class
    top = pred[[f"p_{c}" for c in sorted(TERRAINS)]].max(axis=1)
    above = (float(top.max()) + 1) / 2  # above every answer's confidence, still a probability
    assert top.max() < above <= 1
    for cut, abstains in ((above, True), (float(top.min()) - 1e-4, False)):
        code, _, err = run_cli(
            [
                "proprio",
                "predict",
                "--model",
                model,
                "--data",
                other,
                "--min-confidence",
                cut,
                "--out",
                tmp_path / "a.csv",
            ],
            capsys,
            monkeypatch,
        )
        sure = pd.read_csv(tmp_path / "a.csv")
        assert code == 0 and ((sure.terrain == "abstain") == abstains).all(), err
        assert abstains or (sure.terrain == pred.terrain).all()
    unsure = OnlineTerrainEstimator(model, min_confidence=above)
    assert {unsure.update(run.time[i], {k: v[i] for k, v in run.channels.items()})[0] for i in range(90)} == {"abstain"}
    code, _, err = run_cli(
        [
            "proprio",
            "predict",
            "--model",
            model,
            "--data",
            other,
            "--min-confidence",
            "1.5",
            "--out",
            tmp_path / "b.csv",
        ],
        capsys,
        monkeypatch,
    )
    assert code == 2 and "expected a probability in [0, 1]" in err and not (tmp_path / "b.csv").exists()
    (other / "snow").mkdir()
    drive("grass").to_csv(other / "snow" / "run0.csv", index=False)
    code, _, err = run_cli(["proprio", "score", "--model", model, "--data", other], capsys, monkeypatch)
    assert code == 2 and "terrains grass, gravel, snow, tiles; the model knows grass, gravel, tiles" in err
    slow = terrain_folders(tmp_path / "slow", runs=1)
    for f in slow.glob("*/*.csv"):
        df = pd.read_csv(f)
        df["t_ms"] *= 2
        df.to_csv(f, index=False)
    code, _, err = run_cli(["proprio", "score", "--model", model, "--data", slow], capsys, monkeypatch)
    assert code == 2 and "50.0 Hz, the model was trained at 100.0 Hz" in err
