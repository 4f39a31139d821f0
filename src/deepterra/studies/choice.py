"""``--model auto``: a study's candidates compared on the user's own training data, never on ours.

Each candidate is a model, the input it reads and the study settings it changes (the window of terrain from
proprioception). They are compared on :data:`INNER_FOLDS` grouped inner folds of the data ``fit`` is given — whole
runs, experiments or sessions on one side, or where there are too few of them, blocks of :data:`BLOCK_SECONDS` of
each run — never windows at random. So that the whole choice costs about :data:`BUDGET` times one fit, the inner
fits read a thinned share of the samples (every k-th of each group, which for overlapping windows is a longer
stride). The choice is the highest inner accuracy, ties to the lower log-loss; the table, the choice and the
majority class's accuracy on the same folds are saved with the model (``model.json``'s ``auto``, ``deepterra
describe``) and printed by ``fit``.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from ..errors import DeepterraError
from ..evaluation.protocol import baseline_metrics, class_metrics
from ..models.splits import grouped_folds
from ..progress import progress_bar

AUTO = "auto"
INNER_FOLDS = 3
#: The inner fits together train on at most this many times the samples of the fit on all that follows them.
INNER_SHARE = 2.0
#: ``fit --model auto`` costs about this many fits on all (the inner fits, then the chosen one's).
BUDGET = 1 + INNER_SHARE
#: Where a study's groups are fewer than the folds: blocks of this many seconds of each run are the groups.
BLOCK_SECONDS = 30.0
#: Samples an inner fit reads at the least, thinned or not (a small data set is not thinned).
MIN_INNER = 2000
AUTO_HELP = (
    f"auto: the study's candidates compared on {INNER_FOLDS} grouped inner folds of your data (runs, experiments or "
    f"sessions; else {BLOCK_SECONDS:g} s blocks of each run), the best trained on all: about {BUDGET:g}x one fit on "
    f"large data (the inner fits read a thinned share of the samples; under {MIN_INNER} samples they read all)"
)


@dataclass(frozen=True)
class Candidate:
    """A model, its input and the study settings it changes (``{"window": "3s"}``)."""

    model: str
    input: str
    settings: dict = field(default_factory=dict)

    @property
    def name(self) -> str:
        extra = "".join(f" · {k} {v}" for k, v in self.settings.items())
        return f"{self.model} · {self.input}{extra}"

    def to_dict(self) -> dict:
        return {"model": self.model, "input": self.input, "settings": dict(self.settings), "name": self.name}


def inner_groups(groups: np.ndarray, runs: np.ndarray, time: np.ndarray) -> tuple[np.ndarray, str]:
    """The groups the inner folds keep apart: the study's where there are :data:`INNER_FOLDS` or more, else blocks
    of :data:`BLOCK_SECONDS` of each run (said in the table's ``groups``)."""
    if len(np.unique(groups)) >= INNER_FOLDS:
        return groups, "the study's groups"
    blocks = np.array([f"{r}#{int(t // BLOCK_SECONDS)}" for r, t in zip(runs, time)], dtype=object)
    return blocks, f"blocks of {BLOCK_SECONDS:g} s of each run"


def thinned(groups: np.ndarray, every: int) -> np.ndarray:
    """Every ``every``-th sample of each group, in order (indices)."""
    if every <= 1:
        return np.arange(len(groups))
    rank = np.zeros(len(groups), int)
    for g in np.unique(groups):
        at = np.flatnonzero(groups == g)
        rank[at] = np.arange(len(at))
    return np.flatnonzero(rank % every == 0)


def _log_loss(proba: np.ndarray, y: np.ndarray) -> float:
    picked = np.clip(proba[np.arange(len(y)), y], 1e-12, 1.0)
    return float(-np.log(picked).mean())


def choose(study, ds, classes: list[str], candidates: list[Candidate], make, seed: int, show_progress: bool):
    """(the chosen candidate, the report saved with the model): every candidate's pooled inner-fold scores, the
    majority class's on the same folds, the groups and the thinning. ``make(model, input)`` is a fresh estimator."""
    if not candidates:
        raise DeepterraError(f"{study.name}: no candidate for auto")
    t0 = time.perf_counter()
    by_settings: dict[tuple, list[Candidate]] = {}
    for c in candidates:
        by_settings.setdefault(tuple(sorted(c.settings.items())), []).append(c)
    rows, where, every = [], "", None
    with progress_bar(show_progress) as bar:
        task = bar.add_task("auto: comparing candidates on grouped inner folds", total=len(candidates) * INNER_FOLDS)
        for settings, group in by_settings.items():
            variant = study.variant(**dict(settings))
            cut = variant.thinned(every) if every and every > 1 else None  # the first settings set the thinning
            variant = cut or variant
            built = {}
            for c in group:
                if c.input not in built:
                    built[c.input] = variant.build(ds, c.input)
                inp = built[c.input]
                y = variant.labels(inp, classes)
                groups, where = inner_groups(variant.groups(inp), inp.runs, inp.time)
                if every is None:
                    share = INNER_SHARE * len(y) * INNER_FOLDS / (len(candidates) * (INNER_FOLDS - 1))
                    every = max(1, int(np.ceil(len(y) / max(share, MIN_INNER))))
                keep = np.arange(len(y)) if cut is not None else thinned(groups, every)
                X, yk, gk = inp.X[keep], y[keep], groups[keep]
                probe = make(c.model, c.input)
                if hasattr(probe, "features"):  # a classical model's features once, not once a fold
                    X = probe.features(X)
                folds = grouped_folds(yk, gk, INNER_FOLDS, seed)
                proba = np.zeros((len(yk), len(classes)))
                base = []
                for train, valid in folds:
                    bar.update(task, description=f"auto: {c.name}")
                    est = make(c.model, c.input)
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore")
                        est.fit(X[train], yk[train], groups=gk[train])
                    proba[valid] = est.predict_proba(X[valid])
                    base.append(baseline_metrics(yk[train], yk[valid], len(classes)) | {"n": len(valid)})
                    bar.advance(task)
                scores = class_metrics(yk, proba.argmax(1))
                n = sum(b["n"] for b in base)
                rows.append(
                    {
                        **c.to_dict(),
                        **scores,
                        "log_loss": _log_loss(proba, yk),
                        "majority_accuracy": sum(b["accuracy"] * b["n"] for b in base) / n,
                        "n": int(len(yk)),
                    }
                )
    best = max(rows, key=lambda r: (round(r["accuracy"], 4), -r["log_loss"]))
    chosen = next(c for c in candidates if c.name == best["name"])
    report = {
        "choice": chosen.to_dict(),
        "table": rows,
        "expected": {k: best[k] for k in ("accuracy", "balanced_accuracy", "macro_f1", "majority_accuracy")},
        "folds": INNER_FOLDS,
        "groups": where,
        "thinned_every": every,
        "seconds": time.perf_counter() - t0,
    }
    return chosen, report


def report_lines(report: dict, unit: str = "samples") -> list[str]:
    """The table, the choice and what to expect, as ``fit`` prints them."""
    thin = f", every {report['thinned_every']}th of the {unit}" if report["thinned_every"] > 1 else ""
    lines = [f"auto: {len(report['table'])} candidates on {report['folds']} inner folds by {report['groups']}{thin}:"]
    for r in sorted(report["table"], key=lambda r: -r["accuracy"]):
        lines.append(
            f"  {r['name']:<32} accuracy {100 * r['accuracy']:5.1f} %  balanced {100 * r['balanced_accuracy']:5.1f} %  "
            f"macro-F1 {100 * r['macro_f1']:5.1f} %  log-loss {r['log_loss']:.3f}"
        )
    best = report["expected"]
    lines.append(
        f"auto chose {report['choice']['name']}: expect about {100 * best['accuracy']:.1f} % on new data like these "
        f"(inner validation; balanced {100 * best['balanced_accuracy']:.1f} %), against "
        f"{100 * best['majority_accuracy']:.1f} % for the majority class ({report['seconds']:.0f} s)"
    )
    return lines
