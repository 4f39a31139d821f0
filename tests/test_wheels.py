"""Every wheel: a role that names several columns (a three-omni-wheel robot's motors, in CSV) or a bag's JointState
joints by name (a skid-steer's four wheels, per side) is read as one channel a wheel and their mean, with what the
wheels say together, through fit, predict, export, the online estimator and the node."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bag_helpers import JOINTS, WHEELS_TOML, skid_steer, write_bag
from cli_helpers import run_cli
from deepterra.data.mapping import LogMapping
from deepterra.data.sources import load_signal_dataset, load_terrain_dataset
from deepterra.errors import DataError, DeepterraError
from deepterra.features.signals import build_inputs, used_roles
from deepterra.features.streaming import StreamingInputs
from deepterra.sim.robots import write_logs

MOTORS = ["1st motor current", "2nd motor current", "3rd motor current"]


@pytest.fixture(scope="module")
def omni(tmp_path_factory) -> Path:
    """A three-omni-wheel robot's logs as it writes them: every motor mapped in one line."""
    root = tmp_path_factory.mktemp("omni") / "robot"
    write_logs(root, "omni3", runs_per_surface=3, seconds=4.0, surfaces=("carpet", "gravel"))
    return root


def test_a_role_names_its_wheels_in_a_list_or_in_repeated_map_pairs(tmp_path):
    path = tmp_path / "deepterra.toml"
    path.write_text('[channels]\ncurrent = ["m1", "m2", "m3"]\naccel_x = "ax"\n')
    m = LogMapping.from_toml(path)
    assert m.columns == {"current.1": "m1", "current.2": "m2", "current.3": "m3", "accel_x": "ax"}
    assert m.wheel_counts == {"current": 3}
    again = m.with_pairs(["current=a", "current=b", "gyro_z=gz"])  # the command line's replace the file's
    assert again.channels["current"] == ["a", "b"] and again.channels["accel_x"] == "ax"
    assert LogMapping(channels={"current": ["only"]}).columns == {"current": "only"}  # one wheel: the role itself
    with pytest.raises(DeepterraError, match="expected a column, or a list of one per wheel"):
        LogMapping(channels={"current": []})
    for bad, message in (
        ("current = []\n", "or a list of them, one per wheel"),
        ("current = [1, 2]\n", "expected a column name .text., or a list of them"),
        ('current = ["a", "b"]\ntorque = "a"\n', "both map to 'a'"),
        ('ground_speed = ["a", "b"]\n', "the true motion is one column"),
    ):
        path.write_text("[channels]\n" + bad)
        with pytest.raises((DataError, DeepterraError), match=message):
            LogMapping.from_toml(path)


def test_every_motor_is_a_channel_beside_their_mean_and_what_they_say_together(omni):
    ds = load_terrain_dataset(omni)
    run = ds.runs[0]
    wheels = [run.channels[f"current.{k}"] for k in (1, 2, 3)]
    np.testing.assert_array_equal(run.channels["current"], (wheels[0] + wheels[1] + wheels[2]) / 3)
    assert ds.wheels == {
        "current": ["current.1", "current.2", "current.3"],
        "wheel_speed": [f"wheel_speed.{k}" for k in (1, 2, 3)],
    }
    assert ds.sources["current"] == MOTORS and ds.sources["current.2"] == [MOTORS[1]]
    inp = build_inputs(ds, "proprio", width=16)
    for name in ("current", "current.1", "current.3", "current.spread", "current.max", "current.min", "current.2.dev"):
        assert name in inp.channels
    # the live node subscribes to each wheel, not to their mean (made from them)
    used = used_roles("proprio", {}, inp.channels, ds.roles)
    assert {"current.1", "current.2", "current.3"} <= used and "current" not in used
    assert used_roles("filtered", {"torque": "current"}, [], ds.roles) >= {"current.1", "current.2", "current.3"}


@pytest.mark.parametrize("kind", ["proprio", "filtered"])
def test_a_stream_of_per_wheel_samples_gives_the_batch_inputs(omni, kind):
    ds = load_terrain_dataset(omni)
    inp = build_inputs(ds, kind, width=16) if kind == "proprio" else build_inputs(ds, kind, n_w=8)
    run = ds.runs[0]
    stream = StreamingInputs(kind, inp.signals, 8, 16, channels=inp.channels)
    live = sorted(used_roles(kind, inp.signals, inp.channels, ds.roles))
    rows = [stream.push(t, {r: run.channels[r][i] for r in live}) for i, t in enumerate(run.time)]
    np.testing.assert_allclose(np.array(rows), inp.X[: len(run)], rtol=0, atol=1e-6)


def test_fit_predict_and_export_read_every_motor(omni, tmp_path, capsys, monkeypatch):
    model, onnx = tmp_path / "m", tmp_path / "m.onnx"
    args = ["proprio", "fit", "--data", omni, "--out", model, "--model", "gbm", "--window", "16", "--stride", "8"]
    code, _, err = run_cli([*args, "--quiet"], capsys, monkeypatch)
    assert code == 0, err
    channels = json.loads((model / "model.json").read_text())["meta"]["channels"]
    assert {"current.1", "current.2", "current.3", "current.spread"} <= set(channels)
    code, _, err = run_cli(["export", model, "--out", onnx], capsys, monkeypatch)
    assert code == 0, err
    for name in (model, onnx):
        code, _, err = run_cli(
            ["proprio", "predict", "--model", name, "--data", omni / "gravel", "--out", tmp_path / f"{name.name}.csv"],
            capsys,
            monkeypatch,
        )
        assert code == 0, err
    a, b = pd.read_csv(tmp_path / "m.csv"), pd.read_csv(tmp_path / "m.onnx.csv")
    assert len(a) > 0 and (a["terrain"] == b["terrain"]).all()
    np.testing.assert_allclose(a.filter(like="p_").to_numpy(), b.filter(like="p_").to_numpy(), atol=1e-3)
    # two motors of the three: the model's channels are not the data's, said in one line
    (tmp_path / "two.toml").write_text((omni / "deepterra.toml").read_text().replace(', "3rd motor current"', ""))
    code, _, err = run_cli(
        ["proprio", "predict", "--model", model, "--data", omni / "gravel", "--config", tmp_path / "two.toml"]
        + ["--out", tmp_path / "two.csv"],
        capsys,
        monkeypatch,
    )
    assert code == 2 and "channels differ from the model's" in err and "current.3" in err


@pytest.fixture(scope="module")
def skid(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("skid") / "bags"
    root.mkdir()
    for seed in (0, 1, 2):
        write_bag(root / f"drive{seed}", skid_steer(seconds=5.0, seed=seed))
    (root / "deepterra.toml").write_text(WHEELS_TOML)
    return root


def test_a_bags_joint_states_are_read_by_joint_name_per_side(skid):
    from rosbags.highlevel import AnyReader

    ds = load_signal_dataset(skid)
    run = ds.runs[0]
    assert ds.wheels["current_left"] == ["current_left.1", "current_left.2"]
    with AnyReader([skid / "drive0"]) as reader:
        conn = next(c for c in reader.connections if c.topic == "/joint_states")
        msgs = [reader.deserialize(raw, conn.msgtype) for _, _, raw in reader.messages(connections=[conn])]
    efforts = [dict(zip(m.name, m.effort)) for m in msgs]
    rear_left = {round(e["rear_left_wheel"], 9) for e in efforts}
    assert {round(v, 9) for v in run.channels["current_left.2"]} <= rear_left  # whatever order the joints came in
    np.testing.assert_array_equal(
        run.channels["current_left"], (run.channels["current_left.1"] + run.channels["current_left.2"]) / 2
    )
    assert ds.topics["fields"]["current_right.2"] == "/joint_states:effort[rear_right_wheel]"


def test_a_joint_the_messages_lack_is_one_line_listing_theirs(skid, tmp_path):
    (tmp_path / "deepterra.toml").write_text(WHEELS_TOML.replace("rear_left_wheel", "rear_left"))
    with pytest.raises(DataError, match=r"no joint 'rear_left' in its name list .for current_left.2.; its joints are"):
        load_signal_dataset(skid / "drive0", LogMapping.from_toml(tmp_path / "deepterra.toml"))


def test_the_node_subscribes_to_each_joint_and_answers_what_predict_answers(skid, tmp_path, capsys, monkeypatch):
    """A slip model fitted on the bags, its folder on the node (in process: the messages handed to its callbacks
    as DDS would) and its export on the online estimator, against predict on a bag none of them saw."""
    pytest.importorskip("rclpy", reason="the ros extra is not installed: pip install 'deepterra[ros]'")
    from deepterra.studies.slip import SlipStudy
    from ros_helpers import ros_env
    from test_ros import _bag_messages, _InProcess

    ros_env(tmp_path / "ros_log")  # DDS on this machine only, a domain of this worker's own

    model = tmp_path / "slip"
    args = ["slip", "fit", "--data", skid, "--model", "gbm", "--input", "proprio", "--window", "16", "--out", model]
    code, _, err = run_cli([*args, "--quiet"], capsys, monkeypatch)
    assert code == 0, err
    new = write_bag(tmp_path / "new", skid_steer(seconds=3.0, seed=9))
    inputs_only = LogMapping.from_toml(skid / "deepterra.toml")
    inputs_only.channels.pop("ground_speed")
    est, meta, inp, _ = SlipStudy(mapping=inputs_only).model_inputs(model, new, everything=True)
    proba = est.predict_proba(inp.X)
    nodes = _InProcess()
    try:
        node = nodes.node(model, None)
        assert {s.text for specs in node.topics.fields.values() for s in specs} >= {
            f"/joint_states:effort[{j}]" for j in JOINTS
        }
        for topic, msg, info in _bag_messages(new):
            if topic in node.topics.fields:
                node._on_message(topic, msg, info)
    finally:
        nodes.close()
    assert len(node.answers) == len(proba)
    np.testing.assert_allclose([a[2] for a in node.answers], proba, atol=1e-4, rtol=0)
