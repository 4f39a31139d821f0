"""The slip inputs one sample at a time, for a robot's control loop: O(1) work and memory per sample,
and the same numbers as the batch computation in :mod:`deepterra.features.signals`."""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from ..data.signals import add_wheel_means, wheel_groups
from .signals import (
    CHANNEL_INPUTS,
    DERIVED_BY_LABEL,
    PROPRIO_MEASURED,
    SIGNALS,
    WINDOW_DERIVED,
    WINDOWED,
    YAW_RATE_FROM_YAW,
    Derived,
    base_role,
    is_wheel_stat,
    stand_in,
    wheel_stat,
)


class _RunningVariance:
    """Population variance of the last ``n`` values, by running sums (centred on the first value seen)."""

    def __init__(self, n: int):
        self.n, self.buf, self.s1, self.s2, self.ref = n, deque(), 0.0, 0.0, None

    def push(self, x: float) -> float:
        if self.ref is None:
            self.ref = x
        xc = x - self.ref
        self.buf.append(xc)
        self.s1 += xc
        self.s2 += xc * xc
        if len(self.buf) > self.n:
            old = self.buf.popleft()
            self.s1 -= old
            self.s2 -= old * old
        k = len(self.buf)
        return max(self.s2 / k - (self.s1 / k) ** 2, 0.0)


class _RunningSum:
    """Sum of the last ``n`` values."""

    def __init__(self, n: int):
        self.buf, self.total = deque(maxlen=n), 0.0

    def push(self, x: float) -> float:
        if len(self.buf) == self.buf.maxlen:
            self.total -= self.buf[0]
        self.buf.append(x)
        self.total += x
        return self.total


class _Rate:
    """Backward difference of a value over time; 0 at the first sample, as the batch path."""

    def __init__(self, unwrap: bool = False):
        self.prev, self.unwrap = None, unwrap

    def push(self, t: float, v: float) -> float:
        prev, self.prev = self.prev, (t, v)
        if prev is None:
            return 0.0
        d = v - prev[1]
        if self.unwrap and abs(d) > math.pi:  # as numpy.unwrap: the step modulo 2 pi
            d = (d + math.pi) % (2 * math.pi) - math.pi
        return d / (t - prev[0])


class StreamingInputs:
    """Feed samples (time and channels by role) of one run; get the model's input for each.

    ``signals`` is the paper-signal choice a model was trained with (its ``meta["signals"]``);
    ``channels`` the proprio channel names (its ``meta["channels"]``) for ``kind="proprio"``."""

    def __init__(
        self,
        kind: str,
        signals: dict[str, str] | None = None,
        n_w: int = 10,
        width: int = 32,
        channels: list[str] | None = None,
    ):
        self.kind, self.signals, self.width, self.channels = kind, signals or {}, width, channels or []
        self.var = [_RunningVariance(n_w) for _ in range(3)]
        self.window: deque = deque(maxlen=width)
        self.rates = {sig: _Rate() for sig in SIGNALS}
        self.derived = {label: (d, _Rate()) for label, d in DERIVED_BY_LABEL.items()}
        self.integrates = bool(set(self.channels) & set(WINDOW_DERIVED))  # known once, not per sample
        self.yaw_rate = _Rate(unwrap=True)
        self.wheels: dict[str, list[str]] | None = None  # the roles several wheels play, known at the first sample
        self.dv_accel, self.odom_history = _RunningSum(width), deque(maxlen=width + 1)
        self.t_prev: float | None = None

    def _derived(self, d: Derived, rate: _Rate, t: float, ch: dict) -> float:
        v = float(d.value({k: float(ch[k]) for k in d.needs}))
        return rate.push(t, v) if d.rate else v

    def _paper(self, t: float, ch: dict) -> np.ndarray:
        out = []
        for sig in SIGNALS:
            option = stand_in(sig, self.signals[sig])
            out.append(float(ch[option]) if isinstance(option, str) else self._derived(option, self.rates[sig], t, ch))
        return np.array(out, dtype=np.float32)

    def _proprio(self, t: float, ch: dict) -> np.ndarray:
        ch = dict(ch)
        if "gyro_z" not in ch and "yaw" in ch:
            ch["gyro_z"] = self.yaw_rate.push(t, float(ch["yaw"]))
        integrals = {}
        if self.integrates:
            dt = 0.0 if self.t_prev is None else t - self.t_prev
            dv_accel = self.dv_accel.push(float(ch["accel_x"]) * dt)
            self.odom_history.append(float(ch["odom_speed"]))
            dv_odom = self.odom_history[-1] - self.odom_history[0]
            integrals = {"dv_accel": dv_accel, "dv_odom": dv_odom, "dv_gap": dv_odom - dv_accel}
        out = []
        for name in self.channels:
            if name in ch and base_role(name) in PROPRIO_MEASURED:
                out.append(float(ch[name]))
            elif is_wheel_stat(name):
                out.append(float(wheel_stat(name, ch, self.wheels)))
            elif name == YAW_RATE_FROM_YAW:
                out.append(ch["gyro_z"])
            elif name in self.derived:
                out.append(self._derived(*self.derived[name], t, ch))
            elif name in integrals:
                out.append(integrals[name])
            else:
                raise KeyError(f"sample lacks channel {name!r} of the proprio input")
        return np.array(out, dtype=np.float32)

    def _with_wheel_means(self, channels: dict[str, float]) -> dict[str, float]:
        """The sample with each role several wheels play set to their mean, as the loaders set it."""
        if self.wheels is None:
            self.wheels = wheel_groups(channels)
        return add_wheel_means(dict(channels), self.wheels) if self.wheels else channels

    def push(self, t: float, channels: dict[str, float]) -> np.ndarray:
        channels = self._with_wheel_means(channels)
        vec = self._proprio(t, channels) if self.kind in CHANNEL_INPUTS else self._paper(t, channels)
        self.t_prev = t
        self.window.append(vec)
        if self.kind == "raw":
            return vec
        if self.kind in WINDOWED:
            hist = list(self.window)
            pad = [hist[0]] * (self.width - len(hist))
            return np.stack(pad + hist)
        v = [self.var[j].push(float(vec[j + 1])) for j in range(3)]
        return np.array([abs(vec[0]), *v], dtype=np.float32)
