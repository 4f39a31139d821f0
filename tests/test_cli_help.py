"""Every command's --help, rendered as a user sees it: flags with no value placeholder, arguments named in capitals
in the usage line, every option and argument with a help text that shows whole (rich markup eats ``[soil]``)."""

from __future__ import annotations

import re

import pytest
import typer

from cli_helpers import run_cli
from deepterra.cli import app


def _commands():
    root = typer.main.get_command(app)
    context = type(root.make_context("deepterra", [], resilient_parsing=True))
    found, todo = [], [([], root)]
    while todo:
        path, command = todo.pop()
        found.append((path, command))
        if hasattr(command, "list_commands"):
            ctx = context(command)
            todo += [([*path, n], command.get_command(ctx, n)) for n in command.list_commands(ctx)]
    return sorted(found, key=lambda pc: pc[0])


COMMANDS = _commands()


def test_the_walk_finds_every_group_and_command():
    names = {" ".join(path) for path, _ in COMMANDS}
    assert {"", "data fetch", "slip evaluate", "terrain predict", "proprio fit", "export", "reproduce"} <= names


@pytest.mark.parametrize("path,command", COMMANDS, ids=[" ".join(p) or "deepterra" for p, _ in COMMANDS])
def test_help_reads_as_a_typer_user_expects(path, command, capsys, monkeypatch):
    code, out, err = run_cli([*path, "--help"], capsys, monkeypatch)
    assert code == 0, err
    usage = next(line for line in out.splitlines() if "Usage:" in line)
    assert "{" not in usage and "<" not in usage, usage  # NAMES..., not {names}...
    assert not re.search(r"\s<(bool|int|float|str|path|list\[\w+\])>", out)  # INTEGER, PATH; a flag shows none
    flat = " ".join(re.sub(r"[│╭╮╰╯─]", " ", out).split())
    assert command.help and " ".join(command.help.split()[:4]) in flat
    for param in command.params:
        if param.name == "help":
            continue
        if param.param_type_name == "option" and getattr(param, "is_flag", False):
            for name in param.opts:  # nothing between a flag and its help text
                assert not re.search(rf"{re.escape(name)} +(BOOLEAN|<bool>|TEXT|INTEGER)\b", flat), name
        helptext = (getattr(param, "help", None) or "").replace("\\[", "[")  # as written, before rich's escape
        assert helptext, f"{' '.join(path)}: {param.opts or param.name} has no help"
        for word in helptext.split():
            assert word in flat, f"{' '.join(path)} {param.opts}: {word!r} not shown"


def test_the_motion_commands_speak_motion_not_classes(capsys, monkeypatch):
    """A study that answers paths says so in its commands: median errors and coverage, no class options."""
    for command, words in (
        ("score", ("translation_error_median", "coverage_90", "naive")),
        ("predict", ("end pose", "half-widths")),
        ("fit", ("auto", "gbm_drive")),
    ):
        code, out, err = run_cli(["motion", command, "--help"], capsys, monkeypatch)
        flat = " ".join(re.sub(r"[│╭╮╰╯─]", " ", out).split())
        assert code == 0 and all(w in flat for w in words), (command, flat)
        assert not re.search(r"accuracy|confusion|class probabilities|--min-confidence", flat), (command, flat)
    code, _, err = run_cli(
        ["motion", "predict", "--model", "m", "--data", "d", "--out", "o.csv", "--min-confidence", "0.5"],
        capsys,
        monkeypatch,
    )
    assert code == 2 and "No such option" in err
