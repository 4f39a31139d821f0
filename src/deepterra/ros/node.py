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
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rclpy
from builtin_interfaces.msg import Time
from rclpy._rclpy_pybind11 import RCLError
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

from ..app.models import open_model
from ..data.bags import CLOCK_COUNT_SECONDS, FieldSpec, bag_time, busiest_topic, model_clock
from ..data.mapping import LogMapping
from ..errors import DeepterraError
from ..features.signals import used_roles
from .answering import AnsweringNode, take
from .live import LiveSamples
from .messages import field_getter, field_problem, has_header, message_class, stamp_seconds, type_name

BURST_SECONDS = 0.05  # taken in one callback, before the executor's other work


@dataclass
class Topics:
    """What the node subscribes to: per topic its mapped fields; the clock topic; header or receive time; the
    message type of each topic where known (from the bags the model was trained on)."""

    fields: dict[str, list[FieldSpec]]
    clock: str | None  # None: the busiest topic over the first second, decided live (deepterra.data.bags)
    time: str
    types: dict[str, str]
    clock_source: str = "[log] clock"  # how the clock was chosen, for the start line

    @property
    def roles(self) -> list[str]:
        return [spec.role for specs in self.fields.values() for spec in specs]

    @classmethod
    def for_model(cls, meta: dict, mapping: LogMapping | None, where: str) -> Topics:
        """The topics of the mapping saved with the model, or of ``mapping`` (``--config``) where given; only the
        roles the model's input reads (the label's sources are not needed live)."""
        saved = meta.get("topics") or {}
        if mapping is not None:
            fields, clock, time_source = mapping.columns, mapping.clock, bag_time(mapping, where)
            types = saved.get("types", {})  # where the mapping names the model's topics, their types are known
        elif saved:
            fields, clock, time_source, types = saved["fields"], None, saved["time"], saved["types"]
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
        if clock is not None and clock not in by_topic:
            raise DeepterraError(
                f"[log] clock = {clock!r}: not a topic the model reads ({', '.join(sorted(by_topic))})"
            )
        chosen = model_clock(clock, saved.get("clock"), by_topic)
        source = (
            "[log] clock"
            if clock
            else "the model's own clock"
            if chosen
            else f"the busiest topic over the first {CLOCK_COUNT_SECONDS:g} s"
        )
        return cls(by_topic, chosen, time_source, {t: types[t] for t in by_topic if t in types}, source)


def load_answerer(model: Path, smooth, min_confidence, unknown_above):
    """The online estimator of a saved model (folder or ``.onnx``; a folder answers on its ONNX graph, built in
    memory), through the one door (:func:`deepterra.app.models.open_model`), its study's name and its SHA-256; an
    option its study's estimator does not take is one line."""
    saved = open_model(model)
    options = {"smooth": smooth, "min_confidence": min_confidence, "unknown_above": unknown_above}
    return saved.online(compile=True, **options), saved.study.name, saved.sha256


class SignalNode(AnsweringNode):
    """Samples on the clock topic, answered as they come; a burst (a backlog, a bag played ``--fast``) in one call of
    the model, with the answers and stamps of one at a time (see the module's text)."""

    LIVE = {
        **AnsweringNode.LIVE,
        "smooth": ("", None, ""),
        # 0: a sample is answered as its clock message arrives (the least latency: the other topics as delivered so
        # far). > 0: held up to this many seconds until every other topic has spoken after it, which makes exactly
        # the bag reader's samples however the topics interleave on the way (a bag replayed --fast).
        "hold": (0.0, lambda v: v >= 0, "expected seconds >= 0"),
    }
    #: Clock messages whose stamp steps set the clock's period, from which a gap tells messages lost on the way.
    PERIOD_STEPS = 20

    def __init__(self, model: Path, answerer, study: str, sha: str, topics: Topics, defaults: dict):
        self.answerer, self.topics = answerer, topics
        super().__init__(model, study, sha, list(topics.fields), defaults)
        self.live = LiveSamples(topics.clock or "", list(topics.fields), self.stale_after)
        self.apply({"smooth": self.smooth, "min_confidence": self.min_confidence})
        self.restarts, self.t0, self.pending, self.batch = 0, None, deque(), []
        self.first_second: list = []  # (topic, msg, info, stamp) while the clock is not yet known
        self.clock_steps, self.clock_period, self.last_clock, self.missed, self.period_missed = [], None, None, 0, 0
        self.names = ["slip"] if getattr(answerer, "regressor", False) else list(answerer.classes)
        self.cost_one, self.cost_burst = self._measure_cost()
        self.hold_timer = self.create_timer(0.05, self._flush)  # a held sample is answered when its time is up
        self.msg_types = {t: message_class(n) for t, n in topics.types.items()}
        self.subs, self.getters = {}, {}
        for topic in topics.fields:
            if topic in self.msg_types:
                self._subscribe(topic)
        waiting = [t for t in topics.fields if t not in self.subs]
        if waiting:
            self.get_logger().info(f"waiting for {', '.join(waiting)} to learn their message types")
            self.discover_timer = self.create_timer(0.1, self._discover)
        clock = topics.clock or f"the busiest of {', '.join(sorted(topics.fields))}"
        what = "slip" if self.names == ["slip"] else f"{len(self.names)} classes ({', '.join(self.names)})"
        self.get_logger().info(
            f"ready: {study} model {self.model.name} ({sha[:12]}) on {answerer.runtime}: answers {what} for each sample on "
            f"{clock} ({topics.clock_source}); {1e3 * self.cost_one:.2f} ms a sample alone, "
            f"{1e3 * self.cost_burst:.3f} ms in a burst; on {self.resolve_topic_name('~/label')} and "
            f"{self.resolve_topic_name('~/probabilities')}"
        )

    def _measure_cost(self, alone: int = 20, burst: int = 200) -> tuple[float, float]:
        """Seconds an answer costs, alone and in a burst, on blank samples (the first also pays the model's lazy
        start: ONNX Runtime's first run, imports, so no real sample does); the estimator starts afresh after."""
        blank = dict.fromkeys(self.topics.roles, 0.0)
        self.answerer.update(0.0, blank)
        times = []
        for k in range(alone):
            start = time.perf_counter()
            self.answerer.update(0.01 * (k + 1), blank)
            times.append(time.perf_counter() - start)
        start = time.perf_counter()
        self.answerer.update_many([(0.01 * (alone + k + 1), blank) for k in range(burst)])
        self.answerer.reset()
        return float(np.median(times)), (time.perf_counter() - start) / burst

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

        def callback(msg, info, topic=topic):
            self._on_message(topic, msg, info)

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

    def pace(self) -> tuple[str | None, dict[str, str]]:
        """The share of clock messages answered since start (those lost on the way counted from the gaps in the
        clock's stamps), and behind where messages were lost this period or an answer came late."""
        clock = self.topics.clock
        messages = (self.received_count[clock] if clock else 0) + self.missed
        values = {
            "clock": clock or "not yet chosen",
            "clock_messages": str(messages),
            "clock_messages_lost": str(self.missed),
            "answered_share": f"{self.answered / max(messages, 1):.4f}",
            "cost_per_sample_ms": f"{1e3 * self.cost_one:.3f}",
        }
        if self.period_missed:
            return f"falling behind: {self.period_missed} clock messages lost this period", values
        if self.period_latency > self.warn_after + self.hold:
            return f"falling behind: an answer {1e3 * self.period_latency:.0f} ms after its message", values
        return None, values

    def _diagnose(self) -> None:
        super()._diagnose()
        self.period_missed = 0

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

    def _on_message(self, topic: str, msg, info) -> None:
        if self.topics.clock is None:
            self._count_first_second(topic, msg, info)
        elif topic == self.topics.clock:
            self._on_clock(msg, info)
        else:
            self._on_held(topic, msg, info)

    def _count_first_second(self, topic: str, msg, info) -> None:
        """No clock yet: keep every message until one is stamped a second after the first, then take the busiest
        topic of that second as the clock (the bag reader's rule) and answer what was kept."""
        stamp = self._stamp(msg, info)
        self.first_second.append((topic, msg, info, stamp))
        start = min(item[3] for item in self.first_second)
        if stamp < start + CLOCK_COUNT_SECONDS:
            return
        times = {t: np.array([st for tp, _, _, st in self.first_second if tp == t]) for t in self.topics.fields}
        self.topics.clock = busiest_topic(times)
        self.live = LiveSamples(self.topics.clock, list(self.topics.fields), self.stale_after)
        counts = ", ".join(f"{t} {int((v < start + CLOCK_COUNT_SECONDS).sum())}" for t, v in sorted(times.items()))
        self.get_logger().info(
            f"no [log] clock: samples on {self.topics.clock}, the busiest topic over the first "
            f"{CLOCK_COUNT_SECONDS:g} s (messages: {counts})"
        )
        kept, self.first_second = self.first_second, []
        for topic, msg, info, _ in kept:
            if topic == self.topics.clock:
                self._hold(msg, info)
                self._ready()
            else:
                self._on_held(topic, msg, info)
        self._answer_batch()

    def _on_held(self, topic: str, msg, info) -> None:
        self.received(topic)
        self.live.offer(topic, self._stamp(msg, info), self._values(topic, msg))

    def _on_clock(self, msg, info) -> None:
        """This clock message and those behind it (for at most BURST_SECONDS: the timers' turn comes, a slow model's
        diagnostics too), each after what the other topics have delivered before it; then every sample made, in one
        call of the model."""
        clock_sub, until = self.subs[self.topics.clock], time.monotonic() + BURST_SECONDS
        while True:
            for topic, sub in self.subs.items():
                if topic != self.topics.clock:
                    while (taken := take(sub)) is not None:
                        self._on_held(topic, *taken)
            self._hold(msg, info)
            self._ready()
            taken = take(clock_sub) if time.monotonic() < until else None
            if taken is None:
                break
            msg, info = taken
        self._answer_batch()

    def _hold(self, msg, info) -> None:
        """A clock message, held until its sample can be made; a gap in the clock's stamps counts the messages lost
        on the way (a queue that overflowed while the node was behind)."""
        self.received(self.topics.clock)
        stamp = self._stamp(msg, info)
        self.pending.append((msg, info, stamp, time.monotonic()))
        if self.last_clock is not None and stamp > self.last_clock:
            step = stamp - self.last_clock
            if self.clock_period is None:
                self.clock_steps.append(step)
                if len(self.clock_steps) == self.PERIOD_STEPS:
                    self.clock_period = float(np.median(self.clock_steps))
            elif 1.5 * self.clock_period < step <= self.stale_after:  # longer: the input stopped (stale), not lost
                lost = int(round(step / self.clock_period)) - 1
                self.missed += lost
                self.period_missed += lost
        self.last_clock = stamp

    def _flush(self) -> None:
        self._ready()
        self._answer_batch()

    def _ready(self) -> None:
        """Make the sample of every held clock message whose turn has come (up to ``hold`` seconds, until every
        other topic has spoken after it), in order, for :meth:`_answer_batch`."""
        topic = self.topics.clock
        while self.pending:
            msg, info, stamp, arrived = self.pending[0]
            if self.hold and not self.live.covered(stamp) and time.monotonic() - arrived < self.hold:
                return
            self.pending.popleft()
            sample = self.live.sample(stamp, self._values(topic, msg))
            if self.live.restarts != self.restarts:
                self._answer_batch()  # the old recording's samples, before the estimator starts again
                self.restarts, self.t0 = self.live.restarts, None
                self.answerer.reset()
                self.get_logger().info(f"{topic} went back in time: a new recording, starting again")
            if sample is None:
                self.period_skipped += 1
                continue
            if self.t0 is None:
                self.t0 = stamp  # as the bag reader: a run's time from its first sample
            header = msg.header.stamp if self.topics.time == "header" else to_time(stamp)
            self.batch.append((stamp - self.t0, sample, header, info["received_timestamp"]))

    def _answer_batch(self) -> None:
        """Every sample made since the last call, answered in one call of the model and published in order."""
        if not self.batch:
            return
        batch, self.batch = self.batch, []
        answers = self.answerer.update_many([(t, sample) for t, sample, _, _ in batch])
        for (_, _, header, arrived), (label, values) in zip(batch, answers):
            self.publish_answer(header, self.names, np.ravel(values), label, arrived)


def to_time(seconds: float) -> Time:
    sec = math.floor(seconds)
    return Time(sec=sec, nanosec=min(int(round((seconds - sec) * 1e9)), 999_999_999))


def build_node(model: Path, mapping: LogMapping | None, smooth, min_confidence, unknown_above, args: list[str] | None):
    """The node, ready to spin (rclpy initialised with ``args``, the ``--ros-args`` part of the command line);
    ``smooth``, ``min_confidence`` and ``unknown_above`` are the defaults of its parameters."""
    answerer, study, sha = load_answerer(model, smooth, min_confidence, unknown_above)
    defaults = {"min_confidence": float(min_confidence or 0.0)}
    if answerer.study.reads == "commands":
        from .motion import MotionNode

        if mapping is not None:
            raise DeepterraError("config: a mapping of topics is for signal models; remap a motion model's topics")
        rclpy.init(args=["deepterra", "--ros-args", *(args or [])])
        return MotionNode(model, answerer, study, sha, defaults)
    if answerer.study.reads == "images":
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
