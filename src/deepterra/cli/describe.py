"""``deepterra describe``: what a saved model reads and answers, what it was trained on, and what its ``auto`` chose
and expects."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from . import app


@app.command("describe")
def describe(
    model: Path = typer.Argument(..., help="a model folder written by any 'deepterra … fit', or its ONNX export"),
    as_json: bool = typer.Option(False, "--json", help="print it as JSON"),
):
    """What the model reads (its input, channels, window and rate, bag topics) and answers (its classes), what it was
    trained on, and where fit chose it (--model auto) the candidates' table and the accuracy to expect."""
    from ..app.models import open_model

    saved = open_model(model)
    info = saved.describe()
    if as_json:
        typer.echo(json.dumps(info, indent=2, default=str))
        return
    lines = [f"{saved.path}: a {info['study']} model ({info.get('model', '?')}), reads {info['reads']}"]
    for key in ("input", "classes", "window", "stride", "rate_hz", "horizon", "terrains"):
        if key in info:
            value = ", ".join(map(str, info[key])) if isinstance(info[key], list) else info[key]
            lines.append(f"  {key}: {value}")
    if "channels" in info:
        lines.append(f"  channels ({len(info['channels'])}): {', '.join(info['channels'])}")
    trained = info.get("trained_on") or {}
    if trained:
        counts = trained.get("class_counts")
        n = trained.get("n_samples", trained.get("n_windows"))
        lines.append(f"  trained on {trained.get('source')}: {n} samples" + (f" ({counts})" if counts else ""))
    typer.echo("\n".join(lines))
    if "auto" in info:
        typer.echo("\n".join(saved.study().auto_lines(info["auto"])))
