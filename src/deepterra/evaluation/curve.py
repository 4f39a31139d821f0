"""What to expect on your robot: a learning curve on the user's own data — accuracy against how much of it trains,
in whole groups (runs, experiments, sessions) and in minutes of recording, with its spread across grouped folds —
so that whether ten more minutes of logging would help can be read off it.

The folds are grouped (:func:`deepterra.models.splits.grouped_folds`): a validation side holds whole groups. Within a
fold's training side, the groups are taken in an order that alternates between the classes (each class's groups
shuffled), so that a small share still holds every class it can; each share is a prefix of that order, so the curve
adds data rather than drawing a new set each time.
"""

from __future__ import annotations

import warnings

import numpy as np

from ..models.splits import grouped_folds
from .protocol import baseline_metrics, class_metrics

#: Shares of a fold's training groups the curve trains on.
FRACTIONS = (0.125, 0.25, 0.5, 1.0)
CURVE_FOLDS = 3


def class_interleaved(groups: np.ndarray, y: np.ndarray, rng: np.random.Generator) -> list:
    """The distinct groups, alternating between the classes of their majority label, each class's in random order."""
    by_class: dict[int, list] = {}
    for g in np.unique(groups):
        label = int(np.bincount(y[groups == g]).argmax())
        by_class.setdefault(label, []).append(g)
    queues = [list(rng.permutation(np.array(v, dtype=object))) for _, v in sorted(by_class.items())]
    order = []
    while any(queues):
        for q in queues:
            if q:
                order.append(q.pop(0))
    return order


def _seconds(time: np.ndarray | None, groups: np.ndarray, chosen) -> float:
    """Seconds of recording the chosen groups span (NaN without sample times)."""
    if time is None:
        return float("nan")
    return float(sum(np.ptp(time[groups == g]) for g in chosen))


def shares(groups: np.ndarray, strata: np.ndarray, seed: int = 0, folds: int = CURVE_FOLDS, fractions=FRACTIONS):
    """(fraction, training rows, validation rows, the training groups taken) of each grouped fold and share: the
    shares of a fold are prefixes of one order of its training groups that alternates between ``strata`` (classes,
    terrains), each at least a group of every stratum the fold's training side has."""
    rng = np.random.default_rng(seed)
    for train, valid in grouped_folds(strata, groups, folds, seed):
        order = class_interleaved(groups[train], strata[train], rng)
        least = len(np.unique(strata[train]))
        for f in fractions:
            chosen = order[: max(least, int(np.ceil(f * len(order))))]
            yield f, train[np.isin(groups[train], chosen)], valid, chosen


def summarise(per: dict[float, list[dict]], folds: int) -> dict:
    """Each share's scores as their mean and standard deviation over the folds."""
    points = []
    for f, found in per.items():
        point = {"fraction": f}
        for key in found[0]:
            values = np.array([r[key] for r in found], float)
            if np.isnan(values).any():  # no sample times: no minutes (JSON has no NaN)
                point[f"{key}_mean"] = point[f"{key}_std"] = None
                continue
            point[f"{key}_mean"], point[f"{key}_std"] = float(values.mean()), float(values.std())
        points.append(point)
    return {"folds": folds, "points": points}


def learning_curve(
    make,
    X: np.ndarray,
    y: np.ndarray,
    groups: np.ndarray,
    n_classes: int,
    time: np.ndarray | None = None,
    seed: int = 0,
    folds: int = CURVE_FOLDS,
) -> dict:
    """Per share of the training groups: the groups and minutes it holds, and the accuracy, balanced accuracy and
    macro-F1 on each fold's validation side (mean and standard deviation over the folds), beside the majority
    class of the same training samples. ``make()``: a fresh classifier; ``time``: each sample's time in its group
    [s], for the minutes."""
    per: dict[float, list[dict]] = {}
    for f, rows, valid, chosen in shares(groups, y, seed, folds):
        est = make()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            est.fit(X[rows], y[rows], groups=groups[rows])
        scores = class_metrics(y[valid], est.predict(X[valid]))
        majority = baseline_metrics(y[rows], y[valid], n_classes)["accuracy"]
        minutes = _seconds(time, groups, chosen) / 60
        per.setdefault(f, []).append(
            {**scores, "majority_accuracy": majority, "groups": len(chosen), "minutes": minutes}
        )
    return summarise(per, folds)
