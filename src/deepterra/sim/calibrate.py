"""Fit the wheel-soil model to a real single-wheel rig and test it on trial conditions it never saw.

Every trial of the CMU rig (both wheels, slip angles 0-90 deg, braked and driven slip) gives
(slip, slip angle, measured load) -> predicted drawbar pull, lateral force and sinkage. Fitted per wheel:
k_phi, n and its driving, skid and slip-angle sinkage coefficients n1, n2, n3, c, phi, K, the maximum-stress-angle
coefficients a0, a1 (driving) and a2 (skid), the rear contact angle (rebound), the fade of the contact's fore-aft
asymmetry under a slip angle and the bulldozed soil's unit weight rho (k_c is held at 0: one wheel width cannot
separate k_c / b from k_phi). Residuals are scaled by each quantity's spread
and minimised by trust-region least squares from a few starts.

Held out by condition: the (slip, slip angle) cells are dealt into folds; each fold's trials are predicted
by a soil fitted on the other folds only, so every reported error is on a condition never seen in fitting.
Errors are reported as R², RMSE and in the rig authors' normalised form (force error / measured load,
sinkage error / wheel radius, in %; robomechanics/3d-terramechanics, ``generate_paper_plots.m``).

Compared, on the same folds: the 3-D model (slip angle, lateral shear, side-wall bulldozing), the same
equations run longitudinally (slip angle ignored, no lateral force: the model before), and the rig
authors' hand-tuned soil (``set_soil_params.m``) in these equations, not fitted.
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
from .presets import RIG_AUTHORS_SOILS, SOILS, WHEELS
from .terramechanics import Soil, replace, solve_sinkage

FITTED = ("k_phi", "n", "n1", "n2", "n3", "c", "phi_deg", "K", "a0", "a1", "a2", "rebound", "rho", "fade")
BOUNDS = {
    "k_phi": (1e4, 1e10),
    "n": (0.3, 2.5),
    "n1": (-0.5, 1.5),
    "n2": (-0.5, 2.5),
    "n3": (-0.5, 2.5),
    "c": (0.0, 5e3),
    "phi_deg": (15.0, 50.0),
    "K": (1e-4, 0.5),
    "a0": (0.05, 0.9),
    "a1": (-0.9, 0.9),
    "a2": (-0.9, 0.9),
    "rebound": (0.0, 0.6),
    "rho": (1e3, 1e5),
    "fade": (0.02, 5.0),
}
LOG = {"k_phi", "K", "rho"}  # fitted on a log scale
STARTS = (  # from dry sand; the second sinks a braked wheel and keeps the contact's asymmetry under a slip angle
    {"rebound": 0.3},
    {"k_phi": 5e6, "n": 1.4, "n2": 0.6, "a0": 0.2, "a2": 0.4, "rebound": 0.5, "fade": 0.3},
)
WHEEL_OF = {"smooth": "k10-mini", "grouser": "k10-mini-grouser"}
TARGETS = ("drawbar_pull", "lateral_force", "sinkage")  # N, N, m
MODELS = ("3-D", "longitudinal", "rig authors' soil")


def _pack(soil: Soil) -> np.ndarray:
    vals = {**{k: getattr(soil, k) for k in FITTED}, "n2": soil.skid_n1}
    return np.array([np.log(vals[k]) if k in LOG else vals[k] for k in FITTED])


def _unpack(x: np.ndarray, base: Soil) -> Soil:
    vals = {k: float(np.exp(v) if k in LOG else v) for k, v in zip(FITTED, x)}
    return replace(base, k_c=0.0, **vals)


def predict(soil: Soil, wheel, trials: pd.DataFrame, slip_angle: bool = True) -> dict[str, np.ndarray]:
    """Drawbar pull, lateral force and sinkage of each trial; ``slip_angle=False`` runs every trial straight."""
    beta = np.radians(trials["slip_angle"].to_numpy()) if slip_angle else 0.0
    st = solve_sinkage(trials["load"].to_numpy(), trials["slip"].to_numpy(), soil, wheel, beta, bury=True)
    return {"drawbar_pull": st.drawbar_pull, "lateral_force": st.lateral_force, "sinkage": st.sinkage}


def metrics(measured: np.ndarray, predicted: np.ndarray, norm: np.ndarray) -> dict:
    """R², RMSE and the rig authors' normalised error (mean and std of error / norm, in %)."""
    err = predicted - measured
    ss_tot = ((measured - measured.mean()) ** 2).sum()
    rel = 100 * err / norm
    return {
        "r2": float(1 - (err**2).sum() / ss_tot) if ss_tot > 0 else float("nan"),
        "rmse": float(np.sqrt((err**2).mean())),
        "norm_mean": float(rel.mean()),
        "norm_std": float(rel.std(ddof=1)) if len(rel) > 1 else float("nan"),
        "norm_abs": float(np.abs(rel).mean()),
        "n": int(len(measured)),
    }


def fit(trials: pd.DataFrame, wheel, base: Soil, slip_angle: bool = True, max_nfev: int = 120) -> Soil:
    """The soil that best predicts these trials (the lateral force only where the model has one)."""
    targets = list(TARGETS) if slip_angle else ["drawbar_pull", "sinkage"]
    scale = {k: max(float(trials[k].std()), 1e-3 if k == "sinkage" else 0.5) for k in targets}
    measured = np.concatenate([trials[k].to_numpy() / scale[k] for k in targets])

    def residuals(x):
        p = predict(_unpack(x, base), wheel, trials, slip_angle)
        return np.concatenate([p[k] / scale[k] for k in targets]) - measured

    lo = np.array([np.log(BOUNDS[k][0]) if k in LOG else BOUNDS[k][0] for k in FITTED])
    hi = np.array([np.log(BOUNDS[k][1]) if k in LOG else BOUNDS[k][1] for k in FITTED])
    best = None
    for start in STARTS:  # a few starts: the slip-sinkage valley is narrow
        x0 = np.clip(_pack(replace(base, **start)), lo + 1e-6, hi - 1e-6)
        trial = least_squares(residuals, x0, bounds=(lo, hi), x_scale="jac", max_nfev=max_nfev)
        if best is None or trial.cost < best.cost:
            best = trial
    return _unpack(best.x, base)


def condition_folds(trials: pd.DataFrame, folds: int, seed: int) -> np.ndarray:
    """Fold of each trial: whole (slip, slip angle) conditions dealt at random into ``folds`` folds."""
    cells = sorted(set(zip(trials["vry"], trials["slip_angle"])))
    if folds < 2 or folds > len(cells):
        raise DeepterraError(f"folds {folds}: expected 2 to {len(cells)} (the trial conditions)", parameter="folds")
    order = np.random.default_rng(seed).permutation(len(cells))
    fold_of = {cells[i]: k % folds for k, i in enumerate(order)}
    return np.array([fold_of[c] for c in zip(trials["vry"], trials["slip_angle"])])


def _fit_task(rows: pd.DataFrame, train: np.ndarray, wheel_name: str, slip_angle: bool, max_nfev: int, base: Soil):
    return fit(rows[train], WHEELS[WHEEL_OF[wheel_name]], base, slip_angle, max_nfev)


def calibrate(
    data: Path,
    out: Path,
    folds: int = 5,
    seed: int = 0,
    max_nfev: int = 120,
    jobs: int = 1,
    start: str = "dry-sand",
    on_step=None,
) -> dict:
    """Per wheel: out-of-fold predictions of every trial by the three models, their errors, the soil fitted
    on all trials, and the figures. The fits run in ``jobs`` processes (the same results as one);
    ``on_step()`` is called as each finishes (for a progress bar)."""
    from joblib import Parallel, delayed

    trials = load_cmu_trials(data)
    if trials.empty:
        raise DeepterraError(f"{data}: no trials")
    base = replace(SOILS[start], name="cmu-fitted", source=f"fitted to {data} by deepterra sim calibrate")
    wheels = {name: rows.reset_index(drop=True) for name, rows in trials.groupby("wheel")}
    fold = {name: condition_folds(rows, folds, seed) for name, rows in wheels.items()}
    # Every fit at once: per wheel and fold the 3-D and the longitudinal model, and the 3-D on all trials.
    tasks = [(name, k, model) for name in wheels for k in range(folds) for model in ("3-D", "longitudinal")]
    tasks += [(name, None, "3-D") for name in wheels]
    work = (
        delayed(_fit_task)(
            wheels[name],
            fold[name] != k if k is not None else np.ones(len(wheels[name]), bool),
            name,
            model == "3-D",
            max_nfev,
            base,
        )
        for name, k, model in tasks
    )
    soils = {}
    for task, soil in zip(tasks, Parallel(n_jobs=jobs, return_as="generator")(work)):
        soils[task] = soil
        if on_step:
            on_step()
    report = {"data": str(data), "folds": folds, "seed": seed, "held_out": "by (slip, slip angle) condition"}
    report["wheels"], figures, predictions = {}, {}, []
    for name, rows in wheels.items():
        wheel = WHEELS[WHEEL_OF[name]]
        oof = {m: {k: np.zeros(len(rows)) for k in TARGETS} for m in MODELS}
        for k in range(folds):
            test = fold[name] == k
            for model in ("3-D", "longitudinal"):
                for key, pred in predict(soils[name, k, model], wheel, rows[test], model == "3-D").items():
                    oof[model][key][test] = pred
        oof["rig authors' soil"] = predict(RIG_AUTHORS_SOILS[name], wheel, rows)
        norm = {k: rows["load"].to_numpy() if k != "sinkage" else np.full(len(rows), wheel.radius) for k in TARGETS}

        def errors(model, idx):
            return {k: metrics(rows[k].to_numpy()[idx], oof[model][k][idx], norm[k][idx]) for k in TARGETS}

        angles = sorted(rows["slip_angle"].unique())
        report["wheels"][name] = {
            "wheel": asdict(wheel),
            "soil": asdict(soils[name, None, "3-D"]),
            "n_trials": int(len(rows)),
            "n_conditions": int(rows.groupby(["vry", "slip_angle"]).ngroups),
            "held_out": {m: errors(m, np.ones(len(rows), bool)) for m in MODELS},
            "held_out_by_slip_angle": {
                m: {f"{b:g}": errors(m, (rows["slip_angle"] == b).to_numpy()) for b in angles} for m in MODELS
            },
        }
        figures[name] = (rows, oof["3-D"], soils[name, None, "3-D"], wheel)
        table = rows[["wheel", "slip_angle", "vry", "repetition", "slip", "load", *TARGETS]].assign(fold=fold[name])
        for model in MODELS:
            table = table.assign(**{f"{k} ({model})": oof[model][k] for k in TARGETS})
        predictions.append(table)
    with staged_dir(Path(out)) as stage:
        write_json_atomic(stage / "calibration.json", report)
        (stage / "holdout.md").write_text(holdout_table(report))
        pd.concat(predictions).to_csv(stage / "holdout_predictions.csv", index=False, float_format="%.6g")
        for name, args in figures.items():
            _figure(*args, stage / f"calibration_{name}.png", name)
    return report


def holdout_table(report: dict) -> str:
    """Markdown: per wheel and model, held-out R² and normalised error (mean ± std, %) of each quantity."""
    lines = [
        f"Held out by (slip, slip angle) condition, {report['folds']} folds; normalised error = model - rig, "
        "in % of the measured load (forces) or of the wheel radius (sinkage), mean ± std over trials.",
        "",
        "| wheel | model | Fx R² | Fy R² | sinkage R² | Fx error % | Fy error % | sinkage error % |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for wheel, r in report["wheels"].items():
        for model, m in r["held_out"].items():
            r2 = " | ".join(f"{m[k]['r2']:.2f}" for k in TARGETS)
            norm = " | ".join(f"{m[k]['norm_mean']:+.1f} ± {m[k]['norm_std']:.1f}" for k in TARGETS)
            lines.append(f"| {wheel} | {model} | {r2} | {norm} |")
    return "\n".join(lines) + "\n"


def _figure(rows: pd.DataFrame, oof: dict, soil: Soil, wheel, path: Path, wheel_name: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    angles = sorted(rows["slip_angle"].unique())
    fig, axes = plt.subplots(
        3, len(angles), figsize=(2.3 * len(angles) + 1, 7.5), sharex=True, sharey="row", layout="constrained"
    )
    axes = np.atleast_2d(axes).reshape(3, len(angles))
    rows_spec = (
        ("drawbar_pull", "drawbar pull Fx [N]", 1.0),
        ("lateral_force", "lateral force Fy [N]", 1.0),
        ("sinkage", "sinkage [mm]", 1000.0),
    )
    slips = np.linspace(-1.0, 0.9, 60)
    for j, beta in enumerate(angles):
        sel = rows["slip_angle"] == beta
        grid = pd.DataFrame({"slip": slips, "slip_angle": beta, "load": rows.loc[sel, "load"].mean()})
        curve = predict(soil, wheel, grid)
        for i, (key, label, k) in enumerate(rows_spec):
            ax = axes[i, j]
            ax.plot(
                rows.loc[sel, "slip"], k * rows.loc[sel, key], "o", mfc="none", color="grey", ms=4, label="rig trials"
            )
            ax.plot(rows.loc[sel, "slip"], k * oof[key][sel], "x", color="C3", ms=4, label="model, condition held out")
            ax.plot(slips, k * curve[key], "-", color="C0", label="model fitted on all trials")
            ax.grid(alpha=0.3)
            if i == 0:
                ax.set_title(f"slip angle {beta:.0f}°", fontsize=9)
            if j == 0:
                ax.set_ylabel(label)
            if i == 2:
                ax.set_xlabel("slip (skid < 0)")
    axes[0, 0].legend(fontsize=7, loc="best")
    fig.suptitle(f"CMU single-wheel rig, {wheel_name} wheel: measured and modelled (3-D model)", fontsize=11)
    fig.savefig(path, dpi=100)
    plt.close(fig)
