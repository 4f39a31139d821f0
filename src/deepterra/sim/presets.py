"""Wheel, soil and sensor presets with their sources. Any value is overridable from a TOML config."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..errors import DataError, DeepterraError
from ..paths import read_toml, toml_table
from .terramechanics import Soil, Wheel, replace

# Bekker moduli in SI: kN/m^(n+1) * 1e3 = N/m^(n+1).
SOILS = {
    "dry-sand": Soil(
        "dry-sand",
        n=1.1,
        k_c=0.99e3,
        k_phi=1528.43e3,
        c=1.04e3,
        phi_deg=28.0,
        K=0.025,
        source="Wong (2008) Theory of Ground Vehicles, Table 2.3: dry sand (Land Locomotion Lab) n, k_c, k_phi, c, "
        "phi; K = 2.5 cm, typical of loose dry sand (Wong 2008, ch. 2).",
    ),
    "mars-drift": Soil(
        "mars-drift",
        n=1.0,
        k_c=1.4e3,
        k_phi=820e3,
        c=1.6e3,
        phi_deg=18.0,
        K=0.0178,
        source="c, phi: Viking lander drift material (Moore et al. 1987, USGS Prof. Paper 1389). No Bekker "
        "moduli were measured on Mars: n, k_c, k_phi, K from Bekker's lunar soil (Wong 2008, Table 2.3). "
        "Calibrate against your own rig (deepterra sim calibrate).",
    ),
    "mars-crusty": Soil(
        "mars-crusty",
        n=1.0,
        k_c=1.4e3,
        k_phi=820e3,
        c=1.1e3,
        phi_deg=34.5,
        K=0.0178,
        source="c, phi: Viking lander crusty-to-cloddy material (Moore et al. 1987); n, k_c, k_phi, K as mars-drift.",
    ),
    "cmu-rig": Soil(
        "cmu-rig",
        n=2.5,
        k_c=0.0,
        k_phi=6.51e8,
        c=405.0,
        phi_deg=27.8,
        K=0.0363,
        a0=0.238,
        a1=-0.709,
        a2=0.394,
        rebound=0.0,
        n1=0.565,
        n2=-0.005,
        n3=1.48,
        fade=0.314,
        rho=1.0e5,
        source="Fitted by 'deepterra sim calibrate' to every trial of the CMU Robomechanics single-wheel rig "
        "(grousered K10-mini wheel, slip angles 0-90 deg, braked and driven; robomechanics/3d-terramechanics). "
        "The source does not name its soil; these are effective values of the 3-D model on a 58 mm wheel "
        "(n and rho at their fitting bounds), not measured soil properties. Held-out errors: BENCHMARKS.md.",
    ),
}

WHEELS = {
    "msl": Wheel(
        "msl",
        radius=0.25,
        width=0.40,
        grouser_height=0.0075,
        grousers=24,
        source="MSL Curiosity wheel: 0.50 m diameter, 0.40 m wide, 24 grousers ~7.5 mm "
        "(Heverly et al. 2013, J. Field Robotics 30(6)).",
    ),
    "k10-mini": Wheel(
        "k10-mini",
        radius=0.058,
        width=0.05,
        source="CMU Robomechanics single-wheel testbed, K10-mini smooth wheel: r = 58 mm, b = 50 mm "
        "(robomechanics/3d-terramechanics, set_rover_params.m).",
    ),
    "k10-mini-grouser": Wheel(
        "k10-mini-grouser",
        radius=0.058,
        width=0.05,
        grouser_height=0.005,
        grousers=12,
        source="As k10-mini, with 5 mm grousers (same source; grouser count assumed).",
    ),
}

# The rig authors' hand-tuned soil for each K10-mini wheel (robomechanics/3d-terramechanics, set_soil_params.m:
# k = 8e3 kN/m^(n+2), c = 1 kPa, K = 21 mm, n0 = 1.46, n1 = 0.01, n2 = 0.74 grousered / 0.55 smooth, phi = 29 deg,
# 1.33 t/m^3). Their maximum-stress and rear angles were tuned per trial condition and are not shipped: a0, a1
# are the slip-angle-free terms of their linear fit (a_c, a_s), the rear angle is 0.
RIG_AUTHORS_SOILS = {
    wheel: Soil(
        f"rig-authors-{wheel}",
        n=1.46,
        k_c=0.0,
        k_phi=8e6,
        c=1e3,
        phi_deg=29.0,
        K=0.021,
        a0=a0,
        a1=a1,
        n1=0.01,
        n2=n2,
        rho=1.33e3 * 9.8,
        source="robomechanics/3d-terramechanics set_soil_params.m, hand tuned by the rig's authors",
    )
    for wheel, a0, a1, n2 in (("grouser", 0.2365, 0.6892, 0.74), ("smooth", 0.4045, 0.4198, 0.55))
}


@dataclass(frozen=True)
class SensorModel:
    """Bias (fixed per run, drawn once), white noise (per sample, std), quantisation step, full scale."""

    bias: float
    noise: float
    step: float
    full_scale: float


G = 9.80665
SENSORS = {
    # MicroStrain 3DM-GX2 data sheet (nominal): accelerometers +/-5 g, gyros +/-300 deg/s, 16-bit A/D;
    # bias stability 0.005 g and 0.2 deg/s; noise from the sheet's densities at 100 Hz output (50 Hz band).
    "accel": SensorModel(bias=0.005 * G, noise=0.5e-3 * G * 50**0.5, step=10 * G / 2**16, full_scale=5 * G),
    "gyro": SensorModel(bias=0.0035, noise=0.17 * 3.1416 / 180 * 50**0.5, step=2 * 5.236 / 2**16, full_scale=5.236),
    # Futek FSH03207 reaction torque sensor: capacity assumed 100 N m, nonlinearity/noise ~0.1 % of rated
    # output, 16-bit acquisition over +/- capacity.
    "torque": SensorModel(bias=0.1, noise=0.1, step=200 / 2**16, full_scale=100.0),
}


def soil_preset(name: str) -> Soil:
    if name not in SOILS:
        raise DeepterraError(
            f"soil {name!r}: no such soil preset; expected one of {', '.join(SOILS)}", parameter="soil"
        )
    return SOILS[name]


def wheel_preset(name: str) -> Wheel:
    if name not in WHEELS:
        raise DeepterraError(
            f"wheel {name!r}: no such wheel preset; expected one of {', '.join(WHEELS)}", parameter="wheel"
        )
    return WHEELS[name]


def read_config(path: Path | None) -> dict:
    """``[soil]``, ``[wheel]`` and ``[testbed]`` tables overriding presets, e.g. ``[soil] phi_deg = 32``."""
    if path is None:
        return {}
    cfg = read_toml(path, "simulator config")
    unknown = set(cfg) - {"soil", "wheel", "testbed"}
    if unknown:
        raise DataError(path, f"unknown table [{sorted(unknown)[0]}]; expected [soil], [wheel] or [testbed]")
    tables = {name: toml_table(cfg, name, path) for name in cfg}
    for name, table in tables.items():
        for key, value in table.items():
            kind, what = (str, "a preset name") if key == "preset" else ((int, float, bool), "a number")
            if not isinstance(value, kind):
                raise DataError(path, f"[{name}] {key} = {value!r}: expected {what}")
    return tables


def configured(soil: str, wheel: str, cfg: dict) -> tuple[Soil, Wheel]:
    s = soil_preset(cfg.get("soil", {}).get("preset", soil))
    w = wheel_preset(cfg.get("wheel", {}).get("preset", wheel))
    s = replace(s, **{k: v for k, v in cfg.get("soil", {}).items() if k != "preset"})
    w = replace(w, **{k: v for k, v in cfg.get("wheel", {}).items() if k != "preset"})
    return s, w
