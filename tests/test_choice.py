"""``--model auto`` in the studies a user fits: the candidates compared on grouped inner folds of the user's own data
(whole runs, or blocks of time where runs are few; never windows at random), the clearly better one chosen, the
table saved with the model and printed, ``describe`` showing it."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd

from cli_helpers import run_cli
from deepterra.models.splits import grouped_folds
from deepterra.studies.choice import BLOCK_SECONDS, inner_groups, thinned
from deepterra.studies.motion import MotionStudy
from deepterra.studies.proprio import ProprioStudy
from deepterra.studies.slip import SlipStudy
from test_motion import write_drive

HZ = 20.0


def _pulses(root, period: dict[str, float], runs: int = 4, seconds: float = 30.0, seed: int = 0):
    """A folder per terrain whose only difference is how often a bump shakes the robot: every ``period`` seconds
    (with jitter). A window shorter than the periods often holds no bump and cannot tell; a long one counts them."""
    rng = np.random.default_rng(seed)
    for terrain, every in period.items():
        (root / terrain).mkdir(parents=True)
        for r in range(runs):
            t = np.arange(0, seconds, 1 / HZ)
            az = 9.81 + 0.05 * rng.standard_normal(len(t))
            for start in np.arange(rng.uniform(0, every), seconds, every):
                at = (t >= start + rng.uniform(-0.2, 0.2)) & (t < start + 0.3)
                az[at] += 2.0
            pd.DataFrame({"time": t, "accel_z": az, "accel_x": 0.05 * rng.standard_normal(len(t))}).to_csv(
                root / terrain / f"run{r}.csv", index=False
            )
    return root


def test_the_inner_groups_are_the_studys_or_blocks_of_each_run():
    runs = np.repeat(["a", "b"], 100)
    time = np.tile(np.arange(100) * 1.0, 2)
    groups, where = inner_groups(runs, runs, time)  # two runs: fewer than the folds
    assert where.startswith("blocks") and len(np.unique(groups)) == 2 * int(np.ceil(100 / BLOCK_SECONDS))
    for train, valid in grouped_folds(np.zeros(200, int), groups, 3, seed=0):
        assert not set(groups[train]) & set(groups[valid])  # a block is on one side
    many = np.repeat(list("abcdef"), 10)
    assert inner_groups(many, many, np.zeros(60))[1] == "the study's groups"
    kept = thinned(many, 3)
    assert all((many[kept] == g).sum() == 4 for g in "abcdef")  # every third of each group: 0, 3, 6, 9


def test_proprio_auto_chooses_the_window_that_can_count_the_bumps(tmp_path, capsys, monkeypatch):
    data = _pulses(tmp_path / "robot", {"smooth": 4.0, "rough": 2.5})
    out = tmp_path / "model"
    code, _, err = run_cli(["proprio", "fit", "--data", data, "--out", out, "--quiet"], capsys, monkeypatch)
    assert code == 0, err
    meta = json.loads((out / "model.json").read_text())["meta"]
    report = meta["auto"]
    table = {r["settings"].get("window"): r for r in report["table"] if r["input"] == "proprio"}
    assert report["choice"]["settings"]["window"] in ("3s", "5s")
    assert table[report["choice"]["settings"]["window"]]["accuracy"] >= table["1s"]["accuracy"] + 0.1
    assert meta["window"] == round(float(report["choice"]["settings"]["window"][:-1]) * HZ)  # the chosen, saved
    assert report["groups"] == "the study's groups"
    assert report["expected"]["majority_accuracy"] < report["expected"]["accuracy"]
    assert "auto chose gbm · proprio · window" in err and "for the majority class" in err
    code, shown, err = run_cli(["describe", out], capsys, monkeypatch)
    assert code == 0, err
    assert "a proprio model (gbm)" in shown and "auto chose" in shown


def test_inner_folds_never_split_a_run_so_a_runs_own_signature_does_not_pay(tmp_path):
    """Each run carries an offset of its own and its terrain is drawn at random: on windows at random a GBM learns the
    runs and looks right; on whole runs it has nothing, and auto's estimate says so."""
    rng = np.random.default_rng(1)
    for r in range(12):
        terrain = ["a", "b"][r % 2]
        (tmp_path / "logs" / terrain).mkdir(parents=True, exist_ok=True)
        t = np.arange(0, 12, 1 / HZ)
        offset = rng.normal(0, 3)
        pd.DataFrame({"time": t, "accel_z": offset + 0.1 * rng.standard_normal(len(t))}).to_csv(
            tmp_path / "logs" / terrain / f"run{r}.csv", index=False
        )
    ProprioStudy(window="1s").fit(tmp_path / "logs", tmp_path / "m", "auto", None, show_progress=False)
    report = json.loads((tmp_path / "m" / "model.json").read_text())["meta"]["auto"]
    assert {r["settings"]["window"] for r in report["table"]} == {"1s"}  # a window given: auto keeps it
    assert report["expected"]["accuracy"] < 0.75


def test_slip_auto_chooses_the_input_that_sees_the_wheels(tmp_path):
    """Slip shows in how far the wheel lags its command, not in torque or vibration: GBM on every channel wins."""
    rng = np.random.default_rng(2)
    folder = tmp_path / "logs"
    folder.mkdir()
    for r in range(6):
        n = 400
        slip = np.clip(0.5 + 0.45 * np.sin(np.arange(n) / 40 + r) + 0.02 * rng.standard_normal(n), 0, 1)
        cmd = np.full(n, 10.0)
        pd.DataFrame(
            {
                "time": np.arange(n) / 50,
                "torque": rng.standard_normal(n),
                "accel_x": rng.standard_normal(n),
                "gyro_y": rng.standard_normal(n),
                "accel_z": 9.81 + rng.standard_normal(n),
                "cmd_speed": cmd,
                "wheel_speed": cmd * (1 - 0.5 * slip) + 0.05 * rng.standard_normal(n),
                "slip": slip,
            }
        ).to_csv(folder / f"run{r}.csv", index=False)
    out = SlipStudy().fit(folder, tmp_path / "m", "auto", None, show_progress=False)
    report = json.loads((out / "model.json").read_text())["meta"]["auto"]
    scores = {r["name"]: r["accuracy"] for r in report["table"]}
    assert report["choice"]["name"] == "gbm · proprio" and scores["gbm · proprio"] >= scores["gbm · filtered"] + 0.2


def test_motion_auto_keeps_each_terrains_slip_and_blocks_one_session(tmp_path):
    """Two terrains slip differently: one slip for both (drive_pooled) loses to the models that read the terrain.
    With one session, the inner folds are blocks of it."""
    from deepterra.data.drive import load_drive_windows
    from deepterra.studies.motion import inner_groups

    drive = write_drive(tmp_path / "drive", steps=6)
    MotionStudy().fit(drive, tmp_path / "m", show_progress=False)  # auto: fit's default
    report = json.loads((tmp_path / "m" / "model.json").read_text())["meta"]["auto"]
    scores = {r["model"]: r["score"] for r in report["table"]}
    chosen = report["choice"]["model"]
    assert chosen in ("gbm", "gbm_drive", "drive") and scores[chosen] >= scores["drive_pooled"] + 0.05
    assert chosen == max(scores, key=scores.get) and report["groups"] == "sessions"
    w = load_drive_windows(drive)
    one = w.take(np.flatnonzero(w.session == w.session[0]))
    groups, where = inner_groups(one)
    assert "blocks" in where and len(set(groups)) == int(np.ceil(len(one) / 30))


def test_the_learning_curves_shares_grow_by_whole_groups_never_seen_in_validation():
    from deepterra.evaluation.curve import FRACTIONS, shares

    groups = np.repeat([f"run{k}" for k in range(16)], 20)
    y = np.repeat(np.arange(16) % 2, 20)
    seen = {}
    for _, rows, valid, chosen in shares(groups, y, seed=3):
        assert not set(groups[rows]) & set(groups[valid])  # a held-out run never trains
        assert set(groups[rows]) == set(chosen) and len(set(y[rows])) == min(2, len(chosen))  # classes alternate
        seen.setdefault(tuple(sorted(set(groups[valid]))), []).append(list(chosen))
    for taken in seen.values():  # each share of a fold adds runs to the one before
        assert len(taken) == len(FRACTIONS) and all(a == b[: len(a)] for a, b in zip(taken, taken[1:]))


def test_evaluate_draws_the_learning_curve_by_minutes_of_whole_runs(tmp_path, capsys, monkeypatch):
    data = _pulses(tmp_path / "robot", {"smooth": 4.0, "rough": 2.5}, runs=6)
    out = tmp_path / "eval"
    args = ["proprio", "evaluate", "--data", data, "--out", out, "--models", "gbm", "--runs", "1", "--window", "5s"]
    code, _, err = run_cli([*args, "--quiet"], capsys, monkeypatch)
    assert code == 0, err
    curve = json.loads((out / "results.json").read_text())["learning_curve"]
    assert (curve["model"], curve["unit"], curve["folds"]) == ("gbm", "experiments", 3)
    minutes = [p["minutes_mean"] for p in curve["points"]]
    groups = [p["groups_mean"] for p in curve["points"]]
    assert minutes == sorted(minutes) and groups == sorted(groups) and groups[-1] == 8  # 2/3 of 12 runs
    assert (out / "learning_curve.png").stat().st_size > 0 and "learning curve of gbm (proprio)" in err
