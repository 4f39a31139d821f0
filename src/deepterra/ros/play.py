"""``deepterra ros play``: a bag's messages on their own topics, with their recorded types and timing, from the raw
CDR bytes (as ``ros2 bag play`` does), so that a user without a ROS install, and the tests, can drive a node from
a recording."""

from __future__ import annotations

import time
from pathlib import Path

import rclpy
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..data.bags import find_bags, reading
from ..errors import DataError, DeepterraError
from .messages import message_class

QUEUE = 1000
#: Once the player's writers see their subscribers, how long before the first message: the subscriber learns of the
#: writer a moment after the writer learns of it (DDS discovery runs each way), and a best-effort subscriber drops
#: what comes from a writer it does not know yet.
SETTLE_SECONDS = 0.3
#: At the end, how long to wait for reliable subscribers to have every message (a slow one: a second a thousand).
ACK_SECONDS, ACK_SECONDS_PER_MESSAGE = 10.0, 1e-3


def _read_all(bag: Path, topics: list[str] | None) -> tuple[dict[str, str], list[tuple[int, str, bytes]]]:
    """Each played topic's message type, and every message (receive time [ns], topic, raw CDR) in bag order."""
    with reading(bag) as reader:
        have = {c.topic: c.msgtype for c in reader.connections}
        missing = sorted(set(topics or []) - set(have))
        if missing:
            raise DataError(bag, f"no topic {missing[0]}; the bag has {', '.join(sorted(have)) or 'none'}")
        chosen = [c for c in reader.connections if topics is None or c.topic in topics]
        messages = [(t, c.topic, bytes(raw)) for c, t, raw in reader.messages(connections=chosen)]
    return {c.topic: c.msgtype for c in chosen}, messages


def _publish(pub, raw: bytes) -> None:
    """Publish, again while a subscriber that keeps all is full (the writer's blocking time ran out)."""
    from rclpy._rclpy_pybind11 import RCLError

    while True:
        try:
            return pub.publish(raw)
        except RCLError:
            if not rclpy.ok():
                return
            time.sleep(1e-4)


def play(
    path: Path,
    rate: float = 1.0,
    fast: bool = False,
    loop: bool = False,
    topics: list[str] | None = None,
    wait: float = 0.0,
    subscribers: int = 1,
    args: list[str] | None = None,
    log=print,
) -> int:
    """Publish the bag (or the first bag of a folder); returns the number of messages published. ``wait`` [s]:
    first wait up to this long for ``subscribers`` on every played topic (a volatile subscriber matched later
    misses what was published before)."""
    bags = find_bags(Path(path))
    if not bags:
        raise DataError(path, "no ROS 2 bag (a folder with metadata.yaml, or an .mcap or .db3 file)")
    if not (rate > 0):
        raise DeepterraError(f"rate {rate}: expected a number > 0", parameter="rate")
    types, messages = _read_all(bags[0], topics)
    if not messages:
        raise DataError(bags[0], "no messages to play")
    classes = {t: message_class(name) for t, name in types.items()}
    rclpy.init(args=["deepterra-play", "--ros-args", *(args or [])])
    node = Node("deepterra_play")
    # Reliable, kept until acknowledged: a reliable subscriber that keeps all (the node's reliable:=true) gets every
    # message however fast they come, the writer blocking while it is full; a best-effort one takes what it can.
    qos = QoSProfile(depth=QUEUE, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_ALL)
    pubs = {t: node.create_publisher(cls, t, qos) for t, cls in classes.items()}
    published = 0
    try:
        deadline = time.monotonic() + wait
        few = lambda: sorted(t for t, p in pubs.items() if p.get_subscription_count() < subscribers)  # noqa: E731
        while wait and time.monotonic() < deadline and few():
            time.sleep(0.01)
        if wait and few():
            log(
                f"deepterra: fewer than {subscribers} subscriber(s) on {', '.join(few())} after {wait:g} s; playing anyway"
            )
        elif wait:
            time.sleep(SETTLE_SECONDS)
        log(
            f"playing {bags[0].name}: {len(messages):,} messages on {len(pubs)} topics, "
            + ("as fast as the subscribers take them" if fast else f"at {rate:g}x")
            + (", looping" if loop else "")
        )
        while True:
            start_wall, start_bag = time.monotonic(), messages[0][0]
            for t, topic, raw in messages:
                if not rclpy.ok():  # SIGINT or SIGTERM: rclpy's handlers shut the context down
                    break
                if not fast:
                    delay = start_wall + (t - start_bag) * 1e-9 / rate - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                _publish(pubs[topic], raw)
                published += 1
            if not loop or not rclpy.ok():
                break
        timeout = Duration(seconds=ACK_SECONDS + ACK_SECONDS_PER_MESSAGE * published)
        for p in pubs.values():
            p.wait_for_all_acked(timeout)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return published
