"""The signal-log data model: a data set is a list of runs of time-stamped channels with declared roles."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Channel roles a log may declare. ``gyro_x/y/z`` are roll, pitch and yaw rate [rad/s]; ``pitch``/``yaw``
#: angles from the IMU's own attitude filter [rad]; accelerations in m/s^2; ``wheel_speed``/``cmd_speed``
#: the measured/commanded wheel rate, ``*_left``/``*_right`` per side of a skid-steer robot;
#: ``odom_speed`` [m/s] and ``odom_yaw_rate`` [rad/s] the body motion wheel odometry implies;
#: ``ground_speed`` the true speed over ground (a label source, never an input).
ROLES = (
    "torque",
    "current",
    "current_left",
    "current_right",
    "voltage_left",
    "voltage_right",
    "accel_x",
    "accel_y",
    "accel_z",
    "gyro_x",
    "gyro_y",
    "gyro_z",
    "pitch",
    "yaw",
    "wheel_speed",
    "cmd_speed",
    "wheel_speed_left",
    "wheel_speed_right",
    "cmd_speed_left",
    "cmd_speed_right",
    "odom_speed",
    "odom_yaw_rate",
    "ground_speed",
    "pose_x",
    "pose_y",
    "pose_yaw",
)

#: Roles that measure the robot's true motion: they define the label (slip; the motion study's path: the true pose
#: from lidar, motion capture or GPS) and never enter an input.
LABEL_ROLES = frozenset({"ground_speed", "pose_x", "pose_y", "pose_yaw"})
#: Roles that are set points, not sensors: constant through a constant-speed trial, and rightly so.
COMMAND_ROLES = frozenset({"cmd_speed", "cmd_speed_left", "cmd_speed_right"})

#: A role several columns play, one per wheel (``current = ["m1", "m2", "m3"]``; per side for a skid-steer's four
#: wheels), becomes the channels ``current.1``, ``current.2``, … in the mapping's order, and the role itself their
#: mean (:func:`add_wheel_means`), so every input that reads one channel reads them all.
WHEEL_SEP = "."


def wheel_role(role: str, k: int) -> str:
    """The channel of the ``k``-th wheel (from 1) a role names."""
    return f"{role}{WHEEL_SEP}{k}"


def split_wheel(name: str) -> tuple[str, int] | None:
    """(role, wheel) of a wheel's channel (``current.2`` -> ("current", 2)); None for anything else."""
    role, sep, k = name.rpartition(WHEEL_SEP)
    if sep and role in ROLES and k.isdigit() and int(k) >= 1:
        return role, int(k)
    return None


def base_role(name: str) -> str:
    """The role a channel plays: a wheel's is its role's."""
    wheel = split_wheel(name)
    return wheel[0] if wheel else name


def is_role(name: str) -> bool:
    return name in ROLES or split_wheel(name) is not None


def wheel_groups(names) -> dict[str, list[str]]:
    """Each role several wheels play, with their channels in wheel order (of the channel ``names`` given)."""
    groups: dict[str, list[tuple[int, str]]] = {}
    for name in names:
        wheel = split_wheel(name)
        if wheel:
            groups.setdefault(wheel[0], []).append((wheel[1], name))
    return {role: [n for _, n in sorted(wheels)] for role, wheels in sorted(groups.items())}


def add_wheel_means(channels: dict, groups: dict[str, list[str]] | None = None) -> dict:
    """``channels`` with each role its wheels play set to their mean, one formula for whole runs (arrays) and for
    one sample at a time (numbers), so the two give the same numbers; returned for chaining. ``groups``: the
    :func:`wheel_groups` of the channels, where known already (a stream's, once)."""
    for role, wheels in (wheel_groups(channels) if groups is None else groups).items():
        channels[role] = sum(channels[w] for w in wheels) / len(wheels)
    return channels


@dataclass
class Run:
    """One continuous recording: ``time`` [s], channels by role, and per-sample slip.

    ``slip`` is a fraction (0 = no slip, 1 = wheel spinning in place); NaN marks samples with
    no valid ground truth. Those samples still serve as history for causal features. ``labels`` holds per-sample
    text labels read from a log's label column (``labels["terrain"]``); a run on one terrain says so in
    ``meta["terrain"]`` instead. Labels are never inputs.
    """

    run_id: str
    time: np.ndarray
    channels: dict[str, np.ndarray]
    slip: np.ndarray
    session: str = ""
    meta: dict = field(default_factory=dict)
    labels: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self):
        n = len(self.time)
        for role, values in self.channels.items():
            if not is_role(role):
                raise ValueError(
                    f"run {self.run_id}: unknown channel role {role!r}; expected one of {', '.join(ROLES)} "
                    f"(or ROLE{WHEEL_SEP}K, the K-th wheel of a role)"
                )
            if len(values) != n:
                raise ValueError(f"run {self.run_id}: channel {role} has {len(values)} samples, time has {n}")
        if len(self.slip) != n:
            raise ValueError(f"run {self.run_id}: slip has {len(self.slip)} samples, time has {n}")
        for name, values in self.labels.items():
            if len(values) != n:
                raise ValueError(f"run {self.run_id}: label {name} has {len(values)} samples, time has {n}")
        self.session = self.session or self.run_id

    def __len__(self) -> int:
        return len(self.time)

    @property
    def terrain(self) -> np.ndarray:
        """The terrain of each sample ("" where none is known): the label column's, or the run's one terrain."""
        if "terrain" in self.labels:
            return self.labels["terrain"]
        return np.full(len(self), self.meta.get("terrain", ""), dtype=object)

    @property
    def has_slip(self) -> np.ndarray:
        """Mask of samples with valid ground-truth slip."""
        return np.isfinite(self.slip)


@dataclass
class SignalDataset:
    """Runs plus provenance: where they came from and what the loader dropped, for the report.

    ``sources`` names the file columns behind each role; ``label_sources`` the columns that define the label
    (ground truth: lidar/ICP localisation, GPS, motion capture, a rig's carriage encoder). No input may use a
    role whose sources meet ``label_sources`` (checked in ``deepterra.features.signals``)."""

    name: str
    runs: list[Run]
    source: str = ""
    notes: list[str] = field(default_factory=list)
    dropped: dict[str, int] = field(default_factory=dict)
    sources: dict[str, list[str]] = field(default_factory=dict)
    label_sources: frozenset[str] = frozenset()
    layout: str = ""  # a public data set's own layout ("borealtc", "drive"); "" for a user's logs
    #: Read from ROS 2 bags: the mapping a live node needs ({"time", "clock", "fields": role -> TOPIC:FIELD,
    #: "types": topic -> message type}), saved with a model trained on them.
    topics: dict = field(default_factory=dict)

    @property
    def roles(self) -> set[str]:
        """Roles present in every run."""
        sets = [set(r.channels) for r in self.runs]
        return set.intersection(*sets) if sets else set()

    @property
    def wheels(self) -> dict[str, list[str]]:
        """Each role several wheels play in every run, with their channels (:func:`wheel_groups`)."""
        return wheel_groups(self.roles)

    @property
    def n_with_slip(self) -> int:
        return int(sum(r.has_slip.sum() for r in self.runs))


@dataclass(frozen=True)
class SlipClasses:
    """Slip classes by thresholds on slip as a fraction: low <= 0.3 < moderate <= 0.6 < high (the paper's)."""

    thresholds: tuple[float, ...] = (0.3, 0.6)
    names: tuple[str, ...] = ("low", "moderate", "high")

    def __post_init__(self):
        if len(self.names) != len(self.thresholds) + 1:
            raise ValueError(
                f"slip classes: {len(self.thresholds)} thresholds need {len(self.thresholds) + 1} names, got {len(self.names)}"
            )
        if list(self.thresholds) != sorted(self.thresholds) or not all(0 < t < 1 for t in self.thresholds):
            raise ValueError(f"slip classes: thresholds must be increasing and inside (0, 1), got {self.thresholds}")

    def classify(self, slip: np.ndarray) -> np.ndarray:
        """Class index per sample; a value equal to a threshold falls in the lower class."""
        return np.searchsorted(np.asarray(self.thresholds), np.asarray(slip), side="left")

    def to_dict(self) -> dict:
        return {"thresholds": list(self.thresholds), "names": list(self.names)}
