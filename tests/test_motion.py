"""Slip ahead (the motion study): a small drive generated in DRIVE's table format, then fit, evaluate, score and
predict on it from the command line, the online answer against the batch one, and the protocols' splits."""

import json

import numpy as np
import pandas as pd
import pytest

from cli_helpers import run_cli
from deepterra.data.drive import MOTION_BLOCKS, SAMPLES_PER_WINDOW, load_drive_windows
from deepterra.errors import DataError
from deepterra.models.motion import idd, integrate
from deepterra.studies.motion import PROTOCOLS, MotionStudy, OnlineMotionEstimator, protocol_folds

R, B, DT = 0.3, 1.08, 0.05
#: Per terrain: the share of the wheels' forward and turning speed lost to slip.
SLIP = {"sand": (0.45, 0.55), "asphalt": (0.05, 0.25)}


def write_drive(folder, steps: int = 10, seed: int = 0):
    """Two sessions a terrain, ``steps`` commands each held for three 2 s windows (the first transitory), driven by
    a lagged powertrain and losing each terrain's slip; the path of every window in its own frame, as DRIVE's."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    manifest = []
    for terrain, (slip_x, slip_w) in SLIP.items():
        for k in range(2):
            session = f"warthog_wheels_{terrain}_s{k}"
            rows, wheels = [], np.zeros(2)
            for step in range(steps):
                cmd = rng.uniform(-10, 10, 2)
                for part in range(3):
                    block = {}
                    w = np.empty((SAMPLES_PER_WINDOW, 2))
                    for t in range(SAMPLES_PER_WINDOW):
                        wheels = wheels + (1 - np.exp(-DT / 0.3)) * (cmd - wheels)
                        w[t] = wheels
                    v = idd(w[:, 0], w[:, 1], R, B) * np.array([1 - slip_x, 1, 1 - slip_w])
                    v[:, 1] = 0.05 * v[:, 0] * v[:, 2]
                    v += rng.normal(0, 0.02, v.shape)
                    path = integrate(v[None, :-1], DT)[0]
                    values = {
                        "cmd_left": np.full(SAMPLES_PER_WINDOW, cmd[0]),
                        "cmd_right": np.full(SAMPLES_PER_WINDOW, cmd[1]),
                        "wheel_left": w[:, 0] + rng.normal(0, 0.05, SAMPLES_PER_WINDOW),
                        "wheel_right": w[:, 1] + rng.normal(0, 0.05, SAMPLES_PER_WINDOW),
                        "gyro_z": v[:, 2],
                        "accel_x": np.gradient(v[:, 0], DT),
                        "x": path[:, 0],
                        "y": path[:, 1],
                        "yaw": path[:, 2],
                    }
                    for name, column in MOTION_BLOCKS.items():
                        block.update({f"{column}_{i}": values[name][i] for i in range(SAMPLES_PER_WINDOW)})
                    rows.append({"calib_step": step, "steady_state_mask": float(part > 0), **block})
            pd.DataFrame(rows).to_csv(folder / f"{session}__slip_dataset_all.csv.gz", index=False)
            manifest.append({"session": session, "terrain": terrain})
    pd.DataFrame(manifest).to_csv(folder / "manifest.csv", index=False)
    return folder


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    return write_drive(tmp_path_factory.mktemp("motion") / "drive")


@pytest.fixture(scope="module")
def model(drive, tmp_path_factory):
    out = tmp_path_factory.mktemp("motion-model") / "gbm"
    MotionStudy().fit(drive, out, "gbm", show_progress=False)
    return out


def test_the_loader_reads_the_windows_with_their_terrain_and_order(drive):
    w = load_drive_windows(drive)
    assert len(w) == 4 * 30 and set(w.terrain) == set(SLIP) and w.path.shape == (120, SAMPLES_PER_WINDOW, 3)
    assert sorted(set(w.order)) == list(range(30)) and w.steady.mean() == pytest.approx(2 / 3)


def test_a_table_missing_a_column_is_refused_naming_the_file_and_column(drive, tmp_path):
    bad = tmp_path / "bad"
    bad.mkdir()
    src = next(drive.glob("*sand_s0*"))
    pd.read_csv(src).drop(columns=["left_wheel_vel_7"]).to_csv(bad / src.name, index=False)
    with pytest.raises(DataError, match=rf"{src.name}.*missing column 'left_wheel_vel_7'"):
        load_drive_windows(bad)


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_no_window_a_protocol_validates_on_is_in_its_training(drive, protocol):
    w = load_drive_windows(drive)
    folds = protocol_folds(w, protocol)
    assert folds
    for _, train, test, groups in folds:
        assert not set(train) & set(test) and len(groups) == len(train)
        if protocol == "drive":  # each session's first half trains, its second half validates
            half = {s: (w.session == s).sum() / 2 for s in set(w.session)}
            assert all(w.order[i] < half[w.session[i]] for i in train)
            assert all(w.order[i] >= half[w.session[i]] for i in test)
            assert set(w.session[train]) == set(w.session[test])
        if protocol == "session":  # an unseen session, of a terrain seen
            assert not set(w.session[test]) & set(w.session[train])
            assert set(w.terrain[test]) <= set(w.terrain[train])
        if protocol == "terrain":
            assert not set(w.terrain[test]) & set(w.terrain[train])


def test_fit_score_and_predict_from_the_command_line(drive, model, tmp_path, capsys, monkeypatch):
    code, out, err = run_cli(["motion", "score", "--model", model, "--data", drive, "--json"], capsys, monkeypatch)
    assert code == 0, err
    res = json.loads(out)
    need = {"n", "translation_error_median", "rotation_error_median", "naive_translation_error_median"}
    assert need | {"naive_rotation_error_median", "coverage_90"} <= set(res) and res["n"] == 120
    # the generated slip is large: a model that learnt it is far ahead of the commands' ideal drive
    assert res["translation_error_median"] < 0.5 * res["naive_translation_error_median"]
    assert set(res["per_terrain"]) == set(SLIP) and 0 <= res["coverage_90"] <= 1

    code, _, err = run_cli(
        ["motion", "predict", "--model", model, "--data", drive, "--out", tmp_path / "p.csv"], capsys, monkeypatch
    )
    assert code == 0, err
    pred = pd.read_csv(tmp_path / "p.csv")
    assert len(pred) == 120 and {"x", "y", "yaw", "half_forward", "naive_x", "true_x"} <= set(pred.columns)
    assert (pred.half_forward > 0).all() and set(pred.terrain) == set(SLIP)

    # the one door: a motion model is not a slip model, and says which command reads it
    code, _, err = run_cli(
        ["slip", "predict", "--model", model, "--data", drive, "--out", tmp_path / "q.csv"], capsys, monkeypatch
    )
    assert code == 2 and "a motion model, not a slip model; expected 'deepterra motion predict'" in err
    code, _, err = run_cli(["export", model, "--out", tmp_path / "m.onnx"], capsys, monkeypatch)
    assert code == 2 and "a motion model has no ONNX graph; it answers from its folder" in err
    assert not (tmp_path / "m.onnx").exists()


def test_the_online_answer_is_the_batch_one(drive, model, tmp_path):
    from deepterra.app.models import open_model

    est = open_model(model).online()
    assert isinstance(est, OnlineMotionEstimator)
    w = load_drive_windows(drive)
    study = MotionStudy()
    batch, _ = study.load_model(model)
    from deepterra.studies.motion import motion_inputs

    paths = batch.paths(motion_inputs(w), w.path[:, 0])
    for i in (0, 31, 77):
        b = w.blocks
        a = est.answer(
            b["cmd_left"][i],
            b["cmd_right"][i],
            b["wheel_left"][i, 0],
            b["wheel_right"][i, 0],
            b["gyro_z"][i, 0],
            b["accel_x"][i, 0],
            terrain=w.terrain[i],
            start=w.path[i, 0],
        )
        np.testing.assert_allclose(a.path, paths[i], atol=1e-9)
        assert a.half_widths.shape == (3,) and (a.half_widths > 0).all()
    # a body-velocity command (Twist) becomes the wheel speeds whose ideal drive it is
    left, right = est.twist_to_wheels(1.2, -0.4)
    np.testing.assert_allclose(idd(np.array(left), np.array(right), R, B)[[0, 2]], [1.2, -0.4])


def test_evaluate_writes_every_model_per_terrain_and_the_figures(drive, tmp_path, capsys, monkeypatch):
    out = tmp_path / "ev"
    code, _, err = run_cli(
        ["motion", "evaluate", "--data", drive, "--out", out, "--protocol", "terrain", "--models", "drive,gbm"]
        + ["--quiet"],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    doc = json.loads((out / "results.json").read_text())
    assert doc["protocol"]["name"] == "terrain" and doc["protocol"]["folds"] == sorted(SLIP)
    assert {r["model"] for r in doc["results"]} == {"idd", "drive", "gbm"}  # the naive model always beside
    assert {r["terrain"] for r in doc["results"]} == {"pooled", *SLIP}
    assert all(("coverage_90" in r) == (r["model"] != "idd") for r in doc["results"])
    assert (out / "errors.png").stat().st_size > 5000 and (out / "paths.png").stat().st_size > 5000
    assert "reduction against idd" in err
