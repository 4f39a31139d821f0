"""``deepterra ros run``: one node that answers a saved model on the robot's own topics.

Signal models (``slip``, terrain from ``proprio``) subscribe to the topics of the model's log mapping (saved with a
model trained on bags, or ``--config``), put them on the clock topic's samples as the bag reader does
(:mod:`.live`), feed the study's online estimator and publish, stamped with the sample each answers:

- ``~/probabilities`` (``sensor_msgs/JointState``): ``name`` the class names, ``position`` their probabilities
  (a slip regressor: ``["slip"]`` and its slip);
- ``~/label`` (``std_msgs/String``): the answer, or ``abstain`` below ``min_confidence``; published after its
  probabilities, so the two pair in order.

Image models answer on ``image`` (``sensor_msgs/Image``) and ``image/compressed`` (``CompressedImage``), see
:mod:`.images`. Every node publishes ``/diagnostics`` (``diagnostic_msgs/DiagnosticArray``) once a
``diagnostics_period``: each input topic's rate and age, the answer latency, the shares of abstentions and of
skipped samples by reason, and the model's SHA-256.

Parameters (``--ros-args -p name:=value``, also set while running): ``min_confidence``, ``smooth`` (terrain from
proprioception), ``unknown_above`` (terrain images), ``stale_after``, ``warn_after``, ``hold``; at start only
``diagnostics_period``, ``reliable`` and ``queue_size``.
"""

from __future__ import annotations

import math
import time
from collections import Counter, deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy._rclpy_pybind11 import RCLError
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from ..data.bags import FieldSpec, bag_time
from ..data.mapping import LogMapping
from ..errors import DeepterraError
from ..features.signals import used_roles
from ..models.persist import model_identity
from ..studies.common import ABSTAIN
from .live import LiveSamples
from .messages import field_getter, field_problem, has_header, message_class, stamp_seconds, type_name

NODE_NAME = "deepterra"
QUEUE = 50  # input messages kept for a node that is behind (sensor-data QoS keeps 5: a GC pause would drop some)
ANSWER_QUEUE = 100
BURST_SECONDS = 0.05  # taken in one callback, before the executor's other work


@dataclass
class Topics:
    """What the node subscribes to: per topic its mapped fields; the clock topic; header or receive time; the
    message type of each topic where known (from the bags the model was trained on)."""

    fields: dict[str, list[FieldSpec]]
    clock: str
    time: str
    types: dict[str, str]

    @property
    def roles(self) -> list[str]:
        return [spec.role for specs in self.fields.values() for spec in specs]

    @classmethod
    def for_model(cls, meta: dict, mapping: LogMapping | None, where: str) -> Topics:
        """The topics of the mapping saved with the model, or of ``mapping`` (``--config``) where given; only the
        roles the model's input reads (the label's sources are not needed live)."""
        saved = meta.get("topics") or {}
        if mapping is not None:
            fields, clock, time_source, types = dict(mapping.channels), mapping.clock, bag_time(mapping, where), {}
        elif saved:
            fields, clock, time_source, types = saved["fields"], saved["clock"], saved["time"], saved["types"]
        else:
            raise DeepterraError(
                f"{where}: trained on logs, not bags, so it holds no topics; pass --config with [channels] "
                'such as accel_x = "/imu/data:linear_acceleration.x" and [log] clock = "/imu/data"'
            )
        roles = used_roles(meta["input"], meta.get("signals") or {}, meta["channels"], set(fields))
        missing = sorted(roles - set(fields))
        if missing:
            raise DeepterraError(f"{where}: the model reads {', '.join(missing)}; the mapping maps no topic to it")
        specs = [FieldSpec(role, fields[role], where) for role in sorted(roles)]
        by_topic: dict[str, list[FieldSpec]] = {}
        for spec in specs:
            by_topic.setdefault(spec.topic, []).append(spec)
        if clock is None:
            raise DeepterraError(
                f"{where}: no clock topic: set [log] clock to the topic whose messages are the samples "
                f"(one of {', '.join(sorted(by_topic))})"
            )
        if clock not in by_topic:
            raise DeepterraError(
                f"[log] clock = {clock!r}: not a topic the model reads ({', '.join(sorted(by_topic))})"
            )
        return cls(by_topic, clock, time_source, {t: types[t] for t in by_topic if t in types})


def load_answerer(model: Path, smooth, min_confidence, unknown_above):
    """The online estimator of a saved model (folder or ``.onnx``), its study and its SHA-256."""
    study, sha = model_identity(model)
    if smooth is not None and study != "proprio":
        raise DeepterraError(f"smooth: for terrain-from-proprioception models, not {study}", parameter="smooth")
    if unknown_above is not None and study != "terrain":
        raise DeepterraError(f"unknown_above: for terrain image models, not {study}", parameter="unknown_above")
    if study == "slip":
        from ..online import OnlineSlipEstimator

        return OnlineSlipEstimator(model, min_confidence), study, sha
    if study == "proprio":
        from ..online import OnlineTerrainEstimator

        return OnlineTerrainEstimator(model, smooth, min_confidence), study, sha
    if study in ("terrain", "terrain-map"):
        from ..online import OnlineImageEstimator

        return OnlineImageEstimator(model, min_confidence, unknown_above), study, sha
    raise DeepterraError(f"{model}: a {study} model; the node answers slip, proprio, terrain and dtseg models")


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
        answers = QoSProfile(  # reliable:=true: a reliable subscriber gets every answer (the node waits for it)
            depth=ANSWER_QUEUE,
            reliability=ReliabilityPolicy.RELIABLE,
            history=HistoryPolicy.KEEP_ALL if reliable else HistoryPolicy.KEEP_LAST,
        )
        self.pub_proba = self.create_publisher(JointState, "~/probabilities", answers)
        self.pub_label = self.create_publisher(String, "~/label", answers)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.diag_timer = self.create_timer(period, self._diagnose)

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
        self.latencies.add(time.time() - arrived_ns * 1e-9)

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
        level = DiagnosticStatus.WARN if stale or self.period_skipped else DiagnosticStatus.OK
        array.status.append(
            self._status(
                level,
                f"{self.get_fully_qualified_name()}: answers",
                "no answer on stale inputs" if stale else "answering" if self.answered else "no answer yet",
                answered=str(self.answered),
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
        self.period_skipped = 0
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


class SignalNode(AnsweringNode):
    """Samples on the clock topic, answered as they come (see the module's text)."""

    LIVE = {
        **AnsweringNode.LIVE,
        "smooth": ("", None, ""),
        # 0: a sample is answered as its clock message arrives (the least latency: the other topics as delivered so
        # far). > 0: held up to this many seconds until every other topic has spoken after it, which makes exactly
        # the bag reader's samples however the topics interleave on the way (a bag replayed --fast).
        "hold": (0.0, lambda v: v >= 0, "expected seconds >= 0"),
    }

    def __init__(self, model: Path, answerer, study: str, sha: str, topics: Topics, defaults: dict):
        self.answerer, self.topics = answerer, topics
        super().__init__(model, study, sha, list(topics.fields), defaults)
        self.live = LiveSamples(topics.clock, list(topics.fields), self.stale_after)
        self.apply({"smooth": self.smooth, "min_confidence": self.min_confidence})
        self.restarts, self.t0, self.pending = 0, None, deque()
        # One answer before the first sample: its lazy start-up (ONNX Runtime's first run, imports) is not paid by it
        self.answerer.update(0.0, dict.fromkeys(topics.roles, 0.0))
        self.answerer.reset()
        self.hold_timer = self.create_timer(0.05, self._flush)  # a held sample is answered when its time is up
        self.names = ["slip"] if getattr(answerer, "regressor", False) else list(answerer.classes)
        self.msg_types = {t: message_class(n) for t, n in topics.types.items()}
        self.subs, self.getters = {}, {}
        for topic in topics.fields:
            if topic in self.msg_types:
                self._subscribe(topic)
        waiting = [t for t in topics.fields if t not in self.subs]
        if waiting:
            self.get_logger().info(f"waiting for {', '.join(waiting)} to learn their message types")
            self.discover_timer = self.create_timer(0.1, self._discover)
        self.get_logger().info(
            f"{study} model {self.model.name} ({sha[:12]}): samples on {topics.clock}, answers on "
            f"{self.resolve_topic_name('~/label')} and {self.resolve_topic_name('~/probabilities')}"
        )

    def apply(self, values: dict) -> None:
        if "smooth" in values and values["smooth"] and not hasattr(self.answerer, "smooth"):
            raise DeepterraError("smooth: for terrain models; a slip model answers every sample")
        super().apply(values)
        self.answerer.min_confidence = self.min_confidence or None
        if hasattr(self.answerer, "smooth"):
            from ..studies.proprio import smoothing_span

            span = smoothing_span(self.smooth or None)
            self.answerer.smooth = None if span is None else span.value
        if hasattr(self, "live"):
            self.live.stale_after = self.stale_after

    # -- subscriptions -------------------------------------------------------------------------------------------

    def _subscribe(self, topic: str) -> None:
        cls = self.msg_types[topic]
        for spec in self.topics.fields[topic]:
            problem = field_problem(spec, cls)
            if problem:
                raise DeepterraError(f"topic {topic}: {problem} (for {spec.role} = {spec.text!r})")
        if self.topics.time == "header" and not has_header(cls):
            raise DeepterraError(f'topic {topic} ({type_name(cls)}) has no header stamp: set time = "receive"')
        self.getters[topic] = [(spec.role, field_getter(spec)) for spec in self.topics.fields[topic]]
        if topic == self.topics.clock:
            callback = self._on_clock
        else:

            def callback(msg, info, topic=topic):
                self._on_held(topic, msg, info)

        self.subs[topic] = self.create_subscription(cls, topic, callback, self.qos)

    def _discover(self) -> None:
        graph = dict(self.get_topic_names_and_types())
        for topic in self.topics.fields:
            if topic not in self.subs and graph.get(topic):
                self.msg_types[topic] = message_class(graph[topic][0])
                self._subscribe(topic)
        if len(self.subs) == len(self.topics.fields):
            self.discover_timer.cancel()

    def check(self) -> None:
        """A publisher of a mapped topic with another type than the model's: one line, exit 2."""
        for topic, cls in self.msg_types.items():
            expected = type_name(cls)
            for info in self.get_publishers_info_by_topic(topic):
                if info.topic_type != expected:
                    raise DeepterraError(
                        f"topic {topic}: expected {expected} (the model's mapping), found {info.topic_type} "
                        f"(published by {info.node_namespace.rstrip('/')}/{info.node_name})"
                    )

    def describe_input(self, topic: str) -> dict[str, str]:
        kind = type_name(self.msg_types[topic]) if topic in self.msg_types else "unknown"
        return {"type": kind, "roles": ", ".join(s.role for s in self.topics.fields[topic])}

    def skipped(self) -> dict[str, int]:
        return dict(self.live.skipped)

    # -- answers -------------------------------------------------------------------------------------------------

    def _values(self, topic: str, msg) -> dict[str, float]:
        out = {}
        for role, get in self.getters[topic]:
            try:
                out[role] = get(msg)
            except (TypeError, ValueError):
                out[role] = math.nan
        return out

    def _stamp(self, msg, info) -> float:
        if self.topics.time == "receive":
            return info["received_timestamp"] * 1e-9
        return stamp_seconds(msg.header.stamp)

    def _on_held(self, topic: str, msg, info) -> None:
        self.received(topic)
        self.live.offer(topic, self._stamp(msg, info), self._values(topic, msg))

    def _on_clock(self, msg, info) -> None:
        """This clock message and those behind it (for at most BURST_SECONDS: the timers' turn comes, a slow model's
        diagnostics too), each after what the other topics have delivered before it."""
        clock_sub, until = self.subs[self.topics.clock], time.monotonic() + BURST_SECONDS
        while True:
            for topic, sub in self.subs.items():
                if topic != self.topics.clock:
                    while (taken := take(sub)) is not None:
                        self._on_held(topic, *taken)
            self._answer(msg, info)
            taken = take(clock_sub) if time.monotonic() < until else None
            if taken is None:
                return
            msg, info = taken

    def _answer(self, msg, info) -> None:
        """Hold the clock message (up to ``hold`` seconds, until every other topic has spoken after it), then
        answer every held one whose turn has come, in order."""
        self.received(self.topics.clock)
        self.pending.append((msg, info, time.monotonic()))
        self._flush()

    def _flush(self) -> None:
        topic = self.topics.clock
        while self.pending:
            msg, info, arrived = self.pending[0]
            stamp = self._stamp(msg, info)
            if self.hold and not self.live.covered(stamp) and time.monotonic() - arrived < self.hold:
                return
            self.pending.popleft()
            sample = self.live.sample(stamp, self._values(topic, msg))
            if self.live.restarts != self.restarts:
                self.restarts, self.t0 = self.live.restarts, None
                self.answerer.reset()
                self.get_logger().info(f"{topic} went back in time: a new recording, starting again")
            if sample is None:
                self.period_skipped += 1
                continue
            if self.t0 is None:
                self.t0 = stamp  # as the bag reader: a run's time from its first sample
            label, values = self.answerer.update(stamp - self.t0, sample)
            header = msg.header.stamp if self.topics.time == "header" else to_time(stamp)
            self.publish_answer(header, self.names, np.ravel(values), label, info["received_timestamp"])


def to_time(seconds: float) -> Time:
    sec = math.floor(seconds)
    return Time(sec=sec, nanosec=min(int(round((seconds - sec) * 1e9)), 999_999_999))


def build_node(model: Path, mapping: LogMapping | None, smooth, min_confidence, unknown_above, args: list[str] | None):
    """The node, ready to spin (rclpy initialised with ``args``, the ``--ros-args`` part of the command line);
    ``smooth``, ``min_confidence`` and ``unknown_above`` are the defaults of its parameters."""
    answerer, study, sha = load_answerer(model, smooth, min_confidence, unknown_above)
    defaults = {"min_confidence": float(min_confidence or 0.0)}
    if study in ("terrain", "terrain-map"):
        from .images import ImageNode

        if mapping is not None:
            raise DeepterraError("config: a mapping of topics is for signal models; an image model reads image")
        rclpy.init(args=["deepterra", "--ros-args", *(args or [])])
        return ImageNode(model, answerer, study, sha, {**defaults, "unknown_above": answerer.unknown_above or 0.0})
    topics = Topics.for_model(answerer.meta, mapping, str(model))
    rclpy.init(args=["deepterra", "--ros-args", *(args or [])])
    return SignalNode(
        model, answerer, study, sha, topics, {**defaults, "smooth": "" if smooth is None else str(smooth)}
    )


def spin(node) -> int:
    """Spin until SIGINT or SIGTERM (exit 0); bad input met while running (a mismatched topic type) ends it with
    the one-line error (exit 2, from the CLI)."""
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RCLError:
        if rclpy.ok():
            raise
        # SIGTERM's handler shut the context down while the executor was between two waits: a clean stop too
    finally:
        executor.shutdown()
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0
