"""What every deepterra node shares (:class:`AnsweringNode`): its parameters, its input QoS, the answer topics, the
latency and the diagnostics. The signal node (:mod:`.node`) and the image node (:mod:`.images`) build on it."""

from __future__ import annotations

import math
import time
from collections import Counter
from pathlib import Path

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from ..errors import DeepterraError
from ..studies.common import ABSTAIN

NODE_NAME = "deepterra"
QUEUE = 50  # input messages kept for a node that is behind (sensor-data QoS keeps 5: a GC pause would drop some)
ANSWER_QUEUE = 100


class LatencyHistogram:
    """Latencies in log-spaced bins (10 us to 100 s, 2 % wide): O(1) an answer and its quantiles over every answer
    since start, so the diagnostics cost the control loop nothing (a sort of every latency would)."""

    LOW, HIGH, STEP = 1e-5, 1e2, 1.02

    def __init__(self):
        self.edges = self.LOW * self.STEP ** np.arange(int(math.log(self.HIGH / self.LOW, self.STEP)) + 2)
        self.counts = np.zeros(len(self.edges) + 1, np.int64)

    def add(self, seconds: float) -> None:
        k = 0 if seconds <= self.LOW else int(math.log(seconds / self.LOW, self.STEP)) + 1
        self.counts[min(k, len(self.counts) - 1)] += 1

    def quantile(self, q: float) -> float:
        """The upper edge of the bin holding the q-quantile (NaN before the first answer)."""
        total = int(self.counts.sum())
        if not total:
            return math.nan
        k = int(np.searchsorted(np.cumsum(self.counts), q * total))
        return float(self.edges[min(k, len(self.edges) - 1)])


def input_qos(reliable: bool, depth: int) -> QoSProfile:
    """Sensor-data QoS (best effort, volatile: a late message is worth less than the next), ``depth`` deep; or,
    ``reliable``, every message kept until taken (a bag replayed ``--fast`` loses none)."""
    if reliable:
        return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_ALL)
    return QoSProfile(
        depth=depth,
        reliability=qos_profile_sensor_data.reliability,
        history=HistoryPolicy.KEEP_LAST,
        durability=qos_profile_sensor_data.durability,
    )


def take(sub):
    """The next message waiting on a subscription and its info, or None: what the executor does for one callback,
    without its per-message cost (a burst is taken in one go)."""
    with sub.handle:
        return sub.handle.take_message(sub.msg_type, sub.raw)


class AnsweringNode(Node):
    """What every deepterra node shares: its parameters, its input QoS, the answer topics and the diagnostics. A
    subclass subscribes to its inputs, calls :meth:`received` per message and :meth:`publish_answer` per answer."""

    #: Parameters set while running: name -> (default, check); a subclass adds its own.
    LIVE = {
        "min_confidence": (0.0, lambda v: 0 <= v < 1, "expected [0, 1)"),
        "stale_after": (1.0, lambda v: v > 0, "expected seconds > 0"),
        "warn_after": (0.25, lambda v: v > 0, "expected seconds > 0"),
    }

    def __init__(self, model: Path, study: str, sha: str, inputs: list[str], defaults: dict):
        super().__init__(NODE_NAME)
        loose = ParameterDescriptor(dynamic_typing=True)  # stale_after:=1 as well as 1.0; smooth:=5 as "5s"
        for name, (default, _, _) in self.LIVE.items():
            setattr(self, name, self.declare_parameter(name, defaults.get(name, default), loose).value)
        period = self.declare_parameter("diagnostics_period", 1.0).value
        reliable = self.declare_parameter("reliable", False).value
        self.qos = input_qos(reliable, self.declare_parameter("queue_size", QUEUE).value)
        self.add_on_set_parameters_callback(self._on_parameters)
        self.model, self.study, self.sha, self.inputs = Path(model), study, sha, inputs
        self.received_count, self.period_count, self.last_wall = Counter(), Counter(), {}
        self.answered, self.abstained, self.period_skipped = 0, 0, 0
        self.latencies = LatencyHistogram()  # a message's arrival to its answer, every answer since start
        self.period_latency = 0.0  # the longest this diagnostics period
        self.answer_qos = QoSProfile(  # reliable:=true: a reliable subscriber gets every answer (the node waits)
            depth=ANSWER_QUEUE,
            reliability=ReliabilityPolicy.RELIABLE,
            history=HistoryPolicy.KEEP_ALL if reliable else HistoryPolicy.KEEP_LAST,
        )
        if self.answers_classes():  # a node that answers otherwise (maps, poses) advertises no silent topics
            self.pub_proba = self.create_publisher(JointState, "~/probabilities", self.answer_qos)
            self.pub_label = self.create_publisher(String, "~/label", self.answer_qos)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.diag_timer = self.create_timer(period, self._diagnose)

    def answers_classes(self) -> bool:
        """Whether it answers a class and its probabilities (``~/label``, ``~/probabilities``)."""
        return True

    # -- parameters ------------------------------------------------------------------------------------------------

    def _on_parameters(self, params) -> SetParametersResult:
        for p in params:
            if p.name in self.LIVE:
                _, ok, expected = self.LIVE[p.name]
                try:
                    good = ok is None or ok(p.value)
                except (TypeError, ValueError):
                    good = False
                if not good:
                    return SetParametersResult(successful=False, reason=f"{p.name} {p.value!r}: {expected}")
        try:
            self.apply({p.name: p.value for p in params if p.name in self.LIVE})
        except DeepterraError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def apply(self, values: dict) -> None:
        """Parameters changed while running (already checked)."""
        for name, value in values.items():
            setattr(self, name, value)

    # -- inputs and answers ----------------------------------------------------------------------------------------

    def received(self, topic: str) -> None:
        self.received_count[topic] += 1
        self.period_count[topic] += 1
        self.last_wall[topic] = time.monotonic()

    def skipped(self) -> dict[str, int]:
        """Messages or samples not answered, by reason, since start."""
        return {}

    def publish_answer(self, stamp, names: list[str], values, label: str, arrived_ns: int) -> None:
        """``values`` under ``names`` on ~/probabilities, then ``label`` on ~/label; ``arrived_ns``: when the
        message answered arrived (system time), for the latency."""
        proba = JointState()
        proba.header.stamp = stamp
        proba.name = names
        proba.position = [float(v) for v in values]
        self.pub_proba.publish(proba)
        self.pub_label.publish(String(data=label))
        self.count_answer(label, arrived_ns)

    def count_answer(self, label: str, arrived_ns: int) -> None:
        self.answered += 1
        self.abstained += label == ABSTAIN
        latency = time.time() - arrived_ns * 1e-9
        self.latencies.add(latency)
        self.period_latency = max(self.period_latency, latency)

    def pace(self) -> tuple[str | None, dict[str, str]]:
        """Whether the node fell behind this diagnostics period (what to say, or None) and what the diagnostics show
        of its pace; by default, behind where an answer came later than ``warn_after`` after its message."""
        if self.period_latency > self.warn_after:
            return f"falling behind: an answer {1e3 * self.period_latency:.0f} ms after its message", {}
        return None, {}

    # -- diagnostics -----------------------------------------------------------------------------------------------

    def check(self) -> None:
        """Called once a diagnostics period: raise DeepterraError to stop on bad input (a mismatched type)."""

    def _diagnose(self) -> None:
        self.check()
        now, period = time.monotonic(), self.diag_timer.timer_period_ns * 1e-9
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        stale = False
        for topic in self.inputs:
            age = now - self.last_wall[topic] if topic in self.last_wall else math.inf
            if age <= self.warn_after:
                level, message = DiagnosticStatus.OK, "ok"
            elif age <= self.stale_after:
                level, message = DiagnosticStatus.WARN, f"late: no message for {age:.2f} s"
            else:
                level, stale = DiagnosticStatus.STALE, True
                message = "no message yet" if topic not in self.last_wall else f"stale: no message for {age:.1f} s"
            array.status.append(
                self._status(
                    level,
                    f"{self.get_fully_qualified_name()}: input {self.resolve_topic_name(topic)}",
                    message,
                    rate_hz=f"{self.period_count[topic] / period:.1f}",
                    age_s=f"{age:.3f}",
                    messages=str(self.received_count[topic]),
                    **self.describe_input(topic),
                )
            )
        skipped = self.skipped()
        seen = self.answered + sum(skipped.values())
        behind, pace = self.pace()
        level = DiagnosticStatus.WARN if stale or self.period_skipped or behind else DiagnosticStatus.OK
        message = "answering" if self.answered else "no answer yet"
        array.status.append(
            self._status(
                level,
                f"{self.get_fully_qualified_name()}: answers",
                "no answer on stale inputs" if stale else behind or message,
                answered=str(self.answered),
                **pace,
                abstained_share=f"{self.abstained / max(self.answered, 1):.4f}",
                skipped_share=f"{sum(skipped.values()) / max(seen, 1):.4f}",
                **{f"skipped_{reason}": str(n) for reason, n in sorted(skipped.items())},
                latency_p50_ms=f"{1e3 * self.latencies.quantile(0.50):.3f}",
                latency_p99_ms=f"{1e3 * self.latencies.quantile(0.99):.3f}",
                model=str(self.model),
                model_sha256=self.sha,
                study=self.study,
            )
        )
        self.period_count.clear()
        self.period_skipped, self.period_latency = 0, 0.0
        self.pub_diag.publish(array)

    def describe_input(self, topic: str) -> dict[str, str]:
        """What the diagnostics say of an input topic beside its rate and age."""
        return {}

    def _status(self, level, name: str, message: str, **values) -> DiagnosticStatus:
        return DiagnosticStatus(
            level=level,
            name=name,
            message=message,
            hardware_id=self.sha[:12],
            values=[KeyValue(key=k, value=v) for k, v in values.items()],
        )
