"""Slip-estimation inputs from signal logs, computed causally (past samples only) per run.

* ``filtered`` - the paper's four features: |torque| and the sliding-window variances of
  longitudinal acceleration, pitch rate and vertical acceleration (window ``N_w``).
* ``raw`` - the same four signals unfiltered, one vector per sample (the paper's input size 4).
* ``window`` - the last ``W`` samples of the four raw signals, shape (W, 4): what a 1-D CNN
  over time should see. Samples with less history repeat the run's first sample.
* ``proprio`` - the last ``W`` samples of every proprioceptive channel the log has plus channels derived
  from the physics of wheel slip and skid-steer kinematics (:data:`PROPRIO_DERIVED`), shape (W, C).
* ``signals`` - the last ``W`` samples of every measured proprioceptive channel, nothing derived (what the
  published BorealTC models see).

Inputs never carry the label: the study's labeller turns ``slip`` into classes or targets. No input uses a
role that measures the true motion (``LABEL_ROLES``) or a column the loader marks as a label source.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..data.signals import LABEL_ROLES, ROLES, Run, SignalDataset, base_role, split_wheel, wheel_groups
from ..errors import DeepterraError

INPUTS = ("filtered", "raw", "window", "proprio", "signals")
WINDOWED = ("window", "proprio", "signals")
CHANNEL_INPUTS = ("proprio", "signals")  # named channels, not the paper's four signals

#: The paper's four signals.
SIGNALS = ("torque", "accel_x", "gyro_y", "accel_z")


@dataclass(frozen=True)
class Derived:
    """A channel computed from others: ``value`` works on arrays and on scalars alike (batch and streaming);
    ``rate`` takes its backward time derivative (0 at a run's first sample: causal)."""

    label: str
    needs: tuple[str, ...]
    value: Callable[[dict], np.ndarray]
    rate: bool = False


def _diff(x: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Backward difference (causal): no rate is known at the first sample, so it is 0."""
    d = np.zeros_like(x, dtype=float)
    d[1:] = np.diff(x) / np.diff(t)
    return d


def derive(option: Derived, channels: dict[str, np.ndarray], t: np.ndarray) -> np.ndarray:
    """A derived channel over a whole run."""
    v = np.asarray(option.value(channels), dtype=float)
    return _diff(v, t) if option.rate else v


#: For each paper signal, in order of preference, a role or a derivation that may stand in for it.
STAND_INS = {
    "torque": [
        "torque",
        "current",
        Derived(
            "(current_left + current_right) / 2 (mean motor current)",
            ("current_left", "current_right"),
            lambda c: (c["current_left"] + c["current_right"]) / 2,
        ),
        Derived(
            "cmd_speed - wheel_speed (velocity-tracking error, a motor-effort proxy)",
            ("cmd_speed", "wheel_speed"),
            lambda c: c["cmd_speed"] - c["wheel_speed"],
        ),
        Derived(
            "mean over sides of cmd_speed - wheel_speed (velocity-tracking error, a motor-effort proxy)",
            ("cmd_speed_left", "cmd_speed_right", "wheel_speed_left", "wheel_speed_right"),
            lambda c: (c["cmd_speed_left"] - c["wheel_speed_left"] + c["cmd_speed_right"] - c["wheel_speed_right"]) / 2,
        ),
    ],
    "accel_x": ["accel_x"],
    "gyro_y": [
        "gyro_y",
        Derived(
            "d(pitch)/dt (backward difference of the IMU pitch angle)", ("pitch",), lambda c: c["pitch"], rate=True
        ),
        "gyro_x",
        Derived(
            "d/dt atan2(accel_x, accel_z) (pitch rate of the accelerometer's tilt)",
            ("accel_x", "accel_z"),
            lambda c: np.arctan2(c["accel_x"], c["accel_z"]),
            rate=True,
        ),
    ],
    "accel_z": ["accel_z"],
}


def _label(option) -> str:
    return option if isinstance(option, str) else option.label


def _needs(option) -> tuple[str, ...]:
    return (option,) if isinstance(option, str) else option.needs


def choose_signals(roles: set[str]) -> dict[str, str]:
    """For each paper signal, the description of the channel used; raises if none is available."""
    chosen = {}
    for sig in SIGNALS:
        option = next((o for o in STAND_INS[sig] if set(_needs(o)) <= roles), None)
        if option is None:
            wanted = " or ".join("+".join(_needs(o)) for o in STAND_INS[sig])
            raise DeepterraError(f"no channel for {sig}: the data needs {wanted}; it has {', '.join(sorted(roles))}")
        chosen[sig] = _label(option)
    return chosen


def stand_in(sig: str, choice: str):
    """The role or derivation behind a chosen description."""
    return next(o for o in STAND_INS[sig] if _label(o) == choice)


def _signal(run: Run, sig: str, choice: str) -> np.ndarray:
    option = stand_in(sig, choice)
    return run.channels[option] if isinstance(option, str) else derive(option, run.channels, run.time)


# -- the proprio input --------------------------------------------------------------------------------------

#: Measured roles the proprio input takes as they are, in this order, wherever a log has them: everything
#: proprioceptive. Absolute angles are left out (a heading says where the robot points, not how it slips);
#: the yaw rate derived from the yaw angle stands in where no yaw gyro is logged.
PROPRIO_MEASURED = tuple(r for r in ROLES if r not in LABEL_ROLES and r != "yaw")


def _ratio(num, den, floor: float, limit: float = 3.0):
    """num/den where |den| > floor, else 1 (no evidence either way); clipped to ±limit (noise, not physics)."""
    den = np.asarray(den, dtype=float)
    safe = np.where(np.abs(den) > floor, den, 1.0)
    return np.clip(np.where(np.abs(den) > floor, np.asarray(num) / safe, 1.0), -limit, limit)


#: Channels derived from the physics of wheel slip and skid-steer kinematics (docs/models.md says why).
#: Each is computed only where the log has what it needs.
PROPRIO_DERIVED = (
    Derived("tracking_error", ("cmd_speed", "wheel_speed"), lambda c: c["cmd_speed"] - c["wheel_speed"]),
    Derived(
        "tracking_error_left",
        ("cmd_speed_left", "wheel_speed_left"),
        lambda c: c["cmd_speed_left"] - c["wheel_speed_left"],
    ),
    Derived(
        "tracking_error_right",
        ("cmd_speed_right", "wheel_speed_right"),
        lambda c: c["cmd_speed_right"] - c["wheel_speed_right"],
    ),
    Derived(
        "wheel_speed_difference",
        ("wheel_speed_left", "wheel_speed_right"),
        lambda c: c["wheel_speed_right"] - c["wheel_speed_left"],
    ),
    Derived("yaw_rate_ratio", ("gyro_z", "odom_yaw_rate"), lambda c: _ratio(c["gyro_z"], c["odom_yaw_rate"], 0.1)),
    Derived("yaw_rate_deficit", ("gyro_z", "odom_yaw_rate"), lambda c: c["odom_yaw_rate"] - c["gyro_z"]),
    Derived(
        "centripetal_speed_ratio",
        ("accel_y", "gyro_z", "odom_speed"),
        lambda c: _ratio(c["accel_y"], np.asarray(c["gyro_z"]) * c["odom_speed"], 0.05),
    ),
    Derived(
        "electrical_power",
        ("current_left", "current_right", "voltage_left", "voltage_right"),
        lambda c: c["current_left"] * c["voltage_left"] + c["current_right"] * c["voltage_right"],
    ),
    Derived("current_difference", ("current_left", "current_right"), lambda c: c["current_right"] - c["current_left"]),
)

DERIVED_BY_LABEL = {d.label: d for d in PROPRIO_DERIVED}

#: Window integrals: the velocity change the accelerometer measures over the last W samples, against the one
#: wheel odometry claims; a wheel that spins up without the body following is slipping.
WINDOW_DERIVED = ("dv_accel", "dv_odom", "dv_gap")


#: Where a log has the IMU's yaw angle but no yaw gyro, the angle's rate (unwrapped) plays the gyro.
YAW_RATE_FROM_YAW = "yaw_rate_from_yaw"

#: What the wheels a role names say together beyond their mean (a channel each, ``current.spread``): their spread
#: (the population standard deviation across wheels), the largest and the smallest; and each wheel against their mean
#: (``current.2.dev``: the wheel that works harder than the others, which way the robot crabs or turns).
WHEEL_STATS = ("spread", "max", "min")
WHEEL_DEVIATION = "dev"


def wheel_stat_names(role: str, wheels: list[str]) -> list[str]:
    """The cross-wheel channels of a role its ``wheels`` play (see :data:`WHEEL_STATS`)."""
    return [f"{role}.{stat}" for stat in WHEEL_STATS] + [f"{w}.{WHEEL_DEVIATION}" for w in wheels]


def wheel_stat(name: str, ch: dict, wheels: dict[str, list[str]]):
    """One cross-wheel channel from the wheels' channels (and their mean, the role's own), on whole runs (arrays) or
    one sample (numbers) by one formula, so the batch and the streaming inputs agree."""
    head, _, stat = name.rpartition(".")
    if stat == WHEEL_DEVIATION:
        return ch[head] - ch[base_role(head)]
    values = [ch[w] for w in wheels[head]]
    if stat == "spread":
        mean = ch[head]
        return np.sqrt(sum((v - mean) ** 2 for v in values) / len(values))
    return functools.reduce(np.maximum if stat == "max" else np.minimum, values)


def is_wheel_stat(name: str) -> bool:
    head, _, stat = name.rpartition(".")
    if stat == WHEEL_DEVIATION:
        return split_wheel(head) is not None
    return stat in WHEEL_STATS and head in ROLES


def wheel_stat_roles(name: str, wheels: dict[str, list[str]]) -> set[str]:
    """The wheels' channels a cross-wheel channel reads."""
    head = name.rpartition(".")[0]
    return set(wheels[base_role(head)])


def proprio_channels(roles: set[str], derived: bool = True) -> list[str]:
    """Names of the proprio input's channels for a log with these roles, in input order; ``derived=False``
    keeps the measured ones (the ``signals`` input). Each role several wheels play comes with its wheels' channels
    (``current``, their mean, then ``current.1`` …), and, derived, what they say together (:data:`WHEEL_STATS`)."""
    wheels = wheel_groups(roles)
    names = [n for r in PROPRIO_MEASURED if r in roles for n in [r, *wheels.get(r, [])]]
    if not names:
        raise DeepterraError(
            f"no proprioceptive channel; the data has {', '.join(sorted(roles)) or 'none'}"
            f", expected any of {', '.join(PROPRIO_MEASURED)}"
        )
    if not derived:
        return names
    if "yaw" in roles and "gyro_z" not in roles:
        names.append(YAW_RATE_FROM_YAW)
        roles = roles | {"gyro_z"}
    names += [d.label for d in PROPRIO_DERIVED if set(d.needs) <= roles]
    names += [n for role, own in wheels.items() if role in PROPRIO_MEASURED for n in wheel_stat_names(role, own)]
    if {"accel_x", "odom_speed"} <= roles:
        names += list(WINDOW_DERIVED)
    return names


def _yaw_view(channels: dict, t) -> dict:
    """Channels with ``gyro_z`` filled from the yaw angle's rate where the log has only the angle."""
    if "gyro_z" in channels or "yaw" not in channels:
        return channels
    return {**channels, "gyro_z": _diff(np.unwrap(channels["yaw"]), t)}


def window_sum(x: np.ndarray, width: int) -> np.ndarray:
    """Sum of the last ``width`` values (fewer at the start), O(n)."""
    c = np.concatenate([[0.0], np.cumsum(x)])
    hi = np.arange(1, len(x) + 1)
    return c[hi] - c[np.maximum(hi - width, 0)]


def _window_integrals(ch: dict, t: np.ndarray, width: int) -> dict[str, np.ndarray]:
    dv_accel = window_sum(ch["accel_x"] * np.diff(t, prepend=t[0]), width)
    v = ch["odom_speed"]
    dv_odom = v - v[np.maximum(np.arange(len(v)) - width, 0)]
    return {"dv_accel": dv_accel, "dv_odom": dv_odom, "dv_gap": dv_odom - dv_accel}


def proprio_series(run: Run, names: list[str], width: int) -> np.ndarray:
    """(n, C) per-sample proprio channels of one run."""
    ch = _yaw_view(run.channels, run.time)
    integrals = _window_integrals(ch, run.time, width) if set(names) & set(WINDOW_DERIVED) else {}
    wheels = wheel_groups(run.channels)
    cols = []
    for name in names:
        if name in run.channels and base_role(name) in PROPRIO_MEASURED:
            cols.append(run.channels[name])
        elif is_wheel_stat(name) and name.rpartition(".")[0] in {*wheels, *run.channels}:
            cols.append(wheel_stat(name, ch, wheels))
        elif name == YAW_RATE_FROM_YAW:
            cols.append(ch["gyro_z"])
        elif name in DERIVED_BY_LABEL:
            cols.append(derive(DERIVED_BY_LABEL[name], ch, run.time))
        elif name in integrals:
            cols.append(integrals[name])
        else:
            raise DeepterraError(f"run {run.run_id}: lacks channel {name!r} of the proprio input")
    return np.column_stack(cols).astype(float)


def proprio_roles(names: list[str], roles: set[str]) -> set[str]:
    """The measured roles behind a list of proprio channels."""
    used = set()
    wheels = wheel_groups(roles)
    for name in names:
        if is_wheel_stat(name):
            used |= wheel_stat_roles(name, wheels)
        elif name in DERIVED_BY_LABEL:
            used |= set(DERIVED_BY_LABEL[name].needs)
        elif name in WINDOW_DERIVED:
            used |= {"accel_x", "odom_speed"}
        elif name == YAW_RATE_FROM_YAW:
            used.add("yaw")
        else:
            used.add(name)
    if "gyro_z" in used and "gyro_z" not in roles:
        used = (used - {"gyro_z"}) | {"yaw"}
    return used


# -- windows and sliding statistics -------------------------------------------------------------------------


def sliding_variance(x: np.ndarray, window: int) -> np.ndarray:
    """Population variance of the last ``window`` samples (fewer at the start), O(n) by running sums."""
    if window < 1:
        raise ValueError(f"window must be >= 1 sample, got {window}")
    x = np.asarray(x, dtype=float)
    xc = x - x[0] if len(x) else x  # centring on a past sample keeps the sums conditioned and causal
    c1 = np.concatenate([[0.0], np.cumsum(xc)])
    c2 = np.concatenate([[0.0], np.cumsum(xc * xc)])
    hi = np.arange(1, len(x) + 1)
    lo = np.maximum(hi - window, 0)
    n = hi - lo
    mean = (c1[hi] - c1[lo]) / n
    return np.maximum((c2[hi] - c2[lo]) / n - mean * mean, 0.0)


def trailing_windows(x: np.ndarray, width: int, at: np.ndarray | None = None) -> np.ndarray:
    """(n, width, channels) windows ending at each sample (``at``: at these samples only, so a long window of a long
    run costs what the windows kept cost); history before the run repeats sample 0."""
    padded = np.concatenate([np.repeat(x[:1], width - 1, axis=0), x], axis=0)
    ends = np.arange(len(x)) if at is None else np.asarray(at)
    return padded[ends[:, None] + np.arange(width)[None, :]]


def run_inputs(
    run: Run,
    kind: str,
    choice: dict[str, str] | None,
    channels: list[str] | None,
    n_w: int,
    width: int,
    keep: np.ndarray | None = None,
) -> np.ndarray:
    """Per-sample inputs of one run: of every sample, or of those ``keep`` marks (the features stay causal: computed
    on the whole run)."""
    at = None if keep is None else np.flatnonzero(keep)
    if kind in CHANNEL_INPUTS:
        return trailing_windows(proprio_series(run, channels, width), width, at)
    raw = np.stack([_signal(run, s, choice[s]) for s in SIGNALS], axis=1).astype(float)
    if kind == "window":
        return trailing_windows(raw, width, at)
    if kind == "raw":
        out = raw
    elif kind == "filtered":
        out = np.column_stack([np.abs(raw[:, 0])] + [sliding_variance(raw[:, j], n_w) for j in (1, 2, 3)])
    else:
        raise ValueError(f"unknown input {kind!r}; expected one of {', '.join(INPUTS)}")
    return out if at is None else out[at]


@dataclass
class SignalInputs:
    """Samples ready for a learner, with what a labeller and a leak-free split need; no label.

    ``signals`` (paper inputs: which channel plays each paper signal) or ``channels`` (proprio: the channel
    names) say what the input holds; ``sources`` the file columns it was computed from."""

    X: np.ndarray
    slip: np.ndarray  # the ground truth the labeller uses; NaN where there is none
    time: np.ndarray
    runs: np.ndarray
    sessions: np.ndarray
    terrains: np.ndarray
    kind: str
    signals: dict[str, str]
    channels: list[str]
    sources: list[str]
    params: dict = field(default_factory=dict)

    def describe(self) -> dict:
        """What results.json records about this input."""
        d = {"channels": self.channels, "sources": self.sources, **self.params}
        if self.signals:
            d["signals"] = self.signals
        return d


def used_roles(kind: str, choice: dict[str, str], channels: list[str], roles: set[str]) -> set[str]:
    """The measured roles an input reads (of ``roles``, those the log has): what a live node subscribes to. A role
    several wheels play is read as its wheels (its own channel is their mean, made from them)."""
    if kind in CHANNEL_INPUTS:
        used = proprio_roles(channels, roles)
    else:
        used = {r for sig, c in choice.items() for r in _needs(stand_in(sig, c))}
    wheels = wheel_groups(roles)
    return {w for r in used for w in wheels.get(r, [r])}


def channel_choice(kind: str, roles: set[str]) -> tuple[dict[str, str], list[str]]:
    """(paper-signal choice, channel names) of an input for a log with these roles."""
    if kind in CHANNEL_INPUTS:
        return {}, proprio_channels(roles, derived=kind == "proprio")
    return choose_signals(roles), list(SIGNALS)


def build_inputs(
    ds: SignalDataset, kind: str, n_w: int = 10, width: int = 32, select: Callable[[Run], np.ndarray] | None = None
) -> SignalInputs:
    """Compute inputs on whole runs, then keep every sample, or those ``select(run)`` marks: the study says
    which samples it wants (the slip study those with valid slip, the proprio study one window every stride)."""
    if kind not in INPUTS:
        raise DeepterraError(f"unknown input {kind!r}; expected one of {', '.join(INPUTS)}")
    if n_w < 1 or width < 1:
        raise DeepterraError(f"window lengths must be >= 1 sample, got N_w={n_w}, W={width}")
    for run in ds.runs:  # name the first file that lacks a channel
        try:
            channel_choice(kind, set(run.channels))
        except DeepterraError as exc:
            raise DeepterraError(f"{run.meta.get('file', ds.source)}: input {kind}: {exc}") from None
    roles = ds.roles
    choice, channels = channel_choice(kind, roles)
    used = used_roles(kind, choice, channels, roles)
    sources = sorted({c for r in used for c in ds.sources.get(r, [r])})
    leaked = (used & LABEL_ROLES) | (set(sources) & ds.label_sources)
    if leaked:  # a loader or stand-in bug, never the user's: say exactly what
        raise DeepterraError(f"{ds.source}: input {kind} would use ground truth {sorted(leaked)}; refused")
    if kind in WINDOWED:
        wanted = [r for r in ds.runs if select is None or select(r).any()]
        short = [r for r in wanted if len(r) < width]
        if short and len(short) == len(wanted):
            raise DeepterraError(
                f"{short[0].meta.get('file', ds.source)}: window {width} is longer than every run "
                f"(run {short[0].run_id} has {len(short[0])} samples)",
                parameter="window",
            )
    xs, slips, runs, sessions, times, terrains = [], [], [], [], [], []
    for run in ds.runs:
        keep = select(run) if select else np.ones(len(run), bool)
        if not keep.any():
            continue
        xs.append(run_inputs(run, kind, choice, channels, n_w, width, keep).astype(np.float32))
        slips.append(run.slip[keep])
        times.append(run.time[keep])
        terrains.append(run.terrain[keep])
        for lst, value in ((runs, run.run_id), (sessions, run.session)):
            lst.append(np.full(keep.sum(), value, dtype=object))
    if not xs:
        raise DeepterraError(f"{ds.source}: no sample selected in any run")
    params = {"n_w": n_w} if kind == "filtered" else {"window": width} if kind in WINDOWED else {}
    return SignalInputs(
        X=np.concatenate(xs).astype(np.float32, copy=False),
        slip=np.concatenate(slips),
        time=np.concatenate(times),
        runs=np.concatenate(runs),
        sessions=np.concatenate(sessions),
        terrains=np.concatenate(terrains),
        kind=kind,
        signals=choice,
        channels=channels,
        sources=sources,
        params=params,
    )
