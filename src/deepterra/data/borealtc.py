"""Loader for terrain-labelled proprioceptive logs in the BorealTC layout (LaRocque et al., IROS 2024;
Clearpath Husky A200): ``<TERRAIN>/imu_NN.csv.gz`` + ``<TERRAIN>/pro_NN.csv.gz``, one pair per experiment
(a continuous drive on one terrain); the folder name is the label, whatever it is.

* ``imu_NN``: ``time`` [s], ``wx, wy, wz`` [rad/s], ``ax, ay, az`` [m/s²], ~100 Hz.
* ``pro_NN``: ``time`` [s], ``curL, curR`` [A], ``velL, velR`` [m/s, linear speed of each side], ~6.5 Hz, irregular.

Both streams go onto the IMU clock **without looking ahead**: each IMU sample takes the latest wheel-service
sample at or before it (a causal zero-order hold, BorealTC's own ``merge_upsample(mode="last")``); IMU samples
before the first wheel-service sample are dropped and counted. Each experiment becomes one :class:`Run` with
``meta["terrain"]``; it carries no slip. The wheel odometry follows from the side speeds and the Husky's
track width.

Other robots' column names come in through ``deepterra.toml`` at the folder's root, as for slip logs::

    [log]
    time = "t"
    [channels]
    gyro_z = "yaw_rate"        # looked up in the imu_ file, then in the pro_ file
    wheel_speed_left = "vl"
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import DataError
from ..paths import read_toml, toml_table
from .signals import ROLES, Run, SignalDataset
from .tabular import check_unique_columns, header_names, numeric_column

#: BorealTC's columns, by role. ``wheel_speed_*`` are the sides' linear speeds [m/s] here.
IMU_COLUMNS = {"gyro_x": "wx", "gyro_y": "wy", "gyro_z": "wz", "accel_x": "ax", "accel_y": "ay", "accel_z": "az"}
PRO_COLUMNS = {"current_left": "curL", "current_right": "curR", "wheel_speed_left": "velL", "wheel_speed_right": "velR"}
HUSKY_TRACK_WIDTH = 0.555  # m, Clearpath Husky A200 (a constant scale for the yaw-rate features)
#: A stream that ends this long before the other would be held stale: refused.
MAX_STALE = 2.0  # s (the shared experiments end within 1.4 s of each other)
_PAIR = re.compile(r"^(imu|pro)_(\w+?)\.csv(\.gz)?$")


def is_borealtc_folder(path: Path) -> bool:
    path = Path(path)
    return path.is_dir() and any(path.glob("*/imu_*.csv*"))


def _mapping(folder: Path) -> tuple[str, dict[str, str]]:
    cfg_path = folder / "deepterra.toml"
    channels = {**IMU_COLUMNS, **PRO_COLUMNS}
    if not cfg_path.exists():
        return "time", channels
    cfg = read_toml(cfg_path, "column mapping")
    mapped, log = toml_table(cfg, "channels", cfg_path), toml_table(cfg, "log", cfg_path)
    unknown = [r for r in mapped if r not in ROLES]
    if unknown:
        raise DataError(cfg_path, f"[channels] unknown role {unknown[0]!r}; expected one of {', '.join(ROLES)}")
    bad = next(
        ((k, v) for k, v in [*mapped.items(), ("time", log.get("time", "time"))] if not isinstance(v, str)), None
    )
    if bad:
        raise DataError(cfg_path, f"{bad[0]} = {bad[1]!r}: expected a column name (text)")
    return log.get("time", "time"), mapped or channels


def _read(path: Path, time_col: str) -> tuple[pd.DataFrame, np.ndarray]:
    """The table and its time stamps [s], checked finite and strictly increasing."""
    try:
        df = pd.read_csv(path)
    except (pd.errors.EmptyDataError, pd.errors.ParserError, UnicodeDecodeError, OSError, EOFError) as exc:
        raise DataError(
            path, f"cannot read as CSV ({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})"
        ) from None
    check_unique_columns(header_names(path), path)
    if time_col not in df.columns:
        raise DataError(
            path, f"missing column {time_col!r} (time stamps); columns are {', '.join(map(str, df.columns))}"
        )
    if df.empty:
        raise DataError(path, "no data rows: expected a header row and data rows")
    t = numeric_column(df, time_col, path)
    back = np.flatnonzero(np.diff(t) <= 0)
    if len(back):
        k = int(back[0]) + 1
        raise DataError(
            path,
            f"row {k + 2}, column {time_col!r}: time {t[k]:g} s does not increase "
            f"(previous {t[k - 1]:g} s); expected strictly increasing time stamps",
        )
    return df, t


def experiments(folder: Path) -> list[tuple[str, str, Path, Path]]:
    """(terrain, experiment, imu file, pro file) of every pair; an unpaired file is an error."""
    pairs = []
    for terrain_dir in sorted(p for p in folder.iterdir() if p.is_dir() and not p.name.startswith(".")):
        files: dict[str, dict[str, Path]] = {}
        for f in sorted(terrain_dir.iterdir()):
            m = _PAIR.match(f.name)
            if m:
                files.setdefault(m.group(2), {})[m.group(1)] = f
        for exp, kinds in files.items():
            for have, need in (("imu", "pro"), ("pro", "imu")):
                if have in kinds and need not in kinds:
                    raise DataError(
                        kinds[have],
                        f"has no {need}_{exp}.csv[.gz] beside it: expected both streams "
                        "of an experiment (imu_NN and pro_NN)",
                    )
            pairs.append((terrain_dir.name, exp, kinds["imu"], kinds["pro"]))
    return pairs


def load_borealtc(folder: Path, track_width: float = HUSKY_TRACK_WIDTH) -> SignalDataset:
    folder = Path(folder)
    if not folder.is_dir():
        raise DataError(folder, "no such folder: expected <TERRAIN>/imu_NN.csv.gz + pro_NN.csv.gz")
    time_col, channels = _mapping(folder)
    pairs = experiments(folder)
    if not pairs:
        raise DataError(folder, "no <TERRAIN>/imu_NN.csv[.gz] + pro_NN.csv[.gz] pairs: not the BorealTC layout")
    terrains = sorted({p[0] for p in pairs})
    if len(terrains) < 2:
        raise DataError(folder, f"only one terrain folder ({terrains[0]}): expected at least two classes")
    runs, dropped = [], {"imu_before_first_wheel_sample": 0}
    sources: dict[str, list[str]] = {}
    for terrain, exp, imu_path, pro_path in pairs:
        (imu, t_imu), (pro, t_pro) = _read(imu_path, time_col), _read(pro_path, time_col)
        if t_pro[-1] < t_imu[-1] - MAX_STALE or t_imu[-1] < t_pro[-1] - MAX_STALE:
            short, other = (pro_path, imu_path) if t_pro[-1] < t_imu[-1] else (imu_path, pro_path)
            raise DataError(
                short,
                f"stops at {min(t_pro[-1], t_imu[-1]):.2f} s while {other.name} runs to "
                f"{max(t_pro[-1], t_imu[-1]):.2f} s: expected both streams to cover the experiment",
            )
        held = np.searchsorted(t_pro, t_imu, side="right") - 1  # the latest wheel sample at or before each IMU one
        keep = held >= 0
        dropped["imu_before_first_wheel_sample"] += int((~keep).sum())
        data = {}
        for role, col in channels.items():
            if col in imu.columns:
                data[role] = numeric_column(imu, col, imu_path)[keep]
            elif col in pro.columns:
                data[role] = numeric_column(pro, col, pro_path)[held[keep]]
            else:
                raise DataError(
                    imu_path,
                    f"missing column {col!r} for role {role} (in neither {imu_path.name} "
                    f"nor {pro_path.name}); columns are {', '.join(map(str, imu.columns))}",
                )
            sources[role] = [col]
        if {"wheel_speed_left", "wheel_speed_right"} <= set(data):
            data["odom_speed"] = (data["wheel_speed_left"] + data["wheel_speed_right"]) / 2
            data["odom_yaw_rate"] = (data["wheel_speed_right"] - data["wheel_speed_left"]) / track_width
            sources["odom_speed"] = sources["odom_yaw_rate"] = (
                sources["wheel_speed_left"] + sources["wheel_speed_right"]
            )
        t = t_imu[keep]
        runs.append(
            Run(
                run_id=f"{terrain}/{exp}",
                session=f"{terrain}/{exp}",
                time=t - t[0],
                channels=data,
                slip=np.full(len(t), np.nan),
                meta={"terrain": terrain, "file": str(imu_path)},
            )
        )
    ds = SignalDataset(
        name=folder.name, runs=runs, source=str(folder), dropped=dropped, sources=sources, layout="borealtc"
    )
    ds.notes.append(
        f"{len(runs)} experiments on {len(terrains)} terrains ({', '.join(terrains)}); wheel service held "
        f"causally onto the IMU clock; {dropped['imu_before_first_wheel_sample']} IMU samples before the "
        "first wheel sample dropped"
    )
    return ds
