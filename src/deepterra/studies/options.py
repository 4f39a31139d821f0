"""What a study can be told, declared once: in the signature of its constructor (what decides its samples) and
of :class:`RunOptions` (how a run goes), each setting annotated with its help and the commands that take it.

The command line is generated from these declarations (``deepterra.cli.studies``), as LightningCLI and
jsonargparse build theirs from signatures and type hints: a parameter annotated ``Annotated[T, Opt(...)]`` becomes
the option ``--its-name`` of each command in ``Opt.commands``, with the signature's default; one without ``Opt``
stays a Python-only setting (a saved model's sample rate, say)::

    def __init__(self, window: Annotated[int | str, Opt("samples (32) or seconds (1.6s)")] = 32): ...
"""

from __future__ import annotations

import dataclasses
import inspect
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Annotated, Any

from ..models.calibration import CALIBRATION_FOLDS
from ..models.calibration import DEFAULT as CALIBRATION

#: The commands every study has, in the order ``--help`` lists their options' declarations.
EVALUATE, FIT, SCORE, PREDICT = "evaluate", "fit", "score", "predict"
TRAINING = (EVALUATE, FIT)
ANSWERING = (SCORE, PREDICT)


@dataclass(frozen=True)
class Opt:
    """The help of one setting, the commands that take it (evaluate and fit unless said), its option name
    (``--`` and the parameter's name with dashes unless said) and where a command starts from another default
    (``defaults={"fit": 0}``: fit on every sample where evaluate takes a subset)."""

    help: str
    commands: tuple[str, ...] = TRAINING
    flag: str | None = None
    defaults: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Setting:
    """One declared setting as a command sees it."""

    name: str
    annotation: Any  # the declared type, ``Annotated`` and ``Opt`` taken off
    default: Any
    opt: Opt

    @property
    def flag(self) -> str:
        return self.opt.flag or "--" + self.name.replace("_", "-")


def settings(target, command: str | None = None) -> list[Setting]:
    """The declared settings of a callable (a study class: its constructor's), in signature order; with
    ``command``, those it takes, each with that command's default."""
    func = target.__init__ if inspect.isclass(target) else target
    hints = typing.get_type_hints(func, include_extras=True)
    found = []
    for p in inspect.signature(func).parameters.values():
        hint = hints.get(p.name)
        opt = next((m for m in getattr(hint, "__metadata__", ()) if isinstance(m, Opt)), None)
        if opt is None or (command is not None and command not in opt.commands):
            continue
        default = opt.defaults.get(command, p.default)
        found.append(Setting(p.name, typing.get_args(hint)[0], default, opt))
    return found


@dataclass(frozen=True)
class RunOptions:
    """How a study's runs and fits go, one value for every command and the Python API:
    ``study.run(data, options=RunOptions(runs=5))`` or ``study.run(data, runs=5)``."""

    runs: Annotated[
        int,
        Opt(
            "independent hold-out runs (test fractions cycle 0.3, 0.4, 0.5; a fold protocol sets its own)", (EVALUATE,)
        ),
    ] = 10
    seed: Annotated[int, Opt("seed of the splits, the subsets and the models (run i: seed + i)")] = 0
    epochs: Annotated[int | None, Opt("epochs of the nets (default: each net's own; the paper's nets 35)")] = None
    device: str = "cpu"
    precision: Annotated[
        str,
        Opt(
            "training precision of the nets: auto (bf16 where the CPU has AMX-BF16 or AVX512-BF16, or the GPU "
            "supports it, for the nets it speeds up; fp32 elsewhere), fp32 or bf16"
        ),
    ] = "auto"
    calibration: Annotated[
        str,
        Opt(
            "how classifiers calibrate their probabilities, fitted on what a model never saw (a net's own "
            f"validation split; else {CALIBRATION_FOLDS} grouped folds of the training side, each probe fitted "
            "without its fold): "
            "none, temperature or isotonic (the default measured; see BENCHMARKS.md)"
        ),
    ] = CALIBRATION
    jobs: Annotated[int, Opt("run the protocol's runs in N local processes (same results as serial)", (EVALUATE,))] = 1
    scheduler: Annotated[
        str | None,
        Opt(
            "address of a Dask distributed scheduler (tcp://host:8786) to run the protocol's runs on; needs pip "
            "install 'dask[distributed]'",
            (EVALUATE,),
        ),
    ] = None
    learning_curve: Annotated[
        bool,
        Opt(
            "no learning curve (the best model's accuracy against the minutes or runs of your data it trains on, over "
            "3 grouped folds: whether more logging helps)",
            (EVALUATE,),
            flag="--no-learning-curve",
        ),
    ] = True
    show_progress: Annotated[bool, Opt("no progress bar", flag="--quiet")] = True
    #: Where finished runs are kept, so an interrupted evaluation resumes (:class:`.evaluation.protocol.RunStore`).
    store: Any = None

    def with_settings(self, **changes) -> RunOptions:
        """These options with some changed (an unknown name is a TypeError naming it)."""
        return dataclasses.replace(self, **changes)


def run_options(options: RunOptions | None, changes: dict) -> RunOptions:
    """``options`` (the defaults when None) with the keyword settings a caller gave beside them."""
    return (options or RunOptions()).with_settings(**changes)
