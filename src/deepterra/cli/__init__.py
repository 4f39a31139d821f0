"""The ``deepterra`` command line: a thin layer over the Python API. Each study's group is generated from the study
(:mod:`.studies`); ``data``, ``export`` and ``reproduce`` are modules of their own, and a study may add commands to
its group (:mod:`.terrain`). Errors below name parameters; shown here, a parameter is named as its option."""

from __future__ import annotations

import re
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
#: --quiet of the commands written by hand, as the generated ones declare it (studies.options.RunOptions)
QUIET = typer.Option(False, "--quiet", help="no progress bar")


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


from .studies import add_study_groups  # noqa: E402

add_study_groups(app)

from . import data, describe, export, reproduce, ros, terrain  # noqa: E402, F401  (each adds its commands to app)


def as_option(message, parameter: str | None) -> str:
    """``message`` with the parameter it is about (its first mention as a word) written as the option that sets it:
    ``precision bf16: …`` reads ``--precision bf16: …``."""
    text = str(message)
    if parameter is None:
        return text
    word = rf"(?:^|(?<=[\s(])){re.escape(parameter)}(?=[\s:)]|$)"
    return re.sub(word, "--" + parameter.replace("_", "-"), text, count=1)


def _show_data_warning(message, category, filename, lineno, file=None, line=None):
    if issubclass(category, DeepterraWarning):
        typer.echo(f"deepterra: warning: {as_option(message, getattr(message, 'parameter', None))}", err=True)
    else:
        _show_warning(message, category, filename, lineno, file, line)


_show_warning = warnings.showwarning


def main() -> None:
    """Entry point: bad input becomes one line on stderr and exit code 2; a warning (data left out, a long run
    ahead), one line."""
    warnings.showwarning = _show_data_warning
    add_study_groups(app)  # studies registered since import (a plugin's, say)
    try:
        app()
    except DeepterraError as exc:
        typer.echo(f"deepterra: error: {as_option(exc, exc.parameter)}", err=True)
        sys.exit(2)
