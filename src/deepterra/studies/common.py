"""What every study shares: running the protocol over (model, input) pairs, writing results."""

from __future__ import annotations

import time
from contextlib import nullcontext
from functools import partial
from pathlib import Path

import numpy as np

from ..documents import StudyResults
from ..errors import DeepterraError
from ..evaluation.protocol import Protocol, evaluate, open_set
from ..evaluation.runner import SERIAL, Runner
from ..models import create
from ..models.calibration import CALIBRATION_FOLDS, check_method
from ..models.compute import resolve_precision
from ..paths import staged_dir
from ..progress import progress_bar
from ..provenance import environment
from .options import RunOptions


def check_fit_options(precision: str, device: str, calibration: str) -> None:
    """What a run or fit is told, refused before any work: bf16 where the hardware lacks it, an unknown calibration."""
    resolve_precision(precision, device)
    check_method(calibration)


def make_factory(
    name: str, n_classes: int, seed: int, options: RunOptions | None = None, task: str = "classify", **params
):
    """Run i gets seed + i; nets get the run options' epoch count (when given), device and training precision;
    classifiers calibrate their probabilities as the options say (:mod:`deepterra.models.calibration`)."""
    opts = options or RunOptions()
    takes = create(name).get_params()
    extra = dict(params, task=task)
    if opts.epochs is not None and "epochs" in takes:
        extra["epochs"] = opts.epochs
    if "device" in takes:
        extra["device"], extra["precision"] = opts.device, opts.precision
    return partial(_calibrated_model, name, check_method(opts.calibration), n_classes, seed, extra)


def _calibrated_model(name: str, calibration: str, n_classes: int, seed: int, params: dict, run: int):
    est = create(name, n_classes=n_classes, random_state=seed + run, **params)
    est.calibration = calibration
    return est


#: Settings the protocol uses instead of a saved model's: the SVM votes as the paper's scikit-learn SVC
#: did, without the four-fold cost of calibrated probabilities that only predictions need.
EVALUATION_PARAMS = {"svm": {"probability": False}}


def run_grid(
    pairs: list[tuple[str, str]],
    inputs: dict[str, np.ndarray],
    y: np.ndarray,
    groups: np.ndarray | None,
    protocol: Protocol,
    n_classes: int,
    bar,
    options: RunOptions | None = None,
    *,
    splits: list | None = None,
    model_params: dict | None = None,
    runner: Runner = SERIAL,
    target: np.ndarray | None = None,
    classify=None,
    with_open_set: bool = False,
    drives=None,
) -> list[dict]:
    """Every (model, input) pair under the protocol, on the same splits; one progress task over all fits.
    With ``target`` the models are regressors of it (see :func:`deepterra.evaluation.protocol.evaluate`);
    ``with_open_set`` adds each pair's leave-one-class-out runs (:func:`deepterra.evaluation.protocol.open_set`);
    ``drives`` each run's per-drive scores (:class:`deepterra.evaluation.drives.DriveScores`); ``splits``: the
    protocol's, where the caller has them already."""
    opts, model_params = options or RunOptions(), model_params or {}
    splits = protocol.splits(y, groups) if splits is None else splits
    n_runs = len(splits)
    task = bar.add_task("evaluating", total=len(pairs) * n_runs * (2 if with_open_set else 1))
    held_out = protocol.held_out(groups)
    done = 0  # runs finished, stored ones included

    def finished(i):
        nonlocal done
        done += 1
        bar.update(task, completed=done)

    results = []
    for name, kind in pairs:
        # the protocol's own settings, then the study's by model and by (model, input); for classifiers only
        params = (
            {}
            if target is not None
            else {**EVALUATION_PARAMS.get(name, {}), **model_params.get(name, {}), **model_params.get((name, kind), {})}
        )
        factory = make_factory(
            name, n_classes, protocol.seed, opts, task="classify" if target is None else "regress", **params
        )

        def make(i, name=name, kind=kind, factory=factory, what=protocol.split):
            est = factory(i)
            label = f"{name} · {kind} · {what} · run {i + 1}/{n_runs}"
            bar.update(task, description=label)
            if hasattr(est, "on_epoch"):  # each epoch a share of a run: the bar, and its eta, move during long runs
                start = done
                est.on_epoch = lambda e, n: bar.update(
                    task, completed=start + e / n, description=f"{label} · epoch {e}/{n}"
                )
            return est

        # in-process runs show each epoch; runs sent to other processes take the plain (picklable) factory
        ev = evaluate(
            make if runner.serial else factory,
            inputs[kind],
            y,
            splits,
            n_classes,
            name,
            kind,
            on_run=finished,
            store=opts.store,
            target=target,
            classify=classify,
            groups=groups,
            runner=runner,
            drives=drives,
        )
        ev.extra["n_test"] = [int(len(te)) for _, te in splits]
        net = create(name)
        if hasattr(net, "bf16_pays"):  # what the precision option gave this net (auto: bf16 only where it pays)
            ev.extra["precision"] = resolve_precision(opts.precision, opts.device, net.bf16_pays)
        if target is None:
            ev.extra["calibration"] = opts.calibration
        if params:
            ev.extra["settings"] = params  # what this pair ran with beyond the model's defaults
        if held_out:
            ev.extra["held_out"] = held_out
        if with_open_set:
            ev.extra["open_set"] = open_set(
                lambda i: make(i, what="open set"), inputs[kind], y, splits, n_classes, on_run=finished, groups=groups
            )
        results.append(ev.to_dict())
    return results


def fit_with_progress(est, X, y, label: str, show_progress: bool, groups=None):
    """Fit one estimator, with a bar over its epochs (one step for non-iterative models); ``groups`` keep a
    net's inner validation split leak-free."""
    total = getattr(est, "epochs", 1)
    with progress_bar(show_progress) as bar:
        task = bar.add_task(label, total=total)
        if hasattr(est, "on_epoch"):
            est.on_epoch = lambda e, n: bar.update(task, completed=e)
        est.fit(X, y, groups=groups)
        bar.update(task, completed=total)
    return est


#: Training sets above this many samples get an up-front estimate of the RBF SVM's time: its fit grows with about
#: the square of the samples, and each answer with its support vectors, which grow with them.
SVM_ESTIMATE_ABOVE = 10_000
SVM_PROBE = 2_000


def warn_svm_cost(
    pairs: list[tuple[str, str]],
    inputs: dict[str, np.ndarray],
    y: np.ndarray,
    splits,
    bound: str = "max_samples",
    calibration: str = "none",
) -> float | None:
    """Where an RBF SVM will fit on many samples, time it on a few and say up front (a warning line) how long its
    runs take: the fit scaled with the square of each run's training side, the answers (test side, and each fold a
    calibration probe answers) with the training side times their number; the estimate in minutes, or None."""
    import warnings

    from ..errors import DeepterraWarning

    svm = [k for m, k in pairs if m == "svm"]
    n_train = max(len(tr) for tr, _ in splits)
    if not svm or n_train <= SVM_ESTIMATE_ABOVE:
        return None
    rng = np.random.default_rng(0)
    order = rng.permutation(len(y))
    probe, others = order[:SVM_PROBE], order[SVM_PROBE : 2 * SVM_PROBE]
    seconds = 0.0
    for kind in svm:
        est = create("svm", n_classes=int(y.max()) + 1, **EVALUATION_PARAMS["svm"])
        X = inputs[kind]
        t0 = time.perf_counter()
        est.fit(X[probe], y[probe])
        fit = time.perf_counter() - t0
        t0 = time.perf_counter()
        est.predict_proba(X[others])
        answer = (time.perf_counter() - t0) / len(others)  # one window, against the probe's support vectors
        for tr, te in splits:
            scale = len(tr) / SVM_PROBE
            seconds += fit * scale**2 + answer * scale * len(te)
            if calibration != "none":  # a probe per fold fits without it, then answers it
                inner = 1 - 1 / CALIBRATION_FOLDS
                seconds += CALIBRATION_FOLDS * fit * (inner * scale) ** 2 + answer * inner * scale * len(tr)
    minutes = seconds / 60
    warnings.warn(
        DeepterraWarning(
            f"the RBF SVM fits on up to {n_train:,} samples a run: about {minutes:.0f} min for its {len(svm)} input(s) x "
            f"{len(splits)} runs (timed on {SVM_PROBE:,}: fits scaled with the square, answers with the training side); "
            f"{bound} bounds it",
            parameter=bound,
        )
    )
    return minutes


def subsample(n: int, max_samples: int | None, seed: int) -> np.ndarray:
    """Sorted indices of a seeded random subset of ``max_samples`` of ``n`` (all when there are fewer)."""
    if not max_samples or n <= max_samples:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, max_samples, replace=False))


#: What a prediction says where its top probability is below the asked confidence.
ABSTAIN = "abstain"


def one_thread(model):
    """What an online answer runs under: one sample is too little work to share. A thread pool's wake-up (OpenMP in
    gradient boosting, BLAS) would cost more than the model itself, and the control loop owns the other cores. An
    ONNX model was opened on one thread already (it says so); limiting the pools again would cost it ~10 us."""
    from threadpoolctl import ThreadpoolController

    return nullcontext if getattr(model, "threads_set", False) else partial(ThreadpoolController().limit, limits=1)


def answers(proba: np.ndarray, classes, min_confidence: float | None = None) -> list[str]:
    """The class of each row of probabilities, or :data:`ABSTAIN` where the top one is below ``min_confidence``."""
    if min_confidence is not None and not 0 <= min_confidence <= 1:
        raise DeepterraError(f"min_confidence {min_confidence}: expected a probability in [0, 1]")
    top = proba.argmax(axis=1)
    sure = np.ones(len(top), bool) if min_confidence is None else proba.max(axis=1) >= min_confidence
    return [classes[int(k)] if ok else ABSTAIN for k, ok in zip(top, sure)]


def score_classes(y: np.ndarray, pred: np.ndarray, classes: list[str]) -> dict:
    """``score``'s answer: accuracy, confusion matrix (rows true, columns predicted), classes, n."""
    k = len(classes)
    cm = np.zeros((k, k), int)
    np.add.at(cm, (y, pred), 1)
    return {"accuracy": float((pred == y).mean()), "confusion": cm.tolist(), "classes": list(classes), "n": int(len(y))}


def study_document(
    study: str, dataset: dict, protocol: dict, inputs: dict, results: list[dict], seconds: float, **settings
) -> StudyResults:
    """A study's results document, with the run's settings and environment. ``protocol["runs"]`` is the number of
    runs made (a leave-one-out or fold split sets it, not the runs asked for)."""
    if results:
        protocol = {**protocol, "runs": len(results[0]["accuracies"])}
    return StudyResults(study, dataset, protocol, inputs, results, settings, seconds, environment())


def write_study(study: StudyResults, out: Path) -> Path:
    """results.json and figures, staged and moved into ``out`` only once all are written."""
    from ..report.figures import study_figures  # matplotlib: only where figures are drawn

    with staged_dir(out) as stage:
        study_figures(study, stage)
        study.write(stage / "results.json")
    return Path(out) / "results.json"


class Timer:
    def __enter__(self):
        self.t0 = time.perf_counter()
        return self

    def __exit__(self, *exc):
        self.seconds = time.perf_counter() - self.t0
