"""``deepterra terrain``'s own commands, beside the ones generated from the study (:mod:`.studies`): images in,
one row an image out (``predict``), and whole-frame terrain maps (``map``)."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from ..app.models import open_model
from . import QUIET
from .studies import GROUPS, UNKNOWN_ABOVE_HELP

terrain_app = GROUPS["terrain"]


@terrain_app.command("predict")
def terrain_predict(
    paths: list[Path] = typer.Argument(..., help="image files or folders"),
    model: Path = typer.Option(..., "--model", help="a folder written by 'deepterra terrain fit'"),
    unknown_above: str | None = typer.Option(None, "--unknown-above", help=UNKNOWN_ABOVE_HELP),
    as_json: bool = typer.Option(
        False, "--json", help="print a JSON list of {path, class, probability, unknown_score, probabilities}"
    ),
):
    """Terrain class, its probability and the unknown score for each image."""
    from ..studies.terrain import TerrainStudy

    rows = open_model(model).expect(TerrainStudy, "predict").predict(paths, unknown_above)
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
    quiet: bool = QUIET,
):
    """Label every pixel of each frame with its terrain class; with --masks, score the maps."""
    from ..studies.terrain_map import TerrainMapStudy

    res = open_model(model).expect(TerrainMapStudy, "map").predict(paths, out, masks=masks, show_progress=not quiet)
    line = f"mapped {res['n_frames']} frames to {out}"
    if masks is not None:
        line += f": pixel accuracy {100 * res['pixel_accuracy']:.1f} %, mIoU {res['miou']:.3f}"
    typer.echo(line)
