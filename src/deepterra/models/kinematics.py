"""Kinematics of a skid-steer or differential-drive robot over a command window, what every motion model
(:mod:`.motion`) shares: what a model reads (:class:`MotionInputs`), the ideal differential drive, the path body
velocities integrate to and back, DRIVE's error metric, and the powertrain (a first-order lag plus delay per side)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np


@dataclass
class MotionInputs:
    """What a motion model reads for n windows of T steps, never the truth: the commanded wheel speeds (n, T)
    [rad/s], the measured wheel speeds, yaw rate and forward acceleration at the window's start (n,), the terrain
    of each window where known (None: not told), the step [s] and the robot's wheel radius and track [m]."""

    cmd_left: np.ndarray
    cmd_right: np.ndarray
    wheel_left: np.ndarray
    wheel_right: np.ndarray
    gyro_z: np.ndarray
    accel_x: np.ndarray
    terrain: np.ndarray | None
    dt: float
    wheel_radius: float
    track: float
    groups: np.ndarray | None = field(default=None, repr=False)  # sessions: DRIVE's model is one per group

    def __len__(self) -> int:
        return len(self.cmd_left)

    def take(self, rows) -> MotionInputs:
        rows = np.asarray(rows)
        cut = lambda a: None if a is None else a[rows]  # noqa: E731
        return replace(
            self,
            **{k: cut(getattr(self, k)) for k in ("cmd_left", "cmd_right", "wheel_left", "wheel_right", "gyro_z")},
            accel_x=self.accel_x[rows],
            terrain=cut(self.terrain),
            groups=cut(self.groups),
        )


def idd(left: np.ndarray, right: np.ndarray, radius: float, track: float) -> np.ndarray:
    """Body velocity (…, 3): vx, vy = 0, yaw rate, of the ideal differential drive of wheel speeds [rad/s]."""
    return np.stack([radius * (left + right) / 2, np.zeros_like(left), radius * (right - left) / track], axis=-1)


def integrate(velocity: np.ndarray, dt: float, start: np.ndarray | None = None) -> np.ndarray:
    """The path (n, T + 1, 3) of body velocities (n, T, 3), from ``start`` (n, 3; the origin unless given)."""
    n, steps, _ = velocity.shape
    path = np.zeros((n, steps + 1, 3))
    if start is not None:
        path[:, 0] = start
    if n == 1:  # one window (an answer on the robot): plain floats, a tenth of numpy's per-call cost
        x, y, yaw = path[0, 0].tolist()
        for t, (vx, vy, w) in enumerate(velocity[0].tolist()):
            c, s = math.cos(yaw), math.sin(yaw)
            x, y, yaw = x + dt * (c * vx - s * vy), y + dt * (s * vx + c * vy), yaw + dt * w
            path[0, t + 1] = x, y, yaw
        return path
    for t in range(steps):
        yaw = path[:, t, 2]
        c, s = np.cos(yaw), np.sin(yaw)
        vx, vy, w = velocity[:, t, 0], velocity[:, t, 1], velocity[:, t, 2]
        path[:, t + 1] = path[:, t] + dt * np.stack([c * vx - s * vy, s * vx + c * vy, w], axis=-1)
    return path


def body_velocity(path: np.ndarray, dt: float) -> np.ndarray:
    """The body velocities (n, T - 1, 3) that :func:`integrate` turns back into ``path`` (n, T, 3)."""
    yaw = path[:, :-1, 2]
    d = np.diff(path, axis=1) / dt
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1], d[..., 2]], axis=-1)


def end_errors(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """The true end pose in the predicted one's frame (n, 3): forward, lateral [m], yaw [rad] in [-pi, pi]."""
    d = true[:, -1, :2] - pred[:, -1, :2]
    c, s = np.cos(pred[:, -1, 2]), np.sin(pred[:, -1, 2])
    yaw = np.angle(np.exp(1j * (true[:, -1, 2] - pred[:, -1, 2])))
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], yaw], axis=1)


def path_errors(pred: np.ndarray, true: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per window, DRIVE's metric: the mean position error [m] and mean |yaw error| [rad] over the horizon."""
    pos = np.hypot(*(pred[:, 1:, :2] - true[:, 1:, :2]).transpose(2, 0, 1)).mean(axis=1)
    yaw = np.abs(np.angle(np.exp(1j * (pred[:, 1:, 2] - true[:, 1:, 2])))).mean(axis=1)
    return pos, yaw


class Powertrain:
    """Wheel speed per side after a command: held for ``delay`` steps, then a first-order lag of time constant
    ``tau`` [s] towards it, clipped to the speeds seen in training; from the measured speed at the window's start."""

    TAUS = np.geomspace(0.02, 2.0, 40)
    DELAYS = np.arange(0, 11)

    def __init__(self, tau=(0.2, 0.2), delay=(0, 0), low=(-np.inf, -np.inf), high=(np.inf, np.inf)):
        self.tau, self.delay, self.low, self.high = list(tau), list(delay), list(low), list(high)

    @staticmethod
    def _run(cmd, start, tau, delay, dt, low, high):
        gain = 1 - math.exp(-dt / tau)
        if len(cmd) == 1:  # one window: plain floats, as integrate
            w, out = min(max(float(start[0]), low), high), []
            for t, c in enumerate(cmd[0].tolist()):
                if t >= delay:
                    w = min(max(w + gain * (c - w), low), high)
                out.append(w)
            return np.array([out])
        out = np.empty_like(cmd)
        w = np.clip(start, low, high)
        for t in range(cmd.shape[1]):
            if t >= delay:
                w = np.clip(w + gain * (cmd[:, t] - w), low, high)
            out[:, t] = w
        return out

    def fit(self, X: MotionInputs, measured: tuple[np.ndarray, np.ndarray]) -> Powertrain:
        """Each side's tau and delay: the least squared error against the measured wheel speeds of every window."""
        for side, (cmd, start, seen) in enumerate(
            ((X.cmd_left, X.wheel_left, measured[0]), (X.cmd_right, X.wheel_right, measured[1]))
        ):
            low, high = float(seen.min()), float(seen.max())
            best = min(
                (float(np.mean((self._run(cmd, start, tau, d, X.dt, low, high) - seen) ** 2)), tau, d)
                for tau in self.TAUS
                for d in self.DELAYS
            )
            self.tau[side], self.delay[side], self.low[side], self.high[side] = float(best[1]), int(best[2]), low, high
        return self

    def wheels(self, X: MotionInputs) -> tuple[np.ndarray, np.ndarray]:
        return tuple(
            self._run(cmd, start, self.tau[i], self.delay[i], X.dt, self.low[i], self.high[i])
            for i, (cmd, start) in enumerate(((X.cmd_left, X.wheel_left), (X.cmd_right, X.wheel_right)))
        )

    def to_dict(self) -> dict:
        return {"tau": self.tau, "delay": self.delay, "low": self.low, "high": self.high}
