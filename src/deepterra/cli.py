"""The ``deepterra`` command line: a thin layer over the Python API in ``deepterra.studies``."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Optional

import typer

from .errors import DeepterraError

app = typer.Typer(
    help="Terrain classification and wheel-slip estimation for ground robots, after Gonzalez & Iagnemma, "
         "'DeepTerramechanics'. Each study has its own command group; every command has --help.",
    no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False)
slip_app = typer.Typer(
    help="Wheel-slip classification (low <= 30 % < moderate <= 60 % < high) from torque/current and IMU logs.",
    no_args_is_help=True)
app.add_typer(slip_app, name="slip")
terrain_app = typer.Typer(
    help="Terrain classification from camera images (grayscale 128 x 128): HOG or raw pixels.", no_args_is_help=True)
app.add_typer(terrain_app, name="terrain")
data_app = typer.Typer(help="Make data sets: the terrain-11 benchmark, the simulated single-wheel testbed.",
                       no_args_is_help=True)
app.add_typer(data_app, name="data")
simulate_app = typer.Typer(help="Simulated data sets.", no_args_is_help=True)
data_app.add_typer(simulate_app, name="simulate")
sim_app = typer.Typer(help="The single-wheel terramechanics simulator: calibrate it against a real rig.",
                      no_args_is_help=True)
app.add_typer(sim_app, name="sim")

DATA_HELP = ("A data set name ('sim': the simulated single-wheel testbed; 'drive' or 'drive-current': the DRIVE "
             "field logs under $DEEPTERRA_DATA), a DRIVE folder, or a CSV/Parquet log file or folder of them")
MAP_HELP = "ROLE=COLUMN pairs for your own logs, e.g. --map time=t --map torque=tau (repeatable)"


def _csv(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def _mapping(config: Optional[Path], pairs: list[str]):
    from .data.tabular import LogMapping

    if config is None and not pairs:
        return None
    base = LogMapping.from_toml(config) if config else LogMapping()
    return base.with_pairs(pairs) if pairs else base


def _settings(thresholds: str, n_w: int, window: int):
    from .studies.slip import SlipSettings

    try:
        values = tuple(float(t) for t in _csv(thresholds))
    except ValueError:
        raise DeepterraError(f"--thresholds {thresholds!r}: expected fractions such as 0.3,0.6") from None
    return SlipSettings(thresholds=values, n_w=n_w, window=window)


_opt_config = typer.Option(None, "--config", help="TOML file mapping log columns to roles (see README)")
_opt_map = typer.Option([], "--map", help=MAP_HELP)
_opt_thr = typer.Option("0.3,0.6", "--thresholds", help="slip class boundaries as fractions")
_opt_nw = typer.Option(10, "--n-w", help="samples in the sliding-variance window N_w (filtered input)")
_opt_win = typer.Option(32, "--window", help="samples W of history in the 'window' and 'proprio' inputs")
_opt_target = typer.Option("class", "--target", help="class (slip classes) or slip (regression of the slip fraction)")
SLIP_MODELS_HELP = "svm, mlp, dnn, cnn1d (the paper's), gbm, tcn (the project's)"
SLIP_INPUTS_HELP = ("filtered (paper's 4 features), raw (4 raw signals), window (last W samples of them), "
                    "proprio (last W samples of every proprioceptive channel and derived ones)")


@slip_app.command("evaluate")
def slip_evaluate(
    data: str = typer.Option(..., "--data", help=DATA_HELP),
    out: Path = typer.Option(..., "--out", help="folder for results.json and figures"),
    models: str = typer.Option("svm,mlp,dnn,cnn1d", "--models", help="comma-separated: " + SLIP_MODELS_HELP),
    inputs: str = typer.Option("filtered,raw", "--inputs", help="comma-separated: " + SLIP_INPUTS_HELP),
    runs: int = typer.Option(10, "--runs", help="independent hold-out runs (test fractions cycle 0.3, 0.4, 0.5)"),
    split: str = typer.Option("grouped", "--split",
                              help="grouped (leak-free, default), random (the paper's), or leave-one-out "
                                   "(each group held out in turn, e.g. with --group terrain)"),
    group: str = typer.Option("run", "--group",
                              help="grouping unit of the grouped split: run, session (headline for field logs) "
                                   "or terrain"),
    target: str = _opt_target,
    seed: int = typer.Option(0, "--seed"),
    epochs: Optional[int] = typer.Option(None, "--epochs", help="epochs for DNN/CNN (default: the paper's 35)"),
    max_samples: int = typer.Option(15000, "--max-samples",
                                    help="random subset of labelled samples (the paper had 15,000); 0 = all"),
    thresholds: str = _opt_thr, n_w: int = _opt_nw, window: int = _opt_win,
    config: Optional[Path] = _opt_config, map: list[str] = _opt_map,
    quiet: bool = typer.Option(False, "--quiet", help="no progress bar"),
):
    """Compare models and inputs under the paper's protocol; writes OUT/results.json and PNG figures."""
    from .studies import slip

    study = slip.evaluate(data, out, models=_csv(models), inputs=_csv(inputs), runs=runs, split=split, group=group,
                          seed=seed, epochs=epochs, max_samples=max_samples or None, target=target,
                          settings=_settings(thresholds, n_w, window), mapping=_mapping(config, map),
                          show_progress=not quiet)
    _print_table(study)
    typer.echo(f"wrote {Path(out) / 'results.json'} and figures ({study['wall_seconds']:.0f} s)")


def _print_table(study: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    ds = study["dataset"]
    regress = study.get("target") == "slip"
    t = Table(title=f"{study['study']} · {ds['name']} · {ds['n_samples']} samples · {study['protocol']['split']} split"
                    + (f" by {study['protocol']['group']}" if study["protocol"].get("group") else ""))
    cols = ["model", "input", "accuracy", "balanced acc.", "macro-F1", "majority baseline"]
    cols += ["MAE", "R²"] if regress else ["ECE"]
    for col in cols + ["train s/run", "test s/run"]:
        t.add_column(col)
    for r in study["results"]:
        row = [r["model"], r["input"], f"{100 * r['accuracy_mean']:.1f} ± {100 * r['accuracy_std']:.1f} %",
               f"{100 * r['balanced_accuracy_mean']:.1f} %", f"{r['macro_f1_mean']:.3f}",
               f"{100 * r['baseline']['accuracy']:.1f} %"]
        row += [f"{r['mae_mean']:.3f}", f"{r['r2_mean']:.2f}"] if regress else [f"{r.get('ece_mean', float('nan')):.3f}"]
        t.add_row(*row, f"{sum(r['train_seconds']) / len(r['train_seconds']):.2f}",
                  f"{sum(r['test_seconds']) / len(r['test_seconds']):.3f}")
    Console(file=sys.stderr).print(t)


@slip_app.command("fit")
def slip_fit(
    data: str = typer.Option(..., "--data", help=DATA_HELP),
    model: str = typer.Option("svm", "--model", help=SLIP_MODELS_HELP),
    input: str = typer.Option("filtered", "--input", help="filtered, raw, window or proprio"),
    out: Path = typer.Option(..., "--out", help="model folder to write (model.json + weights; no pickle)"),
    seed: int = typer.Option(0, "--seed"),
    epochs: Optional[int] = typer.Option(None, "--epochs"),
    max_samples: int = typer.Option(0, "--max-samples", help="random subset of labelled samples; 0 = all"),
    target: str = _opt_target,
    thresholds: str = _opt_thr, n_w: int = _opt_nw, window: int = _opt_win,
    config: Optional[Path] = _opt_config, map: list[str] = _opt_map,
    quiet: bool = typer.Option(False, "--quiet"),
):
    """Train one model on all labelled samples and save it with its preprocessing and class thresholds."""
    from .studies import slip

    path = slip.fit(data, out, model=model, input=input, seed=seed, epochs=epochs, max_samples=max_samples or None,
                    target=target, settings=_settings(thresholds, n_w, window), mapping=_mapping(config, map),
                    show_progress=not quiet)
    typer.echo(f"saved {model} ({input}) to {path}")


@slip_app.command("score")
def slip_score(
    model: Path = typer.Option(..., "--model", help="a folder written by 'deepterra slip fit'"),
    data: str = typer.Option(..., "--data", help=DATA_HELP),
    as_json: bool = typer.Option(False, "--json", help="print {accuracy, confusion, classes, n} as JSON"),
    config: Optional[Path] = _opt_config, map: list[str] = _opt_map,
):
    """Accuracy and confusion matrix of a saved model on labelled data."""
    from .studies import slip

    res = slip.score(model, data, _mapping(config, map))
    if as_json:
        typer.echo(json.dumps(res))
    else:
        typer.echo(f"accuracy {100 * res['accuracy']:.1f} % on {res['n']} samples; classes {', '.join(res['classes'])}")
        for name, row in zip(res["classes"], res["confusion"]):
            typer.echo(f"  {name:>10}: {row}")


@slip_app.command("predict")
def slip_predict(
    model: Path = typer.Option(..., "--model", help="a folder written by 'deepterra slip fit'"),
    data: str = typer.Option(..., "--data", help=DATA_HELP + " (slip ground truth optional)"),
    out: Path = typer.Option(..., "--out", help="CSV file: run, time, slip_true, class_true, class, p_<class>…"),
    config: Optional[Path] = _opt_config, map: list[str] = _opt_map,
):
    """Per-sample slip class and class probabilities."""
    from .studies import slip

    path = slip.predict(model, data, out, _mapping(config, map))
    typer.echo(f"wrote {path}")


IMAGES_HELP = "a folder with one sub-folder of images per class (e.g. built by 'deepterra data build terrain11')"


@terrain_app.command("evaluate")
def terrain_evaluate(
    data: Path = typer.Option(..., "--data", help=IMAGES_HELP),
    out: Path = typer.Option(..., "--out", help="folder for results.json and figures"),
    models: str = typer.Option("svm,mlp30,mlp15x15,dnn,cnn1,cnn2", "--models",
                               help="comma-separated: svm, mlp30, mlp15x15, dnn, cnn1, cnn2"),
    inputs: str = typer.Option("hog,raw", "--inputs", help="comma-separated: hog, raw"),
    runs: int = typer.Option(10, "--runs"),
    epochs: Optional[int] = typer.Option(None, "--epochs", help="epochs for DNN/CNNs (default: the paper's 35)"),
    split: str = typer.Option("grouped", "--split", help="grouped (by source image, default) or random (the paper's)"),
    raw_size: Optional[int] = typer.Option(None, "--raw-size",
                                           help="downsample raw pixels to N x N (a CPU reduction; default 128)"),
    batch_size: Optional[int] = typer.Option(None, "--batch-size", help="batch of DNN/CNNs (default: the paper's 100)"),
    all_pairs: bool = typer.Option(False, "--all-pairs",
                                   help="every model on every input (default: the paper's pairs only)"),
    color: str = typer.Option("gray", "--color", help="gray (the paper's) or rgb"),
    skip_bad: bool = typer.Option(False, "--skip-bad", help="skip unreadable or tiny images, reporting the count"),
    seed: int = typer.Option(0, "--seed"),
    quiet: bool = typer.Option(False, "--quiet"),
):
    """Compare models on HOG vs raw pixels under the paper's protocol; writes OUT/results.json and figures."""
    from .studies import terrain

    study = terrain.evaluate(data, out, models=_csv(models), inputs=_csv(inputs), runs=runs, split=split, seed=seed,
                             epochs=epochs, raw_size=raw_size, paper_pairs=not all_pairs, color=color,
                             skip_bad=skip_bad, show_progress=not quiet, batch_size=batch_size)
    _print_table(study)
    typer.echo(f"wrote {Path(out) / 'results.json'} and figures ({study['wall_seconds']:.0f} s)")


@terrain_app.command("fit")
def terrain_fit(
    data: Path = typer.Option(..., "--data", help=IMAGES_HELP),
    model: str = typer.Option("svm", "--model", help="svm, mlp30, mlp15x15, dnn, cnn1 or cnn2"),
    input: str = typer.Option("hog", "--input", help="hog or raw"),
    out: Path = typer.Option(..., "--out", help="model folder to write"),
    epochs: Optional[int] = typer.Option(None, "--epochs"),
    raw_size: Optional[int] = typer.Option(None, "--raw-size"),
    color: str = typer.Option("gray", "--color"),
    skip_bad: bool = typer.Option(False, "--skip-bad"),
    seed: int = typer.Option(0, "--seed"),
    quiet: bool = typer.Option(False, "--quiet"),
):
    """Train one model on every image of the folder and save it (no pickle)."""
    from .studies import terrain

    path = terrain.fit(data, out, model=model, input=input, seed=seed, epochs=epochs, raw_size=raw_size, color=color,
                       skip_bad=skip_bad, show_progress=not quiet)
    typer.echo(f"saved {model} ({input}) to {path}")


@terrain_app.command("score")
def terrain_score(
    model: Path = typer.Option(..., "--model", help="a folder written by 'deepterra terrain fit'"),
    data: Path = typer.Option(..., "--data", help=IMAGES_HELP),
    as_json: bool = typer.Option(False, "--json", help="print {accuracy, confusion, classes, n} as JSON"),
    skip_bad: bool = typer.Option(False, "--skip-bad"),
):
    """Accuracy and confusion matrix of a saved model on a labelled folder."""
    from .studies import terrain

    res = terrain.score(model, data, skip_bad)
    if as_json:
        typer.echo(json.dumps(res))
    else:
        typer.echo(f"accuracy {100 * res['accuracy']:.1f} % on {res['n']} images")


@terrain_app.command("predict")
def terrain_predict(
    paths: list[Path] = typer.Argument(..., help="image files or folders"),
    model: Path = typer.Option(..., "--model", help="a folder written by 'deepterra terrain fit'"),
    as_json: bool = typer.Option(False, "--json", help="print a JSON list of {path, class, probability, probabilities}"),
):
    """Terrain class and its probability for each image."""
    from .studies import terrain

    rows = terrain.predict(model, paths)
    if as_json:
        typer.echo(json.dumps(rows, indent=1))
    else:
        for r in rows:
            typer.echo(f"{r['path']}\t{r['class']}\t{r['probability']:.3f}")


build_app = typer.Typer(help="Build benchmark data sets from public sources.", no_args_is_help=True)
data_app.add_typer(build_app, name="build")


@build_app.command("terrain11")
def build_terrain11(
    ai4mars: Path = typer.Option(..., "--ai4mars", help="AI4Mars folder (manifest.csv, images/, masks/)"),
    pavements: Path = typer.Option(..., "--pavements", help="deep-pavements folder (one folder per class)"),
    out: Path = typer.Option(..., "--out", help="output folder: <class>/*.png, manifest.csv, contact_sheet.png"),
    per_class: str = typer.Option("100", "--per-class", help="images per class, or 'all'"),
    seed: int = typer.Option(0, "--seed"),
    skip_bad: bool = typer.Option(False, "--skip-bad", help="skip unreadable, truncated or tiny images"),
    quiet: bool = typer.Option(False, "--quiet"),
):
    """The paper-scale eleven-class benchmark: 3 Mars classes from AI4Mars, 8 Earth classes from deep-pavements."""
    from .data.terrain11 import CLASSES, build_terrain11 as build
    from .progress import progress_bar

    if per_class != "all" and not per_class.isdigit():
        raise DeepterraError(f"--per-class {per_class!r}: expected a positive number or 'all'")
    n = None if per_class == "all" else int(per_class)
    with progress_bar(not quiet) as bar:
        task = bar.add_task("building terrain11", total=(n or 0) * len(CLASSES) or None)
        info = build(ai4mars, pavements, out, per_class=n, seed=seed, skip_bad=skip_bad,
                     on_image=lambda: bar.advance(task))
    typer.echo(f"wrote {info['n_images']} images to {out} ({info['skipped_bad']} bad skipped): "
               + ", ".join(f"{k} {v}" for k, v in info["class_counts"].items()))


@simulate_app.command("single-wheel")
def simulate_single_wheel(
    out: Path = typer.Option(..., "--out", help="folder for run_XX.csv and metadata.json"),
    runs: int = typer.Option(10, "--runs"),
    seconds: float = typer.Option(130.0, "--seconds", help="length of each run"),
    soil: str = typer.Option("mars-drift", "--soil", help="soil preset: dry-sand, mars-drift, mars-crusty, cmu-rig"),
    wheel: str = typer.Option("msl", "--wheel", help="wheel preset: msl, k10-mini, k10-mini-grouser"),
    load: float = typer.Option(550.0, "--load", help="vertical wheel load [N]"),
    skid: bool = typer.Option(False, "--skid", help="also sweep skid (negative slip, wheel slower than carriage)"),
    seed: int = typer.Option(0, "--seed"),
    config: Optional[Path] = typer.Option(None, "--config", help="TOML with [soil], [wheel], [testbed] overrides"),
    quiet: bool = typer.Option(False, "--quiet"),
):
    """Simulate single-wheel testbed runs (torque, IMU, encoders at 100 Hz) with ground-truth slip."""
    from .progress import progress_bar
    from .sim.presets import configured, read_config
    from .sim.testbed import Testbed, simulate

    cfg = read_config(config)
    soil_m, wheel_m = configured(soil, wheel, cfg)
    try:
        tb = Testbed(**{"seconds": seconds, "load": load, "skid": skid, **cfg.get("testbed", {})})
    except TypeError as exc:
        raise DeepterraError(f"{config}: [testbed] {exc}") from None
    with progress_bar(not quiet) as bar:
        task = bar.add_task(f"simulating {soil_m.name} / {wheel_m.name}", total=runs)
        simulate(out, soil_m, wheel_m, tb, runs=runs, seed=seed, on_run=lambda i: bar.advance(task))
    typer.echo(f"wrote {runs} runs to {out}")


@sim_app.command("calibrate")
def sim_calibrate(
    data: Path = typer.Option(..., "--data", help="the CMU single-wheel rig folder (raw-data-processing/*.mat)"),
    out: Path = typer.Option(..., "--out", help="folder for calibration.json and calibration.png"),
    test_repetition: int = typer.Option(2, "--test-repetition",
                                        help="which repeat of each condition is held out (0-based; default the third)"),
):
    """Fit the soil to part of a real rig's trials; report RMSE and R² on the trials left out."""
    from .sim.calibrate import calibrate

    rep = calibrate(data, out, test_repetition=test_repetition)
    for wheel, r in rep["wheels"].items():
        t = r["test"]
        typer.echo(f"{wheel}: held-out drawbar pull RMSE {t['drawbar_pull']['rmse']:.2f} N, R² {t['drawbar_pull']['r2']:.2f}; "
                   f"sinkage RMSE {1000 * t['sinkage']['rmse']:.1f} mm, R² {t['sinkage']['r2']:.2f} (n = {r['n_test']})")
    typer.echo(f"wrote {out / 'calibration.json'} and {out / 'calibration.png'}")


@app.command("reproduce")
def reproduce_cmd(
    profile: str = typer.Option("quick", "--profile",
                                help="quick (every model and input, reduced, minutes on CPU) or paper (exact, a GPU job)"),
    data: Optional[Path] = typer.Option(None, "--data", help="folder with the public data sets (drive/, ai4mars/, "
                                        "deep-pavements/); default: the simulated testbed and scikit-image textures"),
    out: Path = typer.Option(Path("out/reproduce"), "--out", help="report folder; rerun with the same one to resume"),
    device: str = typer.Option("cpu", "--device", help="cpu or cuda"),
    quiet: bool = typer.Option(False, "--quiet"),
):
    """The whole paper: both studies, both splits, one report (report.html, report.md, results.json)."""
    from .studies.reproduce import reproduce

    doc = reproduce(profile=profile, data=data, out=out, device=device, show_progress=not quiet,
                    warn=lambda m: typer.echo(m, err=True))
    typer.echo(f"wrote {out / 'report.html'}, {out / 'report.md'} and {out / 'results.json'} "
               f"({doc['wall_seconds']:.0f} s)")


def main() -> None:
    """Entry point: bad input becomes one line on stderr and exit code 2."""
    try:
        app()
    except DeepterraError as exc:
        typer.echo(f"deepterra: error: {exc}", err=True)
        sys.exit(2)


if __name__ == "__main__":
    main()
