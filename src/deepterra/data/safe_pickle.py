"""Reading the upstream pickles of the public sets (DRIVE's pandas DataFrames, AI4Mars' split indices) without
running what a pickle names: an allow-list unpickler.

``pickle.load`` calls any global a file names, so a pickle from the internet can run anything. Here every global is
looked up in :data:`ALLOWED`, and each allowed pandas name maps to a plain stand-in that only records its state
(which arrays, which column names, which block holds which columns); a pandas DataFrame is then built from that
state by this project's own pandas. NumPy arrays are rebuilt by NumPy's array constructors, which take bytes and a
dtype and call nothing else. Anything outside the list is refused, naming it. The stand-ins also free the
conversion from the pandas and NumPy 1.x that wrote the files: NumPy's old ``numpy.core`` names map to NumPy 2's.
"""

from __future__ import annotations

import functools
import io
import pickle
from pathlib import Path

import numpy as np

try:
    from numpy._core import multiarray, numeric
except ImportError:  # NumPy 1
    from numpy.core import multiarray, numeric

from ..errors import DeepterraError


class _Frame:
    """A DataFrame as pickled: its state (``_mgr`` holds the blocks and axes)."""

    def __setstate__(self, state):
        self.state = state


class _Manager:
    def __init__(self, blocks, axes, *_):
        self.blocks, self.axes = blocks, axes


class _Block:
    def __init__(self, values, placement, ndim=2, **_):
        self.values, self.placement = values, placement


class _IndexKind:
    def __init__(self, kind: str):
        self.kind = kind


def _new_index(kind, state):
    if not isinstance(kind, _IndexKind):
        raise pickle.UnpicklingError("an index of an unknown kind")
    if kind.kind == "RangeIndex":
        return np.arange(state["start"], state["stop"], state.get("step", 1))
    return np.asarray(state["data"])


#: (module, name) a pickle may name, and what it gets instead.
ALLOWED = {
    ("pandas.core.frame", "DataFrame"): _Frame,
    ("pandas.core.internals.managers", "BlockManager"): _Manager,
    ("pandas.core.internals.blocks", "new_block"): _Block,
    # how pandas 2.1 and later rebuild a block (values, placement, ndim): DRIVE's test_husky and test_warthog frames
    ("pandas._libs.internals", "_unpickle_block"): _Block,
    ("pandas.core.indexes.base", "_new_Index"): _new_index,
    ("pandas.core.indexes.base", "Index"): _IndexKind("Index"),
    ("pandas.core.indexes.range", "RangeIndex"): _IndexKind("RangeIndex"),
    ("numpy", "ndarray"): np.ndarray,
    ("numpy", "dtype"): np.dtype,
    # NumPy's own array constructors, under NumPy 1's module names as well as 2's
    **{
        (f"numpy.{core}.multiarray", name): getattr(multiarray, name)
        for core in ("core", "_core")
        for name in ("_reconstruct", "scalar")
    },
    **{(f"numpy.{core}.numeric", "_frombuffer"): numeric._frombuffer for core in ("core", "_core")},
    ("builtins", "slice"): slice,
    ("functools", "partial"): functools.partial,
}


class _AllowListUnpickler(pickle.Unpickler):
    def find_class(self, module, name):
        found = ALLOWED.get((module, name))
        if found is None:
            raise pickle.UnpicklingError(f"names the global {module}.{name}, which is not on the allow-list")
        return found


def safe_load(path: Path):
    """The object a pickle holds, its globals restricted to :data:`ALLOWED` (pandas names come back as
    stand-ins; see :func:`load_dataframe`). Refused in one line naming the file and the global."""
    path = Path(path)
    try:
        return _AllowListUnpickler(io.BytesIO(path.read_bytes())).load()
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, KeyError, AttributeError, IndexError) as exc:
        raise DeepterraError(f"{path}: not read as a pickle of plain tables ({exc})") from None


def load_dataframe(path: Path):
    """A pandas DataFrame pickled by (any recent) pandas, rebuilt from its columns' arrays alone."""
    import pandas as pd

    frame = safe_load(path)
    mgr = getattr(frame, "state", {}).get("_mgr") if isinstance(frame, _Frame) else None
    if not isinstance(mgr, _Manager) or len(mgr.axes) != 2:
        raise DeepterraError(f"{path}: expected a pickled pandas DataFrame, found {type(frame).__name__}")
    columns = list(mgr.axes[0])
    data: dict[int, np.ndarray] = {}
    for block in mgr.blocks:
        if not isinstance(block, _Block):
            raise DeepterraError(f"{path}: a DataFrame block of an unknown kind")
        placement = block.placement
        positions = (
            range(*placement.indices(len(columns)))
            if isinstance(placement, slice)
            else np.asarray(placement).ravel().tolist()
        )
        values = np.asarray(block.values)
        values = values.reshape(1, -1) if values.ndim == 1 else values
        for row, position in enumerate(positions):
            data[position] = values[row]
    if sorted(data) != list(range(len(columns))):
        raise DeepterraError(f"{path}: the DataFrame's blocks do not cover its {len(columns)} columns")
    return pd.DataFrame({columns[i]: data[i] for i in range(len(columns))}, columns=columns)
