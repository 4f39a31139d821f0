"""The ``deepterra`` command line: a thin layer over the Python API in ``deepterra.studies``, one module
per study (``slip``, ``terrain``, ``proprio``) plus ``data``, ``export`` and ``reproduce``."""

from __future__ import annotations

import sys

import typer

from ..errors import DeepterraError

app = typer.Typer(
    help="Terrain classification and wheel-slip estimation for ground robots, after Gonzalez & Iagnemma, "
         "'DeepTerramechanics'. Each study has its own command group; every command has --help.",
    no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False)

from . import data, export, proprio, reproduce, slip, terrain  # noqa: E402  (each adds its commands to app)


def main() -> None:
    """Entry point: bad input becomes one line on stderr and exit code 2."""
    try:
        app()
    except DeepterraError as exc:
        typer.echo(f"deepterra: error: {exc}", err=True)
        sys.exit(2)
