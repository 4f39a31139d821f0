"""ROS 2 traffic for tests and benchmarks, kept on this machine: discovery on localhost only, a domain of each
pytest worker's own, and a Fast DDS profile that allows only shared memory and UDP on 127.0.0.1. Every wait has a
timeout, so a test fails rather than hangs."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

PROFILE = Path(__file__).with_name("fastdds_localhost.xml")
#: The ROS domains of these tests: one per pytest-xdist worker (benchmarks take BENCH_DOMAIN).
FIRST_DOMAIN, BENCH_DOMAIN = 60, 90


def ros_env(log_dir: Path, domain: int | None = None) -> dict[str, str]:
    """The environment of every process that speaks DDS here (also set in this process, for the collector)."""
    if domain is None:
        worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
        domain = FIRST_DOMAIN + int(worker.removeprefix("gw") or 0)
    env = {
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
        "ROS_DOMAIN_ID": str(domain),
        "FASTRTPS_DEFAULT_PROFILES_FILE": str(PROFILE),
        "RMW_IMPLEMENTATION": "rmw_fastrtps_cpp",
        "ROS_LOG_DIR": str(log_dir),
    }
    os.environ.update(env)
    return {**os.environ, **env}


def deepterra(*args) -> list[str]:
    """The command line of the installed CLI (beside this interpreter)."""
    return [str(Path(sys.executable).with_name("deepterra")), *map(str, args)]


class Stream:
    """One node's answers, in order: (stamp, class names, probabilities) and labels."""

    def __init__(self, node_name: str):
        self.topics = (f"{node_name}/probabilities", f"{node_name}/label")
        self.probabilities, self.labels = [], []

    def on_probabilities(self, msg):
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        self.probabilities.append((stamp, list(msg.name), list(msg.position)))


class Answers:
    """Nodes' answers (``~/probabilities`` with ``~/label``) and ``/diagnostics``, collected in this process on
    one rclpy context of its own (one executor: every node's answers are taken while any is waited for)."""

    def __init__(self, *node_names: str, answers: bool = True):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState
        from std_msgs.msg import String

        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("test_collector", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_ALL)
        self.streams = {name: Stream(name) for name in node_names or ("/deepterra",)}
        # answers=False: diagnostics only (a collector that takes answers slower than a reliable node makes them
        # paces the node, as any such subscriber would)
        subscribed = self.streams.values() if answers else ()
        for stream in subscribed:
            self.node.create_subscription(JointState, stream.topics[0], stream.on_probabilities, qos)
            self.node.create_subscription(String, stream.topics[1], lambda m, s=stream: s.labels.append(m.data), qos)
        self.diagnostics = []
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self.diagnostics.append, 100)
        first = next(iter(self.streams.values()))
        self.probabilities, self.labels = first.probabilities, first.labels  # one node's, the usual case

    def wait(self, done, timeout: float) -> bool:
        """Spin until ``done()`` or ``timeout`` seconds; whether it came."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if done():
                return True
            self.executor.spin_once(timeout_sec=0.05)
        return done()

    def connected(self) -> bool:
        """Whether every node's answer topics have their publisher (answers made before would be lost)."""
        return all(self.node.count_publishers(t) for s in self.streams.values() for t in s.topics)

    def publisher(self, cls, topic: str):
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        return self.node.create_publisher(cls, topic, QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))

    def subscribers(self, topic: str) -> int:
        return self.node.count_subscribers(topic)

    def status(self, suffix: str):
        """The latest diagnostic status whose name ends with ``suffix``, or None."""
        for array in reversed(self.diagnostics):
            for status in array.status:
                if status.name.endswith(suffix):
                    return status
        return None

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()


def refusing(folder: Path, modules=("torch", "sklearn")) -> dict[str, str]:
    """Environment entries under which a Python process cannot import ``modules``: each try is written to
    ``folder/refused.txt`` (a caller that swallows the ImportError is still caught)."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "sitecustomize.py").write_text(
        "import sys\n"
        f"REFUSED, LOG = {tuple(modules)!r}, {str(folder / 'refused.txt')!r}\n"
        "class _Refuse:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in REFUSED:\n"
        "            open(LOG, 'a').write(name + '\\n')\n"
        "            raise ImportError(f'{name}: refused here (the robot has only onnxruntime)')\n"
        "sys.meta_path.insert(0, _Refuse())\n"
    )
    return {"PYTHONPATH": str(folder)}


class NodeProcess:
    """``deepterra ros run`` in a process of its own, its output in a file; stopped (SIGINT, then killed) on exit."""

    def __init__(self, args, env: dict, log: Path):
        self.log = log
        self.out = open(log, "w")
        self.proc = subprocess.Popen(deepterra("ros", "run", *args), env=env, stdout=self.out, stderr=subprocess.STDOUT)

    def output(self) -> str:
        if not self.out.closed:
            self.out.flush()
        return self.log.read_text()

    def stop(self, signal_number: int | None = None, timeout: float = 15.0) -> int:
        import signal

        if self.proc.poll() is None:
            self.proc.send_signal(signal_number or signal.SIGINT)
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)
            return -9
        finally:
            self.out.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()
