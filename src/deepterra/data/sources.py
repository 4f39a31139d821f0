"""Resolve ``--data PATH_OR_NAME`` to a loaded data set."""

from __future__ import annotations

from pathlib import Path

from ..errors import DeepterraError
from ..paths import DATA_ENV, data_root
from .bags import find_bags, load_bags
from .drive import is_drive_folder, load_drive
from .signals import SignalDataset
from .tabular import LogMapping, load_logs

#: Named public data sets, as folders under the data root.
NAMED = {"drive": "drive", "drive-current": "drive", "borealtc": "borealtc"}


def resolve(spec: str) -> Path:
    """A named data set under the data root, or a path."""
    if spec in NAMED:
        root = data_root()
        if root is None or not (root / NAMED[spec]).exists():
            raise DeepterraError(
                f"data set {spec!r} not found: set {DATA_ENV} to the folder holding {NAMED[spec]}/ "
                f"(see README, 'Data') or pass a path")
        return root / NAMED[spec]
    return Path(spec)


def load_signal_dataset(spec: str | Path, mapping: LogMapping | None = None,
                        require_slip: bool = True) -> SignalDataset:
    """DRIVE folders are recognised by their file names and ROS 2 bags by their layout; anything else goes through
    the generic log loader. ``require_slip=False`` (prediction) accepts logs without ground truth."""
    path = resolve(str(spec))
    if mapping is None and is_drive_folder(path):
        return load_drive(path, with_current=str(spec) == "drive-current")
    if path.exists() and find_bags(path):
        return load_bags(path, mapping, require_slip=require_slip)
    return load_logs(path, mapping, require_slip=require_slip)
