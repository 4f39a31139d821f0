"""The CMU Robomechanics single-wheel rig (robomechanics/3d-terramechanics): steady-state trial summaries.

``raw-data-processing/all_{smooth,grouser}_data.mat`` hold one struct per trial with mean forces
``avg_Fx/Fy/Fz`` [N], carriage/rim speeds, slip angle ``beta`` [deg], ``avg_Z`` [mm, negative = down]
and the upstream slip ratio ``slip = (Vry - Vx) / max(Vx, Vry)``. The force sensor turns with the wheel
(as the rig authors read it, ``average_data_to_model.m``): its y axis is the wheel's heading, so drawbar pull
``DP = -Fy`` (a locked wheel is resisted), its x axis the wheel's axle, so the lateral force is ``Fx``
(positive for a positive slip angle); vertical load ``W = -Fz`` and sinkage ``-Z``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import DataError

WHEEL_FILES = {"smooth": "all_smooth_data.mat", "grouser": "all_grouser_data.mat"}


def load_cmu_trials(folder: Path) -> pd.DataFrame:
    """One row per trial: wheel, vry, slip_angle [deg], trial, repetition (0, 1, … per condition, in file
    order), slip, drawbar_pull, lateral_force, load [N], sinkage [m] and their stds."""
    from scipy.io import loadmat

    folder = Path(folder)
    base = folder / "raw-data-processing" if (folder / "raw-data-processing").is_dir() else folder
    rows = []
    for wheel, name in WHEEL_FILES.items():
        path = base / name
        if not path.exists():
            raise DataError(path, "missing: expected the rig's steady-state summary (MATLAB 5 .mat)")
        try:
            mat = loadmat(path, squeeze_me=True, struct_as_record=False)
        except (ValueError, OSError, NotImplementedError) as exc:
            raise DataError(path, f"cannot read as a MATLAB file ({exc})") from None
        if "all_results" not in mat:
            raise DataError(path, "no variable 'all_results'")
        for r in np.atleast_1d(mat["all_results"]):
            try:
                rows.append(
                    {
                        "wheel": wheel,
                        "vry": float(r.Vry),
                        "slip_angle": float(r.beta),
                        "trial": int(r.trial_num),
                        "slip": float(r.slip),
                        "drawbar_pull": -float(r.avg_Fy),
                        "drawbar_pull_std": float(r.std_Fy),
                        "lateral_force": float(r.avg_Fx),
                        "lateral_force_std": float(r.std_Fx),
                        "load": -float(r.avg_Fz),
                        "sinkage": -float(r.avg_Z) / 1000.0,
                        "sinkage_std": float(r.std_Z) / 1000.0,
                    }
                )
            except AttributeError as exc:
                raise DataError(path, f"trial struct lacks a field ({exc})") from None
    df = pd.DataFrame(rows)
    # The rig repeats each condition; trial_num does not always count the repeats, so number them here.
    df["repetition"] = df.groupby(["wheel", "vry", "slip_angle"]).cumcount()
    return df
