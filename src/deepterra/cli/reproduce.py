"""``deepterra reproduce``: the whole paper, one report."""

from __future__ import annotations

from pathlib import Path

import typer

from ..studies.profiles import PROFILES
from . import app
from .studies import run_option


@app.command("reproduce")
def reproduce_cmd(
    profile: str = typer.Option(
        "quick", "--profile", help="; ".join(f"{p.name} ({p.summary})" for p in PROFILES.values())
    ),
    data: Path | None = typer.Option(
        None,
        "--data",
        help="folder with the public data sets (drive/, ai4mars/, "
        "deep-pavements/); default: the simulated testbed and scikit-image textures",
    ),
    out: Path = typer.Option(Path("out/reproduce"), "--out", help="report folder; rerun with the same one to resume"),
    device: str = typer.Option("cpu", "--device", help="cpu or cuda"),
    precision: str = run_option("precision"),
    jobs: int = run_option("jobs"),
    scheduler: str | None = run_option("scheduler"),
    quiet: bool = run_option("show_progress"),
):
    """The whole paper: both studies, both splits, one report (report.html, report.md, results.json)."""
    from ..app.reproduce import reproduce

    doc = reproduce(
        profile=profile,
        data=data,
        out=out,
        device=device,
        precision=precision,
        jobs=jobs,
        scheduler=scheduler,
        show_progress=not quiet,
        warn=lambda m: typer.echo(m, err=True),
    )
    typer.echo(
        f"wrote {out / 'report.html'}, {out / 'report.md'} and {out / 'results.json'} ({doc.wall_seconds:.0f} s)"
    )
