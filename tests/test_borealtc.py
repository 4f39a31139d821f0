"""Terrain from proprioception: the BorealTC-layout loader, the study end to end, its protocols, bad input and
the online estimator, on generated experiments (and the shared BorealTC where present)."""

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from cli_helpers import run_cli
from deepterra.data.borealtc import load_borealtc
from deepterra.errors import DeepterraError
from deepterra.online import OnlineTerrainEstimator

#: Each terrain shakes the robot at its own frequency and loads the motors differently.
TERRAINS = {"GRAVEL": (9.0, 1.5, 20.0), "ICE": (2.0, 0.3, 8.0), "SNOW": (5.0, 0.8, 30.0)}


def write_experiment(
    folder: Path, terrain: str, exp: str, seconds: float = 12.0, seed: int = 0, gz: bool = True
) -> None:
    hz, amp, current = TERRAINS[terrain]
    rng = np.random.default_rng(seed)
    t = np.round(np.arange(0, seconds, 0.01), 4)
    shake = amp * np.sin(2 * np.pi * hz * t + rng.uniform(0, 6)) + 0.2 * rng.standard_normal(len(t))
    imu = pd.DataFrame(
        {
            "time": t,
            "wx": 0.1 * shake,
            "wy": 0.1 * rng.standard_normal(len(t)),
            "wz": 0.2 + 0.05 * rng.standard_normal(len(t)),
            "ax": 0.3 * shake,
            "ay": 0.2 * rng.standard_normal(len(t)),
            "az": 9.81 + shake,
        }
    )
    tp = np.cumsum(rng.uniform(0.12, 0.19, int(seconds / 0.12)))
    tp = np.concatenate([[0.0], tp[tp < seconds + 0.3]])
    pro = pd.DataFrame(
        {
            "time": tp,
            "curL": current + rng.standard_normal(len(tp)),
            "curR": current + rng.standard_normal(len(tp)),
            "velL": 0.5 + 0.02 * rng.standard_normal(len(tp)),
            "velR": 0.6 + 0.02 * rng.standard_normal(len(tp)),
        }
    )
    (folder / terrain).mkdir(parents=True, exist_ok=True)
    suffix = ".csv.gz" if gz else ".csv"
    imu.to_csv(folder / terrain / f"imu_{exp}{suffix}", index=False)
    pro.to_csv(folder / terrain / f"pro_{exp}{suffix}", index=False)


@pytest.fixture
def boreal(tmp_path) -> Path:
    folder = tmp_path / "boreal"
    for k, terrain in enumerate(TERRAINS):
        for e in range(3):
            write_experiment(folder, terrain, f"{e:02d}", seed=10 * k + e)
    return folder


def test_streams_share_the_imu_clock_without_looking_ahead(boreal):
    ds = load_borealtc(boreal)
    assert len(ds.runs) == 9 and {r.meta["terrain"] for r in ds.runs} == set(TERRAINS)
    run = next(r for r in ds.runs if r.run_id == "ICE/01")
    imu = pd.read_csv(boreal / "ICE" / "imu_01.csv.gz")
    pro = pd.read_csv(boreal / "ICE" / "pro_01.csv.gz")
    for i in (0, 57, 333, len(run) - 1):  # the wheel value at an IMU sample is the latest one at or before it
        t = imu.time.iloc[i]
        latest = pro[pro.time <= t].iloc[-1]
        assert run.channels["current_left"][i] == latest.curL and run.channels["wheel_speed_right"][i] == latest.velR
    np.testing.assert_allclose(run.channels["gyro_x"], imu.wx)
    np.testing.assert_allclose(
        run.channels["odom_speed"], (run.channels["wheel_speed_left"] + run.channels["wheel_speed_right"]) / 2
    )


def test_other_robots_map_their_columns(tmp_path):
    folder = tmp_path / "rover"
    for terrain in ("GRAVEL", "ICE"):
        write_experiment(folder, terrain, "00", gz=False)
        for kind in ("imu", "pro"):
            f = folder / terrain / f"{kind}_00.csv"
            pd.read_csv(f).rename(columns={"time": "t", "wz": "yaw_rate", "curL": "iL"}).to_csv(f, index=False)
    (folder / "deepterra.toml").write_text(
        '[log]\ntime = "t"\n[channels]\ngyro_z = "yaw_rate"\ncurrent_left = "iL"\naccel_z = "az"\n'
    )
    ds = load_borealtc(folder)
    assert set(ds.runs[0].channels) == {"gyro_z", "current_left", "accel_z"}


@pytest.mark.parametrize(
    "damage,message",
    [
        (lambda f: (f / "ICE" / "pro_01.csv.gz").unlink(), "imu_01.csv.gz: has no pro_01"),
        (
            lambda f: _edit(f / "SNOW" / "imu_02.csv.gz", lambda d: d.assign(time=d.time[::-1].to_numpy())),
            "imu_02.csv.gz: row 3, column 'time': time",
        ),
        (lambda f: _edit(f / "GRAVEL" / "pro_00.csv.gz", lambda d: d[d.time < 6]), "pro_00.csv.gz: stops at"),
        (lambda f: [(f / t).rename(f.parent / f"x{t}") for t in ("ICE", "SNOW")], "only one terrain folder"),
        (
            lambda f: _edit(
                f / "ICE" / "imu_00.csv.gz", lambda d: d.assign(ax=d.ax.astype(object).where(d.index != 5, "abc"))
            ),
            "imu_00.csv.gz: row 7, column 'ax': 'abc', expected a finite number",
        ),
        (
            lambda f: _edit(f / "ICE" / "pro_00.csv.gz", lambda d: d.assign(curL=d.curL.where(d.index != 3))),
            "pro_00.csv.gz: row 5, column 'curL': empty, NaN or Inf",
        ),
        (
            lambda f: _edit(f / "SNOW" / "imu_01.csv.gz", lambda d: d.rename(columns={"wy": "ax"})),
            "imu_01.csv.gz: column 'ax' appears twice in the header",
        ),
    ],
)
def test_bad_input_is_one_line_and_writes_nothing(boreal, tmp_path, capsys, monkeypatch, damage, message):
    damage(boreal)
    out = tmp_path / "out"
    code, _, err = run_cli(
        ["proprio", "evaluate", "--data", boreal, "--out", out, "--models", "gbm", "--runs", "1"]
        + ["--no-learning-curve", "--quiet"],
        capsys,
        monkeypatch,
    )
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1, err
    assert not out.exists()


def _edit(path: Path, change) -> None:
    change(pd.read_csv(path)).to_csv(path, index=False)


def test_an_experiment_shorter_than_a_window_is_left_out_and_named(boreal, tmp_path, capsys, monkeypatch):
    """One short experiment among many is left out, counted and named in one line (results.json records it); the
    evaluation goes on with the others."""
    write_experiment(boreal, "ICE", "09", seconds=1.0)
    out = tmp_path / "o"
    code, _, err = run_cli(
        ["proprio", "evaluate", "--data", boreal, "--out", out, "--models", "gbm", "--runs", "1"]
        + ["--no-learning-curve", "--quiet"],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    line = next(x for x in err.splitlines() if "shorter than one window" in x)
    assert "left out 1 of" in line and "170 samples (1.70 s at 100.0 Hz)" in line and "09" in line
    left_out = json.loads((out / "results.json").read_text())["dataset"]["short_runs_left_out"]
    assert len(left_out) == 1 and next(iter(left_out.values())) < 170


def test_evaluate_by_experiment_and_by_the_published_protocol(boreal, tmp_path, capsys, monkeypatch):
    out = tmp_path / "ev"
    code, _, err = run_cli(
        [
            "proprio",
            "evaluate",
            "--data",
            boreal,
            "--out",
            out,
            "--models",
            "gbm,mcs_cnn",
            "--inputs",
            "proprio,signals",
            "--runs",
            "2",
            "--epochs",
            "2",
            "--window",
            "100",
            "--stride",
            "25",
            "--calibration",
            "none",  # calibration is tested in tests/test_calibration.py: here, four fewer GBM fits a run
            "--no-learning-curve",  # tested in tests/test_choice.py
            "--quiet",
        ],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    res = json.loads((out / "results.json").read_text())
    assert res["study"] == "proprio" and res["protocol"]["group"] == "experiment"
    assert res["dataset"]["classes"] == sorted(TERRAINS) and res["dataset"]["published"]["CNN (spectrogram)"] == 0.9396
    assert "odom_speed" in res["inputs"]["proprio"]["channels"] and "dv_gap" not in res["inputs"]["signals"]["channels"]
    for r in res["results"]:
        assert {"balanced_accuracy_mean", "macro_f1_mean", "baseline", "ece_mean"} <= set(r)
    gbm = next(r for r in res["results"] if (r["model"], r["input"]) == ("gbm", "proprio"))
    assert gbm["accuracy_mean"] > 0.8  # each generated terrain has its own vibration; chance is 1/3
    assert (out / "accuracy.png").exists() and (out / "confusion_gbm_proprio.png").exists()

    code, _, err = run_cli(
        [
            "proprio",
            "evaluate",
            "--data",
            boreal,
            "--out",
            tmp_path / "b",
            "--models",
            "gbm",
            "--protocol",
            "borealtc",
            "--window",
            "100",
            "--stride",
            "25",
            "--calibration",
            "none",
            "--no-learning-curve",
            "--quiet",
        ],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    res = json.loads((tmp_path / "b" / "results.json").read_text())
    r = res["results"][0]
    assert res["protocol"]["protocol"] == "borealtc" and len(r["accuracies"]) == 5
    assert sum(r["n_test"]) == res["dataset"]["n_samples"]  # five folds: every window tested once


def test_fit_predict_and_online_agree(boreal, tmp_path, capsys, monkeypatch):
    model = tmp_path / "m"
    code, _, err = run_cli(
        [
            "proprio",
            "fit",
            "--data",
            boreal,
            "--model",
            "gbm",
            "--window",
            "60",
            "--stride",
            "30",
            "--out",
            model,
            "--quiet",
        ],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    code, out, err = run_cli(["proprio", "score", "--model", model, "--data", boreal, "--json"], capsys, monkeypatch)
    assert code == 0 and json.loads(out)["accuracy"] > 0.8, err
    code, _, err = run_cli(
        ["proprio", "predict", "--model", model, "--data", boreal, "--out", tmp_path / "p.csv"], capsys, monkeypatch
    )
    assert code == 0, err
    pred = pd.read_csv(tmp_path / "p.csv")
    run = next(r for r in load_borealtc(boreal).runs if r.run_id == "SNOW/02")
    est = OnlineTerrainEstimator(model)
    ends = set(range(59, len(run), 30))
    online = [est.update(run.time[i], {k: v[i] for k, v in run.channels.items()}) for i in range(len(run))]
    mine = pred[pred.experiment == "SNOW/02"]
    assert [online[i][0] for i in sorted(ends)] == mine.terrain.tolist()
    np.testing.assert_allclose([online[i][1][2] for i in sorted(ends)], mine.p_SNOW, atol=2e-3)
    from deepterra.online import OnlineSlipEstimator

    with pytest.raises(DeepterraError, match="a proprio model, not a slip model"):
        OnlineSlipEstimator(model)


def test_the_shared_borealtc_loads_whole(borealtc_dir):
    ds = load_borealtc(borealtc_dir)
    manifest = pd.read_csv(borealtc_dir / "manifest.csv")
    assert len(ds.runs) == len(manifest) and {r.meta["terrain"] for r in ds.runs} == set(manifest.terrain)
    assert {"gyro_z", "accel_x", "current_left", "wheel_speed_right", "odom_yaw_rate"} <= ds.roles
    n = {r.run_id: len(r) for r in ds.runs}
    row = manifest.iloc[0]
    assert n[f"{row.terrain}/{row.experiment:02d}"] <= row.imu_rows  # IMU samples before the first wheel one dropped


def test_the_report_shows_the_study_beside_the_published_numbers(boreal, tmp_path):
    from deepterra.documents import Report
    from deepterra.report.document import write_report
    from deepterra.report.figures import study_figures
    from deepterra.studies.proprio import ProprioStudy

    proprio = ProprioStudy(window=100, stride=25)
    study = proprio.run(boreal, models=["gbm"], runs=1, show_progress=False)
    (tmp_path / "figures").mkdir()
    figures = proprio.report_figures(study, {p.name: p for p in study_figures(study, tmp_path / "figures")})
    assert any("confusion matrix of GBM (proprio)" in cap for cap, _ in figures)
    doc = Report(
        studies=[],
        beyond=[study],
        profile={"name": "quick", "reductions": {}},
        machine={"cpu": "cpu", "cores": 2, "gpu": None},
        versions={},
        data={},
        device="cpu",
        seed=0,
        wall_seconds=1.0,
    )
    md, _ = write_report(doc, [], tmp_path, [(proprio.caption(study), study)], figures)
    text = md.read_text()
    assert "Terrain from proprioception on boreal" in text and "CNN (spectrogram) 93.96 %" in text
    assert "| GBM | proprio |" in text
