"""Generic loader for a user's own CSV or Parquet logs, with a column-to-role mapping.

The mapping comes from a TOML file (``deepterra.toml`` beside the logs, or ``--config``) or
from ``role=column`` pairs on the command line; columns already named like roles map themselves::

    [log]
    time = "t_ms"          # time stamp column
    time_unit = "ms"       # s | ms | us | ns (default: a units row's, else s)
    header_rows = 2        # rows under the header that are not data (default: rows of units or names, recognised)
    run = "trial"          # optional: splits a file into runs (default: one run per file)
    slip = "slip_pct"      # optional ground truth ...
    slip_unit = "percent"  # fraction | percent
    terrain = "surface"    # optional: a label column naming each sample's terrain (deepterra proprio)
    rate = 100             # Hz, optional: resample every run onto one clock of this rate (causally)
    delimiter = ","
    wheel_radius = 0.25    # m; with ground_speed + wheel_speed [rad/s] gives slip = 1 - v / (omega r)
    track_width = 0.55     # m; with wheel_radius and wheel_speed_left/right gives the wheel odometry
    clock = "/imu/data"    # ROS 2 bags only: the topic whose messages are the samples (see deepterra.data.bags)

    [channels]
    torque = "tau_Nm"
    accel_x = "ax"
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import DataError, DataWarning, DeepterraWarning
from .mapping import SLIP_SCALE, TIME_SCALE, TIME_UNIT_NAMES, LogMapping
from .signals import (
    COMMAND_ROLES,
    LABEL_ROLES,
    ROLES,
    Run,
    SignalDataset,
    add_wheel_means,
    base_role,
    is_role,
    wheel_groups,
)
from .timebase import step_back

CONFIG_NAME = "deepterra.toml"
LOG_SUFFIXES = (".csv", ".csv.gz", ".tsv", ".parquet", ".pq")
#: How many folders above the logs' own a ``deepterra.toml`` is looked for: a terrain's folder, or a run's, read alone
#: still finds its root's.
CONFIG_LEVELS_UP = 2


def find_config(path: Path) -> Path | None:
    """The ``deepterra.toml`` of logs at ``path``: in their folder (a file's own), else in the nearest of the
    :data:`CONFIG_LEVELS_UP` folders above it, said in one line; None where none is."""
    folder = Path(path) if Path(path).is_dir() else Path(path).parent
    for level, where in enumerate([folder, *folder.absolute().parents][: CONFIG_LEVELS_UP + 1]):
        if (where / CONFIG_NAME).is_file():
            if level:
                warnings.warn(DeepterraWarning(f"{path}: no {CONFIG_NAME} beside the logs; read {where / CONFIG_NAME}"))
            return where / CONFIG_NAME
    return None


def find_logs(path: Path) -> list[Path]:
    path = Path(path)
    if path.is_file():
        return [path]
    files = sorted(p for p in path.iterdir() if p.is_file() and p.name.lower().endswith(LOG_SUFFIXES))
    if not files:
        raise DataError(path, f"no log files ({', '.join(LOG_SUFFIXES)}) in this folder")
    return files


def load_logs(
    path: Path,
    mapping: LogMapping | None = None,
    name: str | None = None,
    require_slip: bool = True,
    finish: bool = True,
) -> SignalDataset:
    """Load one log file or a folder of them. Without a mapping, ``deepterra.toml`` beside the logs is used.
    ``finish=False``: the caller pools this folder with others and calls :func:`finish_dataset` on the whole."""
    path = Path(path)
    if not path.exists():
        raise DataError(path, "no such file or folder")
    if mapping is None:
        cfg = find_config(path)
        mapping = LogMapping.from_toml(cfg) if cfg is not None else LogMapping()
    runs: list[Run] = []
    dropped = {"slip_outside_0_1": 0}
    files = find_logs(path)
    sources: dict[str, list[str]] = {}
    for file in files:
        runs += _load_file(file, mapping, dropped, require_slip, sources)
    where = files[0] if len(files) == 1 else f"{path} ({len(files)} files)"
    if mapping.terrain:
        sources["terrain"] = [mapping.terrain]  # a label: never an input (see signal_dataset)
    ds = signal_dataset(
        name or path.stem.split(".")[0],
        runs,
        path,
        dropped,
        sources,
        slip_source=mapping.slip or "slip",
        slip_what=f"column {mapping.slip or 'slip'!r}",
        slip_unit=mapping.slip_unit,
        require_slip=require_slip,
        where=where,
    )
    return finish_dataset(ds) if finish else ds


def signal_dataset(
    name: str,
    runs: list[Run],
    source: Path,
    dropped: dict,
    sources: dict[str, list[str]],
    slip_source: str | None,
    slip_what: str,
    slip_unit: str,
    require_slip: bool,
    where,
    notes: list[str] | None = None,
) -> SignalDataset:
    """What a log loader returns: its runs, with the label sources marked (the slip's ``slip_source`` and those
    of every label role), refused where slip is required and none is valid (``slip_what`` names where it came
    from), and a note of the slip :func:`with_derived` dropped."""
    labels = {c for role, cols in sources.items() if role in LABEL_ROLES | {"terrain"} for c in cols}
    labels |= {slip_source} if slip_source else set()
    ds = SignalDataset(
        name=name,
        runs=runs,
        source=str(source),
        dropped=dropped,
        sources=sources,
        label_sources=frozenset(labels),
        notes=list(notes or []),
    )
    if require_slip and ds.n_with_slip == 0:
        raise DataError(
            where, f"no sample with valid slip ({slip_what}, expected values within [0, 1] as a {slip_unit})"
        )
    if dropped["slip_outside_0_1"]:
        share = dropped["slip_outside_0_1"] / (ds.n_with_slip + dropped["slip_outside_0_1"])
        note = f"dropped {dropped['slip_outside_0_1']} samples ({100 * share:.1f} %) with slip outside [0, 1]"
        ds.notes.append(note)
        warnings.warn(DataWarning(f"{where}: {note}"))
    return ds


def finish_dataset(ds: SignalDataset) -> SignalDataset:
    """What a data set's runs say only together, said once: a measured channel constant in every run that has it is
    refused (an unplugged sensor), one constant in some runs is kept with a warning naming them; the rows under the
    headers read as units or names (not data) are one line."""
    constant: dict[str, list[Run]] = {}
    for run in ds.runs:
        for role in run.meta.get("constant", {}):
            constant.setdefault(role, []).append(run)
    for role, runs in constant.items():
        name, value = runs[0].meta["constant"][role]["name"], runs[0].meta["constant"][role]["value"]
        having = [r for r in ds.runs if role in r.channels]
        where = runs[0].meta.get("file", runs[0].run_id)
        if len(runs) == len(having) == 1:
            raise DataError(
                where,
                f"{name!r} ({role}) is constant ({value:g}) in all {len(runs[0])} samples: "
                "expected a logged signal (unplugged sensor? leave it out of the mapping)",
            )
        if len(runs) == len(having):
            raise DataError(
                where,
                f"{name!r} ({role}) is constant in every one of the {len(runs)} runs: expected a logged signal "
                "(unplugged sensor? leave it out of the mapping)",
            )
        named = ", ".join(r.run_id for r in runs[:3]) + (f" and {len(runs) - 3} more" if len(runs) > 3 else "")
        note = (
            f"{name!r} ({role}) is constant in {len(runs)} of {len(having)} runs ({named}): kept, though it says "
            "nothing there (a sensor unplugged for those runs?)"
        )
        ds.notes.append(note)
        warnings.warn(DataWarning(f"{where}: {note}"))
    _say_header_rows(ds)
    return ds


def _say_header_rows(ds: SignalDataset) -> None:
    """One line for the rows under the headers skipped as units or names, and the time unit read from them."""
    read = [r for r in ds.runs if r.meta.get("header_rows")]
    if not read:
        return
    files = sorted({r.meta.get("file", r.run_id) for r in read})
    first = read[0].meta
    rows = "; ".join(", ".join(cells[:6]) + (", …" if len(cells) > 6 else "") for cells in first["header_rows"])
    unit = f"; time in {first['time_unit_read']} from them" if first.get("time_unit_read") else ""
    more = f" (and {len(files) - 1} other files)" if len(files) > 1 else ""
    note = (
        f"{len(first['header_rows'])} row(s) under the header read as units or names, not data, and skipped: "
        f"{rows}{unit} (set header_rows in [log] to say otherwise)"
    )
    ds.notes.append(f"{files[0]}{more}: {note}")
    warnings.warn(DataWarning(f"{files[0]}{more}: {note}"))


def read_manifest(path: Path) -> pd.DataFrame:
    """A manifest CSV as text cells (empty cells stay ""), or the one-line error naming it."""
    try:
        return pd.read_csv(path, dtype=str, keep_default_na=False)
    except (pd.errors.EmptyDataError, pd.errors.ParserError, UnicodeDecodeError, OSError) as exc:
        raise DataError(path, f"cannot read as CSV ({type(exc).__name__})") from None


def check_unique_columns(names, file: Path) -> None:
    """Refuse a header that names a column twice, or two that differ only in case or surrounding spaces: one of them
    would be read in place of the other without a word."""
    seen = {}
    for name in map(str, names):
        key = name.strip().casefold()
        if key in seen:
            same = (
                f"column {name!r} appears twice"
                if seen[key] == name
                else f"columns {seen[key]!r} and {name!r} differ only in case or spaces"
            )
            raise DataError(file, f"{same} in the header: expected each column once (rename or drop one)")
        seen[key] = name


def header_names(file: Path, delimiter: str = ",") -> list:
    """The header's names as written (pandas renames a repeated one ``name.1``)."""
    if file.name.lower().endswith((".parquet", ".pq")):
        import pyarrow.parquet as pq

        return pq.read_schema(file).names
    return pd.read_csv(file, sep=delimiter, header=None, nrows=1, dtype=str).iloc[0].tolist()


def _read_table(file: Path, delimiter: str) -> pd.DataFrame:
    if file.stat().st_size == 0:
        raise DataError(file, "empty file: expected a header row and data rows")
    if file.name.lower().endswith((".parquet", ".pq")):
        try:
            names = header_names(file, delimiter)
        except Exception as exc:  # pyarrow raises several unrelated types
            raise DataError(file, f"cannot read as Parquet ({type(exc).__name__})") from None
        check_unique_columns(names, file)
        try:
            return pd.read_parquet(file)
        except Exception as exc:
            raise DataError(file, f"cannot read as Parquet ({type(exc).__name__})") from None
    if file.name.lower().endswith(".tsv"):
        delimiter = "\t"
    try:
        df = pd.read_csv(file, sep=delimiter)
    except pd.errors.EmptyDataError:
        raise DataError(file, "empty file: expected a header row and data rows") from None
    except (pd.errors.ParserError, UnicodeDecodeError, EOFError, OSError) as exc:
        raise DataError(file, f"cannot parse as {delimiter!r}-delimited CSV ({str(exc).splitlines()[0]})") from None
    if df.shape[1] == 1:
        header = str(df.columns[0])
        for other in (";", "\t", "|", ","):
            if other != delimiter and other in header:
                raise DataError(
                    file,
                    f"header has one column {header[:40]!r}: expected {delimiter!r}-delimited columns, "
                    f"found {other!r} (set delimiter in {CONFIG_NAME})",
                )
    if df.empty:
        raise DataError(file, "no data rows: expected a header row and data rows")
    check_unique_columns(header_names(file, delimiter), file)
    return df


#: At most this many rows under a table's header are recognised as more header (units, short names).
MAX_HEADER_ROWS = 3


def count_header_rows(df: pd.DataFrame, numeric: list[str]) -> int:
    """How many rows at the top of ``df`` are more header, not data: in each, no cell of the ``numeric`` columns (those
    the data hold numbers in) is a number, and one at least holds text (a units row, a row of short names)."""
    k = 0
    for i in range(min(MAX_HEADER_ROWS, len(df) - 1)):
        cells = df[numeric].iloc[i]
        texts = [c for c in cells if isinstance(c, str) and c.strip()]
        if not texts or pd.to_numeric(cells, errors="coerce").notna().any():
            break
        k += 1
    return k


def _time_unit(cells: list[str]) -> str | None:
    """The standard time unit a header row writes under the time column (``ms``, ``[s]``, ``(us)``), or None."""
    for cell in cells:
        unit = TIME_UNIT_NAMES.get(str(cell).strip().strip("[]()").strip().lower())
        if unit:
            return unit
    return None


def numeric_column(df: pd.DataFrame, column: str, file: Path, row_base: int = 2) -> np.ndarray:
    """A column as finite floats, or the one-line error naming file, row and column (``row_base``: the file row
    of data row 0; 2 for CSV, whose line 1 is the header)."""
    values = pd.to_numeric(df[column], errors="coerce").to_numpy(dtype=float)
    bad = ~np.isfinite(values)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raw = df[column].iloc[i]
        what = "empty, NaN or Inf" if isinstance(raw, (int, float, np.floating)) else f"{raw!r}"
        raise DataError(file, f"row {i + row_base}, column {column!r}: {what}, expected a finite number")
    return values


def _odometry(data: dict[str, np.ndarray], m: LogMapping, sources: dict[str, list[str]]) -> None:
    """Body speed and yaw rate of ideal differential drive from the wheel rates per side [rad/s]."""
    if m.wheel_radius is None or m.track_width is None:
        return
    if not {"wheel_speed_left", "wheel_speed_right"} <= set(data) or "odom_speed" in data:
        return
    left, right = data["wheel_speed_left"] * m.wheel_radius, data["wheel_speed_right"] * m.wheel_radius
    data["odom_speed"] = (left + right) / 2
    data["odom_yaw_rate"] = (right - left) / m.track_width
    both = sources["wheel_speed_left"] + sources["wheel_speed_right"]
    sources["odom_speed"] = sources["odom_yaw_rate"] = both


def with_derived(
    where,
    data: dict[str, np.ndarray],
    names: dict[str, str],
    slip: np.ndarray | None,
    m: LogMapping,
    dropped: dict,
    sources: dict[str, list[str]],
) -> np.ndarray:
    """What every log loader does once its channels are numbers (``names``: the column or field behind each role):
    a role several wheels play becomes their mean too, add the wheel odometry, take the slip (``slip``, in the
    mapping's unit) or derive it from ground and wheel speed; slip outside [0, 1] becomes NaN and is counted in
    ``dropped``."""
    sources.update({role: [name] for role, name in names.items()})
    add_wheel_means(data)
    for role, wheels in wheel_groups(names).items():
        sources[role] = [names[w] for w in wheels]
    _odometry(data, m, sources)
    n = len(next(iter(data.values())))
    given = slip is not None
    if given:
        slip = slip * SLIP_SCALE[m.slip_unit]
    elif {"ground_speed", "wheel_speed"} <= set(data):
        rim = data["wheel_speed"] * (m.wheel_radius or 1.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            slip = np.where(np.abs(rim) > 1e-6, 1.0 - data["ground_speed"] / rim, np.nan)
    else:
        slip = np.full(n, np.nan)
    finite = np.isfinite(slip)
    outside = finite & ((slip < 0) | (slip > 1))
    if outside.sum() > MOST * finite.sum():
        _refuse_slip_unit(where, slip[finite], int(outside.sum()), given, m)
    dropped["slip_outside_0_1"] += int(outside.sum())
    return np.where(outside, np.nan, slip)


def constant_channels(channels: dict[str, np.ndarray], names: dict[str, str]) -> dict:
    """A run's measured channels that never change (role -> {"name", "value"}), for :func:`finish_dataset` to judge
    across runs (``names``: the column or field behind each role); a set point (``cmd_speed``) may be constant."""
    return {
        role: {"name": name, "value": float(channels[role][0])}
        for role, name in names.items()
        if role in channels
        and base_role(role) not in COMMAND_ROLES
        and len(channels[role]) > 1
        and (channels[role] == channels[role][0]).all()
    }


#: Share of a run's slip outside [0, 1] beyond which its unit, not the ground, is taken to be wrong.
MOST = 0.5


def _refuse_slip_unit(where, values: np.ndarray, outside: int, given: bool, m: LogMapping) -> None:
    """Most of a run's slip outside [0, 1], where a unit read wrongly explains it: one line saying which to set
    (otherwise the samples are dropped as any others outside [0, 1])."""
    share = f"{outside} of {len(values)} slip values lie outside [0, 1]"
    if given and m.slip_unit == "fraction" and values.min() >= 0 and values.max() <= 100:
        raise DataError(where, f'{share}, all within [0, 100]: percent? set slip_unit = "percent" in [log]')
    if not given:
        raise DataError(
            where,
            f"{share} (derived as 1 - ground_speed / (wheel_speed x wheel_radius)): expected "
            "wheel_speed in rad/s (not rpm), ground_speed in m/s and wheel_radius in m",
        )


def _load_file(
    file: Path, m: LogMapping, dropped: dict, require_slip: bool = True, sources: dict[str, list[str]] | None = None
) -> list[Run]:
    if m.clock:
        raise DataError(file, f"[log] clock = {m.clock!r} is for ROS 2 bags; a table has one clock, its time column")
    df = _read_table(file, m.delimiter)
    row_base = 1 if file.name.lower().endswith((".parquet", ".pq")) else 2  # CSV: line 1 is the header
    channels = m.columns or {c: c for c in df.columns if is_role(c)}
    slip_col = m.slip or ("slip" if "slip" in df.columns else None)
    needed = {"time": m.time, **channels}
    if slip_col:
        needed["slip"] = slip_col
    elif require_slip and not ({"ground_speed", "wheel_speed"} <= {base_role(r) for r in channels}):
        raise DataError(file, "no slip ground truth: map a slip column, or ground_speed and wheel_speed")
    for role, col in needed.items():
        if col not in df.columns:
            raise DataError(
                file, f"missing column {col!r} for role {role}; columns are {', '.join(map(str, df.columns[:12]))}"
            )
    if len(channels) == 0:
        raise DataError(file, f"no channel columns: name columns after roles ({', '.join(ROLES)}) or give a mapping")

    skip = count_header_rows(df, list(dict.fromkeys(needed.values()))) if m.header_rows is None else m.header_rows
    if skip >= len(df):
        raise DataError(file, f"no data rows under the header and its {skip} row(s) of units or names")
    header_rows = [[str(c) for c in df.iloc[i]] for i in range(skip)]
    unit_read = _time_unit([row[df.columns.get_loc(m.time)] for row in header_rows]) if m.time_unit is None else None
    df, row_base = df.iloc[skip:].reset_index(drop=True), row_base + skip
    t = numeric_column(df, m.time, file, row_base) * TIME_SCALE[m.time_unit or unit_read or "s"]
    data = {role: numeric_column(df, col, file, row_base) for role, col in channels.items()}
    given = numeric_column(df, slip_col, file, row_base) if slip_col else None
    slip = with_derived(file, data, channels, given, m, dropped, {} if sources is None else sources)
    read = {"header_rows": header_rows, "time_unit_read": unit_read} if skip and m.header_rows is None else {}

    if m.run and m.run not in df.columns:
        raise DataError(file, f"missing column {m.run!r} for the run id")
    terrain = _label_column(df, m.terrain, file, row_base) if m.terrain else None
    run_ids = df[m.run].astype(str).to_numpy() if m.run else np.full(len(df), "")
    runs = []
    for rid in pd.unique(run_ids):
        idx = np.flatnonzero(run_ids == rid)
        tr = t[idx]
        k = step_back(tr)
        if k is not None:
            raise DataError(
                file,
                f"row {idx[k] + row_base}, column {m.time!r}: time {tr[k]:g} s does not increase "
                f"(previous {tr[k - 1]:g} s); expected strictly increasing time stamps within a run",
            )
        name = f"{file.name}/{rid}" if rid else file.name
        run_channels = {r: v[idx] for r, v in data.items()}
        runs.append(
            Run(
                run_id=name,
                session=file.name,
                time=tr - tr[0],
                channels=run_channels,
                slip=slip[idx],
                meta={"file": str(file), **read, "constant": constant_channels(run_channels, channels)},
                labels={} if terrain is None else {"terrain": terrain[idx]},
            )
        )
    return runs


def _label_column(df: pd.DataFrame, column: str, file: Path, row_base: int) -> np.ndarray:
    """A text label per row (spaces around it dropped), or the one-line error naming the first empty cell."""
    if column not in df.columns:
        raise DataError(
            file, f"missing column {column!r} for the terrain label; columns are {', '.join(map(str, df.columns[:12]))}"
        )
    values = df[column].astype("string").str.strip()
    empty = values.isna() | (values == "")
    if empty.any():
        i = int(np.flatnonzero(empty.to_numpy())[0])
        raise DataError(file, f"row {i + row_base}, column {column!r}: empty, expected the sample's terrain name")
    return values.to_numpy(dtype=object)
