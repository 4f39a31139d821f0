"""``deepterra slip …``: wheel-slip classification and regression from signal logs."""

from __future__ import annotations

from pathlib import Path

import typer

from ..errors import DeepterraError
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

slip_app = typer.Typer(
    help="Wheel-slip classification (low <= 30 % < moderate <= 60 % < high) from torque/current and IMU logs.",
    no_args_is_help=True,
)
app.add_typer(slip_app, name="slip")

DATA_HELP = (
    "A data set name ('sim': the simulated single-wheel testbed; 'drive' or 'drive-current': the DRIVE "
    "field logs under $DEEPTERRA_DATA), a DRIVE folder, or a CSV/Parquet log file or folder of them"
)


def _settings(thresholds: str, n_w: int, window: str):
    from ..studies.slip import SlipSettings

    try:
        values = tuple(float(t) for t in csv_list(thresholds))
    except ValueError:
        raise DeepterraError(f"--thresholds {thresholds!r}: expected fractions such as 0.3,0.6") from None
    return SlipSettings(thresholds=values, n_w=n_w, window=window)


_opt_thr = typer.Option("0.3,0.6", "--thresholds", help="slip class boundaries as fractions")
_opt_nw = typer.Option(10, "--n-w", help="samples in the sliding-variance window N_w (filtered input)")
_opt_win = typer.Option(
    "32",
    "--window",
    help="history W of the 'window' and 'proprio' inputs: samples (32) or seconds (1.6s, at the logs' one sample rate)",
)
_opt_target = typer.Option("class", "--target", help="class (slip classes) or slip (regression of the slip fraction)")
_opt_label = typer.Option(
    "sample",
    "--label",
    help="what labels a sample: sample (its own slip), step (the median slip of its steady "
    "command step: a DRIVE calib step, a log's run, or a stretch of constant commanded "
    "speed) or window (the median slip of its input window)",
)
SLIP_MODELS_HELP = "svm, mlp, dnn, cnn1d (the paper's), gbm, tcn (the project's)"
SLIP_INPUTS_HELP = (
    "filtered (paper's 4 features), raw (4 raw signals), window (last W samples of them), "
    "proprio (last W samples of every proprioceptive channel and derived ones)"
)


@slip_app.command("evaluate")
def slip_evaluate(
    data: str = typer.Option(..., "--data", help=DATA_HELP),
    out: Path = typer.Option(..., "--out", help="folder for results.json and figures"),
    models: str = typer.Option("svm,mlp,dnn,cnn1d", "--models", help="comma-separated: " + SLIP_MODELS_HELP),
    inputs: str = typer.Option("filtered,raw", "--inputs", help="comma-separated: " + SLIP_INPUTS_HELP),
    runs: int = typer.Option(10, "--runs", help="independent hold-out runs (test fractions cycle 0.3, 0.4, 0.5)"),
    split: str = typer.Option(
        "grouped",
        "--split",
        help="grouped (leak-free, default), random (the paper's), or leave-one-out "
        "(each group held out in turn, e.g. with --group terrain)",
    ),
    group: str = typer.Option(
        "run", "--group", help="grouping unit of the grouped split: run, session (headline for field logs) or terrain"
    ),
    target: str = _opt_target,
    label: str = _opt_label,
    seed: int = typer.Option(0, "--seed"),
    epochs: int | None = typer.Option(None, "--epochs", help="epochs for DNN/CNN (default: the paper's 35)"),
    max_samples: int = typer.Option(
        15000, "--max-samples", help="random subset of labelled samples (the paper had 15,000); 0 = all"
    ),
    thresholds: str = _opt_thr,
    n_w: int = _opt_nw,
    window: str = _opt_win,
    config: Path | None = OPT_CONFIG,
    map: list[str] = OPT_MAP,
    precision: str = OPT_PRECISION,
    calibration: str | None = OPT_CALIBRATION,
    jobs: int = OPT_JOBS,
    scheduler: str | None = OPT_SCHEDULER,
    quiet: bool = typer.Option(False, "--quiet", help="no progress bar"),
):
    """Compare models and inputs under the paper's protocol; writes OUT/results.json and PNG figures."""
    from ..studies.slip import SlipStudy

    study = SlipStudy(
        _settings(thresholds, n_w, window), log_mapping(config, map), target, split, group, max_samples or None, label
    ).evaluate(
        data,
        out,
        models=csv_list(models),
        inputs=csv_list(inputs),
        runs=runs,
        seed=seed,
        epochs=epochs,
        precision=precision,
        jobs=jobs,
        scheduler=scheduler,
        show_progress=not quiet,
        **calibration_option(calibration),
    )
    print_table(study)
    typer.echo(f"wrote {Path(out) / 'results.json'} and figures ({study['wall_seconds']:.0f} s)")


@slip_app.command("fit")
def slip_fit(
    data: str = typer.Option(..., "--data", help=DATA_HELP),
    model: str = typer.Option("svm", "--model", help=SLIP_MODELS_HELP),
    input: str = typer.Option("filtered", "--input", help="filtered, raw, window or proprio"),
    out: Path = typer.Option(..., "--out", help="model folder to write (model.json + weights; no pickle)"),
    seed: int = typer.Option(0, "--seed"),
    epochs: int | None = typer.Option(None, "--epochs"),
    max_samples: int = typer.Option(0, "--max-samples", help="random subset of labelled samples; 0 = all"),
    target: str = _opt_target,
    label: str = _opt_label,
    thresholds: str = _opt_thr,
    n_w: int = _opt_nw,
    window: str = _opt_win,
    config: Path | None = OPT_CONFIG,
    map: list[str] = OPT_MAP,
    precision: str = OPT_PRECISION,
    calibration: str | None = OPT_CALIBRATION,
    quiet: bool = typer.Option(False, "--quiet"),
):
    """Train one model on all labelled samples and save it with its preprocessing and class thresholds."""
    from ..studies.slip import SlipStudy

    path = SlipStudy(
        _settings(thresholds, n_w, window),
        log_mapping(config, map),
        target,
        max_samples=max_samples or None,
        label=label,
    ).fit(
        data,
        out,
        model=model,
        input=input,
        seed=seed,
        epochs=epochs,
        precision=precision,
        show_progress=not quiet,
        **calibration_option(calibration),
    )
    typer.echo(f"saved {model} ({input}) to {path}")


@slip_app.command("score")
def slip_score(
    model: Path = typer.Option(..., "--model", help="a folder written by 'deepterra slip fit'"),
    data: str = typer.Option(..., "--data", help=DATA_HELP),
    as_json: bool = OPT_JSON,
    config: Path | None = OPT_CONFIG,
    map: list[str] = OPT_MAP,
):
    """Accuracy and confusion matrix of a saved model on labelled data."""
    from ..studies.slip import SlipStudy

    res = SlipStudy(mapping=log_mapping(config, map)).score(model, data)
    echo_score(res, as_json, "samples", f"; classes {', '.join(res['classes'])}")
    if not as_json:
        for name, row in zip(res["classes"], res["confusion"]):
            typer.echo(f"  {name:>10}: {row}")


@slip_app.command("predict")
def slip_predict(
    model: Path = typer.Option(..., "--model", help="a folder written by 'deepterra slip fit'"),
    data: str = typer.Option(..., "--data", help=DATA_HELP + " (slip ground truth optional)"),
    out: Path = typer.Option(..., "--out", help="CSV file: run, time, slip_true, class_true, class, p_<class>…"),
    min_confidence: float | None = OPT_MIN_CONFIDENCE,
    config: Path | None = OPT_CONFIG,
    map: list[str] = OPT_MAP,
):
    """Per-sample slip class and class probabilities."""
    from ..studies.slip import SlipStudy

    path = SlipStudy(mapping=log_mapping(config, map)).predict(model, data, out, min_confidence)
    typer.echo(f"wrote {path}")
