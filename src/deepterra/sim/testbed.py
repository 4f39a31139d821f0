"""The single-wheel testbed (after MIT's, used by the paper): carriage at a set speed, wheel driven at
another rate to impose slip, soil ripples, IMU and torque sensor at 100 Hz.

The model, per run (internally at 1 kHz, then averaged to the output rate as the sensors' filters do):

* Kinematics: carriage speed ``v``; a slip profile of held levels with ramps sweeps 0–95 % (or, with
  skid, -50–95 %); the wheel rate follows from it, ``omega = v / (r (1 - s))`` (skid: ``v (1 + s) / r``).
* Terramechanics: steady-state sinkage, drawbar pull, lateral force and torque from :class:`WheelTable` at
  the instantaneous slip, the run's slip angle and the dynamic load ``m (g + z'')``.
* Vertical dynamics: the wheel mass on the soil's linearised stiffness ``k = dW/dz`` (from the same
  model) with damping ratio ``zeta``, excited by the ripple profile under the contact, the change of
  static sinkage with slip (slip-sinkage), the grousers' polygon effect ``r (1 - cos(pi / N))``
  (attenuated by the soil), and slip-driven excavation roughness.
* Pitch: the wheel bracket's compliance under the torque reaction and drawbar pull, plus the
  ripple slope under the wheel; pitch rate is its derivative.
* Longitudinal acceleration: the speed-controlled carriage yields to drawbar-pull fluctuations
  (first-order controller compliance).
* Sensors: bias (per run), white noise, quantisation and clipping per :data:`presets.SENSORS`; the
  accelerometer measures specific force in the tilted bracket frame.
* Ground truth slip as the rig measured it: from encoder readings of wheel and carriage speed.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from scipy import signal

from .. import __version__
from ..errors import DeepterraError
from ..paths import staged_dir
from .presets import SENSORS, G, SensorModel
from .terramechanics import Soil, Wheel, WheelTable, solve_sinkage

INTERNAL_HZ = 1000
COLUMNS = (
    "time",
    "torque",
    "accel_x",
    "accel_z",
    "gyro_y",
    "wheel_speed",
    "ground_speed",
    "slip",
    "sinkage",
    "drawbar_pull",
    "lateral_force",
    "slip_angle",
)


@dataclass(frozen=True)
class Testbed:
    """Rig and run settings. Units SI; slip as a fraction."""

    __test__ = False  # not a pytest class, despite the name

    seconds: float = 130.0
    hz: float = 100.0
    carriage_speed: float = 0.15
    load: float = 550.0  # N, vertical load on the wheel
    slip_min: float = 0.0
    slip_max: float = 0.95
    skid: bool = False  # also sweep negative (skid) slip down to -0.5: a braked wheel
    slip_angles: tuple[float, ...] = (0.0,)  # deg; run i is steered at slip_angles[i % len]
    hold_seconds: float = 6.0  # each slip level is held this long (plus a 1 s ramp)
    ripple_wavelength: float = 0.25
    ripple_height: float = 0.01  # m, peak to trough
    damping_ratio: float = 0.3
    grouser_attenuation: float = 0.2
    excavation: float = 0.15  # slip-driven roughness, as a fraction of static sinkage
    bracket_compliance: float = 2e-4  # rad per N m of torque reaction
    controller_hz: float = 2.0

    def __post_init__(self):
        checks = {
            "seconds": (0, 1e5),
            "hz": (0, 1e4),
            "carriage_speed": (0, 10),
            "load": (0, 1e5),
            "hold_seconds": (0, 1e4),
            "ripple_wavelength": (0, 100),
            "damping_ratio": (0, 10),
            "controller_hz": (0, 1e3),
        }
        for name, (lo, hi) in checks.items():
            v = getattr(self, name)
            if not lo < v < hi:
                raise DeepterraError(f"testbed parameter {name} = {v}: expected a value in ({lo}, {hi})")
        for name in ("ripple_height", "grouser_attenuation", "excavation", "bracket_compliance"):
            if getattr(self, name) < 0:
                raise DeepterraError(f"testbed parameter {name} = {getattr(self, name)}: expected a value >= 0")
        lo = -0.5 if self.skid else 0.0
        if not (lo <= self.slip_min < self.slip_max <= 0.99):
            raise DeepterraError(
                f"testbed slip sweep [{self.slip_min}, {self.slip_max}]: expected "
                f"{lo} <= slip_min < slip_max <= 0.99" + ("" if self.skid else " (skid off)")
            )
        if not self.slip_angles or any(not -90 <= a <= 90 for a in self.slip_angles):
            raise DeepterraError(
                f"testbed slip angles {list(self.slip_angles)}: expected one or more angles in [-90, 90] deg"
            )
        if self.hz > INTERNAL_HZ or INTERNAL_HZ % self.hz:
            raise DeepterraError(f"testbed parameter hz = {self.hz}: expected a divisor of {INTERNAL_HZ}")


def slip_profile(tb: Testbed, t: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Held slip levels drawn uniformly over the sweep, joined by 1 s linear ramps."""
    lo = -0.5 if tb.skid else tb.slip_min
    n_levels = int(np.ceil(t[-1] / (tb.hold_seconds + 1.0))) + 2
    levels = rng.uniform(lo, tb.slip_max, n_levels)
    knots_t, knots_s = [], []
    for k, level in enumerate(levels):
        start = k * (tb.hold_seconds + 1.0)
        knots_t += [start, start + tb.hold_seconds]
        knots_s += [level, level]
    return np.interp(t, knots_t, knots_s)


def _sensor(x: np.ndarray, m: SensorModel, rng: np.random.Generator) -> np.ndarray:
    y = x + rng.normal(0, m.bias) + rng.normal(0, m.noise, x.shape)
    return np.clip(np.round(y / m.step) * m.step, -m.full_scale, m.full_scale)


def _lowpass(x: np.ndarray, cutoff: float, fs: float) -> np.ndarray:
    b, a = signal.butter(2, cutoff / (fs / 2))
    y, _ = signal.lfilter(b, a, x, zi=signal.lfilter_zi(b, a) * x[0])  # starts settled at x[0]
    return y


ENCODER_SPAN = 10  # samples each side: 0.2 s at 100 Hz, as rigs difference encoder counts


def _rate(pos: np.ndarray, hz: float) -> np.ndarray:
    """Central difference over +/- ENCODER_SPAN samples (one-sided at the ends)."""
    n = len(pos)
    hi = np.minimum(np.arange(n) + ENCODER_SPAN, n - 1)
    lo = np.maximum(np.arange(n) - ENCODER_SPAN, 0)
    return (pos[hi] - pos[lo]) * hz / np.maximum(hi - lo, 1)


def _decimate(x: np.ndarray, k: int) -> np.ndarray:
    """Block means: the sensor's averaging filter down to the output rate."""
    n = len(x) // k * k
    return x[:n].reshape(-1, k).mean(1)


def simulate_run(tb: Testbed, soil: Soil, wheel: Wheel, table: WheelTable, rng: np.random.Generator) -> dict:
    """One run: a dict of output columns at ``tb.hz``."""
    fs = INTERNAL_HZ
    t = np.arange(int(tb.seconds * fs)) / fs
    dt = 1.0 / fs
    r = wheel.radius
    v = tb.carriage_speed
    s = slip_profile(tb, t, rng)
    omega = np.where(s >= 0, v / (r * (1 - s)), v * (1 + s) / r)
    phase = np.cumsum(omega) * dt
    x = v * t

    # Soil stiffness about the nominal load, for the vertical dynamics.
    beta = np.radians(table.slip_angle)
    z_lo = solve_sinkage(0.9 * tb.load, 0.3, soil, wheel, beta).sinkage
    z_hi = solve_sinkage(1.1 * tb.load, 0.3, soil, wheel, beta).sinkage
    k_soil = 0.2 * tb.load / max(z_hi - z_lo, 1e-9)
    mass = tb.load / G
    wn = np.sqrt(k_soil / mass)

    ripple = 0.5 * tb.ripple_height * np.sin(2 * np.pi * x / tb.ripple_wavelength + rng.uniform(0, 2 * np.pi))
    ripple += _lowpass(rng.normal(0, 0.1 * tb.ripple_height + 1e-9, len(t)), 2 * v / tb.ripple_wavelength, fs)
    z_static = table(s, np.full_like(s, tb.load)).sinkage
    polygon = 0.0
    if wheel.grousers:
        amp = r * (1 - np.cos(np.pi / wheel.grousers)) * tb.grouser_attenuation
        polygon = amp * 0.5 * (1 - np.cos(wheel.grousers * phase))
    digging = tb.excavation * np.abs(s) * z_static * _lowpass(rng.standard_normal(len(t)), 15.0, fs)
    base = ripple - z_static + polygon + digging  # wheel-centre height the soil pushes towards

    # Base-excited mass-spring-damper: y'' = wn^2 (u - y) + 2 zeta wn (u' - y').
    num = [2 * tb.damping_ratio * wn, wn**2]
    den = [1, 2 * tb.damping_ratio * wn, wn**2]
    bz, az = signal.bilinear(num, den, fs)
    y = signal.lfilter(bz, az, base - base[0]) + base[0]
    acc_z = np.gradient(np.gradient(y, dt), dt)
    load = np.clip(mass * (G + acc_z), 0.2 * tb.load, 3 * tb.load)
    sink, dp, lateral, torque, _ = table(s, load)
    if wheel.grousers:
        torque = torque * (1 + 0.05 * np.sin(wheel.grousers * phase))

    pitch = tb.bracket_compliance * (torque - dp * (r - sink)) + 0.3 * np.gradient(
        ripple, x[1] - x[0] if len(x) > 1 else 1
    )
    pitch_rate = np.gradient(pitch, dt)
    # The carriage's speed loop holds v below its bandwidth; faster drawbar-pull changes accelerate the wheel.
    acc_x = (dp - _lowpass(dp, tb.controller_hz, fs)) / mass
    leak = 1 - 2 * np.pi * tb.controller_hz * dt  # the speed loop pulls the deviation back to v
    carriage_v = v + signal.lfilter([dt], [1, -leak], acc_x)

    k = int(fs // tb.hz)
    dec = lambda a: _decimate(a, k)  # noqa: E731
    pitch_d = dec(pitch)
    f_x = dec(acc_x) + G * np.sin(pitch_d)
    f_z = dec(G + acc_z) * np.cos(pitch_d)
    # Encoders: wheel (4096 counts/rev) and carriage pulley (0.1 mm), differenced over +/- ENCODER_SPAN samples.
    enc_w = np.round(phase[k - 1 :: k] * 4096 / (2 * np.pi)) * 2 * np.pi / 4096
    enc_x = np.round(np.cumsum(carriage_v)[k - 1 :: k] * dt / 1e-4) * 1e-4
    w_meas, v_meas = _rate(enc_w, tb.hz), _rate(enc_x, tb.hz)
    rim = w_meas * r
    with np.errstate(divide="ignore", invalid="ignore"):
        slip_meas = np.where(rim >= v_meas, 1 - v_meas / rim, rim / v_meas - 1)
    return {
        "time": np.arange(len(pitch_d)) / tb.hz,
        "torque": _sensor(dec(torque), SENSORS["torque"], rng),
        "accel_x": _sensor(f_x, SENSORS["accel"], rng),
        "accel_z": _sensor(f_z, SENSORS["accel"], rng),
        "gyro_y": _sensor(dec(pitch_rate), SENSORS["gyro"], rng),
        "wheel_speed": w_meas,
        "ground_speed": v_meas,
        "slip": slip_meas,
        "sinkage": dec(sink),
        "drawbar_pull": dec(dp),
        "lateral_force": dec(lateral),
        "slip_angle": np.full(len(pitch_d), table.slip_angle),
    }


def simulate(
    out: Path, soil: Soil, wheel: Wheel, testbed: Testbed = Testbed(), runs: int = 10, seed: int = 0, on_run=None
) -> Path:
    """Write ``run_XX.csv`` per run and ``metadata.json`` into ``out`` (atomically). Same seed, same bytes."""
    if runs < 1:
        raise DeepterraError(f"runs {runs}: expected at least 1", parameter="runs")
    tables = {
        angle: WheelTable.build(
            soil,
            wheel,
            load=(0.2 * testbed.load, 3 * testbed.load),
            slip=(-0.6 if testbed.skid else -0.05, 0.99),
            slip_angle=angle,
        )
        for angle in set(testbed.slip_angles)
    }
    with staged_dir(Path(out)) as stage:
        for i in range(runs):
            rng = np.random.default_rng([seed, i])
            cols = simulate_run(testbed, soil, wheel, tables[testbed.slip_angles[i % len(testbed.slip_angles)]], rng)
            data = np.column_stack([cols[c] for c in COLUMNS])
            with open(stage / f"run_{i:02d}.csv", "w") as fh:
                fh.write(",".join(COLUMNS) + "\n")
                np.savetxt(fh, data, delimiter=",", fmt="%.6g")
            if on_run:
                on_run(i)
        meta = {
            "generator": "deepterra single-wheel testbed",
            "deepterra": __version__,
            "seed": seed,
            "runs": runs,
            "soil": asdict(soil),
            "wheel": asdict(wheel),
            "testbed": asdict(testbed),
            "columns": {
                "time": "s",
                "torque": "N m (sensor)",
                "accel_x": "m/s^2 (sensor, specific force)",
                "accel_z": "m/s^2 (sensor, specific force)",
                "gyro_y": "rad/s pitch rate (sensor)",
                "wheel_speed": "rad/s (encoder)",
                "ground_speed": "m/s carriage (encoder)",
                "slip": "fraction, from the encoders as the rig measures it; skid negative",
                "sinkage": "m (model truth)",
                "drawbar_pull": "N (model truth), along the wheel's heading",
                "lateral_force": "N (model truth), across the wheel, positive for a positive slip angle",
                "slip_angle": "deg, the run's steering angle against the carriage's travel",
            },
        }
        (stage / "metadata.json").write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
    return Path(out)
