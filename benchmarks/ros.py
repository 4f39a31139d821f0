"""The ROS 2 node on real DDS (on this machine only: tests/fastdds_localhost.xml, localhost discovery, a domain of its
own). ``python benchmarks/bench.py ros [--seconds 60] [--models gbm,mlp,cnn1d,tcn] [--json]``.

Slip models are fitted on two simulated drives recorded as bags (IMU 200 Hz, joint states 50 Hz: tests/bag_helpers),
exported to ONNX, and each node runs on one core (pinned) while ``ros play`` publishes a third bag from another. Each
model runs from its folder (which the node compiles to ONNX in memory at start) and from its export:

- at 1x: the samples lost (the bag's clock messages the node neither answered nor skipped), and the latency from a
  clock message's arrival to its answer's publication, p50 and p99 over every answer (the node's diagnostics);
- ``--fast`` with ``reliable:=true``: samples answered per second while the bag streams, from the node's answered
  count over time between 5 % and 95 % of the bag;
- where the time goes: the node process's CPU time per answered sample at 1x, beside the model's own cost per
  sample (alone, as the node measures it at start): the rest is the node's (taking, aligning, publishing).

An image model (lite0, one epoch on scikit-image's textures, ONNX) gets 640x480 rgb8 frames at 10 Hz: frames lost,
latency. Each row names the model file: the folder (scikit-learn or PyTorch in-process) or its ONNX export."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

TESTS = Path(__file__).resolve().parent.parent / "tests"
sys.path.insert(0, str(TESTS))

from bag_helpers import TOML, drive, write_bag  # noqa: E402
from ros_helpers import BENCH_DOMAIN, Answers, NodeProcess, deepterra, ros_env  # noqa: E402

NODE_CORE, PLAYER_CORE = 0, 1
EPOCHS = "3"  # the nets' weights are real; their accuracy is not what is measured here


def _cli(*args, env, timeout=1800):
    res = subprocess.run(deepterra(*args), env=env, capture_output=True, text=True, timeout=timeout)
    if res.returncode:
        raise SystemExit(f"{' '.join(map(str, args[:3]))}: {res.stderr.strip().splitlines()[-1]}")
    return res


def _pinned(core: int) -> list[str]:
    return ["taskset", "-c", str(core)]


def _values(status) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values} if status else {}


def _skipped(values: dict[str, str]) -> dict[str, int]:
    """The node's skipped counts by reason (its skipped_<reason> values; skipped_share is a share)."""
    return {
        k.removeprefix("skipped_"): int(v)
        for k, v in values.items()
        if k.startswith("skipped_") and k != "skipped_share"
    }


def _run_node(model: Path, bag: Path, env: dict, tmp: Path, fast: bool, n_clock: int) -> dict:
    collector = Answers(answers=False)  # diagnostics only: a slow answer subscriber would pace the node
    args = ["-p", "warn_after:=1.0", "-p", "stale_after:=2.0"]  # at 1x the node's defaults otherwise
    if fast:  # diagnostics ten times a second: the answered count over time
        args += ["-p", "reliable:=true", "-p", "hold:=5.0", "-p", "diagnostics_period:=0.1"]
    log = tmp / f"node-{model.name}-{'fast' if fast else '1x'}.log"
    node = NodeProcess(["--model", model, "--ros-args", *args], env, log)
    os.sched_setaffinity(node.proc.pid, {NODE_CORE})
    seen = []  # (wall time, answered)
    cpu_start = None
    try:
        ok = collector.wait(lambda: collector.subscribers("/imu/data") and collector.subscribers("/wheel/state"), 60)
        if not ok:
            raise SystemExit(f"node did not start: {node.output()}")
        collector.wait(lambda: False, 1.0)
        cpu_start = _cpu_seconds(node.proc.pid)
        player = subprocess.Popen(
            _pinned(PLAYER_CORE)
            + deepterra(
                "ros", "play", bag, *(["--fast"] if fast else []), "--wait", "20", "--topics", "/imu/data,/wheel/state"
            ),
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        deadline = time.monotonic() + 120 + 5 * n_clock / 200  # a slow model's backlog, played --fast

        def count() -> int | None:
            values = _values(collector.status(": answers"))
            return int(values["answered"]) + sum(_skipped(values).values()) if values else None

        while time.monotonic() < deadline:  # until every clock message is accounted for, or none for 5 s after play
            collector.wait(lambda: False, 0.1)
            n = count()
            if n is not None and (not seen or n != seen[-1][1]):
                seen.append((time.monotonic(), n))
            if n is not None and n >= n_clock and player.poll() is not None:
                break
            if player.poll() is not None and (not seen or time.monotonic() - seen[-1][0] > 5):
                break
        collector.wait(lambda: False, 0.5)
        final = _values(collector.status(": answers"))
        cpu = _cpu_seconds(node.proc.pid) - cpu_start
    finally:
        node.stop()
        collector.close()
    answered = int(final.get("answered", 0))
    skipped = _skipped(final)
    row = {
        "answered": answered,
        "clock_messages": n_clock,
        "lost": n_clock - answered - sum(skipped.values()),
        "skipped": skipped,
    }
    row["runtime"] = _runtime(node.output())
    row["model_ms_per_sample"] = float(final.get("cost_per_sample_ms", "nan"))
    row["node_cpu_ms_per_sample"] = 1e3 * cpu / max(answered, 1)
    # The pace while the bag streams: from the first count past 5 % of the clock messages to the last below 95 % (the
    # player's start before, and the last samples held for hold:=5 s after, are not the node's pace).
    streaming = [(t, n) for t, n in seen if 0.05 * n_clock <= n <= 0.95 * n_clock]
    if fast and len(streaming) > 2:
        (t0, n0), (t1, n1) = streaming[0], streaming[-1]
        row["answers_per_s"] = (n1 - n0) / (t1 - t0)
    else:
        row["latency_p50_ms"], row["latency_p99_ms"] = float(final["latency_p50_ms"]), float(final["latency_p99_ms"])
    return row


def _cpu_seconds(pid: int) -> float:
    """User and system CPU time of a process so far (/proc/PID/stat's utime and stime)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _runtime(log: str) -> str:
    """What the node's start line says it answers on."""
    for line in log.splitlines():
        if "saved graph" in line:
            return "ONNX (the folder's saved graph)"
        if "answering on onnxruntime" in line:
            return "ONNX (the trees' graph, built at start)" if "built at start" in line else "ONNX"
        if " on ONNX Runtime" in line:
            return "ONNX (compiled in memory)" if "built in memory" in line else "ONNX"
        if " on the model folder" in line:
            return "folder (in-process)"
    return "?"


def _bags(tmp: Path, seconds: float) -> tuple[dict, Path, Path]:
    """The benchmark's DDS environment, two 30 s bags of generated drives to fit on (mapped) and a bag of ``seconds``
    to play."""
    env = ros_env(tmp / "log", BENCH_DOMAIN)
    train = tmp / "train"
    train.mkdir()
    for seed in (0, 1):
        write_bag(train / f"drive{seed}", drive(seconds=30.0, seed=seed))
    (train / "deepterra.toml").write_text(TOML)
    return env, train, write_bag(tmp / "drive", drive(seconds=seconds, seed=7))


def run(as_json: bool = False, seconds: float = 60.0, models=("gbm", "mlp", "cnn1d", "tcn")) -> list[dict]:
    rows = []
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        env, train, bag = _bags(tmp, seconds)
        n_clock = int(round(seconds * 200))
        for name in models:
            inputs = {"gbm": "proprio", "mlp": "filtered", "cnn1d": "window", "tcn": "proprio"}[name]
            folder = tmp / name
            epochs = ["--epochs", EPOCHS] if name in ("mlp", "cnn1d", "tcn") else []
            _cli(
                "slip",
                "fit",
                "--data",
                train,
                "--model",
                name,
                "--input",
                inputs,
                "--window",
                "32",
                *epochs,
                "--out",
                folder,
                "--quiet",
                env=env,
            )
            _cli("export", folder, "--out", tmp / f"{name}.onnx", env=env)
            exported = tmp / f"{name}.onnx"
            for model, fast in [(folder, False), (folder, True), (exported, False), (exported, True)]:
                row = {
                    "model": name,
                    "input": inputs,
                    "file": "ONNX" if model.suffix == ".onnx" else "folder",
                    "played": "--fast" if fast else "1x",
                    **_run_node(model, bag, env, tmp, fast, n_clock),
                }
                rows.append(row)
                print(json.dumps(row), file=sys.stderr, flush=True)
        rows.append(_image_row(tmp, env))
        print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    if as_json:
        print(json.dumps(rows, indent=2))
    else:
        _table(rows)
    return rows


def _image_row(tmp: Path, env: dict, seconds: float = 20.0, hz: float = 10.0) -> dict:
    from PIL import Image as PILImage
    from sensor_msgs.msg import Image
    from skimage import data as skdata

    from deepterra.studies.terrain import textures_folder

    folder = textures_folder(tmp / "textures")
    _cli(
        "terrain",
        "fit",
        "--data",
        folder,
        "--model",
        "lite0",
        "--input",
        "raw",
        "--color",
        "rgb",
        "--epochs",
        "1",
        "--out",
        tmp / "lite0",
        "--quiet",
        env=env,
    )
    _cli("export", tmp / "lite0", "--out", tmp / "lite0.onnx", env=env)
    rgb = np.ascontiguousarray(np.asarray(PILImage.fromarray(skdata.brick()).convert("RGB").resize((640, 480))))
    collector = Answers(answers=False)
    pub = collector.publisher(Image, "/image")
    node = NodeProcess(
        ["--model", tmp / "lite0.onnx", "--ros-args", "-p", "diagnostics_period:=0.2"], env, tmp / "node-image.log"
    )
    os.sched_setaffinity(node.proc.pid, {NODE_CORE})
    n = int(seconds * hz)
    try:
        collector.wait(lambda: collector.subscribers("/image") > 0, 60)
        collector.wait(lambda: False, 1.0)
        start = time.monotonic()
        for k in range(n):
            pub.publish(Image(height=480, width=640, encoding="rgb8", step=640 * 3, data=rgb.tobytes()))
            collector.wait(lambda: False, max(0.0, start + (k + 1) / hz - time.monotonic()))
        collector.wait(lambda: int(_values(collector.status(": answers")).get("answered", 0)) >= n, 10)
        final = _values(collector.status(": answers"))
    finally:
        node.stop()
        collector.close()
    answered = int(final.get("answered", 0))
    return {
        "model": "lite0",
        "input": "raw (rgb)",
        "file": "ONNX",
        "played": f"640x480 rgb8 at {hz:g} Hz",
        "answered": answered,
        "clock_messages": n,
        "lost": n - answered - sum(_skipped(final).values()),
        "latency_p50_ms": float(final["latency_p50_ms"]),
        "latency_p99_ms": float(final["latency_p99_ms"]),
    }


def _table(rows: list[dict]) -> None:
    print(
        "| model | input | file | answers on | played | answered of clock messages | lost | latency p50 / p99 ms "
        "| answers/s | node CPU ms a sample | model ms a sample |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        latency = f"{r['latency_p50_ms']:.2f} / {r['latency_p99_ms']:.2f}" if "latency_p50_ms" in r else "—"
        rate = f"{r['answers_per_s']:,.0f}" if "answers_per_s" in r else "—"
        cpu = f"{r['node_cpu_ms_per_sample']:.3f}" if "node_cpu_ms_per_sample" in r else "—"
        own = f"{r['model_ms_per_sample']:.3f}" if "model_ms_per_sample" in r else "—"
        print(
            f"| {r['model']} | {r['input']} | {r['file']} | {r.get('runtime', '—')} | {r['played']} | "
            f"{r['answered']:,} of {r['clock_messages']:,} | {r['lost']} | {latency} | {rate} | {cpu} | {own} |"
        )


#: The topic each kind of node subscribes to that says it is ready.
START_TOPICS = {"signals": "/imu/data", "images": "/image", "commands": "/cmd_vel"}


def start(as_json: bool = False, models=("gbm", "mlp", "cnn1d", "tcn")) -> list[dict]:
    """``ros run`` with a model folder as fit wrote it: the seconds from the process's start to its ``ready:`` line
    (the stamp ROS's logger gave it; the node subscribes just before) and to its subscription showing on the ROS graph
    (which adds DDS discovery), the imports' own seconds beside (a Python that imports rclpy and deepterra's node and
    exits), the runtime it answers on; then a bag played at once (the player waiting for the subscriber, as
    ``ros play --subscribers 1`` does): how many of its clock messages were answered. Slip models on bags, an image
    model (lite0, one epoch) and a motion model (gbm on a generated drive)."""
    from test_motion import write_drive

    rows = []
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        env, train, bag = _bags(tmp, 10.0)
        folders = {}
        for name in models:
            inputs = {"gbm": "proprio", "mlp": "filtered", "cnn1d": "window", "tcn": "proprio"}[name]
            epochs = ["--epochs", EPOCHS] if name in ("mlp", "cnn1d", "tcn") else []
            args = ["slip", "fit", "--data", train, "--model", name, "--input", inputs, "--window", "32", *epochs]
            _cli(*args, "--out", tmp / name, "--quiet", env=env)
            folders[f"slip {name} · {inputs}"] = (tmp / name, "signals")
        from deepterra.studies.terrain import textures_folder

        images = textures_folder(tmp / "textures")
        args = ["terrain", "fit", "--data", images, "--model", "lite0", "--input", "raw", "--epochs", "1"]
        _cli(*args, "--out", tmp / "lite0", "--quiet", env=env)
        folders["terrain lite0 · raw"] = (tmp / "lite0", "images")
        drive_dir = write_drive(tmp / "motion_drive")
        _cli("motion", "fit", "--data", drive_dir, "--model", "gbm", "--out", tmp / "motion", "--quiet", env=env)
        folders["motion gbm"] = (tmp / "motion", "commands")
        imports = _import_seconds(env)
        for label, (folder, reads) in folders.items():
            collector = Answers(answers=False)
            t0, t0_wall = time.monotonic(), time.time()
            node = NodeProcess(["--model", folder], env, tmp / f"start-{folder.name}.log")
            try:
                topic = START_TOPICS[reads]
                if not collector.wait(lambda: collector.subscribers(topic) > 0, 120):
                    raise SystemExit(f"{label}: no subscription: {node.output()}")
                subscribed = time.monotonic() - t0
                row = {"model": label, "start_to_subscribed_s": subscribed, "imports_s": imports}
                row["after_imports_s"] = subscribed - imports
                collector.wait(lambda: "ready:" in node.output(), 30)  # the start line follows the subscription
                row["runtime"] = _runtime(node.output())
                row["start_to_ready_s"] = _ready_stamp(node.output()) - t0_wall
                if reads == "signals":
                    played = subprocess.run(
                        deepterra("ros", "play", bag, "--subscribers", "1", "--wait", "20")
                        + ["--topics", "/imu/data,/wheel/state"],
                        env=env,
                        capture_output=True,
                        text=True,
                        timeout=120,
                    )
                    if played.returncode:
                        raise SystemExit(played.stderr)
                    n_clock = int(round(10.0 * 200))

                    def answered() -> int:
                        values = _values(collector.status(": answers"))
                        return int(values.get("answered", 0)) + sum(_skipped(values).values())

                    collector.wait(lambda: answered() >= n_clock, 30)
                    row["bag_answered"], row["bag_clock_messages"] = answered(), n_clock
                rows.append(row)
                print(json.dumps(row), file=sys.stderr, flush=True)
            finally:
                node.stop()
                collector.close()
    if as_json:
        print(json.dumps(rows, indent=2))
    else:
        print(
            "| model folder | answers on | start to its ready line, s | start to subscribed on the graph, s | "
            "imports alone, s | ready after imports, s | bag at once |"
        )
        print("|---|---|---|---|---|---|---|")
        for r in rows:
            bag_cell = f"{r['bag_answered']:,} of {r['bag_clock_messages']:,}" if "bag_answered" in r else "—"
            print(
                f"| {r['model']} | {r['runtime']} | {r['start_to_ready_s']:.2f} | {r['start_to_subscribed_s']:.2f} | "
                f"{r['imports_s']:.2f} | {r['start_to_ready_s'] - r['imports_s']:.2f} | {bag_cell} |"
            )
    return rows


def _ready_stamp(log: str) -> float:
    """The wall-clock stamp ROS's logger gave the node's ``ready:`` line (NaN where there is none)."""
    import re

    for line in log.splitlines():
        found = re.search(r"\[(\d+\.\d+)\].*ready:", line)
        if found:
            return float(found.group(1))
    return float("nan")


def _import_seconds(env: dict, repeat: int = 3) -> float:
    """The fastest of ``repeat`` fresh Pythons importing what ``ros run`` imports before it loads a model."""
    code = "import rclpy, deepterra.cli, deepterra.ros.node, deepterra.ros.motion, deepterra.ros.images"
    best = float("inf")
    for _ in range(repeat):
        t0 = time.monotonic()
        subprocess.run([sys.executable, "-c", code], env=env, check=True)
        best = min(best, time.monotonic() - t0)
    return best
