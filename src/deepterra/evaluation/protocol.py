"""The paper's hold-out protocol, and a leak-free grouped variant of it.

Ten independent runs cycle the test fraction through 0.3, 0.4, 0.5 (70/30, 60/40, 50/50);
each run draws a fresh stratified split, fits a fresh model and scores it on the held-out part.
``random`` splits samples (the paper's); ``grouped`` keeps every group (a run, session or
source image) on one side, so neighbouring, strongly correlated samples never straddle it;
``leave-one-out`` holds out each group in turn (e.g. each terrain), one run per group; ``stratified-folds``
deals whole groups into five class-stratified folds and tests each fold once (BorealTC's published protocol,
where the groups are 5-second partitions of the experiments, so one drive sits on both sides).

Every run records accuracy, balanced accuracy and macro-F1 with the majority-class baseline (the training
side's most frequent class, answered always) beside them; classifiers also the expected calibration error,
a reliability histogram of their probabilities (and both before calibration, where the model calibrates) and their
selective accuracy (on the most confident 50 %, 80 % and all answers, and the area under the risk-coverage curve);
regressors (a continuous target) MAE, RMSE and R², and the class metrics of the classes their predictions fall in.

Open set (:func:`open_set`): run i leaves class i mod K out of its training side and asks how well the
unknown score (1 − the top class probability) tells that class's test samples from the known ones (AUROC); where the
model has a feature space (a feature-vector input, or a net's own features) also the distance to the nearest known
training samples, and what the threshold a saved model would keep does on the test side
(:mod:`deepterra.models.novelty`).
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..errors import DeepterraError  # scikit-learn loads where a function needs it: the CLI reads this module
from ..models.novelty import FEATURE_SCORE, attach_novelty, unknown_score
from .drives import DriveScores, pool_drives
from .runner import SERIAL, Runner

TEST_FRACTIONS = (0.3, 0.4, 0.5)
SPLITS = ("grouped", "random", "leave-one-out", "stratified-folds")
FOLDS = 5
RELIABILITY_BINS = 10


@dataclass(frozen=True)
class Protocol:
    runs: int = 10
    test_fractions: tuple[float, ...] = TEST_FRACTIONS
    split: str = "grouped"
    seed: int = 0

    def __post_init__(self):
        if self.split not in SPLITS:
            raise DeepterraError(f"split {self.split!r}: expected one of {', '.join(SPLITS)}", parameter="split")
        if self.runs < 1:
            raise DeepterraError(f"runs {self.runs}: expected at least 1", parameter="runs")
        if not all(0 < f < 1 for f in self.test_fractions):
            raise DeepterraError(f"test fractions must lie in (0, 1), got {self.test_fractions}")

    def fraction(self, i: int) -> float:
        return self.test_fractions[i % len(self.test_fractions)]

    def to_dict(self) -> dict:
        return {"runs": self.runs, "test_fractions": list(self.test_fractions), "split": self.split, "seed": self.seed}

    def held_out(self, groups: np.ndarray | None) -> list[str] | None:
        """The group each leave-one-out run holds out, in run order."""
        return [str(g) for g in np.unique(groups)] if self.split == "leave-one-out" else None

    def splits(self, y: np.ndarray, groups: np.ndarray | None) -> list[tuple[np.ndarray, np.ndarray]]:
        """(train, test) indices of every run; the same for every model and input."""
        from sklearn.model_selection import StratifiedGroupKFold, StratifiedShuffleSplit

        if self.split == "leave-one-out":
            if groups is None or len(np.unique(groups)) < 2:
                raise DeepterraError("leave-one-out needs at least 2 groups (e.g. terrains) in the data")
            return [(np.flatnonzero(groups != g), np.flatnonzero(groups == g)) for g in np.unique(groups)]
        if self.split == "stratified-folds":
            folds = StratifiedGroupKFold(n_splits=FOLDS, shuffle=True, random_state=self.seed)
            return list(folds.split(np.zeros(len(y)), y, groups))
        out = []
        for i in range(self.runs):
            seed = self.seed + i
            if self.split == "random":
                sss = StratifiedShuffleSplit(n_splits=1, test_size=self.fraction(i), random_state=seed)
                out.append(next(sss.split(np.zeros(len(y)), y)))
            else:
                if groups is None:
                    raise DeepterraError("grouped split needs groups (runs, sessions or source images)")
                out.append(stratified_group_split(y, groups, self.fraction(i), seed))
        return out


def stratified_group_split(
    y: np.ndarray, groups: np.ndarray, test_fraction: float, seed: int, candidates: int = 50
) -> tuple[np.ndarray, np.ndarray]:
    """Whole groups to the test side until it holds ``test_fraction`` of the samples; of
    ``candidates`` random group orders, keep the one whose class mix best matches the whole."""
    uniq, inverse = np.unique(groups, return_inverse=True)
    if len(uniq) < 2:
        raise DeepterraError(f"grouped split needs at least 2 groups, the data has {len(uniq)}")
    k = int(y.max()) + 1
    counts = np.zeros((len(uniq), k))
    np.add.at(counts, (inverse, y), 1)
    total = counts.sum(0)
    target = test_fraction * total.sum()
    rng = np.random.default_rng(seed)
    best, best_score = None, np.inf
    for _ in range(candidates):
        order = rng.permutation(len(uniq))
        cum = np.cumsum(counts[order].sum(1))
        n_test = int(np.searchsorted(cum, target)) + 1
        n_test = min(max(n_test, 1), len(uniq) - 1)
        test_counts = counts[order[:n_test]].sum(0)
        mix = test_counts / max(test_counts.sum(), 1)
        train_counts = total - test_counts
        score = np.abs(mix - total / total.sum()).sum() + abs(test_counts.sum() - target) / total.sum()
        score += 10.0 * ((train_counts == 0) & (total > 0)).sum()  # every class must be learnable
        if score < best_score:
            best, best_score = order[:n_test], score
    test_mask = np.isin(inverse, best)
    return np.flatnonzero(~test_mask), np.flatnonzero(test_mask)


def class_metrics(y: np.ndarray, pred: np.ndarray) -> dict:
    """Accuracy, balanced accuracy (mean recall over the classes present) and macro-F1 (over the classes
    present in truth or prediction)."""
    from sklearn.metrics import balanced_accuracy_score, f1_score

    labels = np.union1d(np.unique(y), np.unique(pred))
    with warnings.catch_warnings():  # a held-out group may lack a class the model predicts: that is the point
        warnings.simplefilter("ignore", UserWarning)
        balanced = float(balanced_accuracy_score(y, pred)) if len(np.unique(y)) > 1 else float((pred == y).mean())
    return {
        "accuracy": float((pred == y).mean()),
        "balanced_accuracy": balanced,
        "macro_f1": float(f1_score(y, pred, labels=labels, average="macro", zero_division=0)),
    }


def baseline_metrics(y_train: np.ndarray, y_test: np.ndarray, n_classes: int) -> dict:
    """The always-answer-the-training-majority baseline's class metrics on the test side."""
    majority = np.bincount(y_train, minlength=n_classes).argmax()
    return class_metrics(y_test, np.full(len(y_test), majority))


def reliability(proba: np.ndarray, y: np.ndarray, bins: int = RELIABILITY_BINS) -> dict:
    """Counts, correct answers and summed confidence per equal-width bin of the top-class probability."""
    conf = proba.max(axis=1)
    correct = proba.argmax(axis=1) == y
    b = np.minimum((conf * bins).astype(int), bins - 1)
    return {
        "count": np.bincount(b, minlength=bins).tolist(),
        "correct": np.bincount(b, weights=correct, minlength=bins).tolist(),
        "confidence": np.bincount(b, weights=conf, minlength=bins).tolist(),
    }


#: Coverages of the selective accuracy: the most confident half, 80 %, and every answer.
COVERAGES = (0.5, 0.8, 1.0)
#: Points of the risk-coverage curve each run keeps (coverage 5 %, 10 %, …, 100 %).
CURVE_POINTS = 20


def _accuracy_at(hits: np.ndarray, coverage: float) -> float:
    m = max(int(round(coverage * len(hits))), 1)
    return float(hits[m - 1] / m)


def selective_scores(proba: np.ndarray, y: np.ndarray) -> tuple[dict, list[float]]:
    """Accuracy on the most confident ``c`` of the samples for each coverage c (``selective_<c>``) and the area under
    the risk-coverage curve (``aurc``: the mean, over k = 1..n, of the error rate of the k most confident answers;
    lower is better); and the curve itself, the accuracy on the surest 5 %, 10 %, …, 100 %. Ties in confidence keep
    the samples' order."""
    order = np.argsort(-proba.max(axis=1), kind="stable")
    hits = np.cumsum((proba.argmax(axis=1) == y)[order])
    metrics = {f"selective_{c:g}": _accuracy_at(hits, c) for c in COVERAGES}
    metrics["aurc"] = float(np.mean(1 - hits / np.arange(1, len(y) + 1)))
    return metrics, [_accuracy_at(hits, (i + 1) / CURVE_POINTS) for i in range(CURVE_POINTS)]


def expected_calibration_error(rel: dict) -> float:
    """Sum over bins of (share of samples) x |accuracy - mean confidence|."""
    n = np.asarray(rel["count"], float)
    gap = np.abs(np.asarray(rel["correct"]) - np.asarray(rel["confidence"]))  # n_b * |acc_b - conf_b|
    return float(gap.sum() / max(n.sum(), 1))


def regression_metrics(truth: np.ndarray, pred: np.ndarray) -> dict:
    err = pred - truth
    ss = float(((truth - truth.mean()) ** 2).sum())
    return {
        "mae": float(np.abs(err).mean()),
        "rmse": float(np.sqrt((err**2).mean())),
        "r2": float(1 - (err**2).sum() / ss) if ss > 0 else float("nan"),
    }


@dataclass
class RunRecord:
    """One run: its confusion matrix, metrics (see :func:`class_metrics` and :func:`regression_metrics`),
    the baseline's metrics, a reliability histogram (classifiers) and timings."""

    confusion: np.ndarray
    metrics: dict
    baseline: dict
    train_seconds: float
    test_seconds: float
    history: dict | None = None
    reliability: dict | None = None
    drives: dict | None = None  # per-drive scores (see .drives), where the study asks for them
    selective: list[float] | None = None  # the risk-coverage curve (classifiers; see selective_scores)
    uncalibrated_reliability: dict | None = None  # the reliability before calibration, where the model calibrates
    choice: dict | None = None  # what a model that chooses among candidates chose, and its inner scores (auto)

    @property
    def accuracy(self) -> float:
        return self.metrics["accuracy"]

    def to_dict(self) -> dict:
        return {
            "accuracy": self.accuracy,
            "metrics": self.metrics,
            "baseline": self.baseline,
            "confusion": np.asarray(self.confusion).tolist(),
            "reliability": self.reliability,
            "train_seconds": self.train_seconds,
            "test_seconds": self.test_seconds,
            "history": self.history,
            "drives": self.drives,
            "selective": self.selective,
            "uncalibrated_reliability": self.uncalibrated_reliability,
            "choice": self.choice,
        }

    @classmethod
    def from_dict(cls, d: dict) -> RunRecord:
        return cls(
            np.asarray(d["confusion"]),
            d["metrics"],
            d["baseline"],
            d["train_seconds"],
            d["test_seconds"],
            d["history"],
            d.get("reliability"),
            d.get("drives"),
            d.get("selective"),
            d.get("uncalibrated_reliability"),
            d.get("choice"),
        )


def _mean_std(values) -> tuple[float, float]:
    a = np.asarray(values, dtype=float)
    return float(np.nanmean(a)), float(np.nanstd(a))


@dataclass
class Evaluation:
    """All runs of one (model, input); ``to_dict`` gives the results.json entry."""

    model: str
    input: str
    n_classes: int
    records: list[RunRecord] = field(default_factory=list)
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        acc = np.array([r.accuracy for r in self.records])
        hist = [r.history for r in self.records if r.history]
        out = {
            "model": self.model,
            "input": self.input,
            "accuracy_mean": float(acc.mean()),
            "accuracy_std": float(acc.std()),
            "accuracies": acc.tolist(),
        }
        for key in self.records[0].metrics:
            if key != "accuracy":
                out[f"{key}_mean"], out[f"{key}_std"] = _mean_std([r.metrics.get(key, np.nan) for r in self.records])
        out["baseline"] = {k: _mean_std([r.baseline[k] for r in self.records])[0] for k in self.records[0].baseline}
        if "aurc" in self.records[0].metrics:
            out["selective_accuracy"] = {f"{c:.1f}": out[f"selective_{c:g}_mean"] for c in COVERAGES}
        curves = [r.selective for r in self.records if r.selective]
        if curves:
            out["risk_coverage"] = {
                "coverage": [(i + 1) / CURVE_POINTS for i in range(CURVE_POINTS)],
                "accuracy": np.mean(curves, axis=0).tolist(),
            }
        for key in ("reliability", "uncalibrated_reliability"):
            rel = [getattr(r, key) for r in self.records if getattr(r, key)]
            if rel:
                out[key] = {k: np.sum([r[k] for r in rel], axis=0).tolist() for k in rel[0]}
        out.update(
            {
                "runs": [r.metrics for r in self.records],
                "confusion": np.sum([r.confusion for r in self.records], axis=0).astype(int).tolist(),
                "train_seconds": [r.train_seconds for r in self.records],
                "test_seconds": [r.test_seconds for r in self.records],
                "history": _mean_history(hist) if hist else None,
                **self.extra,
            }
        )
        choices = [r.choice for r in self.records if r.choice]
        if choices:
            out["choices"] = choices
            out["chosen"] = {
                c: sum(r["choice"] == c for r in choices) for c in dict.fromkeys(r["choice"] for r in choices)
            }
        drives = [r.drives for r in self.records if r.drives]
        if drives:
            out["drives"] = pool_drives(drives)
        return out


def _mean_history(hist: list[dict]) -> dict:
    """Per-epoch mean and std over runs of each recorded curve."""
    out = {"epoch": max((h["epoch"] for h in hist), key=len)}
    for key in hist[0]:
        if key == "epoch":
            continue
        arr = np.full((len(hist), len(out["epoch"])), np.nan)  # a run that stopped early has a shorter curve:
        for row, h in zip(arr, hist):  # later epochs average the runs that reached them
            row[: len(h[key])] = h[key]
        out[key], out[f"{key}_std"] = np.nanmean(arr, 0).tolist(), np.nanstd(arr, 0).tolist()
    return out


class RunStore:
    """Where finished runs are kept so an interrupted evaluation resumes (see ``deepterra.app.reproduce``)."""

    def get(self, model: str, input: str, run: int) -> RunRecord | None:
        return None

    def put(self, model: str, input: str, run: int, record: RunRecord) -> None:
        pass


@dataclass(frozen=True)
class RunTask:
    """Everything one run needs, so that it can run in another process."""

    make_model: Callable[[int], object]
    run: int
    X: np.ndarray
    y: np.ndarray
    train: np.ndarray
    test: np.ndarray
    n_classes: int
    target: np.ndarray | None = None
    classify: Callable[[np.ndarray], np.ndarray] | None = None
    groups: np.ndarray | None = None
    drives: DriveScores | None = None


def fit_and_score(task: RunTask) -> RunRecord:
    """Fit a fresh model (seeded by the run number) on the training side and score it on the test side."""
    from sklearn.metrics import confusion_matrix

    X, y, tr, te, target = task.X, task.y, task.train, task.test, task.target
    est = task.make_model(task.run)
    fit_on = y if target is None else target
    t0 = time.perf_counter()
    est.fit(X[tr], fit_on[tr], eval_set=(X[te], fit_on[te]), groups=None if task.groups is None else task.groups[tr])
    t1 = time.perf_counter()
    values = est.predict(X[te])
    t2 = time.perf_counter()  # test time: the predictions only (the probabilities below are for calibration)
    rel = raw_rel = drives = selective = None
    if target is None:
        pred = values
        raw = est.raw_proba(X[te])
        proba = est.calibrated(raw)
        rel = reliability(proba, y[te])
        raw_rel = None if est.calibrator_ is None else reliability(raw, y[te])
        selected, selective = selective_scores(proba, y[te])
        drives = task.drives(te, y[te], proba, class_metrics) if task.drives else None
    else:
        pred = task.classify(np.clip(values, 0.0, 1.0))
    metrics = class_metrics(y[te], pred)
    if target is None:
        metrics["ece"] = expected_calibration_error(rel)
        if raw_rel is not None:
            metrics["ece_uncalibrated"] = expected_calibration_error(raw_rel)
        metrics.update(selected)
    else:
        metrics.update(regression_metrics(target[te], values))
    return RunRecord(
        confusion=confusion_matrix(y[te], pred, labels=np.arange(task.n_classes)),
        metrics=metrics,
        baseline=baseline_metrics(y[tr], y[te], task.n_classes),
        train_seconds=t1 - t0,
        test_seconds=t2 - t1,
        history=getattr(est, "history_", None),
        reliability=rel,
        drives=drives,
        selective=selective,
        uncalibrated_reliability=raw_rel,
        choice=model_choice(est),
    )


def model_choice(est) -> dict | None:
    """What a model that chooses among candidates on its inner split chose (``choice_``), with the scores it chose
    by (``inner_``) and the candidates it left out; None for any other model."""
    if not hasattr(est, "choice_"):
        return None
    return {"choice": est.choice_, **est.inner_, "left_out": est.left_out_}


def evaluate(
    make_model: Callable[[int], object],
    X: np.ndarray,
    y: np.ndarray,
    splits: list[tuple[np.ndarray, np.ndarray]],
    n_classes: int,
    model: str,
    input: str,
    on_run: Callable[[int], None] | None = None,
    store: RunStore | None = None,
    target: np.ndarray | None = None,
    classify: Callable[[np.ndarray], np.ndarray] | None = None,
    groups: np.ndarray | None = None,
    runner: Runner = SERIAL,
    drives: DriveScores | None = None,
) -> Evaluation:
    """Fit and score a fresh model (seeded by run number) on every split; runs in ``store`` are reused, the
    others go to ``runner`` (serial, local processes or a cluster) and are stored as each finishes.

    With ``target`` (a continuous value per sample) the models are regressors fitted on it; ``classify`` turns
    their predictions into the classes ``y`` counts, so both framings are scored alike. ``groups`` go to each fit
    with its training side, so a model's inner validation split is leak-free as the protocol's. ``drives`` adds each
    run's per-drive scores (:class:`.drives.DriveScores`)."""
    ev = Evaluation(model=model, input=input, n_classes=n_classes)
    store = store or RunStore()
    records = {i: store.get(model, input, i) for i in range(len(splits))}
    for i, record in records.items():
        if record is not None and on_run:
            on_run(i)
    todo = [
        RunTask(make_model, i, X, y, tr, te, n_classes, target, classify, groups, drives)
        for i, (tr, te) in enumerate(splits)
        if records[i] is None
    ]
    for task, record in zip(todo, runner.map(fit_and_score, todo)):
        store.put(model, input, task.run, record)
        records[task.run] = record
        if on_run:
            on_run(task.run)
    ev.records = [records[i] for i in range(len(splits))]
    return ev


def open_set(
    make_model: Callable[[int], object],
    X: np.ndarray,
    y: np.ndarray,
    splits: list[tuple[np.ndarray, np.ndarray]],
    n_classes: int,
    on_run: Callable[[int], None] | None = None,
    groups: np.ndarray | None = None,
) -> dict:
    """Leave one class out: run i fits a fresh model on its training side without class i mod K, then scores
    :func:`unknown_score` on the whole test side; the AUROC of that score for "is the left-out class" (0.5 is
    chance), and the accuracy on the known classes. A model with a feature space (see
    :func:`deepterra.models.novelty.attach_novelty`) also gets the AUROC of the distance to the same known training
    samples there (``feature_auroc``), and, at the threshold it chose on its inner split, the share of the left-out
    class called unknown (``detected``) and of known test samples (``false_alarm``). A run whose test side lacks the
    class records ``None``."""
    from sklearn.metrics import roc_auc_score

    held, aurocs, known = [], [], []
    feature = {"feature_auroc": [], "detected": [], "false_alarm": []}
    for i, (tr, te) in enumerate(splits):
        k = i % n_classes
        tr = tr[y[tr] != k]
        est = make_model(i)
        train_groups = None if groups is None else groups[tr]
        est.fit(X[tr], y[tr], groups=train_groups)
        attach_novelty(est, X[tr], y[tr], train_groups, seed=i)
        proba, distance = est.predict_unknown(X[te])
        novel = y[te] == k
        held.append(k)
        scorable = 0 < novel.sum() < len(novel)
        aurocs.append(float(roc_auc_score(novel, unknown_score(proba))) if scorable else None)
        if est.novelty_ is not None:
            threshold = est.novelty_.threshold
            flagged = distance > threshold if threshold is not None else None
            feature["feature_auroc"].append(float(roc_auc_score(novel, distance)) if scorable else None)
            feature["detected"].append(float(flagged[novel].mean()) if flagged is not None and novel.any() else None)
            feature["false_alarm"].append(
                float(flagged[~novel].mean()) if flagged is not None and (~novel).any() else None
            )
        known.append(float((proba[~novel].argmax(1) == y[te][~novel]).mean()) if (~novel).any() else None)
        if on_run:
            on_run(i)
    out = {
        "score": "1 - max probability",
        "held_out_class": held,
        "auroc": aurocs,
        **_mean_std_valid("auroc", aurocs),
        "known_accuracy": known,
    }
    if feature["feature_auroc"]:
        out["feature_score"] = FEATURE_SCORE
        for key, values in feature.items():
            out.update({key: values, **_mean_std_valid(key, values)})
    return out


def _mean_std_valid(key: str, values: list) -> dict:
    valid = [v for v in values if v is not None]
    return {
        f"{key}_mean": float(np.mean(valid)) if valid else None,
        f"{key}_std": float(np.std(valid)) if valid else None,
    }
