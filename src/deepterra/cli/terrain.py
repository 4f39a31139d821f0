"""``deepterra terrain …``: terrain classification from camera images."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from . import app
from .common import (
    OPT_CALIBRATION,
    OPT_JOBS,
    OPT_JSON,
    OPT_PRECISION,
    OPT_SCHEDULER,
    calibration_option,
    csv_list,
    echo_score,
    print_table,
)

terrain_app = typer.Typer(
    help="Terrain classification from camera images (128 x 128, grey or colour): the paper's models on HOG or raw "
    "pixels, its classical learners on a texture descriptor and on a frozen ImageNet embedding, deepterra's own net "
    "(dtnet) and an ImageNet-pretrained EfficientNet-Lite0 fine-tuned (lite0).",
    no_args_is_help=True,
)
app.add_typer(terrain_app, name="terrain")

IMAGES_HELP = "a folder with one sub-folder of images per class (e.g. built by 'deepterra data build terrain11')"


@terrain_app.command("evaluate")
def terrain_evaluate(
    data: Path = typer.Option(..., "--data", help=IMAGES_HELP),
    out: Path = typer.Option(..., "--out", help="folder for results.json and figures"),
    models: str = typer.Option(
        "svm,mlp30,mlp15x15,dnn,cnn1,cnn2,dtnet,logreg,lite0",
        "--models",
        help="comma-separated: svm, mlp30, mlp15x15, dnn, cnn1, cnn2, dtnet, logreg, lite0",
    ),
    inputs: str = typer.Option(
        "hog,raw,texture,embed",
        "--inputs",
        help="comma-separated: hog, raw, texture, embed (the frozen ImageNet Lite0's pooled features)",
    ),
    runs: int = typer.Option(10, "--runs"),
    epochs: int | None = typer.Option(
        None, "--epochs", help="epochs of the nets (default: the paper's 35; dtnet's 40, early-stopped; lite0's 12)"
    ),
    split: str = typer.Option("grouped", "--split", help="grouped (by source image, default) or random (the paper's)"),
    raw_size: int | None = typer.Option(
        None, "--raw-size", help="downsample raw pixels to N x N (a CPU reduction; default 128)"
    ),
    batch_size: int | None = typer.Option(
        None, "--batch-size", help="batch of the nets (default: the paper's 100; dtnet's 64; lite0's 32)"
    ),
    all_pairs: bool = typer.Option(
        False,
        "--all-pairs",
        help="every model on every input (default: the paper's pairs, the classical "
        "learners on texture, svm and logreg on embed, dtnet and lite0 on raw)",
    ),
    color: str = typer.Option("gray", "--color", help="gray (the paper's) or rgb"),
    skip_bad: bool = typer.Option(False, "--skip-bad", help="skip unreadable or tiny images, reporting the count"),
    open_set: bool = typer.Option(
        False,
        "--open-set",
        help="also run leave-one-class-out fits and report how well the unknown score "
        "(1 - top probability) finds the left-out terrain (AUROC), and for "
        "feature inputs the distance to the nearest known training images",
    ),
    seed: int = typer.Option(0, "--seed"),
    precision: str = OPT_PRECISION,
    calibration: str | None = OPT_CALIBRATION,
    jobs: int = OPT_JOBS,
    scheduler: str | None = OPT_SCHEDULER,
    quiet: bool = typer.Option(False, "--quiet"),
):
    """Compare models on HOG, raw pixels, texture and the pretrained embedding under the paper's protocol; writes OUT/results.json and figures."""
    from ..studies.terrain import TerrainStudy

    study = TerrainStudy(split, color, raw_size, skip_bad, all_pairs, batch_size, open_set).evaluate(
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


@terrain_app.command("fit")
def terrain_fit(
    data: Path = typer.Option(
        ..., "--data", help=IMAGES_HELP + "; for dtseg, a folder in the AI4Mars layout (manifest.csv, images, masks)"
    ),
    model: str = typer.Option(
        "svm",
        "--model",
        help="svm, mlp30, mlp15x15, dnn, cnn1, cnn2, dtnet, logreg, lite0, or dtseg (whole-frame terrain maps)",
    ),
    input: str = typer.Option("hog", "--input", help="hog, raw, texture or embed"),
    out: Path = typer.Option(..., "--out", help="model folder to write"),
    epochs: int | None = typer.Option(None, "--epochs"),
    raw_size: int | None = typer.Option(None, "--raw-size"),
    batch_size: int | None = typer.Option(None, "--batch-size", help="batch of the nets (default: each net's own)"),
    color: str = typer.Option("gray", "--color"),
    skip_bad: bool = typer.Option(False, "--skip-bad"),
    encoder: str = typer.Option(
        "dtnet", "--encoder", help="dtseg's encoder: dtnet (from scratch) or lite0 (ImageNet-pretrained)"
    ),
    seed: int = typer.Option(0, "--seed"),
    precision: str = OPT_PRECISION,
    calibration: str | None = OPT_CALIBRATION,
    quiet: bool = typer.Option(False, "--quiet"),
):
    """Train one model on every image of the folder and save it (no pickle); dtseg trains on the manifest's
    train rows."""
    from ..studies.terrain import TerrainStudy

    path = TerrainStudy(color=color, raw_size=raw_size, skip_bad=skip_bad, batch_size=batch_size, encoder=encoder).fit(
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


@terrain_app.command("score")
def terrain_score(
    model: Path = typer.Option(..., "--model", help="a folder written by 'deepterra terrain fit'"),
    data: Path = typer.Option(..., "--data", help=IMAGES_HELP),
    as_json: bool = OPT_JSON,
    skip_bad: bool = typer.Option(False, "--skip-bad"),
):
    """Accuracy and confusion matrix of a saved model on a labelled folder."""
    from ..studies.terrain import TerrainStudy

    echo_score(TerrainStudy(skip_bad=skip_bad).score(model, data), as_json, "images")


@terrain_app.command("predict")
def terrain_predict(
    paths: list[Path] = typer.Argument(..., help="image files or folders"),
    model: Path = typer.Option(..., "--model", help="a folder written by 'deepterra terrain fit'"),
    unknown_above: float | None = typer.Option(
        None, "--unknown-above", help="answer 'unknown' where the unknown score (1 - top probability) exceeds this"
    ),
    as_json: bool = typer.Option(
        False, "--json", help="print a JSON list of {path, class, probability, unknown_score, probabilities}"
    ),
):
    """Terrain class, its probability and the unknown score for each image."""
    from ..studies.terrain import TerrainStudy

    rows = TerrainStudy().predict(model, paths, unknown_above)
    if as_json:
        typer.echo(json.dumps(rows, indent=1))
    else:
        for r in rows:
            typer.echo(f"{r['path']}\t{r['class']}\t{r['probability']:.3f}\tunknown {r['unknown_score']:.3f}")


@terrain_app.command("map")
def terrain_map(
    paths: list[Path] = typer.Argument(..., help="frames (image files) or folders of them"),
    model: Path = typer.Option(..., "--model", help="a folder written by 'deepterra terrain fit --model dtseg'"),
    out: Path = typer.Option(..., "--out", help="folder for <stem>_labels.png, <stem>_overlay.png (and metrics)"),
    masks: Path | None = typer.Option(
        None,
        "--masks",
        help="folder of label masks with the frames' file stems: also write "
        "metrics.json (pixel accuracy, IoU per class, mIoU) and worst_frames.png",
    ),
    quiet: bool = typer.Option(False, "--quiet"),
):
    """Label every pixel of each frame with its terrain class; with --masks, score the maps."""
    from ..studies import terrain_map as tm

    res = tm.map_frames(model, paths, out, masks=masks, show_progress=not quiet)
    line = f"mapped {res['n_frames']} frames to {out}"
    if masks is not None:
        line += f": pixel accuracy {100 * res['pixel_accuracy']:.1f} %, mIoU {res['miou']:.3f}"
    typer.echo(line)
