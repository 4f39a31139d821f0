"""Command windows, what motion models read and answer: DRIVE's tables hold them as recorded
(:func:`deepterra.data.drive.load_drive_windows`); any robot's logs are cut into them here (:func:`cut_windows`):
the commanded and measured wheel speeds per side, the IMU's yaw rate and forward acceleration, and the robot's true
pose (``pose_x``, ``pose_y`` [m], ``pose_yaw`` [rad]: lidar, motion capture, GPS — the label, never an input), on one
clock, in consecutive windows of a horizon each."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..errors import DataError
from .signals import SignalDataset
from .timebase import resample

#: What each block of a window holds: commands and measured wheel speeds [rad/s], the IMU; the true path in the
#: window's own frame (x, y, yaw) is the label.
BLOCKS = ("cmd_left", "cmd_right", "wheel_left", "wheel_right", "gyro_z", "accel_x", "x", "y", "yaw")
TRUTH = ("x", "y", "yaw")
#: The roles of a log each block is cut from; the IMU's may be missing (then zero).
LOG_ROLES = {
    "cmd_left": "cmd_speed_left",
    "cmd_right": "cmd_speed_right",
    "wheel_left": "wheel_speed_left",
    "wheel_right": "wheel_speed_right",
    "gyro_z": "gyro_z",
    "accel_x": "accel_x",
}
POSE_ROLES = ("pose_x", "pose_y", "pose_yaw")
#: DRIVE's horizon: 40 steps at 20 Hz.
STEPS, RATE = 40, 20.0


@dataclass
class MotionWindows:
    """Command windows: ``blocks[name]`` (n_windows, steps) for each of :data:`BLOCKS`; per window its session,
    terrain, position in its session (``order``: 0, 1, …) and whether its command is steady (held since the window
    before, as DRIVE's steady-state windows). ``dt`` [s], the robot's wheel radius and track [m]."""

    blocks: dict[str, np.ndarray]
    session: np.ndarray
    terrain: np.ndarray
    order: np.ndarray
    steady: np.ndarray
    source: str
    dt: float
    wheel_radius: float
    track: float

    def __len__(self) -> int:
        return len(self.session)

    def take(self, rows) -> MotionWindows:
        rows = np.asarray(rows)
        return replace(
            self,
            blocks={k: v[rows] for k, v in self.blocks.items()},
            session=self.session[rows],
            terrain=self.terrain[rows],
            order=self.order[rows],
            steady=self.steady[rows],
        )

    @property
    def path(self) -> np.ndarray:
        """The true path, (n, steps, 3): x, y [m], yaw [rad] in the window's frame."""
        return np.stack([self.blocks[k] for k in TRUTH], axis=-1)


def cut_windows(
    ds: SignalDataset, wheel_radius: float, track: float, steps: int = STEPS, rate: float = RATE
) -> MotionWindows:
    """Each run of ``ds`` on a ``rate`` Hz clock (a causal hold), cut into consecutive windows of ``steps``; each
    window's path in its own frame (its first pose at the origin, heading along x). A run's terrain is its
    ``meta["terrain"]``, else ``unknown``; its session the run's session, else the run itself."""
    need = [LOG_ROLES[k] for k in ("cmd_left", "cmd_right", "wheel_left", "wheel_right")] + list(POSE_ROLES)
    missing = [r for r in need if r not in ds.roles]
    if missing:
        raise DataError(
            ds.source,
            f"no {', '.join(missing)} in every run: the motion study needs the commanded and measured wheel speeds "
            "per side (cmd_speed_left/right, wheel_speed_left/right, rad/s) and the true pose (pose_x, pose_y, "
            "pose_yaw)",
        )
    parts, order_of = {k: [] for k in BLOCKS}, {}
    sessions, terrains, orders, steady = [], [], [], []
    for run in ds.runs:
        run = resample(run, rate)
        n = len(run.time) // steps
        if n == 0:
            continue
        cut = lambda a: np.asarray(a[: n * steps], float).reshape(n, steps)  # noqa: E731
        for name, role in LOG_ROLES.items():
            values = run.channels.get(role)
            parts[name].append(cut(values) if values is not None else np.zeros((n, steps)))
        x, y = cut(run.channels["pose_x"]), cut(run.channels["pose_y"])
        yaw = cut(np.unwrap(run.channels["pose_yaw"]))
        dx, dy = x - x[:, :1], y - y[:, :1]
        c, s = np.cos(yaw[:, :1]), np.sin(yaw[:, :1])
        parts["x"].append(c * dx + s * dy)
        parts["y"].append(-s * dx + c * dy)
        parts["yaw"].append(yaw - yaw[:, :1])
        session = run.session or run.run_id
        first = order_of.get(session, 0)
        order_of[session] = first + n
        sessions += [session] * n
        terrains += [str(run.meta.get("terrain") or "unknown")] * n
        orders += list(range(first, first + n))
        cmd = np.stack([parts["cmd_left"][-1], parts["cmd_right"][-1]], axis=-1)
        held = np.ptp(cmd, axis=1).max(axis=1) < 1e-9
        same = np.r_[False, np.abs(cmd[1:, 0] - cmd[:-1, -1]).max(axis=1) < 1e-9]
        steady += list(held & same)
    if not sessions:
        raise DataError(ds.source, f"no run as long as one window ({steps} steps at {rate:g} Hz)")
    return MotionWindows(
        blocks={k: np.concatenate(v) for k, v in parts.items()},
        session=np.array(sessions, dtype=object),
        terrain=np.array(terrains, dtype=object),
        order=np.array(orders),
        steady=np.array(steady, dtype=bool),
        source=ds.source,
        dt=1.0 / rate,
        wheel_radius=float(wheel_radius),
        track=float(track),
    )
