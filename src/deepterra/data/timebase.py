"""Time in samples or seconds: a run's sample rate, one clock for a data set, and spans such as ``--window 1.7s``.

Robots log at 20–400 Hz, so a window of "170 samples" means 1.7 s on one robot and 0.4 s on another. A
:class:`Span` is either; it becomes samples with the data's measured rate. The runs of one data set must share
that rate (within :data:`RATE_TOLERANCE`), or be put onto one clock with :func:`resample` (``[log] rate``)."""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from ..errors import DataError, DeepterraError
from .signals import Run

#: Runs whose sample rates differ by more than this share are not on one clock.
RATE_TOLERANCE = 0.05
_SPAN = re.compile(r"^\s*(\d+(?:\.\d*)?|\.\d+)\s*(s|ms)?\s*$")


def sample_rate(run: Run) -> float:
    """Samples per second: the inverse of the median step (robust to a dropped sample or two)."""
    if len(run) < 2:
        raise DataError(run.meta.get("file", run.run_id), "one sample: expected a recording with a sample rate")
    return float(1.0 / np.median(np.diff(run.time)))


def common_rate(runs: list[Run]) -> float:
    """The runs' one sample rate [Hz] (their median), or the one-line refusal naming the run furthest from it."""
    rates = np.array([sample_rate(r) for r in runs])
    rate = float(np.median(rates))
    worst = int(np.argmax(np.abs(rates / rate - 1)))
    if abs(rates[worst] / rate - 1) > RATE_TOLERANCE:
        run = runs[worst]
        raise DataError(
            run.meta.get("file", run.run_id),
            f"run {run.run_id} samples at {rates[worst]:.1f} Hz, the others at {rate:.1f} Hz: expected one "
            f"rate (within {100 * RATE_TOLERANCE:.0f} %); set rate = {rate:g} in [log] of the mapping to "
            "resample every run onto one clock (causally)",
        )
    return rate


def resample(run: Run, rate: float) -> Run:
    """The run on a clock of ``rate`` Hz from its first sample: each new sample holds the latest recorded one at
    or before it (a causal zero-order hold: nothing is looked up ahead), channels, slip and labels alike."""
    t = np.arange(0.0, run.time[-1] - run.time[0] + 1e-9, 1.0 / rate) + run.time[0]
    held = np.searchsorted(run.time, t + 1e-6 / rate, side="right") - 1  # "at": within a millionth of a step
    labels = {k: v[held] for k, v in run.labels.items()}
    return Run(
        run_id=run.run_id,
        time=t,
        channels={k: v[held] for k, v in run.channels.items()},
        slip=run.slip[held],
        session=run.session,
        meta={**run.meta, "resampled_hz": rate},
        labels=labels,
    )


@dataclass(frozen=True)
class Span:
    """A length of time in samples (``170``) or seconds (``"1.7s"``, ``"250ms"``)."""

    value: float
    seconds: bool = False

    @classmethod
    def parse(cls, text, what: str) -> Span:
        """``what`` names the parameter in the error (``window``)."""
        if isinstance(text, Span):
            return text
        if isinstance(text, (int, np.integer)) and not isinstance(text, bool):
            return cls(float(text))
        m = _SPAN.match(str(text))
        if not m:
            raise DeepterraError(f"{what} {text!r}: expected a number of samples (170) or seconds (1.7s, 250ms)")
        value = float(m.group(1)) * (1e-3 if m.group(2) == "ms" else 1.0)
        if not m.group(2) and value != int(value):
            raise DeepterraError(f"{what} {text!r}: a number of samples is whole; seconds end in s (1.7s)")
        return cls(value, seconds=bool(m.group(2)))

    def samples(self, rate: float | None = None) -> int:
        """The span in whole samples at ``rate`` Hz (seconds need one)."""
        if not self.seconds:
            return int(self.value)
        if rate is None:
            raise DeepterraError(f"{self}: a span in seconds needs the data's sample rate")
        return max(int(round(self.value * rate)), 1)

    def __str__(self) -> str:
        return f"{self.value:g}s" if self.seconds else f"{int(self.value)}"


def step_back(t: np.ndarray) -> int | None:
    """The first index whose time stamp does not increase on the one before it, or None (strictly increasing)."""
    back = np.flatnonzero(np.diff(t) <= 0)
    return int(back[0]) + 1 if len(back) else None
