"""Resolve ``--data PATH_OR_NAME`` to a loaded data set."""

from __future__ import annotations

from pathlib import Path

from ..errors import DataError, DeepterraError
from ..paths import DATA_ENV, data_root
from .bags import find_bags, load_bags
from .borealtc import is_borealtc_folder, load_borealtc
from .drive import is_drive_folder, load_drive
from .mapping import LogMapping
from .signals import SignalDataset
from .tabular import CONFIG_NAME, LOG_SUFFIXES, finish_dataset, load_logs
from .timebase import resample

#: Named public data sets, as folders under the data root.
NAMED = {"drive": "drive", "drive-current": "drive", "borealtc": "borealtc"}


def resolve(spec: str) -> Path:
    """A named data set under the data root, or a path."""
    if spec in NAMED:
        root = data_root()
        if root is None or not (root / NAMED[spec]).exists():
            raise DeepterraError(
                f"data set {spec!r} not found: set {DATA_ENV} to the folder holding {NAMED[spec]}/ "
                f"(see docs/data.md) or pass a path"
            )
        return root / NAMED[spec]
    return Path(spec)


def load_signal_dataset(
    spec: str | Path,
    mapping: LogMapping | None = None,
    require_slip: bool = True,
    finish: bool = True,
    slip_reference: str = "wheels",
) -> SignalDataset:
    """DRIVE folders are recognised by their file names and ROS 2 bags by their layout; anything else goes through
    the generic log loader. ``require_slip=False`` (prediction, terrain) accepts logs without ground truth. A
    mapping's ``rate`` puts every run on one clock. ``finish=False``: part of a larger data set, which the caller
    finishes (:func:`deepterra.data.tabular.finish_dataset`). ``slip_reference``: DRIVE's label
    (:data:`deepterra.data.drive.SLIP_REFERENCES`); other logs give their slip, or measure it against their wheels."""
    path = resolve(str(spec))
    if mapping is None and is_drive_folder(path):
        return load_drive(path, with_current=str(spec) == "drive-current", slip_reference=slip_reference)
    if slip_reference != "wheels":
        raise DeepterraError(
            f"slip_reference {slip_reference}: for DRIVE's logs (its powertrain model's idd_vel_x); {spec} gives its "
            "slip, or it is measured against its wheels",
            parameter="slip_reference",
        )
    if path.exists() and find_bags(path):
        ds = load_bags(path, mapping, require_slip=require_slip, finish=finish)
    else:
        ds = load_logs(path, mapping, require_slip=require_slip, finish=finish)
    if mapping is not None and mapping.rate:
        ds.runs = [resample(r, mapping.rate) for r in ds.runs]
        ds.notes.append(f"every run resampled onto one {mapping.rate:g} Hz clock (causal zero-order hold)")
    return ds


def _logs_in(folder: Path) -> list[Path]:
    """The log files and bags directly in ``folder``."""
    return [p for p in folder.iterdir() if p.is_file() and p.name.lower().endswith(LOG_SUFFIXES)] + find_bags(folder)


def load_terrain_dataset(
    spec: str | Path, mapping: LogMapping | None = None, require_label: bool = True
) -> SignalDataset:
    """Terrain-labelled signal logs in any layout the slip study reads:

    * BorealTC's ``<TERRAIN>/imu_NN.csv + pro_NN.csv`` pairs;
    * a folder per terrain, ``<terrain>/<run>.csv|.parquet|.mcap|<rosbag2 folder>``, one run per file;
    * logs with a label column (``[log] terrain = "surface"``), each sample labelled by it.

    The mapping is ``mapping`` (``--config``/``--map``), else the ``deepterra.toml`` at the root, else each
    terrain folder's own (or the nearest above it: a terrain's folder read alone finds its root's).
    ``require_label=False`` (prediction) accepts logs with no terrain at all."""
    path = resolve(str(spec))
    if not path.exists():
        raise DataError(path, "no such file or folder")
    if mapping is None and is_borealtc_folder(path):
        return load_borealtc(path)
    if mapping is None and path.is_dir() and (path / CONFIG_NAME).is_file():
        mapping = LogMapping.from_toml(path / CONFIG_NAME)
    if (mapping is not None and mapping.terrain) or path.is_file() or find_bags(path) == [path]:  # labels in the logs
        return _labelled(load_signal_dataset(path, mapping, require_slip=False), require_label)
    loose = _logs_in(path)
    folders = sorted(p for p in path.iterdir() if p.is_dir() and not p.name.startswith(".") and p not in loose)
    if loose and (require_label or folders):
        raise DataError(
            sorted(loose)[0],
            "has no terrain: put each log in a folder named after its terrain "
            '(<terrain>/<run>.csv) or map a label column ([log] terrain = "...")',
        )
    if loose:
        return load_signal_dataset(path, mapping, require_slip=False)
    if not folders:
        raise DataError(
            path,
            "no logs: expected a folder per terrain (<terrain>/<run>.csv|.parquet|.mcap) or "
            "BorealTC's <TERRAIN>/imu_NN.csv + pro_NN.csv",
        )
    parts = []
    for folder in folders:
        if not _logs_in(folder):
            raise DataError(
                folder,
                f"holds no log ({', '.join(LOG_SUFFIXES)}, .mcap or a rosbag2 folder): expected "
                "the runs on this terrain",
            )
        ds = load_signal_dataset(folder, mapping, require_slip=False, finish=False)
        for run in ds.runs:
            run.run_id, run.session = f"{folder.name}/{run.run_id}", f"{folder.name}/{run.session}"
            run.meta["terrain"] = folder.name
        parts.append(ds)
    return finish_dataset(_merged(path, parts))


def _labelled(ds: SignalDataset, require_label: bool) -> SignalDataset:
    if require_label and not any(r.terrain.any() for r in ds.runs):
        raise DataError(
            ds.source,
            'no terrain label: map a label column ([log] terrain = "...") or put each log '
            "in a folder named after its terrain",
        )
    return ds


def _merged(path: Path, parts: list[SignalDataset]) -> SignalDataset:
    """One data set of the terrain folders' runs, their provenance pooled."""
    sources: dict[str, list[str]] = {}
    dropped: dict[str, int] = {}
    for ds in parts:
        for role, cols in ds.sources.items():
            sources[role] = sorted(set(sources.get(role, [])) | set(cols))
        for key, n in ds.dropped.items():
            dropped[key] = dropped.get(key, 0) + n
    terrains = [Path(ds.source).name for ds in parts]
    notes = [f"{sum(len(ds.runs) for ds in parts)} runs in {len(parts)} terrain folders ({', '.join(terrains)})"]
    notes += sorted({n for ds in parts for n in ds.notes})
    return SignalDataset(
        name=path.name,
        runs=[r for ds in parts for r in ds.runs],
        source=str(path),
        notes=notes,
        dropped=dropped,
        sources=sources,
        label_sources=frozenset().union(*(ds.label_sources for ds in parts)),
        topics=next((ds.topics for ds in parts if ds.topics), {}),  # one mapping serves every terrain folder
    )
