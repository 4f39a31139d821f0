"""Fit the terramechanics model's soil to a real single-wheel rig and test it on trials left out.

Fitted: k_phi, n, the slip-sinkage coefficient n1, c, phi, K and the maximum-stress-angle coefficients
a0, a1 (k_c is held at 0: one
wheel width cannot separate k_c / b from k_phi). Each trial gives (slip, measured load) -> predicted
drawbar pull and sinkage; residuals are scaled by each quantity's spread and minimised by
trust-region least squares. Straight running (beta = 0), driving slip (s >= 0) only: the model is
longitudinal and its stress distribution is the driven-wheel one.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.optimize import least_squares

from ..data.cmu import load_cmu_trials
from ..errors import DeepterraError
from ..paths import staged_dir, write_json_atomic
from .presets import SOILS, WHEELS
from .terramechanics import Soil, replace, solve_sinkage

FITTED = ("k_phi", "n", "n1", "c", "phi_deg", "K", "a0", "a1")
BOUNDS = {
    "k_phi": (1e4, 1e8),
    "n": (0.3, 2.0),
    "n1": (0.0, 1.5),
    "c": (0.0, 5e3),
    "phi_deg": (15.0, 50.0),
    "K": (1e-4, 0.1),
    "a0": (0.05, 0.9),
    "a1": (-0.5, 0.9),
}
LOG = {"k_phi", "K"}  # fitted on a log scale
STARTS = [(n1, k) for n1 in (0.0, 0.6, 1.2) for k in (1e5, 1.5e6)]
WHEEL_OF = {"smooth": "k10-mini", "grouser": "k10-mini-grouser"}


def _pack(soil: Soil) -> np.ndarray:
    return np.array([np.log(getattr(soil, k)) if k in LOG else getattr(soil, k) for k in FITTED])


def _unpack(x: np.ndarray, base: Soil) -> Soil:
    vals = {k: float(np.exp(v) if k in LOG else v) for k, v in zip(FITTED, x)}
    return replace(base, k_c=0.0, **vals)


def predict(soil: Soil, wheel, trials: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    z, dp, _, _ = solve_sinkage(trials["load"].to_numpy(), trials["slip"].to_numpy(), soil, wheel)
    return dp, z


def metrics(measured: np.ndarray, predicted: np.ndarray) -> dict:
    err = predicted - measured
    ss_tot = ((measured - measured.mean()) ** 2).sum()
    return {
        "rmse": float(np.sqrt((err**2).mean())),
        "r2": float(1 - (err**2).sum() / ss_tot) if ss_tot > 0 else float("nan"),
        "n": int(len(measured)),
    }


def calibrate(data: Path, out: Path, test_repetition: int = 2, start: str = "dry-sand") -> dict:
    """Per wheel: hold out repetition ``test_repetition`` of every condition (the third run of each slip
    by default), fit on the other repetitions, report on the held-out ones."""
    trials = load_cmu_trials(data)
    trials = trials[(trials["beta"] == 0) & (trials["slip"] >= -1e-3)].copy()
    trials["slip"] = trials["slip"].clip(lower=0.0)
    if trials.empty:
        raise DeepterraError(f"{data}: no straight-running (beta = 0) driving trials")
    base = replace(SOILS[start], name="cmu-fitted", source=f"fitted to {data} by deepterra sim calibrate")
    report = {"data": str(data), "test_repetition": test_repetition, "wheels": {}}
    curves = {}
    for wheel_name, rows in trials.groupby("wheel"):
        wheel = WHEELS[WHEEL_OF[wheel_name]]
        train, test = rows[rows["repetition"] != test_repetition], rows[rows["repetition"] == test_repetition]
        if train.empty or test.empty:
            raise DeepterraError(f"{data}: wheel {wheel_name} has no repetition {test_repetition} to hold out")
        scale_dp = max(train["drawbar_pull"].std(), 0.5)
        scale_z = max(train["sinkage"].std(), 1e-3)

        def residuals(x):
            try:
                dp, z = predict(_unpack(x, base), wheel, train)
            except DeepterraError:  # a soil too soft to bear the load: far from any fit
                return np.full(2 * len(train), 1e3)
            return np.concatenate([(dp - train["drawbar_pull"]) / scale_dp, (z - train["sinkage"]) / scale_z])

        lo = [np.log(BOUNDS[k][0]) if k in LOG else BOUNDS[k][0] for k in FITTED]
        hi = [np.log(BOUNDS[k][1]) if k in LOG else BOUNDS[k][1] for k in FITTED]
        fit = None
        for start_n1, start_k in STARTS:  # a few starts: the slip-sinkage valley is narrow
            x0 = np.clip(_pack(replace(base, n1=start_n1, k_phi=start_k)), np.array(lo) + 1e-6, np.array(hi) - 1e-6)
            trial = least_squares(residuals, x0, bounds=(lo, hi), x_scale="jac", max_nfev=200)
            if fit is None or trial.cost < fit.cost:
                fit = trial
        soil = _unpack(fit.x, base)
        dp_tr, z_tr = predict(soil, wheel, train)
        dp_te, z_te = predict(soil, wheel, test)
        report["wheels"][wheel_name] = {
            "wheel": asdict(wheel),
            "soil": asdict(soil),
            "n_train": int(len(train)),
            "n_test": int(len(test)),
            "train": {
                "drawbar_pull": metrics(train["drawbar_pull"].to_numpy(), dp_tr),
                "sinkage": metrics(train["sinkage"].to_numpy(), z_tr),
            },
            "test": {
                "drawbar_pull": metrics(test["drawbar_pull"].to_numpy(), dp_te),
                "sinkage": metrics(test["sinkage"].to_numpy(), z_te),
            },
        }
        grid = pd.DataFrame({"slip": np.linspace(0, 0.9, 46), "load": rows["load"].mean()})
        curves[wheel_name] = (rows, test, grid, *predict(soil, wheel, grid))
    with staged_dir(Path(out)) as stage:
        write_json_atomic(stage / "calibration.json", report)
        _figure(curves, stage / "calibration.png")
    return report


def _figure(curves: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(curves), figsize=(5 * len(curves), 6.5), squeeze=False, layout="constrained")
    for j, (wheel, (rows, test, grid, dp, z)) in enumerate(curves.items()):
        train = rows[~rows.index.isin(test.index)]
        for i, (key, pred, unit, k) in enumerate((("drawbar_pull", dp, "N", 1.0), ("sinkage", z, "mm", 1000.0))):
            ax = axes[i, j]
            ax.plot(train["slip"], k * train[key], "o", mfc="none", color="grey", label="rig, fitted trials")
            ax.plot(test["slip"], k * test[key], "o", color="C3", label="rig, held-out trial")
            ax.plot(grid["slip"], k * pred, "-", color="C0", label="model (fitted soil)")
            ax.set_xlabel("slip")
            ax.set_ylabel(f"{key.replace('_', ' ')} [{unit}]")
            ax.set_title(f"{wheel} wheel", fontsize=10)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
    fig.savefig(path, dpi=110)
    plt.close(fig)
