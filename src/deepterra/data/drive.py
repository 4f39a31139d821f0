"""Loader for the DRIVE field logs (Baril et al., arXiv:2309.10718; Clearpath Warthog).

Each ``*__slip_dataset_all.csv.gz`` row is one 2 s command window of 40 samples at 20 Hz;
three consecutive windows share a ``calib_step`` (one constant command, 6 s): the first is
transitory, the other two steady. A calib step becomes one :class:`Run`, so causal features
see the transitory window as history while only steady-state samples carry a slip label.

Longitudinal slip per sample, as the paper defines it (``slip_reference="wheels"``, the default):
``s = 1 - icp_vel_x / (r (omega_l + omega_r) / 2)``, the ICP (lidar localisation, the ground truth) speed against the
rim speed of the *measured* wheel speeds (r = 0.30 m), where that rim speed exceeds 0.3 m/s. ``"powertrain"`` keeps
DRIVE's own reference, ``idd_vel_x``: the ideal drive of its powertrain model's wheel speeds, which carries that
model's error (the two labels give other classes for 1-14 % of a session's samples). Samples with ``s`` outside
[0, 1] are dropped, as the paper drops slip outside [0, 100] %.

The slip windows carry no motor current or torque and no pitch-rate gyro: the loader provides
what is there — accelerations, the IMU yaw-rate gyro (``imu_yaw``, rad/s: DRIVE's own ``icp_vel_yaw`` is
this gyro), measured and commanded wheel speeds per side, and the body velocity and yaw rate of ideal
differential drive (``idd_vel_x``/``idd_vel_yaw``) — and
the feature layer's stand-ins say what replaces what (see ``deepterra.features.signals``). Nothing from the
ICP (lidar) localisation becomes a channel: it defines the label (``SignalDataset.label_sources``).

``idd_vel_*`` is the ideal drive of DRIVE's *modelled* wheel speeds (``transitory_vel_*``, its powertrain's answer to
the commands), exactly (r 0.30 m, b 1.08 m); not of the measured ones (a 0.37 m/s residual). The reference the label is
taken against is also the wheel odometry (``odom_speed``, ``odom_yaw_rate``): the measured wheels' ideal drive under
``"wheels"``, DRIVE's modelled one under ``"powertrain"`` (a model of the commands, not odometry).

Where a session also has its 20 Hz ``*__raw_dataframe.csv.gz`` (grass, two asphalt sessions), each
window is located in it by its exact accelerometer samples, and the runs gain the motor current and
voltage per side (``current`` = their mean), and the roll- and pitch-rate gyros ``gyro_x``/``gyro_y``
(``imu_x``/``imu_y``). ``with_current=True`` keeps only those sessions, so every run has the paper's own signals.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import DataError, DeepterraError
from .motion import MotionWindows
from .signals import Run, SignalDataset
from .tabular import numeric_column, read_manifest

SAMPLES_PER_WINDOW = 40
DT = 0.05  # s, 20 Hz
MIN_SPEED = 0.3  # m/s, below it the slip ratio is ill-conditioned
SLIP_SUFFIX = "__slip_dataset_all.csv.gz"
RAW_SUFFIX = "__raw_dataframe.csv.gz"

#: What the slip label's speed is measured against: the measured wheels' rim speed (the paper's ``1 - v / (r omega)``)
#: or DRIVE's powertrain model's answer to the commands (its ``idd_vel_x``).
SLIP_REFERENCES = {
    "wheels": "1 - v / (r omega), omega the measured wheel speeds (the paper's)",
    "powertrain": "1 - v / idd_vel_x, DRIVE's ideal drive of its powertrain model's wheel speeds",
}

_REQUIRED = (
    "calib_step",
    "steady_state_mask",
    "idd_vel_x",
    "icp_vel_x",
    "imu_acceleration_x",
    "imu_acceleration_y",
    "imu_acceleration_z",
    "imu_yaw",
    "idd_vel_yaw",
    "left_wheel_vel",
    "right_wheel_vel",
    "cmd_left",
    "cmd_right",
)

#: File columns behind each role (per-window blocks ``<column>_0 … _39``; raw-log columns for the extra ones).
SOURCES = {
    "accel_x": ["imu_acceleration_x"],
    "accel_y": ["imu_acceleration_y"],
    "accel_z": ["imu_acceleration_z"],
    "gyro_z": ["imu_yaw"],
    "wheel_speed": ["left_wheel_vel", "right_wheel_vel"],
    "cmd_speed": ["cmd_left", "cmd_right"],
    "wheel_speed_left": ["left_wheel_vel"],
    "wheel_speed_right": ["right_wheel_vel"],
    "cmd_speed_left": ["cmd_left"],
    "cmd_speed_right": ["cmd_right"],
}
#: The wheel odometry's file columns: the measured wheel speeds' ideal drive, or DRIVE's modelled one.
ODOMETRY_SOURCES = {
    "wheels": {
        "odom_speed": ["left_wheel_vel", "right_wheel_vel"],
        "odom_yaw_rate": ["left_wheel_vel", "right_wheel_vel"],
    },
    "powertrain": {"odom_speed": ["idd_vel_x"], "odom_yaw_rate": ["idd_vel_yaw"]},
}
RAW_SOURCES = {
    "current": ["left_wheel_current", "right_wheel_current"],
    "current_left": ["left_wheel_current"],
    "current_right": ["right_wheel_current"],
    "voltage_left": ["left_wheel_voltage"],
    "voltage_right": ["right_wheel_voltage"],
    "gyro_x": ["imu_x"],
    "gyro_y": ["imu_y"],
}
#: The ICP (lidar) localisation: ground truth, it defines the slip label.
LABEL_SOURCES = frozenset(
    {
        "icp_vel_x",
        "icp_vel_y",
        "icp_vel_yaw",
        "icp_x",
        "icp_y",
        "icp_z",
        "icp_roll",
        "icp_pitch",
        "icp_yaw",
        "icp_vx",
        "icp_vy",
        "icp_omega",
        "icp_pos_x",
        "icp_pos_y",
        "icp_pos_z",
        "icp_quat_x",
        "icp_quat_y",
        "icp_quat_z",
        "icp_quat_w",
    }
)


def is_drive_folder(path: Path) -> bool:
    return Path(path).is_dir() and any(Path(path).glob(f"*{SLIP_SUFFIX}"))


def _block(df: pd.DataFrame, base: str, path: Path) -> np.ndarray:
    cols = [f"{base}_{k}" for k in range(SAMPLES_PER_WINDOW)]
    missing = [c for c in cols if c not in df.columns]
    if missing:
        raise DataError(path, f"missing column {missing[0]!r} (expected {base}_0 … {base}_{SAMPLES_PER_WINDOW - 1})")
    block = df[cols].apply(pd.to_numeric, errors="coerce").to_numpy(dtype=float)
    bad = ~np.isfinite(block)
    if bad.any():
        row, col = (int(v) for v in np.argwhere(bad)[0])
        raise DataError(
            path, f"row {row + 2}, column {cols[col]!r}: {df[cols[col]].iloc[row]!r}, expected a finite number"
        )
    return block


def load_drive(
    folder: Path, terrains: list[str] | None = None, with_current: bool = False, slip_reference: str = "wheels"
) -> SignalDataset:
    """All slip windows of a DRIVE folder as runs (one per session and calib step); with ``with_current``
    only the sessions whose raw logs give motor current and the pitch-rate gyro; ``slip_reference``: what the label's
    speed is measured against (:data:`SLIP_REFERENCES`)."""
    if slip_reference not in SLIP_REFERENCES:
        raise DeepterraError(
            f"slip_reference {slip_reference!r}: expected {' or '.join(SLIP_REFERENCES)}", parameter="slip_reference"
        )
    folder = Path(folder)
    files = sorted(folder.glob(f"*{SLIP_SUFFIX}"))
    if with_current:
        files = [f for f in files if (folder / f.name.replace(SLIP_SUFFIX, RAW_SUFFIX)).exists()]
    if not files:
        raise DataError(folder, f"no *{SLIP_SUFFIX} files: not a DRIVE folder")
    terrain_of = _manifest_terrains(folder)

    runs: list[Run] = []
    dropped = {"speed_below_0.3": 0, "slip_outside_0_1": 0, "transitory": 0}
    for path in files:
        session = path.name[: -len(SLIP_SUFFIX)]
        terrain = terrain_of.get(session, session.split("_")[2] if session.count("_") >= 2 else "unknown")
        if terrains and terrain not in terrains:
            continue
        raw = folder / f"{session}{RAW_SUFFIX}"
        runs += _session_runs(path, session, terrain, dropped, raw if with_current else None, slip_reference)
    if not runs:
        raise DataError(folder, f"no session matches terrains {terrains}" if terrains else "no session with raw logs")
    ds = SignalDataset(
        name="drive-current" if with_current else "drive",
        runs=runs,
        source=str(folder),
        dropped=dropped,
        sources={**SOURCES, **(RAW_SOURCES if with_current else {}), **ODOMETRY_SOURCES[slip_reference]},
        label_sources=LABEL_SOURCES,
        layout="drive",
    )
    if ds.n_with_slip == 0:
        raise DataError(folder, "no sample with valid slip (steady state, |idd_vel_x| > 0.3 m/s, 0 <= s <= 1)")
    ds.notes.append(
        f"DRIVE: {len(files)} sessions' slip windows, 20 Hz; slip = {SLIP_REFERENCES[slip_reference]} "
        f"(slip_reference {slip_reference}); steady-state samples with a reference speed over {MIN_SPEED} m/s "
        f"labelled; dropped: {dropped['slip_outside_0_1']} with slip outside [0, 1], "
        f"{dropped['speed_below_0.3']} below {MIN_SPEED} m/s, {dropped['transitory']} transitory"
    )
    return ds


def _raw_signals(raw_path: Path, accel_x: np.ndarray) -> dict[str, np.ndarray]:
    """Motor current and pitch rate for every window sample, found by matching the window's first
    accelerometer samples in the raw log (the slip windows are cut from it unchanged)."""
    try:
        raw = pd.read_csv(raw_path).iloc[1:]  # row 0 is an all-zero initialisation row
    except (pd.errors.EmptyDataError, pd.errors.ParserError, UnicodeDecodeError, OSError, EOFError) as exc:
        raise DataError(raw_path, f"cannot read as gzip CSV ({type(exc).__name__})") from None
    needed = ["imu_acceleration_x", *{c for cols in RAW_SOURCES.values() for c in cols}]
    for col in needed:
        if col not in raw.columns:
            raise DataError(raw_path, f"missing column {col!r}")
    raw = raw[needed].apply(pd.to_numeric, errors="coerce")  # text in the raw log: that window finds no match
    ax = raw["imu_acceleration_x"].to_numpy(float)
    key = np.round(ax, 9)  # both tables went through CSV: equal to ~1e-15, not to the bit
    index = {}
    for i in range(len(ax) - 2):
        index.setdefault((key[i], key[i + 1], key[i + 2]), i)
    series = {role: raw[cols].to_numpy(float).mean(axis=1) for role, cols in RAW_SOURCES.items()}
    out = {role: np.full(accel_x.shape, np.nan) for role in series}
    for row, w in enumerate(accel_x):
        k = np.round(w[:3], 9)
        start = index.get((k[0], k[1], k[2]))
        if start is None or start + len(w) > len(ax) or not np.allclose(ax[start : start + len(w)], w, atol=1e-9):
            continue
        for role, values in series.items():
            out[role][row] = values[start : start + len(w)]
    return out


def _session_runs(
    path: Path, session: str, terrain: str, dropped: dict, raw_path: Path | None = None, slip_reference: str = "wheels"
) -> list[Run]:
    df = _read_table(path)
    for col in ("calib_step", "steady_state_mask"):
        if col not in df.columns:
            raise DataError(path, f"missing column {col!r}")
        df[col] = numeric_column(df, col, path)
    b = {base: _block(df, base, path) for base in _REQUIRED[2:]}
    if slip_reference == "wheels":  # the measured wheels' ideal drive: the label's reference and the odometry
        left, right = b["left_wheel_vel"] * WARTHOG_WHEEL_RADIUS, b["right_wheel_vel"] * WARTHOG_WHEEL_RADIUS
        b["idd_vel_x"], b["idd_vel_yaw"] = (left + right) / 2, (right - left) / WARTHOG_TRACK
    idd, icp = b["idd_vel_x"], b["icp_vel_x"]
    moving = np.abs(idd) > MIN_SPEED
    with np.errstate(divide="ignore", invalid="ignore"):
        slip = np.where(moving, 1.0 - icp / np.where(moving, idd, 1.0), np.nan)
    steady = df["steady_state_mask"].to_numpy(dtype=float) > 0.5
    dropped["transitory"] += int(np.isfinite(slip[~steady]).sum())
    slip[~steady] = np.nan
    dropped["speed_below_0.3"] += int((~moving[steady]).sum())
    outside = np.isfinite(slip) & ((slip < 0) | (slip > 1))
    dropped["slip_outside_0_1"] += int(outside.sum())
    slip[outside] = np.nan

    extra = _raw_signals(raw_path, b["imu_acceleration_x"]) if raw_path is not None else {}
    if extra:
        unmatched = ~np.isfinite(extra["current"]).all(axis=1)
        dropped["window_not_in_raw_log"] = dropped.get("window_not_in_raw_log", 0) + int(
            np.isfinite(slip[unmatched]).sum()
        )
        slip[unmatched] = np.nan
        for v in extra.values():
            v[unmatched] = 0.0  # history only; these samples carry no label
    runs = []
    steps = df["calib_step"].to_numpy()
    for step in pd.unique(steps):
        rows = np.flatnonzero(steps == step)
        cat = lambda a: a[rows].reshape(-1)  # noqa: E731 - windows of one step, in order
        n = len(rows) * SAMPLES_PER_WINDOW
        channels = {role: cat(sum(b[c] for c in cols) / len(cols)) for role, cols in SOURCES.items()}
        channels.update(odom_speed=cat(b["idd_vel_x"]), odom_yaw_rate=cat(b["idd_vel_yaw"]))  # the label's reference
        channels.update({role: cat(v) for role, v in extra.items()})
        runs.append(
            Run(
                run_id=f"{session}/step{int(step)}",
                session=session,
                time=np.arange(n) * DT,
                channels=channels,
                slip=cat(slip),
                meta={"terrain": terrain},
            )
        )
    return runs


#: The Warthog's wheel radius and track [m], as DRIVE's tables give them (their ideal differential drive of the
#: modelled wheel speeds, ``idd_vel_*``, is exactly r (l + r) / 2 and r (r - l) / b with these).
WARTHOG_WHEEL_RADIUS, WARTHOG_TRACK = 0.30, 1.08
#: The columns of each block of a window (deepterra.data.motion.BLOCKS): commands and measured wheel speeds
#: [rad/s], the IMU; the true path (ICP poses smoothed by DRIVE's spline, in the window's own frame) the label.
MOTION_BLOCKS = {
    "cmd_left": "cmd_left",
    "cmd_right": "cmd_right",
    "wheel_left": "left_wheel_vel",
    "wheel_right": "right_wheel_vel",
    "gyro_z": "imu_yaw",
    "accel_x": "imu_acceleration_x",
    "x": "icp_interpolated_x",
    "y": "icp_interpolated_y",
    "yaw": "icp_interpolated_yaw",
}


def load_drive_windows(folder: Path, terrains: list[str] | None = None) -> MotionWindows:
    """Every 2 s window of a DRIVE folder's slip tables (one file a session), in session order; the terrain of each
    session from the folder's manifest where it has one, else the session's name (``warthog_wheels_<terrain>_…``)."""
    folder = Path(folder)
    files = sorted(folder.glob(f"*{SLIP_SUFFIX}"))
    if not files:
        raise DataError(folder, f"no *{SLIP_SUFFIX} files: not a DRIVE folder")
    terrain_of = _manifest_terrains(folder)
    parts = []
    for path in files:
        session = path.name[: -len(SLIP_SUFFIX)]
        terrain = terrain_of.get(session, session.split("_")[2] if session.count("_") >= 2 else "unknown")
        if terrains and terrain not in terrains:
            continue
        df = _read_table(path)
        if "steady_state_mask" not in df.columns:
            raise DataError(path, "missing column 'steady_state_mask'")
        blocks = {name: _block(df, column, path) for name, column in MOTION_BLOCKS.items()}
        n = len(df)
        parts.append((blocks, session, terrain, numeric_column(df, "steady_state_mask", path) > 0.5, n))
    if not parts:
        raise DataError(folder, f"no session matches terrains {terrains}")
    return MotionWindows(
        blocks={k: np.concatenate([p[0][k] for p in parts]) for k in MOTION_BLOCKS},
        session=np.concatenate([np.full(p[4], p[1], dtype=object) for p in parts]),
        terrain=np.concatenate([np.full(p[4], p[2], dtype=object) for p in parts]),
        order=np.concatenate([np.arange(p[4]) for p in parts]),
        steady=np.concatenate([np.asarray(p[3], dtype=bool) for p in parts]),
        source=str(folder),
        dt=DT,
        wheel_radius=WARTHOG_WHEEL_RADIUS,
        track=WARTHOG_TRACK,
    )


def _manifest_terrains(folder: Path) -> dict[str, str]:
    manifest = folder / "manifest.csv"
    if not manifest.exists():
        return {}
    m = read_manifest(manifest)
    if not {"session", "terrain"} <= set(m.columns):
        raise DataError(manifest, "expected columns session and terrain")
    return dict(zip(m["session"], m["terrain"]))


def _read_table(path: Path) -> pd.DataFrame:
    try:
        return pd.read_csv(path)
    except (pd.errors.EmptyDataError, pd.errors.ParserError, UnicodeDecodeError, OSError, EOFError) as exc:
        detail = str(exc).splitlines()[0] if str(exc) else "no detail"
        raise DataError(path, f"cannot read as gzip CSV ({type(exc).__name__}: {detail})") from None
