"""Every study's command group, generated from the study alone: its class says what it runs (models, inputs, their
defaults, what its data is), its constructor's declared settings and :class:`RunOptions` say which options each
command takes, with their defaults and help (:mod:`deepterra.studies.options`). Nothing here names a study.

Each declared setting becomes one option (``--config`` and ``--map`` for a log mapping); a setting that is on by
default becomes a flag that turns it off (``--quiet``); a list of numbers is written comma-separated; a value that
is a number or a span ("32", "1.6s") is passed as written, for the study to read.
"""

from __future__ import annotations

import inspect
import json
import types
import typing
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import typer

from ..app.models import open_model
from ..data.mapping import LogMapping
from ..errors import DeepterraError
from ..studies.base import Study
from ..studies.choice import AUTO
from ..studies.options import RunOptions, Setting, settings
from ..studies.registry import load_studies
from .common import csv_list, curve_line, log_mapping, print_table

#: Each study's generated group, by name: where a study's own commands (``terrain predict``) join it.
GROUPS: dict[str, typer.Typer] = {}


@dataclass(frozen=True)
class Param:
    """One parameter of a generated command: its Python name, command-line type and typer option."""

    name: str
    annotation: object
    info: object  # what typer.Option(...) returns


def _option(name: str, annotation, default, flag: str, help: str) -> Param:
    from rich.markup import escape  # typer reads help as rich markup: "pip install 'dask[distributed]'" stays whole

    return Param(name, annotation, typer.Option(default, flag, help=escape(help)))


def _plain(annotation) -> tuple[list, bool]:
    """The types a declared annotation allows, None taken out, and whether None was one."""
    union = (
        isinstance(annotation, types.UnionType) or typing.get_origin(annotation) is typing.Union
    )  # X | None, Optional
    args = typing.get_args(annotation) if union else (annotation,)
    return [a for a in args if a is not type(None)], type(None) in args


def _params_of(setting: Setting) -> tuple[list[Param], Callable[[dict], object]]:
    """The command-line parameters of one declared setting, and how their values become the setting's."""
    kinds, optional = _plain(setting.annotation)
    flag, help, default = setting.flag, setting.opt.help, setting.default
    if kinds == [LogMapping]:
        params = [
            _option(
                "config", Path | None, None, "--config", "TOML file mapping log columns to roles (see docs/logs.md)"
            ),
            _option(
                "map_pairs",
                list[str],
                [],
                "--map",
                "ROLE=COLUMN pairs for your own logs, e.g. --map time=t --map torque=tau (repeatable); a role given "
                "again names its next wheel: --map current=m1 --map current=m2 --map current=m3",
            ),
        ]
        return params, lambda v: log_mapping(v["config"], v["map_pairs"])
    if kinds == [bool] and default is True:  # a flag that turns it off
        return [_option(setting.name, bool, False, flag, help)], lambda v: not v[setting.name]
    if typing.get_origin(kinds[0]) is tuple:  # numbers, comma-separated
        number = typing.get_args(kinds[0])[0]

        def numbers(v):
            try:
                return tuple(number(t) for t in csv_list(v[setting.name]))
            except ValueError:
                raise DeepterraError(f"{flag} {v[setting.name]!r}: expected numbers such as 0.3,0.6") from None

        return [_option(setting.name, str, ",".join(map(str, default)), flag, help)], numbers
    cli = str if len(kinds) > 1 else kinds[0]  # a number or a span: as written
    shown = default if default is None or len(kinds) == 1 else str(default)
    return [_option(setting.name, cli | None if optional and default is None else cli, shown, flag, help)], (
        lambda v: v[setting.name]
    )


def _declared(target, command: str, only=None) -> tuple[list[Param], Callable[[dict], dict]]:
    """The parameters of every setting ``target`` declares for ``command`` (of those named in ``only``, where
    given), and the settings from their values."""
    params, readers = [], {}
    for setting in settings(target, command):
        if only is not None and setting.name not in only:
            continue
        found, reader = _params_of(setting)
        params += found
        readers[setting.name] = reader
    return params, lambda values: {name: read(values) for name, read in readers.items()}


def _command(name: str, doc: str, params: list[Param], body: Callable[[dict], None]) -> Callable:
    """A function typer reads as a command with ``params``, calling ``body`` with their values."""

    def command(**values):
        body(values)

    command.__name__ = command.__qualname__ = name.replace("-", "_")
    command.__doc__ = doc
    command.__signature__ = inspect.Signature(
        [
            inspect.Parameter(p.name, inspect.Parameter.KEYWORD_ONLY, default=p.info, annotation=p.annotation)
            for p in params
        ]
    )
    command.__annotations__ = {p.name: p.annotation for p in params}
    return command


def _names_help(names, about: str) -> str:
    return ", ".join(names) + (f" ({about})" if about else "")


def _names_option(name: str, default, names, about: str) -> Param:
    """``--models`` or ``--inputs``: comma-separated, the study's defaults unless told."""
    return _option(name, str, ",".join(default), f"--{name}", "comma-separated: " + _names_help(names, about))


def _generated(cls: type[Study], command: str, fixed: list[Param], body: Callable, doc: str) -> Callable:
    """``command`` of ``cls``'s group: the ``fixed`` parameters, then the study's and the run options' declared for
    it; ``body(study, values, options)`` runs it on the study configured as told."""
    study_params, study_settings = _declared(cls, command)
    run_params, run_settings = _declared(RunOptions, command, cls.run_options)

    def call(values):
        body(cls(**study_settings(values)), values, RunOptions(**run_settings(values)))

    return _command(command, cls.command_help.get(command, doc), [*fixed, *study_params, *run_params], call)


def _evaluate(cls: type[Study]) -> Callable:
    fixed = [
        _option("data", str, ..., "--data", cls.data_help),
        _option("out", Path, ..., "--out", "folder for results.json and figures"),
        _names_option("models", cls.default_models, cls.models, cls.about_models),
        _names_option("inputs", cls.default_inputs, cls.inputs, cls.about_inputs),
    ]

    def body(study, v, options):
        doc = study.evaluate(v["data"], v["out"], csv_list(v["models"]), csv_list(v["inputs"]), options)
        lines = study.result_lines(doc)
        if lines is None:
            print_table(doc)
            if doc.learning_curve:
                typer.echo(curve_line(doc.learning_curve), err=True)
        else:
            typer.echo("\n".join(lines), err=True)
        if doc.dataset.get("published"):
            published = ", ".join(f"{k} {100 * a:.2f} %" for k, a in doc.dataset["published"].items())
            typer.echo(f"published (its authors' own protocol): {published}")
        typer.echo(f"wrote {Path(v['out']) / 'results.json'} and figures ({doc.wall_seconds:.0f} s)")

    doc = "Compare models and inputs under the study's protocol; writes OUT/results.json and figures."
    return _generated(cls, "evaluate", fixed, body, doc)


def _fit(cls: type[Study]) -> Callable:
    model, input = cls.default_fit
    fixed = [
        _option("data", str, ..., "--data", cls.data_help),
        _option("out", Path, ..., "--out", "model folder to write (model.json + weights; no pickle)"),
        _option("model", str, model, "--model", _fit_model_help(cls)),
        _option(
            "input",
            str | None,
            None,
            "--input",
            _names_help(cls.inputs, cls.about_inputs)
            + f"; default: the model's own input where it reads one, else {input}",
        ),
    ]

    def body(study, v, options):
        input = v["input"] or study.fit_input(v["model"])
        path = study.fit(v["data"], v["out"], v["model"], input, options)
        meta = open_model(path).meta
        saved = f"{v['model']} ({input})"
        if "auto" in meta:
            typer.echo("\n".join(study.auto_lines(meta["auto"])), err=True)
            saved = f"auto's choice, {meta['auto']['choice']['name']},"
        typer.echo(f"saved {saved} to {path}")

    doc = "Train one model on every labelled sample and save it with what rebuilds its input."
    return _generated(cls, "fit", fixed, body, doc)


def _fit_model_help(cls: type[Study]) -> str:
    text = _names_help(cls.fit_choices(), cls.about_models)
    return text + (f"; {cls.auto_help}" if AUTO in cls.fit_choices() and cls.auto_help else "")


def _score(cls: type[Study]) -> Callable:
    fixed = [
        _option("model", Path, ..., "--model", f"a folder written by 'deepterra {cls.name} fit'"),
        _option("data", str, ..., "--data", cls.data_help),
        _option("as_json", bool, False, "--json", f"print {cls.score_json} as JSON"),
    ]

    def body(study, v, options):
        res = open_model(v["model"]).expect(cls, "score").score(v["data"], configured=study)
        typer.echo(json.dumps(res) if v["as_json"] else "\n".join(study.score_lines(res)))

    return _generated(cls, "score", fixed, body, "Accuracy and confusion matrix of a saved model on labelled data.")


#: --min-confidence of every command that answers (predict here, ros run beside)
MIN_CONFIDENCE_HELP = "answer 'abstain' where the top class probability is below this (0-1)"
UNKNOWN_ABOVE_HELP = (
    "answer 'unknown' where the unknown score exceeds this: a number, or 'auto', the threshold the model chose on its "
    "inner validation split (5 % of known terrain called unknown). The score: the cosine distance to the 10th nearest "
    "training image in the model's feature space where it keeps one, else 1 - top probability"
)


def _predict(cls: type[Study]) -> Callable:
    fixed = [
        _option("model", Path, ..., "--model", f"a folder written by 'deepterra {cls.name} fit' (or its ONNX export)"),
        _option("data", str, ..., "--data", cls.data_help + " (labels optional)"),
        _option("out", Path, ..., "--out", cls.predict_columns),
        *(
            [_option("min_confidence", float | None, None, "--min-confidence", MIN_CONFIDENCE_HELP)]
            if cls.answers_classes
            else []
        ),
    ]

    def body(study, v, options):
        model = open_model(v["model"]).expect(cls, "predict")
        typer.echo(f"wrote {model.predict(v['data'], v['out'], v.get('min_confidence'), configured=study)}")

    return _generated(cls, "predict", fixed, body, "The answer and class probabilities for every sample of new data.")


def run_option(name: str):
    """The typer option of one run option, as the study commands have it (for commands beside them)."""
    (setting,) = [s for s in settings(RunOptions) if s.name == name]
    (param,), _ = _params_of(setting)
    return param.info


COMMANDS = {"evaluate": _evaluate, "fit": _fit, "score": _score, "predict": _predict}


def add_study_groups(app: typer.Typer) -> None:
    """A command group on ``app`` for every registered study that has commands and has none yet (a study registered
    after this module was imported gets its group when the command line runs)."""
    for name, cls in load_studies().items():
        if not cls.commands or name in GROUPS:
            continue
        group = typer.Typer(help=cls.summary, no_args_is_help=True)
        for command in cls.commands:
            group.command(command)(COMMANDS[command](cls))
        app.add_typer(group, name=name)
        GROUPS[name] = group
