"""``deepterra data …`` and ``deepterra sim …``: build benchmark sets, simulate and calibrate the testbed."""

from __future__ import annotations

from pathlib import Path

import typer

from ..errors import DeepterraError
from . import QUIET, app

data_app = typer.Typer(
    help="Make data sets: the terrain-11 benchmark, the simulated single-wheel testbed.", no_args_is_help=True
)
app.add_typer(data_app, name="data")
simulate_app = typer.Typer(help="Simulated data sets.", no_args_is_help=True)
data_app.add_typer(simulate_app, name="simulate")
sim_app = typer.Typer(
    help="The single-wheel terramechanics simulator: calibrate it against a real rig.", no_args_is_help=True
)
app.add_typer(sim_app, name="sim")

build_app = typer.Typer(help="Build benchmark data sets from public sources.", no_args_is_help=True)
data_app.add_typer(build_app, name="build")


@build_app.command("terrain11")
def build_terrain11(
    ai4mars: Path = typer.Option(..., "--ai4mars", help="AI4Mars folder (manifest.csv, images/, masks/)"),
    pavements: Path = typer.Option(..., "--pavements", help="deep-pavements folder (one folder per class)"),
    out: Path = typer.Option(..., "--out", help="output folder: <class>/*.png, manifest.csv, contact_sheet.png"),
    per_class: str = typer.Option("100", "--per-class", help="images per class, or 'all'"),
    seed: int = typer.Option(0, "--seed", help="random seed of the draw of images"),
    color: str = typer.Option(
        "gray", "--color", help="gray (the paper's) or rgb (Earth photos keep colour; NAVCAM frames stay grey)"
    ),
    skip_bad: bool = typer.Option(False, "--skip-bad", help="skip unreadable, truncated or tiny images"),
    quiet: bool = QUIET,
):
    """The paper-scale eleven-class benchmark: 3 Mars classes from AI4Mars, 8 Earth classes from deep-pavements."""
    from ..data.terrain11 import CLASSES
    from ..data.terrain11 import build_terrain11 as build
    from ..progress import progress_bar

    if per_class != "all" and not per_class.isdigit():
        raise DeepterraError(f"--per-class {per_class!r}: expected a positive number or 'all'")
    n = None if per_class == "all" else int(per_class)
    with progress_bar(not quiet) as bar:
        task = bar.add_task("building terrain11", total=(n or 0) * len(CLASSES) or None)
        info = build(
            ai4mars,
            pavements,
            out,
            per_class=n,
            seed=seed,
            skip_bad=skip_bad,
            on_image=lambda: bar.advance(task),
            color=color,
        )
    typer.echo(
        f"wrote {info['n_images']} images to {out} ({info['skipped_bad']} bad skipped): "
        + ", ".join(f"{k} {v}" for k, v in info["class_counts"].items())
    )


@simulate_app.command("single-wheel")
def simulate_single_wheel(
    out: Path = typer.Option(..., "--out", help="folder for run_XX.csv and metadata.json"),
    runs: int = typer.Option(10, "--runs", help="runs to simulate, one file each"),
    seconds: float = typer.Option(130.0, "--seconds", help="length of each run"),
    soil: str = typer.Option("mars-drift", "--soil", help="soil preset: dry-sand, mars-drift, mars-crusty, cmu-rig"),
    wheel: str = typer.Option("msl", "--wheel", help="wheel preset: msl, k10-mini, k10-mini-grouser"),
    load: float = typer.Option(550.0, "--load", help="vertical wheel load, N"),
    skid: bool = typer.Option(
        False, "--skid", help="also sweep skid (negative slip, down to -0.5: a braked wheel slower than the carriage)"
    ),
    slip_angle: str = typer.Option(
        "0", "--slip-angle", help="steering angle(s) against the travel, deg; a list (0,15,30) steers run i at the i-th"
    ),
    seed: int = typer.Option(0, "--seed", help="random seed of the commands and the sensor noise"),
    config: Path | None = typer.Option(None, "--config", help="TOML of overrides: its soil, wheel and testbed tables"),
    quiet: bool = QUIET,
):
    """Simulate single-wheel testbed runs (torque, IMU, encoders at 100 Hz) with ground-truth slip."""
    from ..progress import progress_bar
    from ..sim.presets import configured, read_config
    from ..sim.testbed import Testbed, simulate

    cfg = read_config(config)
    soil_m, wheel_m = configured(soil, wheel, cfg)
    try:
        angles = tuple(float(a) for a in slip_angle.split(","))
    except ValueError:
        raise DeepterraError(
            f"--slip-angle {slip_angle!r}: expected degrees, or a comma-separated list of them", parameter="slip_angle"
        ) from None
    try:
        tb = Testbed(
            **{"seconds": seconds, "load": load, "skid": skid, "slip_angles": angles, **cfg.get("testbed", {})}
        )
    except TypeError as exc:
        raise DeepterraError(f"{config}: [testbed] {exc}") from None
    with progress_bar(not quiet) as bar:
        task = bar.add_task(f"simulating {soil_m.name} / {wheel_m.name}", total=runs)
        simulate(out, soil_m, wheel_m, tb, runs=runs, seed=seed, on_run=lambda i: bar.advance(task))
    typer.echo(f"wrote {runs} runs to {out}")


@sim_app.command("calibrate")
def sim_calibrate(
    data: Path = typer.Option(..., "--data", help="the CMU single-wheel rig folder (raw-data-processing/*.mat)"),
    out: Path = typer.Option(..., "--out", help="folder for calibration.json, holdout.md and the figures"),
    folds: int = typer.Option(5, "--folds", help="folds of whole (slip, slip angle) conditions held out in turn"),
    seed: int = typer.Option(0, "--seed", help="random seed of the conditions' deal into folds"),
    jobs: int = typer.Option(1, "--jobs", help="fit in N local processes (the same results as one)"),
    quiet: bool = QUIET,
):
    """Fit the soil to a real rig's trials; report R², RMSE and normalised errors on conditions held out."""
    from ..progress import progress_bar
    from ..sim.calibrate import MODELS, calibrate

    with progress_bar(not quiet) as bar:
        task = bar.add_task("fitting the soil, conditions held out", total=2 * (2 * folds + 1))
        rep = calibrate(data, out, folds=folds, seed=seed, jobs=jobs, on_step=lambda: bar.advance(task))
    for wheel, r in rep["wheels"].items():
        for model in MODELS:
            h = r["held_out"][model]
            typer.echo(
                f"{wheel}, {model}: held-out R² drawbar pull {h['drawbar_pull']['r2']:.2f}, lateral force "
                f"{h['lateral_force']['r2']:.2f}, sinkage {h['sinkage']['r2']:.2f} (n = {r['n_trials']})"
            )
    typer.echo(
        f"wrote {out / 'calibration.json'}, {out / 'holdout.md'}, {out / 'holdout_predictions.csv'} and the "
        "figures calibration_<wheel>.png"
    )


@data_app.command("fetch")
def fetch_cmd(
    names: list[str] = typer.Argument(
        ..., help="data sets: drive, borealtc, ai4mars, deep-pavements, cmu-single-wheel, or all"
    ),
    out: Path = typer.Option(
        ...,
        "--out",
        help="data root: each set into OUT/<set>, the upstream files kept in "
        "OUT/.upstream (a rerun fetches only what is missing or corrupt)",
    ),
    mirror: str | None = typer.Option(
        None,
        "--mirror",
        help="base URL of a mirror in the raw-file layout "
        "(OWNER/REPO/COMMIT/PATH); default $DEEPTERRA_MIRROR, else GitHub's raw files",
    ),
    workers: int = typer.Option(8, "--workers", help="parallel downloads"),
    subset: str = typer.Option(
        "all",
        "--subset",
        help="all (every file upstream) or team (the fixed draws of "
        "../shared/data: 3,600 AI4Mars images, 150 per deep-pavements class, 24 CMU trials, "
        "3 in 4 BorealTC experiments; DRIVE whole)",
    ),
    quiet: bool = QUIET,
):
    """The public data sets from their upstream repositories, each file pinned to a commit and a SHA-256, written
    in the layout the loaders read (--data OUT/drive, reproduce --data OUT)."""
    from ..data.fetch import fetch
    from ..progress import progress_bar

    with progress_bar(not quiet, transfer=True) as bar:
        summary = fetch(names, out, mirror=mirror, workers=workers, bar=bar, subset=subset)
    for row in summary:
        typer.echo(
            f"{row['folder']}: {row['files']:,} files, {row['bytes'] / 2**20:.1f} MiB "
            f"({row['downloaded']:,} of {row['upstream_files']:,} upstream files downloaded); "
            f"licence: {row['licence']}"
        )


@data_app.command("check")
def check_cmd(
    root: Path = typer.Argument(..., help="a data root written by deepterra data fetch"),
    names: list[str] | None = typer.Argument(None, help="the sets to check (default: every set fetched there)"),
):
    """Verify a fetched data root: upstream files against the registry, converted files against what fetch wrote."""
    from ..data.fetch import check

    problems = check(root, names or None)
    for line in problems:
        typer.echo(line, err=True)
    if problems:
        raise DeepterraError(f"{root}: {len(problems)} problem(s) found (listed above)")
    typer.echo(f"{root}: every file intact")
