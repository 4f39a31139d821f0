"""Slip ahead (the motion study): a small drive generated in DRIVE's table format, then fit, evaluate, score and
predict on it from the command line, the online answer against the batch one, and the protocols' splits."""

import json

import numpy as np
import pandas as pd
import pytest

from cli_helpers import heavy_imports_opening, run_cli
from deepterra.data.drive import MOTION_BLOCKS, SAMPLES_PER_WINDOW, load_drive_windows
from deepterra.errors import DataError
from deepterra.models.kinematics import end_errors, idd, integrate
from deepterra.studies import motion
from deepterra.studies.motion import PROTOCOLS, MotionStudy, OnlineMotionEstimator, protocol_folds

R, B, DT = 0.3, 1.08, 0.05
#: Per terrain: the share of the wheels' forward and turning speed lost to slip.
SLIP = {"sand": (0.45, 0.55), "asphalt": (0.05, 0.25)}


def write_drive(folder, steps: int = 10, seed: int = 0, noise: dict | None = None):
    """Two sessions a terrain, ``steps`` commands each held for three 2 s windows (the first transitory), driven by
    a lagged powertrain and losing each terrain's slip, with ``noise`` on the body velocity (m/s, rad/s; 0.02
    unless given for the terrain); the path of every window in its own frame, as DRIVE's."""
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
                    v += rng.normal(0, (noise or {}).get(terrain, 0.02), v.shape)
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
        a = est.answer_window(w, i, start=tuple(w.path[i, 0]))
        np.testing.assert_allclose(a.path, paths[i], atol=1e-9)
        assert a.half_widths.shape == (3,) and (a.half_widths > 0).all()
    # compiled (as the node runs it): the trees on their ONNX graph, the same answers
    fast = open_model(model).online(compile=True)
    assert fast.runtime == "onnxruntime (the folder's saved graph)" and fast.compile_note is None
    assert est.runtime == "folder"
    for i in (5, 90):
        np.testing.assert_allclose(fast.answer_window(w, i).path, est.answer_window(w, i).path, atol=1e-5)
    assert heavy_imports_opening(model) == []  # the node starts without onnx, scikit-learn or PyTorch
    # a body-velocity command (Twist) becomes the wheel speeds whose ideal drive it is
    left, right = est.twist_to_wheels(1.2, -0.4)
    np.testing.assert_allclose(idd(np.array(left), np.array(right), R, B)[[0, 2]], [1.2, -0.4])


def test_a_batch_of_candidates_rolls_out_as_many_single_answers(model):
    """A planner's K command sequences in one call (wheel speeds, or twists through the robot's geometry; a terrain
    or terrain probabilities): each path and interval the one :meth:`answer` gives for it; the saved graph answers."""
    from deepterra.app.models import open_model
    from deepterra.models.motion_trees import GRAPH_FILE

    assert (model / GRAPH_FILE).is_file()  # fit saved the trees' graph: the node starts on it
    est = open_model(model).online(compile=True)
    assert est.runtime == "onnxruntime (the folder's saved graph)" and est.compile_note is None
    rng = np.random.default_rng(4)
    k, steps = 25, est.steps
    left, right = rng.uniform(-8, 8, (k, steps)), rng.uniform(-8, 8, (k, steps))
    state = dict(wheel_left=3.0, wheel_right=-1.0, gyro_z=0.1, accel_x=0.2)
    batch = est.rollout(left, right, **state, terrain="sand", start=(1.0, 2.0, 0.5))
    for i in (0, 7, 24):
        one = est.answer(left[i], right[i], *state.values(), terrain="sand", start=(1.0, 2.0, 0.5))
        np.testing.assert_allclose(batch.paths[i], one.path, atol=1e-6)
        np.testing.assert_allclose(batch.half_widths[i], one.half_widths, atol=1e-6)
        np.testing.assert_allclose(batch.slip[i], one.slip, atol=1e-6)
    vx, omega = R * (left + right) / 2, R * (right - left) / B
    np.testing.assert_allclose(
        est.rollout(twist=(vx, omega), **state, terrain="sand").paths,
        est.rollout(left, right, **state, terrain="sand").paths,
        atol=1e-6,
    )
    sure = est.rollout(left, right, **state, terrain={"sand": 1.0, "asphalt": 0.0})
    np.testing.assert_allclose(sure.paths, est.rollout(left, right, **state, terrain="sand").paths, atol=1e-9)
    mixed = est.rollout(left, right, **state, terrain={"sand": 0.5, "asphalt": 0.5})
    asphalt = est.rollout(left, right, **state, terrain="asphalt")
    travel = lambda r: np.hypot(*r.ends[:, :2].T)  # noqa: E731 - sand slips more: the mixture goes between
    assert np.all(travel(mixed) >= np.minimum(travel(sure), travel(asphalt)) - 1e-6)
    assert np.all(travel(mixed) <= np.maximum(travel(sure), travel(asphalt)) + 1e-6)


@pytest.mark.parametrize("kind", ["gbm", "gbm_drive", "drive", "idd"])
def test_a_motion_model_exports_as_one_graph_answering_as_its_folder(drive, model, kind, tmp_path, capsys, monkeypatch):
    """``deepterra export`` of a motion model: one ONNX graph that ONNX Runtime alone runs with the documented inputs,
    answering K candidates as the folder's rollout does on a terrain, one not told and a mixture; ``motion predict``
    and the online estimator take the file in place of the folder."""
    import onnxruntime as ort

    folder = model if kind == "gbm" else tmp_path / kind
    if kind != "gbm":
        MotionStudy().fit(drive, folder, kind, show_progress=False)
    code, out, err = run_cli(["export", folder, "--out", tmp_path / "m.onnx"], capsys, monkeypatch)
    assert code == 0, err
    est, exported = OnlineMotionEstimator(folder), OnlineMotionEstimator(tmp_path / "m.onnx")
    assert exported.runtime == "onnxruntime (the exported file)"
    rng = np.random.default_rng(1)
    left, right = rng.uniform(-9, 9, (30, est.steps)), rng.uniform(-9, 9, (30, est.steps))
    state = dict(wheel_left=2.0, wheel_right=-3.0, gyro_z=-0.2, accel_x=0.4, start=(0.5, -1.0, 2.0))
    for terrain in ("sand", None, "gravel", {"sand": 0.25, "asphalt": 0.75}):
        mine, theirs = (
            est.rollout(left, right, **state, terrain=terrain),
            exported.rollout(left, right, **state, terrain=terrain),
        )
        for a, b in ((mine.paths, theirs.paths), (mine.half_widths, theirs.half_widths), (mine.slip, theirs.slip)):
            np.testing.assert_allclose(b, a, atol=1e-6)
    # a robot with only ONNX Runtime: the documented inputs, the asphalt slot for every candidate
    session = ort.InferenceSession(str(tmp_path / "m.onnx"), providers=["CPUExecutionProvider"])
    terrains = est.terrains
    feed = {
        "cmd_left": left,
        "cmd_right": right,
        "state": np.tile([2.0, -3.0, -0.2, 0.4], (30, 1)),
        "start": np.tile([0.5, -1.0, 2.0], (30, 1)),
        "terrain": np.array([[float(t == "asphalt") for t in terrains]]),
        "weights": np.ones((30, 1)),
    }
    path, half = session.run(["path", "half_widths"], feed)
    asphalt = est.rollout(left, right, **state, terrain="asphalt")
    np.testing.assert_allclose(path, asphalt.paths, atol=1e-6)
    np.testing.assert_allclose(half, asphalt.half_widths, atol=1e-6, equal_nan=True)
    for source, name in ((folder, "folder.csv"), (tmp_path / "m.onnx", "file.csv")):
        code, _, err = run_cli(
            ["motion", "predict", "--model", source, "--data", drive, "--out", tmp_path / name], capsys, monkeypatch
        )
        assert code == 0, err
    a, b = pd.read_csv(tmp_path / "folder.csv"), pd.read_csv(tmp_path / "file.csv")
    assert a.columns.equals(b.columns) and (a.terrain == b.terrain).all()
    numbers = a.select_dtypes("number").columns
    np.testing.assert_allclose(b[numbers].to_numpy(), a[numbers].to_numpy(), atol=1e-3)  # CSV's 4 decimals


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
    curve = doc["learning_curve"]  # what more driving buys, on blocks or sessions held out whole
    assert curve["model"] == "gbm" and curve["unit"] == "sessions" and len(curve["points"]) == 4
    minutes = [p["minutes_mean"] for p in curve["points"]]
    assert minutes == sorted(minutes) and (out / "learning_curve.png").stat().st_size > 5000
    assert "learning curve of gbm" in err


@pytest.mark.parametrize("source", ["folder", "export"])
def test_the_node_answers_each_command_with_the_end_pose_and_slip_the_estimator_gives(model, source, tmp_path):
    """A Twist on cmd_vel, after a wheel state on joint_states and the IMU: ~/end_pose and ~/slip as the online
    estimator answers the same command; a command before any wheel speed is skipped and counted. The node on the
    model's ONNX export answers the same."""
    pytest.importorskip("rclpy", reason="the ros extra is not installed: pip install 'deepterra[ros]'")
    import signal

    from geometry_msgs.msg import PoseWithCovarianceStamped, Twist, Vector3Stamped
    from sensor_msgs.msg import Imu, JointState

    from deepterra.app.models import open_model
    from ros_helpers import Answers, NodeProcess, ros_env

    env = ros_env(tmp_path / "ros_log")
    est = OnlineMotionEstimator(model)
    left, right = est.twist_to_wheels(1.5, 0.3)
    expected = est.answer(left, right, 4.0, 5.0, 0.2, 0.1, terrain="sand")

    answers = Answers(answers=False)
    poses, slips = [], []
    answers.node.create_subscription(PoseWithCovarianceStamped, "/deepterra/end_pose", poses.append, 10)
    answers.node.create_subscription(Vector3Stamped, "/deepterra/slip", slips.append, 10)
    cmd, wheels, imu = (
        answers.publisher(c, t) for c, t in ((Twist, "/cmd_vel"), (JointState, "/joint_states"), (Imu, "/imu"))
    )
    answering = model if source == "folder" else open_model(model).export(tmp_path / "motion.onnx")
    node = NodeProcess(["--model", answering, "--ros-args", "-p", "terrain:=sand"], env, tmp_path / "node.log")
    try:
        assert answers.wait(lambda: answers.subscribers("/cmd_vel") and answers.subscribers("/imu"), 60), node.output()
        answers.wait(lambda: False, 0.5)
        twist = Twist()
        twist.linear.x, twist.angular.z = 1.5, 0.3
        cmd.publish(twist)  # no wheel speed yet: skipped
        state = JointState(name=["front_left_wheel", "rear_left_wheel", "front_right_wheel", "rear_right_wheel"])
        state.velocity = [4.0, 4.0, 5.0, 5.0]
        wheels.publish(state)
        m = Imu()
        m.angular_velocity.z, m.linear_acceleration.x = 0.2, 0.1
        imu.publish(m)
        answers.wait(lambda: False, 0.5)
        cmd.publish(twist)
        assert answers.wait(lambda: poses and slips, 30), node.output()

        def skipped():
            status = answers.status(": answers")
            return {kv.key: kv.value for kv in status.values}.get("skipped_no_wheel_state") if status else None

        assert answers.wait(lambda: skipped() == "1", 10), node.output()
    finally:
        rc = node.stop(signal.SIGTERM)
        answers.close()
    assert rc == 0, node.output()
    p = poses[0].pose
    yaw = 2 * np.arctan2(p.pose.orientation.z, p.pose.orientation.w)
    np.testing.assert_allclose([p.pose.position.x, p.pose.position.y, yaw], expected.end, atol=1e-6)
    assert p.covariance[0] > 0 and p.covariance[35] > 0 and poses[0].header.frame_id == "base_link"
    np.testing.assert_allclose([slips[0].vector.x, slips[0].vector.y, slips[0].vector.z], expected.slip, atol=1e-6)


def write_logs(folder, seconds: float = 60.0, seed: int = 1):
    """A robot's own CSV logs, a folder per terrain, two drives each at 50 Hz: commands held 3 s, the wheels'
    lag, each terrain's slip, and the true pose (as motion capture would give it), with its geometry in the
    mapping."""
    rng = np.random.default_rng(seed)
    rate = 50.0
    for terrain, (slip_x, slip_w) in SLIP.items():
        (folder / terrain).mkdir(parents=True, exist_ok=True)
        for k in range(2):
            n = int(seconds * rate)
            cmd = np.repeat(rng.uniform(-10, 10, (n // 150 + 1, 2)), 150, axis=0)[:n]
            wheels, pose, rows, last = np.zeros(2), np.zeros(3), [], 0.0
            for t in range(n):
                wheels = wheels + (1 - np.exp(-1 / rate / 0.3)) * (cmd[t] - wheels)
                vx, _, w = idd(wheels[0], wheels[1], R, B) * np.array([1 - slip_x, 1, 1 - slip_w])
                accel, last = (vx - last) * rate, vx
                rows.append([t / rate, *cmd[t], *(wheels + rng.normal(0, 0.05, 2)), w, accel, *pose])
                pose = pose + np.array([np.cos(pose[2]) * vx, np.sin(pose[2]) * vx, w]) / rate
            columns = ["time", "cmd_speed_left", "cmd_speed_right", "wheel_speed_left", "wheel_speed_right"]
            columns += ["gyro_z", "accel_x", "pose_x", "pose_y", "pose_yaw"]  # named after their roles
            pd.DataFrame(rows, columns=columns).to_csv(folder / terrain / f"drive{k}.csv", index=False)
    (folder / "deepterra.toml").write_text(f"[log]\nwheel_radius = {R}\ntrack_width = {B}\n")
    return folder


def test_a_robots_own_logs_are_cut_into_windows_fitted_and_scored(tmp_path, capsys, monkeypatch):
    logs = write_logs(tmp_path / "robot")
    w = MotionStudy().load(logs)
    assert len(w) == 4 * 30 and set(w.terrain) == set(SLIP) and w.dt == pytest.approx(0.05)
    np.testing.assert_allclose(w.path[:, 0], 0, atol=1e-12)  # each window in its own frame
    code, _, err = run_cli(
        ["motion", "fit", "--data", logs, "--model", "drive", "--out", tmp_path / "m"], capsys, monkeypatch
    )
    assert code == 0, err
    code, out, err = run_cli(
        ["motion", "score", "--model", tmp_path / "m", "--data", logs, "--json"], capsys, monkeypatch
    )
    assert code == 0, err
    res = json.loads(out)
    assert res["n"] == 120 and res["translation_error_median"] < 0.5 * res["naive_translation_error_median"]
    # without the robot's geometry the commands' ideal drive cannot be made: one line naming the mapping
    (logs / "deepterra.toml").write_text('[log]\ntime = "time"\n')
    code, _, err = run_cli(["motion", "score", "--model", tmp_path / "m", "--data", logs], capsys, monkeypatch)
    assert code == 2 and "deepterra.toml" in err and "wheel_radius and track_width" in err


def test_reproduce_gains_a_motion_section_per_protocol_in_the_profiles_order(drive, tmp_path, monkeypatch):
    from dataclasses import replace

    from deepterra.app import reproduce as rp
    from deepterra.documents import MotionResults, Report

    monkeypatch.setattr(rp, "load_studies", lambda: {"motion": MotionStudy})
    for name, params in (("gbm", {}), ("gbm_no_terrain", {"terrain": False})):  # fewer trees: the report, not the fit
        monkeypatch.setitem(motion.MODELS, name, ("motion-gbm", {**params, "max_iter": 20}))
    profile = replace(rp.PROFILES["demo"], motion_protocols=("terrain", "drive"))
    monkeypatch.setitem(rp.PROFILES, "demo", profile)
    out = tmp_path / "report"
    rp.reproduce(profile="demo", data=drive.parent, out=out, show_progress=False, warn=lambda m: None)
    doc = Report.read(out / "results.json")  # read back from the file, as another tool would
    assert [(type(s), s.protocol["name"]) for s in doc.beyond] == [(MotionResults, "terrain"), (MotionResults, "drive")]
    examples = doc.beyond[0].examples
    assert examples["gbm"].shape == examples["true"].shape and set(examples["terrain"]) == set(SLIP)  # each shows
    md = (out / "report.md").read_text()
    section = md.split("## Beyond the paper")[1]
    assert section.index("each terrain held out in turn") < section.index("DRIVE's protocol (each session's")
    rows = [line for line in section.splitlines() if line.startswith("| idd (naive) |") or line.startswith("| gbm |")]
    assert len(rows) == 4 and all(len(r.split("|")) == len(rows[0].split("|")) for r in rows)
    for protocol in ("terrain", "drive"):
        assert (out / "figures" / f"motion-{protocol}" / "paths.png").stat().st_size > 5000
        assert f"predicted against true paths of six windows — drive, protocol {protocol}" in md
    assert "data:image/png;base64," in (out / "report.html").read_text()


def test_a_model_that_reads_the_terrain_sizes_its_interval_per_terrain(tmp_path):
    w = load_drive_windows(write_drive(tmp_path / "drive", noise={"sand": 0.3}))
    rows = np.arange(len(w))
    sand, asphalt = w.terrain == "sand", w.terrain == "asphalt"
    widths = {}
    for name in ("drive", "gbm_no_terrain"):
        est = motion.fit_model(motion.make_model(name), w, rows)
        pred = est.paths(motion.motion_inputs(w), w.path[:, 0])
        half = est.end_interval(pred, w.terrain) / est.end_interval(pred)  # per terrain / pooled
        widths[name] = (half[sand].mean(), half[asphalt].mean())
        inside = est.end_inside(pred, w.path, w.terrain)
        assert inside[sand].mean() >= 0.8 and inside[asphalt].mean() >= 0.8
        box = est.end_interval(pred, w.terrain)  # per axis: inside the box is inside on every axis
        e = np.abs(end_errors(pred, w.path))
        assert np.array_equal(inside, (e <= box).all(axis=1)) and (box[:, 2] <= np.pi).all()
    assert widths["drive"][0] > 1 > widths["drive"][1]  # the noisy terrain's wider, the other's narrower
    assert widths["gbm_no_terrain"] == (1, 1)  # a model blind to the terrain: one interval for all


def test_trees_correcting_drives_regression_answer_the_same_once_saved(drive, tmp_path):
    from deepterra.models import create
    from deepterra.models.persist import save_model

    w = load_drive_windows(drive)
    X = motion.motion_inputs(w)
    fitted = {}
    for base in ("drive", "powertrain"):
        est = create("motion-gbm", task="motion", corrects=base, max_iter=20)
        fitted[base] = motion.fit_model(est, w, np.arange(len(w)))
    save_model(fitted["drive"], tmp_path / "m", {"study": "motion"})
    loaded, _ = MotionStudy().load_model(tmp_path / "m")
    answer = fitted["drive"].predict(X)
    assert loaded.blr_ is not None and np.allclose(loaded.predict(X), answer, atol=1e-9)
    assert not np.allclose(answer, fitted["powertrain"].predict(X))  # the regression is what the trees start from


def test_a_terrain_node_tells_a_motion_node_the_ground_on_real_dds(model, tmp_path, capsys, monkeypatch):
    """The chain on the robot: a terrain-from-proprioception node answers a bag played into it; a motion node takes
    the terrain from its ~/probabilities (the answers on each terrain it knows, mixed), says the terrain and its age
    in /diagnostics, and answers a command as the estimator does on that terrain."""
    pytest.importorskip("rclpy", reason="the ros extra is not installed: pip install 'deepterra[ros]'")
    import signal
    import subprocess

    from geometry_msgs.msg import PoseWithCovarianceStamped, Twist
    from sensor_msgs.msg import Imu, JointState

    from bag_helpers import TOML, write_bag
    from bag_helpers import drive as bag_drive
    from ros_helpers import Answers, NodeProcess, deepterra, ros_env

    bags = tmp_path / "terrain_bags"
    for seed, terrain in ((2, "gravel"), (3, "sand"), (4, "gravel"), (5, "sand")):
        (bags / terrain).mkdir(parents=True, exist_ok=True)
        write_bag(bags / terrain / f"drive{seed}", bag_drive(seconds=4.0, seed=seed + (terrain == "sand") * 10))
    (bags / "deepterra.toml").write_text(TOML)
    terrain_model = tmp_path / "terrain"
    args = ["proprio", "fit", "--data", bags, "--out", terrain_model, "--model", "svm", "--window", "16"]
    code, _, err = run_cli([*args, "--stride", "8", "--calibration", "none", "--quiet"], capsys, monkeypatch)
    assert code == 0, err
    new_bag = write_bag(tmp_path / "new", bag_drive(seconds=4.0, seed=13))

    env = ros_env(tmp_path / "ros_log")
    est = OnlineMotionEstimator(model)
    left, right = est.twist_to_wheels(1.5, 0.3)
    expected = est.answer(left, right, 4.0, 5.0, 0.2, 0.1, terrain="sand")  # sand: the one terrain both know
    answers = Answers(answers=False)
    poses = []
    answers.node.create_subscription(PoseWithCovarianceStamped, "/motion/end_pose", poses.append, 10)
    cmd, wheels, imu = (
        answers.publisher(c, t) for c, t in ((Twist, "/cmd_vel"), (JointState, "/joint_states"), (Imu, "/imu"))
    )
    terrain_node = NodeProcess(
        ["--model", terrain_model, "--ros-args", "-r", "__node:=terrain"], env, tmp_path / "t.log"
    )
    motion_node = NodeProcess(
        ["--model", model, "--ros-args", "-r", "__node:=motion", "-p", "terrain_topic:=/terrain/probabilities"],
        env,
        tmp_path / "m.log",
    )

    def told():
        status = answers.status(": input /terrain/probabilities")
        values = {kv.key: kv.value for kv in status.values} if status else {}
        return values if values.get("terrain", "not told") != "not told" else None

    try:
        ready = lambda: answers.subscribers("/imu/data") and answers.subscribers("/cmd_vel")  # noqa: E731
        assert answers.wait(ready, 60), terrain_node.output() + motion_node.output()
        play = subprocess.run(
            deepterra(
                "ros", "play", new_bag, "--wait", "20", "--subscribers", "1", "--topics", "/imu/data,/wheel/state"
            ),
            env=env,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert play.returncode == 0, play.stderr
        assert answers.wait(told, 30), motion_node.output()
        assert told()["terrain"] == "sand 1.00" and float(told()["age_s"]) < 30 and int(told()["messages"]) > 0
        state = JointState(name=["left_wheel", "right_wheel"])
        state.velocity = [4.0, 5.0]
        wheels.publish(state)
        m = Imu()
        m.angular_velocity.z, m.linear_acceleration.x = 0.2, 0.1
        imu.publish(m)
        answers.wait(lambda: False, 0.5)
        twist = Twist()
        twist.linear.x, twist.angular.z = 1.5, 0.3
        cmd.publish(twist)
        assert answers.wait(lambda: poses, 30), motion_node.output()
    finally:
        codes = [n.stop(signal.SIGTERM) for n in (terrain_node, motion_node)]
        answers.close()
    assert codes == [0, 0], terrain_node.output() + motion_node.output()
    p = poses[0].pose
    yaw = 2 * np.arctan2(p.pose.orientation.z, p.pose.orientation.w)
    np.testing.assert_allclose([p.pose.position.x, p.pose.position.y, yaw], expected.end, atol=1e-6)
    assert "terrain from /terrain/probabilities" in motion_node.output()


def test_the_planner_drives_toward_a_goal_on_the_models_paths(model):
    """pytorch-mppi's MPPI with the motion model as its dynamics, on a tiny problem: the robot (the same model, held
    one step at a time) ends nearer a goal 2 m ahead; every candidate of a cycle is one of the model's paths."""
    pytest.importorskip("pytorch_mppi", reason="the planning extra is not installed: pip install 'deepterra[planning]'")
    from deepterra.planning import MotionPlanner, goal_cost

    est = OnlineMotionEstimator(model, compile=True)
    planner = MotionPlanner(est, goal_cost((2.0, 0.5)), samples=64, seed=1)
    pose, wheels = np.zeros(3), (0.0, 0.0)
    for _ in range(20):
        planner.observe(*wheels, terrain="asphalt")
        vx, omega = planner.command(pose)
        left, right = est.twist_to_wheels(vx, omega)
        step = est.answer(left, right, *wheels, terrain="asphalt", start=tuple(pose))
        pose, wheels = step.path[1], (left, right)
    assert planner.last_paths.shape == (64, est.steps, 3)
    assert np.hypot(pose[0] - 2.0, pose[1] - 0.5) < np.hypot(2.0, 0.5) - 0.5


def test_the_planner_sends_the_twist_its_models_wheels_answer_first(drive, tmp_path):
    """Where the wheels answer a command only after a delay, the candidates' first twists move no path of DRIVE's
    model; the planner sends the nominal twist at the model's dead time (the first the wheels follow), or the one
    asked for."""
    pytest.importorskip("pytorch_mppi", reason="the planning extra is not installed: pip install 'deepterra[planning]'")
    from deepterra.planning import MotionPlanner, goal_cost

    MotionStudy().fit(drive, tmp_path / "drive", "drive", show_progress=False)
    est = OnlineMotionEstimator(tmp_path / "drive")
    est.model.powertrain_.delay = [4, 4]  # as a robot with a dead time of 0.2 s
    assert est.dead_steps == 4
    rng = np.random.default_rng(2)
    early = rng.uniform(-8, 8, (2, 4))  # two sequences differing only before the delay: the same path
    tail = rng.uniform(-8, 8, est.steps - 4)
    left = np.stack([np.r_[early[0], tail], np.r_[early[1], tail]])
    same = est.rollout(left, np.full_like(left, 3.0), 1.0, 1.0, terrain="asphalt")
    np.testing.assert_allclose(same.paths[0], same.paths[1], atol=1e-9)
    for send_step, expected in ((None, 4), (0, 0)):
        planner = MotionPlanner(est, goal_cost((2.0, 0.5)), samples=32, seed=1, send_step=send_step)
        vx, omega = planner.command(np.zeros(3))
        assert planner.send_step == expected
        np.testing.assert_allclose([vx, omega], planner.mppi.get_action_sequence()[expected].numpy())
