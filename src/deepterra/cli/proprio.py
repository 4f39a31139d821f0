"""``deepterra proprio …``: terrain classification from proprioception (any robot's terrain logs; BorealTC)."""

from __future__ import annotations

from pathlib import Path

import typer

from . import app
from .common import (
    OPT_CALIBRATION,
    OPT_CONFIG,
    OPT_JOBS,
    OPT_JSON,
    OPT_MAP,
    OPT_MIN_CONFIDENCE,
    OPT_PRECISION,
    OPT_SCHEDULER,
    calibration_option,
    csv_list,
    echo_score,
    log_mapping,
    print_table,
)

proprio_app = typer.Typer(
    help="Terrain classification from proprioception: IMU, motor current, wheel odometry, from any robot's logs.",
    no_args_is_help=True,
)
app.add_typer(proprio_app, name="proprio")

DATA_HELP = (
    "'borealtc' (under $DEEPTERRA_DATA), a folder per terrain (<terrain>/<run>.csv|.parquet|.mcap, the "
    "folder name the label), logs with a label column ([log] terrain = ...), or BorealTC's layout "
    "(<TERRAIN>/imu_NN.csv + pro_NN.csv)"
)
_opt_window = typer.Option("170", "--window", help="window length: samples (170) or seconds (1.7s)")
_opt_stride = typer.Option("10", "--stride", help="between window ends: samples (10) or seconds (0.1s)")
_opt_smooth = typer.Option(
    None,
    "--smooth",
    help="also the answer smoothed along each drive: the mean of its window probabilities "
    "since at most this long ago (5s), reported as its own row",
)


@proprio_app.command("evaluate")
def proprio_evaluate(
    data: str = typer.Option(..., "--data", help=DATA_HELP),
    out: Path = typer.Option(..., "--out", help="folder for results.json and figures"),
    models: str = typer.Option(
        "svm,mcs_cnn,gbm",
        "--models",
        help="comma-separated: svm, mlp, dnn, cnn1d (the paper's), mcs_cnn (BorealTC's "
        "spectrogram CNN), gbm, tcn (the project's)",
    ),
    inputs: str = typer.Option(
        "proprio", "--inputs", help="proprio (every channel + derived ones) or signals (the measured channels)"
    ),
    protocol: str = typer.Option(
        "experiment",
        "--protocol",
        help="experiment (ten hold-out runs, whole experiments on one side: leak-free), "
        "random (windows at random) or borealtc (the published protocol: 5 s "
        "partitions in 5 stratified folds)",
    ),
    runs: int = typer.Option(10, "--runs", help="hold-out runs (experiment and random protocols)"),
    window: str = _opt_window,
    stride: str = _opt_stride,
    smooth: str | None = _opt_smooth,
    epochs: int | None = typer.Option(None, "--epochs", help="epochs of the nets (default: each net's own)"),
    max_samples: int = typer.Option(0, "--max-samples", help="random subset of windows; 0 = all"),
    seed: int = typer.Option(0, "--seed"),
    config: Path | None = OPT_CONFIG,
    map: list[str] = OPT_MAP,
    precision: str = OPT_PRECISION,
    calibration: str | None = OPT_CALIBRATION,
    jobs: int = OPT_JOBS,
    scheduler: str | None = OPT_SCHEDULER,
    quiet: bool = typer.Option(False, "--quiet"),
):
    """Compare models under a protocol; writes OUT/results.json and figures."""
    from ..studies.proprio import ProprioStudy

    study = ProprioStudy(protocol, window, stride, max_samples or None, log_mapping(config, map), smooth).evaluate(
        data,
        out,
        models=csv_list(models),
        inputs=csv_list(inputs),
        runs=runs,
        epochs=epochs,
        seed=seed,
        precision=precision,
        jobs=jobs,
        scheduler=scheduler,
        show_progress=not quiet,
        **calibration_option(calibration),
    )
    print_table(study)
    if study["dataset"].get("published"):
        published = ", ".join(f"{k} {100 * v:.2f} %" for k, v in study["dataset"]["published"].items())
        typer.echo(f"published (BorealTC's own protocol): {published}")
    typer.echo(f"wrote {Path(out) / 'results.json'} and figures ({study['wall_seconds']:.0f} s)")


@proprio_app.command("fit")
def proprio_fit(
    data: str = typer.Option(..., "--data", help=DATA_HELP),
    out: Path = typer.Option(..., "--out", help="model folder to write (model.json + weights; no pickle)"),
    model: str = typer.Option("gbm", "--model"),
    input: str = typer.Option("proprio", "--input", help="proprio or signals"),
    window: str = _opt_window,
    stride: str = _opt_stride,
    epochs: int | None = typer.Option(None, "--epochs"),
    seed: int = typer.Option(0, "--seed"),
    config: Path | None = OPT_CONFIG,
    map: list[str] = OPT_MAP,
    precision: str = OPT_PRECISION,
    calibration: str | None = OPT_CALIBRATION,
    quiet: bool = typer.Option(False, "--quiet"),
):
    """Train one model on every window and save it with its channels, terrain classes and sample rate."""
    from ..studies.proprio import ProprioStudy

    study = ProprioStudy(window=window, stride=stride, mapping=log_mapping(config, map))
    path = study.fit(
        data,
        out,
        model=model,
        input=input,
        epochs=epochs,
        seed=seed,
        precision=precision,
        show_progress=not quiet,
        **calibration_option(calibration),
    )
    typer.echo(f"saved {model} ({input}) to {path}")


@proprio_app.command("score")
def proprio_score(
    model: Path = typer.Option(..., "--model", help="a folder written by 'deepterra proprio fit'"),
    data: str = typer.Option(..., "--data", help=DATA_HELP),
    smooth: str | None = _opt_smooth,
    config: Path | None = OPT_CONFIG,
    map: list[str] = OPT_MAP,
    as_json: bool = OPT_JSON,
):
    """Window accuracy and confusion matrix of a saved model on labelled logs."""
    from ..studies.proprio import ProprioStudy

    res = ProprioStudy(mapping=log_mapping(config, map), smooth=smooth).score(model, data)
    echo_score(res, as_json, "windows")
    if res.get("smoothed") and not as_json:
        typer.echo(
            f"smoothed over {res['smoothed']['seconds']:g} s: accuracy {100 * res['smoothed']['accuracy']:.1f} %"
        )


@proprio_app.command("predict")
def proprio_predict(
    model: Path = typer.Option(..., "--model", help="a folder written by 'deepterra proprio fit'"),
    data: str = typer.Option(..., "--data", help=DATA_HELP),
    out: Path = typer.Option(..., "--out", help="CSV: experiment, time, terrain_true, terrain, p_<class>…"),
    smooth: str | None = _opt_smooth,
    min_confidence: float | None = OPT_MIN_CONFIDENCE,
    config: Path | None = OPT_CONFIG,
    map: list[str] = OPT_MAP,
):
    """Terrain and class probabilities per window (terrain labels optional)."""
    from ..studies.proprio import ProprioStudy

    study = ProprioStudy(mapping=log_mapping(config, map), smooth=smooth)
    typer.echo(f"wrote {study.predict(model, data, out, min_confidence)}")
