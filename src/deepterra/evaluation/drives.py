"""Scores per drive: how each held-out drive (experiment, run) fared, and the answer smoothed along a drive.

Window accuracy counts every window alike, so a model that sends one whole drive to the wrong class and the
rest right reads as "80 %" without saying which drive failed. :class:`DriveScores` adds to each run, beside
the window figures and never mixed into them:

* ``per_group``: each test drive's class, accuracy and its windows' predicted classes in time order;
* ``smoothed`` (with ``smooth_seconds``): the class metrics of the **causally smoothed** answer, the mean of the
  drive's window probabilities since at most ``smooth_seconds`` ago: the terrain the robot has been driving on,
  which is what :class:`deepterra.online.OnlineTerrainEstimator` answers with ``smooth``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def smooth_proba(proba: np.ndarray, groups: np.ndarray, time: np.ndarray, seconds: float) -> np.ndarray:
    """Each row replaced by the mean of its group's rows with time in (t - seconds, t]: past windows only."""
    out = np.empty_like(proba, dtype=float)
    for g in np.unique(groups):
        idx = np.flatnonzero(groups == g)
        idx = idx[np.argsort(time[idx], kind="stable")]
        t = time[idx]
        csum = np.concatenate([np.zeros((1, proba.shape[1])), np.cumsum(proba[idx], axis=0)])
        hi = np.arange(1, len(idx) + 1)
        lo = np.searchsorted(t, t - seconds, side="right")
        out[idx] = (csum[hi] - csum[lo]) / (hi - lo)[:, None]
    return out


@dataclass(frozen=True)
class DriveScores:
    """What one run adds per drive: ``groups`` and ``time`` (window end, s) of every sample of the data set."""

    groups: np.ndarray
    time: np.ndarray
    smooth_seconds: float | None = None

    def __call__(self, test: np.ndarray, y: np.ndarray, proba: np.ndarray, metrics) -> dict:
        """``metrics(y, pred)``: the class metrics the window figures use."""
        groups, time = self.groups[test], self.time[test]
        pred = proba.argmax(axis=1)
        per_group = {}
        for g in np.unique(groups):
            idx = np.flatnonzero(groups == g)
            idx = idx[np.argsort(time[idx], kind="stable")]
            per_group[str(g)] = {
                "class": int(np.bincount(y[idx]).argmax()),
                "n": int(len(idx)),
                "accuracy": float((pred[idx] == y[idx]).mean()),
                "pred": pred[idx].tolist(),
            }
        out = {"per_group": per_group, "smooth_seconds": self.smooth_seconds}
        if self.smooth_seconds:
            smoothed = smooth_proba(proba, groups, time, self.smooth_seconds).argmax(axis=1)
            out["smoothed"] = metrics(y, smoothed)
        return out


def pool_drives(records: list[dict]) -> dict:
    """The runs' drive scores as one results entry: each drive's accuracy over the runs that held it out (and its
    windows' predictions from the first of them), and the smoothed metrics' mean and spread."""
    groups: dict[str, dict] = {}
    for rec in records:
        for g, d in rec["per_group"].items():
            entry = groups.setdefault(g, {"class": d["class"], "runs": 0, "n": 0, "correct": 0.0, "pred": d["pred"]})
            entry["runs"] += 1
            entry["n"] += d["n"]
            entry["correct"] += d["accuracy"] * d["n"]
    per_group = {
        g: {"class": e["class"], "runs": e["runs"], "accuracy": e["correct"] / e["n"], "pred": e["pred"]}
        for g, e in sorted(groups.items())
    }
    out = {"per_group": per_group}
    smooth_seconds = records[0].get("smooth_seconds")
    if smooth_seconds:
        runs = [rec["smoothed"] for rec in records]
        out["smoothed"] = {
            "seconds": smooth_seconds,
            "runs": runs,
            **{
                f"{k}_{stat}": float(fn([r[k] for r in runs]))
                for k in runs[0]
                for stat, fn in (("mean", np.mean), ("std", np.std))
            },
        }
    return out
