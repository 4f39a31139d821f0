"""The inner splits of a training side, held out where they cannot leak: the one a net picks its epoch and calibrates
on, the grouped folds whose probes calibrate the other models, the one that sets the unknown score's threshold and
the one ``auto`` chooses on. Groups (sessions, experiments, source images) stay on one side."""

from __future__ import annotations

import numpy as np

#: Share of the training side a net leaves out to calibrate on (and to pick its best epoch).
CALIBRATION_FRACTION = 0.2


def inner_split(y: np.ndarray, groups, share: float, seed: int, stratify: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """(train, validation) indices of a training side, ``share`` of it held out; groups (sessions, experiments, source
    images) stay on one side where there are two or more, class-stratified where every class has samples enough. Of
    the grouped folds, the one whose validation side holds the most classes, then the nearest to ``share``: with
    few groups a class (its drives) can miss one fold, and a validation split without it calibrates for the rest."""
    from sklearn import model_selection as ms

    idx = np.arange(len(y))
    classes = y if stratify and np.asarray(y).ndim == 1 else None
    present, counts = np.unique(classes, return_counts=True) if classes is not None else ([], [0])
    if min(counts) < 2 or share * len(y) < len(present):
        classes = None  # too few samples to stratify: a class with one, or fewer validation samples than classes
    if groups is not None and len(np.unique(groups)) >= 2:
        folds = min(max(2, round(1 / share)), len(np.unique(groups)))
        if classes is not None:
            folds = max(2, min(folds, int(min(counts))))  # no more folds than the rarest class has samples
        kind = (
            ms.GroupKFold(folds, shuffle=True, random_state=seed)
            if classes is None
            else ms.StratifiedGroupKFold(folds, shuffle=True, random_state=seed)
        )
        folds = kind.split(idx, classes, groups)
        if classes is None:
            return next(folds)
        return max(folds, key=lambda tv: (len(np.unique(classes[tv[1]])), -abs(len(tv[1]) / len(y) - share)))
    kind = ms.ShuffleSplit if classes is None else ms.StratifiedShuffleSplit
    return next(kind(1, test_size=share, random_state=seed).split(idx, classes))


def grouped_folds(y: np.ndarray, groups, folds: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """``folds`` (train, validation) index pairs whose validation sides cover the training side once; groups stay on
    one side where there are two or more (then no more folds than groups), class-stratified where the rarest class
    has a sample for every fold."""
    from sklearn import model_selection as ms

    idx, y = np.arange(len(y)), np.asarray(y)
    counts = np.unique(y, return_counts=True)[1] if y.ndim == 1 else [0]
    n_groups = len(np.unique(groups)) if groups is not None else 0
    folds = max(2, min(folds, n_groups)) if n_groups >= 2 else max(2, min(folds, len(y)))
    stratify = min(counts) >= folds
    if n_groups >= 2:
        kind = ms.StratifiedGroupKFold if stratify else ms.GroupKFold
        return list(kind(folds, shuffle=True, random_state=seed).split(idx, y if stratify else None, groups))
    kind = ms.StratifiedKFold if stratify else ms.KFold
    return list(kind(folds, shuffle=True, random_state=seed).split(idx, y if stratify else None))
