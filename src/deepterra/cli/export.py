"""``deepterra export``: a saved model as one ONNX file for the robot."""

from __future__ import annotations

from pathlib import Path

import typer

from . import app


@app.command("export")
def export(
    model: Path = typer.Argument(..., help="a model folder written by 'deepterra slip|proprio|terrain|motion fit'"),
    out: Path = typer.Option(..., "--out", help="the ONNX file to write (FILE.onnx)"),
):
    """Write the model as ONNX: its input in, class probabilities and label (or the slip value) out, with the
    standardisation inside and classes, thresholds and channel order in the metadata; a motion model: K command
    windows, their start state and pose and terrain in, paths, 90 % half-widths and slip out (docs/motion.md).
    Any 'predict --model' and 'ros run --model' take the file in place of the folder; ONNX Runtime runs it
    without PyTorch or scikit-learn."""
    from ..app.export import export_model

    path = export_model(model, out)
    typer.echo(f"wrote {path} ({path.stat().st_size / 1024:.0f} KiB)")
