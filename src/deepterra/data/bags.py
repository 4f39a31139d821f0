"""ROS 2 bags read directly: rosbag2 folders (SQLite3 or MCAP storage), bare ``.mcap`` / ``.db3`` files, or a folder
of them (one run per bag), with the ``rosbags`` library (pure Python; no ROS installation).

The mapping is the ``deepterra.toml`` of CSV logs, with message fields in place of columns — topic, colon, field
path with an optional index::

    [log]
    time = "header"          # each message's header stamp (the default); "receive": the bag's receive time
    clock = "/imu/data"      # optional: the topic whose messages are the samples (default: the busiest mapped one)
    wheel_radius = 0.3       # with ground_speed and wheel_speed: slip = 1 - v / (omega r), as for CSV logs

    [channels]
    torque = "/wheel/state:effort[0]"
    accel_x = "/imu/data:linear_acceleration.x"
    gyro_y = "/imu/data:angular_velocity.y"
    wheel_speed = "/wheel/state:velocity[0]"
    ground_speed = "/odom:twist.twist.linear.x"

Topics at different rates are put on the clock topic's samples: every other topic is held at its latest message
at or before each sample (a causal zero-order hold: nothing is looked up ahead), and samples before every mapped
topic has spoken are dropped.
"""

from __future__ import annotations

import re
import warnings
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from ..errors import DataError, DeepterraError, DeepterraWarning
from .mapping import LogMapping
from .signals import Run, SignalDataset, base_role
from .tabular import CONFIG_NAME, constant_channels, find_config, finish_dataset, signal_dataset, with_derived
from .timebase import step_back

BAG_FILES = (".mcap", ".db3")
TIME_SOURCES = ("header", "receive")
#: A field path's step: a name, and an index (a number, or a name looked up in the message's ``name`` list: a
#: JointState's joint, ``effort[front_left_wheel]``).
_SEGMENT = re.compile(r"^([A-Za-z_]\w*)(?:\[([^\].]+)\])?$")


def _is_bag(path: Path) -> bool:
    """A rosbag2 folder (with its metadata.yaml) or a bare storage file."""
    return (path.is_dir() and (path / "metadata.yaml").is_file()) or (
        path.is_file() and path.suffix.lower() in BAG_FILES
    )


def find_bags(path: Path) -> list[Path]:
    """The bags ``path`` is or holds (none: not a bag source)."""
    path = Path(path)
    if _is_bag(path):
        return [path]
    if path.is_dir():
        return sorted(p for p in path.iterdir() if _is_bag(p))
    return []


def _index(text: str | None) -> int | str | None:
    if text is None:
        return None
    return int(text) if text.strip().isdigit() else text.strip()


def joint_index(parent, joint: str) -> int | None:
    """Where ``joint`` stands in a message's ``name`` list (a JointState's joints), or None."""
    names = list(getattr(parent, "name", None) or [])
    return names.index(joint) if joint in names else None


class FieldSpec:
    """``/topic:field.sub[index]``: one number out of each message of a topic; the index a position, or a joint's
    name in the message's ``name`` list (``/joint_states:velocity[rear_left_wheel]``)."""

    def __init__(self, role: str, text: str, where):
        topic, sep, path = text.partition(":")
        self.role, self.text, self.topic = role, text, topic
        self.steps: list[tuple[str, int | str | None]] = []
        for part in path.split(".") if sep else []:
            m = _SEGMENT.match(part)
            if not m:
                break
            self.steps.append((m.group(1), _index(m.group(2))))
        if not sep or not topic.startswith("/") or not path or len(self.steps) != len(path.split(".")):
            raise DataError(
                where,
                f"[channels] {role} = {text!r}: expected TOPIC:FIELD such as "
                "'/imu/data:linear_acceleration.x', '/wheel/state:effort[0]' or '/joint_states:velocity[left_wheel]'",
            )

    def value(self, msg, where, index: int) -> float:
        """The number this field holds in ``msg`` (the ``index``-th message of the topic, for errors)."""
        obj, done = msg, []
        for name, item in self.steps:
            if not hasattr(obj, name):
                fields = [f for f in getattr(obj, "__dataclass_fields__", {}) if f != "__msgtype__"]
                at = ".".join(done) or "the message"
                raise DataError(
                    where,
                    f"topic {self.topic} ({msg.__msgtype__}): {at} has no field {name!r} "
                    f"(for {self.role}); fields are {', '.join(fields) or 'none'}",
                )
            parent, obj = obj, getattr(obj, name)
            done.append(name)
            if isinstance(item, str):
                at = joint_index(parent, item)
                if at is None:
                    names = ", ".join(map(str, getattr(parent, "name", None) or [])) or "none"
                    raise DataError(
                        where,
                        f"topic {self.topic}, message {index + 1}: no joint {item!r} in its name list (for "
                        f"{self.role}); its joints are {names}",
                    )
                item = at
            if item is not None:
                if len(obj) <= item:
                    raise DataError(
                        where,
                        f"topic {self.topic}, message {index + 1}: {'.'.join(done)} has {len(obj)} "
                        f"values, expected index {item} (for {self.role})",
                    )
                obj = obj[item]
                done[-1] += f"[{item}]"
        if isinstance(obj, (bool, str, bytes)) or not np.isscalar(obj) or not np.isfinite(float(obj)):
            raise DataError(
                where,
                f"topic {self.topic}, message {index + 1}: {'.'.join(done)} is {obj!r:.40}, "
                f"expected a finite number (for {self.role})",
            )
        return float(obj)


def _stamp(msg, topic: str, where) -> float:
    header = getattr(msg, "header", None)
    if header is None:
        raise DataError(where, f'topic {topic} ({msg.__msgtype__}) has no header stamp: set time = "receive" in [log]')
    return header.stamp.sec + header.stamp.nanosec * 1e-9


@contextmanager
def reading(bag: Path):
    """rosbags' reader of a bag (a folder, an .mcap or a .db3); whatever it raises on a truncated or foreign file
    (SQLite, MCAP and YAML errors of several types) becomes one line naming the bag."""
    from rosbags.highlevel import AnyReader

    try:
        with AnyReader([bag]) as reader:
            yield reader
    except DeepterraError:
        raise
    except Exception as exc:
        detail = str(exc).splitlines()[0][:120] if str(exc) else "no detail"
        raise DataError(bag, f"cannot read as a ROS 2 bag ({type(exc).__name__}: {detail})") from None


def _read(bag: Path, specs: list[FieldSpec], time_source: str, types: dict[str, str]):
    """Per mapped topic: its message times [s] and each mapped field's values, in the bag's order; each mapped
    topic's message type is put in ``types``."""
    by_topic: dict[str, list[FieldSpec]] = {}
    for s in specs:
        by_topic.setdefault(s.topic, []).append(s)
    topics = set(by_topic)
    out: dict[str, tuple[list, dict[str, list]]] = {t: ([], {s.role: [] for s in by_topic[t]}) for t in topics}
    with reading(bag) as reader:
        have = {c.topic: c.msgtype for c in reader.connections}
        missing = sorted(topics - set(have))
        if missing:
            listing = ", ".join(f"{t} ({m})" for t, m in sorted(have.items())) or "none"
            role = by_topic[missing[0]][0].role
            raise DataError(bag, f"no topic {missing[0]} (for {role}); the bag has {listing}")
        connections = [c for c in reader.connections if c.topic in topics]
        types.update({c.topic: c.msgtype for c in connections})
        for conn, received, raw in reader.messages(connections=connections):
            try:
                msg = reader.deserialize(raw, conn.msgtype)
            except Exception as exc:  # rosbags' own error types, and struct errors of broken data
                raise DataError(
                    bag,
                    f"topic {conn.topic}: cannot decode a {conn.msgtype} message "
                    f"({type(exc).__name__}: {str(exc)[:80]})",
                ) from None
            times, fields = out[conn.topic]
            n = len(times)
            times.append(received * 1e-9 if time_source == "receive" else _stamp(msg, conn.topic, bag))
            for s in by_topic[conn.topic]:
                fields[s.role].append(s.value(msg, bag, n))
    return {t: (np.asarray(ts, float), {r: np.asarray(v, float) for r, v in f.items()}) for t, (ts, f) in out.items()}


def _on_one_clock(bag: Path, topics: dict, clock: str) -> tuple[np.ndarray, dict[str, np.ndarray], int]:
    """Every field on the clock topic's samples, each other topic held at its latest message at or before a sample;
    samples before every topic has a message are dropped (their count is returned)."""
    t, own = topics[clock]
    if len(t) < 2:
        raise DataError(bag, f"clock topic {clock}: {len(t)} message(s), expected a recording")
    k = step_back(t)
    if k is not None:
        raise DataError(
            bag,
            f"clock topic {clock}, message {k + 1}: time {t[k]:.6f} s does not increase (previous "
            f'{t[k - 1]:.6f} s); expected strictly increasing stamps (or set time = "receive")',
        )
    data, first = dict(own), 0
    for topic, (times, fields) in topics.items():
        if topic == clock:
            continue
        if not len(times):
            raise DataError(bag, f"topic {topic}: no messages")
        order = np.argsort(times, kind="stable")
        times = times[order]
        held = np.searchsorted(times, t, side="right") - 1  # the latest message at or before each sample
        first = max(first, int(np.searchsorted(held, 0)))  # held stays -1 until the topic's first message
        for role, values in fields.items():
            data[role] = values[order][np.maximum(held, 0)]
    if first >= len(t) - 1:
        raise DataError(bag, f"no clock sample after every mapped topic has a message (clock {clock})")
    return t[first:], {r: v[first:] for r, v in data.items()}, first


#: Without ``[log] clock``, the samples are the messages of the mapped topic that speaks most in this first stretch.
CLOCK_COUNT_SECONDS = 1.0


def busiest_topic(times: dict[str, np.ndarray]) -> str:
    """The clock of a mapping without one: the mapped topic with the most messages in the first
    :data:`CLOCK_COUNT_SECONDS` after the first message of any (ties: the later name). ``times``: each topic's
    message times [s], in the order they came; the live node counts the same stretch as it arrives."""
    spoken = [t for t in times.values() if len(t)]
    if not spoken:
        raise DeepterraError("no message on any mapped topic: cannot tell which is the clock")
    until = min(float(np.min(t)) for t in spoken) + CLOCK_COUNT_SECONDS
    return max(times, key=lambda topic: (int((np.asarray(times[topic]) < until).sum()), topic))


def model_clock(mapping_clock: str | None, saved_clock: str | None, topics) -> str | None:
    """The clock one rule gives for the bag reader and the node alike: ``[log] clock`` where set; else the clock the
    model was trained on where the mapping's ``topics`` include it; else None: the busiest (:func:`busiest_topic`)."""
    if mapping_clock:
        return mapping_clock
    return saved_clock if saved_clock in set(topics) else None


def bag_time(mapping: LogMapping, where) -> str:
    """Which time a mapping's topics are sampled by: ``header`` (also the mapping's default) or ``receive``."""
    time_source = "header" if mapping.time == "time" else mapping.time  # "time": the mapping's default
    if time_source not in TIME_SOURCES:
        raise DataError(
            where,
            f"[log] time = {mapping.time!r}: for a bag, expected header (message stamps) or "
            "receive (the bag's receive time)",
        )
    return time_source


def load_bags(
    path: Path, mapping: LogMapping | None = None, require_slip: bool = True, finish: bool = True
) -> SignalDataset:
    """Each bag ``path`` is or holds as one run, with ``mapping`` (or the ``deepterra.toml`` in or beside it);
    ``finish``: as :func:`deepterra.data.tabular.load_logs`."""
    path = Path(path)
    bags = find_bags(path)
    if not bags:
        raise DataError(path, "no ROS 2 bag (a folder with metadata.yaml, or an .mcap or .db3 file)")
    if mapping is None:
        inside = path / CONFIG_NAME
        config = inside if inside.is_file() else find_config(path.parent)  # in the bag, else beside it or above
        if config is None:
            raise DataError(
                path,
                f"a ROS 2 bag needs a mapping of topics to roles: put a {CONFIG_NAME} with [channels] "
                'such as torque = "/wheel/state:effort[0]" beside it, or pass --config',
            )
        mapping = LogMapping.from_toml(config)
    time_source = bag_time(mapping, path)
    if not mapping.channels:
        raise DataError(path, "no [channels] mapped: expected roles mapped to TOPIC:FIELD")
    if mapping.terrain:
        raise DataError(
            path,
            f"[log] terrain = {mapping.terrain!r}: a label column is for tables; put each bag in a "
            "folder named after its terrain (<terrain>/<run>.mcap)",
        )
    specs = [FieldSpec(role, text, path) for role, text in mapping.columns.items()]
    if mapping.slip:
        specs.append(FieldSpec("slip", mapping.slip, path))
    roles = {base_role(s.role) for s in specs}
    if require_slip and "slip" not in roles and not {"ground_speed", "wheel_speed"} <= roles:
        raise DataError(path, "no slip ground truth: map slip, or ground_speed and wheel_speed (with wheel_radius)")
    clock, mapped = mapping.clock, sorted({s.topic for s in specs})
    if clock is not None and clock not in mapped:
        raise DataError(path, f"[log] clock = {clock!r}: not a mapped topic ({', '.join(mapped)})")
    names = {s.role: s.text for s in specs if s.role != "slip"}

    runs, dropped, sources, clocks, types = [], {"slip_outside_0_1": 0, "before_every_topic": 0}, {}, {}, {}
    for bag in bags:
        topics = _read(bag, specs, time_source, types)
        busiest = clock or busiest_topic({tp: times for tp, (times, _) in topics.items()})
        t, data, early = _on_one_clock(bag, topics, busiest)
        dropped["before_every_topic"] += early
        given = data.pop("slip", None)
        slip = with_derived(bag, data, names, given, mapping, dropped, sources)
        runs.append(
            Run(
                run_id=bag.name,
                session=bag.name,
                time=t - t[0],
                channels=data,
                slip=slip,
                meta={
                    "file": str(bag),
                    "time": time_source,
                    "clock": busiest,
                    "constant": constant_channels(data, names),
                },
            )
        )
        clocks[busiest] = clocks.get(busiest, []) + [(len(t) - 1) / (t[-1] - t[0])]
    if clock is None:
        chosen = ", ".join(sorted(clocks))
        warnings.warn(
            DeepterraWarning(
                f"{path}: no [log] clock: samples on {chosen}, the busiest mapped topic over the first "
                f"{CLOCK_COUNT_SECONDS:g} s (set clock in [log] to choose another)"
            )
        )
    stamps = "message header stamps" if time_source == "header" else "the bags' receive times"
    notes = [
        f"{len(bags)} ROS 2 bag(s); times from {stamps}; samples on "
        + ", ".join(f"{c} ({min(r):.0f}-{max(r):.0f} Hz)" for c, r in clocks.items())
        + (
            f"; dropped {dropped['before_every_topic']} samples before every topic had a message"
            if dropped["before_every_topic"]
            else ""
        )
    ]
    what = f"field {mapping.slip!r}" if mapping.slip else "derived from ground_speed and wheel_speed"
    ds = signal_dataset(
        path.stem,
        runs,
        path,
        dropped,
        sources,
        slip_source=mapping.slip,
        slip_what=what,
        slip_unit=mapping.slip_unit,
        require_slip=require_slip,
        where=path,
        notes=notes,
    )
    ds.topics = {"time": time_source, "clock": next(iter(clocks)), "fields": names, "types": types}
    return finish_dataset(ds) if finish else ds
