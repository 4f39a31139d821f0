"""Logs as a multi-wheel robot writes them: a three-omni-wheel robot and a six-wheeled rover (three wheels a side),
driven at constant set points on several surfaces, one folder a surface, each motor's current and wheel speed its own
column, ``;``-delimited under a header of names, a units row and a row of short names, time in ms.

What each wheel's motor draws follows the load it carries: rolling resistance (a coefficient per surface, times the
wheel's share of the weight, which the surface's roughness shakes), a viscous term in the wheel's speed, and on the
omni wheels the side rollers' resistance to the sliding across the wheel. Each run drives one heading, so one motor
alone, or the mean of all, mixes the surface with where the robot goes: the wheels together tell them apart, which
is what a mapping of every motor is for (:mod:`deepterra.data.mapping`). The numbers are made up but physical in
shape; no real robot is modelled.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..paths import atomic_open


@dataclass(frozen=True)
class Surface:
    """Rolling resistance coefficient, the omni rollers' sliding resistance, and the vibration it puts in the
    body: its main frequency per m/s of speed [Hz s/m] and amplitude [m/s^2]."""

    rolling: float
    sliding: float
    shake_hz_per_mps: float
    shake: float


#: Surfaces whose vibrations overlap (carpet and tiles, gravel and grass), so the motors have to tell them apart.
SURFACES = {
    "carpet": Surface(rolling=0.050, sliding=0.30, shake_hz_per_mps=12.0, shake=0.40),
    "tiles": Surface(rolling=0.030, sliding=0.15, shake_hz_per_mps=12.5, shake=0.40),
    "grass": Surface(rolling=0.090, sliding=0.40, shake_hz_per_mps=6.0, shake=1.0),
    "gravel": Surface(rolling=0.075, sliding=0.25, shake_hz_per_mps=6.3, shake=1.0),
}


@dataclass(frozen=True)
class Robot:
    """Where each wheel drives (its rolling direction in the body frame [rad]), the side of each (+1 left, -1
    right, 0 for an omni wheel), mass [kg], wheel radius [m], the motors' torque constant times gear [N m / A], and
    which columns the logger writes."""

    name: str
    directions: tuple[float, ...]
    sides: tuple[int, ...]
    omni: bool
    mass: float = 12.0
    wheel_radius: float = 0.05
    torque_per_amp: float = 0.9
    idle_amps: float = 0.25

    @property
    def wheels(self) -> int:
        return len(self.directions)

    def motor_names(self, what: str) -> list[str]:
        ordinal = ["1st", "2nd", "3rd", *(f"{k}th" for k in range(4, 10))]
        if self.omni:
            return [f"{ordinal[k]} motor {what}" for k in range(self.wheels)]
        place = ("front", "middle", "rear")
        per_side = self.wheels // 2
        return [f"{'left' if s > 0 else 'right'} {place[k % per_side]} {what}" for k, s in enumerate(self.sides)]


#: Three omni wheels 120 degrees apart, each rolling tangentially; a rocker-bogie rover's six wheels, three a side.
ROBOTS = {
    "omni3": Robot("omni3", directions=tuple(np.deg2rad([0.0, 120.0, 240.0])), sides=(0, 0, 0), omni=True),
    "rover6": Robot(
        "rover6", directions=(0.0,) * 6, sides=(1, 1, 1, -1, -1, -1), omni=False, mass=40.0, wheel_radius=0.1
    ),
}
HZ = 32.0
TRACK = 0.5  # m, the rover's


def drive(robot: Robot, surface: Surface, seconds: float, speed: float, heading: float, turn: float, seed: int):
    """(time [s], per-wheel currents [A] and speeds [rad/s], body accelerations x/y/z [m/s^2], yaw rate [rad/s]) of
    one constant-set-point run: the body at ``speed`` [m/s] toward ``heading`` [rad] (omni) or along its axis
    turning at ``turn`` [rad/s] (rover)."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, seconds, 1 / HZ)
    n = len(t)
    vx, vy = speed * np.cos(heading), speed * np.sin(heading)
    hz = surface.shake_hz_per_mps * max(speed, 0.05)
    shake = surface.shake * (0.5 + speed) * np.sin(2 * np.pi * hz * t + rng.uniform(0, 2 * np.pi))
    shake += 0.5 * surface.shake * rng.standard_normal(n)
    load = robot.mass * (9.81 + shake) / robot.wheels  # each wheel's share of the weight, shaken by the ground
    currents, speeds = [], []
    for k, (angle, side) in enumerate(zip(robot.directions, robot.sides)):
        if robot.omni:  # rolling and sliding speed of the wheel's contact
            roll = -np.sin(angle) * vx + np.cos(angle) * vy
            slide = np.cos(angle) * vx + np.sin(angle) * vy
        else:
            roll, slide = vx - side * turn * TRACK / 2, abs(turn) * TRACK / 2 * (k % 3 != 1)  # corners scrub in a turn
        force = surface.rolling * load * np.tanh(roll / 0.02) + 2.0 * roll
        force += surface.sliding * load * abs(slide) / max(speed, 0.05) * 0.2 * np.sign(roll + 1e-9)
        amps = robot.idle_amps * np.sign(roll) + force * robot.wheel_radius / robot.torque_per_amp
        currents.append(amps * rng.normal(1, 0.08) + 0.15 * rng.standard_normal(n))  # a motor's own gain, and noise
        speeds.append(roll / robot.wheel_radius * (1 + 0.02 * rng.standard_normal(n)))
    ax = 0.3 * shake * np.cos(heading) + 0.05 * rng.standard_normal(n)
    ay = 0.3 * shake * np.sin(heading) + 0.05 * rng.standard_normal(n)
    az = 9.81 + shake
    yaw_rate = (0.0 if robot.omni else turn) + 0.01 * rng.standard_normal(n)
    return t, np.array(currents), np.array(speeds), np.array([ax, ay, az]), yaw_rate


def write_logs(
    root: Path,
    robot: str = "omni3",
    runs_per_surface: int = 12,
    seconds: float = 6.0,
    surfaces: tuple[str, ...] = tuple(SURFACES),
    seed: int = 0,
) -> dict:
    """A folder per surface of ``runs_per_surface`` constant-set-point runs, and the ``deepterra.toml`` that maps
    every motor, one line a role; the mapping's channels are returned (role -> columns)."""
    bot = ROBOTS[robot]
    rng = np.random.default_rng(seed)
    currents, wheel_speeds = bot.motor_names("current"), bot.motor_names("speed")
    names = ["Time", *currents, *wheel_speeds, "Acceleration X", "Acceleration Y", "Acceleration Z", "Gyro Z"]
    units = ["ms", *["A"] * bot.wheels, *["rad/s"] * bot.wheels, "m/s^2", "m/s^2", "m/s^2", "rad/s"]
    short = ["t", *[f"i{k + 1}" for k in range(bot.wheels)], *[f"w{k + 1}" for k in range(bot.wheels)]]
    short += ["ax", "ay", "az", "gz"]
    names, units, short = names + ["Set speed"], units + ["m/s"], short + ["v_set"]
    for surface in surfaces:
        (root / surface).mkdir(parents=True, exist_ok=True)
        for r in range(runs_per_surface):
            speed = float(rng.uniform(0.15, 0.6))
            heading = float(rng.uniform(-np.pi, np.pi)) if bot.omni else 0.0
            turn = 0.0 if bot.omni else float(rng.uniform(-0.6, 0.6))
            t, amps, omega, accel, gyro = drive(
                bot, SURFACES[surface], seconds, speed, heading, turn, int(rng.integers(1 << 31))
            )
            table = np.column_stack([np.round(1000 * t), *amps, *omega, *accel, gyro, np.full(len(t), speed)])
            rows = [names, units, short] + [[f"{v:.5g}" for v in row] for row in table]
            with atomic_open(root / surface / f"run{r:03d}.csv") as fh:
                fh.write("\n".join(";".join(row) for row in rows) + "\n")
    if bot.omni:
        channels = {"current": currents, "wheel_speed": wheel_speeds}
    else:
        half = bot.wheels // 2
        channels = {
            "current_left": currents[:half],
            "current_right": currents[half:],
            "wheel_speed_left": wheel_speeds[:half],
            "wheel_speed_right": wheel_speeds[half:],
        }
    channels |= {"accel_x": "Acceleration X", "accel_y": "Acceleration Y", "accel_z": "Acceleration Z"}
    channels |= {"gyro_z": "Gyro Z", "cmd_speed": "Set speed"}
    lines = ["[log]", 'time = "Time"', 'delimiter = ";"', "", "[channels]"]
    lines += [f"{role} = {_toml(cols)}" for role, cols in channels.items()]
    with atomic_open(root / "deepterra.toml") as fh:
        fh.write("\n".join(lines) + "\n")
    return channels


def _toml(value) -> str:
    if isinstance(value, list):
        return "[" + ", ".join(f'"{v}"' for v in value) + "]"
    return f'"{value}"'
