"""``deepterra proprio …``: terrain classification from proprioception (the BorealTC benchmark)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from . import app
from .common import OPT_JOBS, OPT_JSON, OPT_PRECISION, OPT_SCHEDULER, csv_list, echo_score, print_table

proprio_app = typer.Typer(
    help="Terrain classification from proprioception: IMU, motor current, wheel odometry (BorealTC layout).",
    no_args_is_help=True)
app.add_typer(proprio_app, name="proprio")

DATA_HELP = ("'borealtc' (under $DEEPTERRA_DATA) or a folder in its layout: <TERRAIN>/imu_NN.csv[.gz] + "
             "pro_NN.csv[.gz], the folder name the label")
_opt_window = typer.Option(170, "--window", help="window length in IMU samples (170 = 1.7 s at 100 Hz)")
_opt_stride = typer.Option(10, "--stride", help="samples between window ends (10 = 0.1 s at 100 Hz)")


@proprio_app.command("evaluate")
def proprio_evaluate(
    data: str = typer.Option(..., "--data", help=DATA_HELP),
    out: Path = typer.Option(..., "--out", help="folder for results.json and figures"),
    models: str = typer.Option("svm,mcs_cnn,gbm", "--models",
                               help="comma-separated: svm, mlp, dnn, cnn1d (the paper's), mcs_cnn (BorealTC's "
                                    "spectrogram CNN), gbm, tcn (the project's)"),
    inputs: str = typer.Option("proprio", "--inputs",
                               help="proprio (every channel + derived ones) or signals (the measured channels)"),
    protocol: str = typer.Option("experiment", "--protocol",
                                 help="experiment (ten hold-out runs, whole experiments on one side: leak-free), "
                                      "random (windows at random) or borealtc (the published protocol: 5 s "
                                      "partitions in 5 stratified folds)"),
    runs: int = typer.Option(10, "--runs", help="hold-out runs (experiment and random protocols)"),
    window: int = _opt_window, stride: int = _opt_stride,
    epochs: Optional[int] = typer.Option(None, "--epochs", help="epochs of the nets (default: each net's own)"),
    max_samples: int = typer.Option(0, "--max-samples", help="random subset of windows; 0 = all"),
    seed: int = typer.Option(0, "--seed"),
    precision: str = OPT_PRECISION, jobs: int = OPT_JOBS, scheduler: Optional[str] = OPT_SCHEDULER,
    quiet: bool = typer.Option(False, "--quiet"),
):
    """Compare models under a protocol; writes OUT/results.json and figures."""
    from ..studies.proprio import ProprioStudy

    study = ProprioStudy(protocol, window, stride, max_samples or None).evaluate(
        data, out, models=csv_list(models), inputs=csv_list(inputs), runs=runs, epochs=epochs, seed=seed,
        precision=precision, jobs=jobs, scheduler=scheduler, show_progress=not quiet)
    print_table(study)
    published = ", ".join(f"{k} {100 * v:.2f} %" for k, v in study["dataset"]["published"].items())
    typer.echo(f"published (BorealTC's own protocol): {published}")
    typer.echo(f"wrote {Path(out) / 'results.json'} and figures ({study['wall_seconds']:.0f} s)")


@proprio_app.command("fit")
def proprio_fit(
    data: str = typer.Option(..., "--data", help=DATA_HELP),
    out: Path = typer.Option(..., "--out", help="model folder to write (model.json + weights; no pickle)"),
    model: str = typer.Option("gbm", "--model"),
    input: str = typer.Option("proprio", "--input", help="proprio or signals"),
    window: int = _opt_window, stride: int = _opt_stride,
    epochs: Optional[int] = typer.Option(None, "--epochs"),
    seed: int = typer.Option(0, "--seed"),
    precision: str = OPT_PRECISION,
    quiet: bool = typer.Option(False, "--quiet"),
):
    """Train one model on every window and save it with its channels and terrain classes."""
    from ..studies.proprio import ProprioStudy

    path = ProprioStudy(window=window, stride=stride).fit(data, out, model=model, input=input, epochs=epochs,
                                                          seed=seed, precision=precision,
                                                          show_progress=not quiet)
    typer.echo(f"saved {model} ({input}) to {path}")


@proprio_app.command("score")
def proprio_score(
    model: Path = typer.Option(..., "--model", help="a folder written by 'deepterra proprio fit'"),
    data: str = typer.Option(..., "--data", help=DATA_HELP),
    as_json: bool = OPT_JSON,
):
    """Window accuracy and confusion matrix of a saved model on a labelled folder."""
    from ..studies.proprio import ProprioStudy

    echo_score(ProprioStudy().score(model, data), as_json, "windows")


@proprio_app.command("predict")
def proprio_predict(
    model: Path = typer.Option(..., "--model", help="a folder written by 'deepterra proprio fit'"),
    data: str = typer.Option(..., "--data", help=DATA_HELP),
    out: Path = typer.Option(..., "--out", help="CSV: experiment, time, terrain_true, terrain, p_<class>…"),
):
    """Terrain and class probabilities per window."""
    from ..studies.proprio import ProprioStudy

    typer.echo(f"wrote {ProprioStudy().predict(model, data, out)}")
