"""Shared fixtures: generated signal logs, and the team's public data (skipped where absent, failed under CI)."""

from __future__ import annotations

import os

# `make test` runs one pytest-xdist worker per core: each worker's thread pools get its share of the cores (set before
# NumPy and torch read it), so that the workers do not fight over them.
if os.environ.get("PYTEST_XDIST_WORKER"):
    _share = max(1, (os.cpu_count() or 1) // int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")))
    os.environ.setdefault("OMP_NUM_THREADS", str(_share))
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import settings

# Fuzzing budgets (tests/test_fuzz.py): small in `make test`, larger in `make fuzz` (HYPOTHESIS_PROFILE=fuzz).
settings.register_profile("ci", max_examples=15, deadline=None, derandomize=True)
settings.register_profile("fuzz", max_examples=400, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

from deepterra.paths import data_root  # noqa: E402  (after the profiles: hypothesis reads them at import)


def make_log(n: int = 400, seed: int = 0, hz: float = 100.0) -> pd.DataFrame:
    """A log whose slip drives torque level and IMU vibration, as on a real wheel."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / hz
    slip = np.clip(0.5 + 0.45 * np.sin(2 * np.pi * t / (n / hz / 2)) + 0.02 * rng.standard_normal(n), 0, 1)
    vib = 0.2 + 2.0 * slip
    return pd.DataFrame(
        {
            "time": t,
            "torque": 5 + 20 * slip + rng.standard_normal(n),
            "accel_x": vib * rng.standard_normal(n),
            "gyro_y": 0.5 * vib * rng.standard_normal(n),
            "accel_z": 9.81 + vib * rng.standard_normal(n),
            "slip": slip,
        }
    )


@pytest.fixture
def log_folder(tmp_path: Path) -> Path:
    folder = tmp_path / "logs"
    folder.mkdir()
    for k in range(4):
        make_log(seed=k).to_csv(folder / f"run{k}.csv", index=False)
    return folder


def _shared(name: str) -> Path:
    root = data_root()
    if root is None or not (root / name).exists():
        msg = f"public data set {name!r} not found (set DEEPTERRA_DATA or place it in ../shared/data)"
        if os.environ.get("CI") == "true":
            pytest.fail(msg + "; under CI=true it must be present")
        pytest.skip(msg)
    return root / name


@pytest.fixture
def drive_dir() -> Path:
    return _shared("drive")


@pytest.fixture
def borealtc_dir() -> Path:
    return _shared("borealtc")
