"""The ``deepterra`` command line: a thin layer over the Python API in ``deepterra.studies``, one module
per study (``slip``, ``terrain``, ``proprio``) plus ``data``, ``export`` and ``reproduce``."""

from __future__ import annotations

import sys
import warnings

import typer

from ..errors import DeepterraError, DeepterraWarning

app = typer.Typer(
    help="Terrain classification and wheel-slip estimation for ground robots, after Gonzalez & Iagnemma, "
    "'DeepTerramechanics'. Each study has its own command group; every command has --help.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _version(value: bool) -> None:
    if value:
        from ..provenance import versions

        found = versions()
        commit = f" (git {found['git_commit']})" if found["git_commit"] else ""
        typer.echo(
            f"deepterra {found['deepterra']}{commit}; "
            + ", ".join(f"{k} {v or 'not installed'}" for k, v in found.items() if k not in ("deepterra", "git_commit"))
        )
        raise typer.Exit()


@app.callback()
def _options(
    version: bool = typer.Option(
        False,
        "--version",
        callback=_version,
        is_eager=True,
        help="print the version, git commit and the package versions, and exit",
    ),
):
    """Terrain classification and wheel-slip estimation for ground robots."""


from . import data, export, proprio, reproduce, slip, terrain  # noqa: E402, F401  (each adds its commands to app)


def _show_data_warning(message, category, filename, lineno, file=None, line=None):
    if issubclass(category, DeepterraWarning):
        typer.echo(f"deepterra: warning: {message}", err=True)
    else:
        _show_warning(message, category, filename, lineno, file, line)


_show_warning = warnings.showwarning


def main() -> None:
    """Entry point: bad input becomes one line on stderr and exit code 2; a warning (data left out, a long run
    ahead), one line."""
    warnings.showwarning = _show_data_warning
    try:
        app()
    except DeepterraError as exc:
        typer.echo(f"deepterra: error: {exc}", err=True)
        sys.exit(2)
