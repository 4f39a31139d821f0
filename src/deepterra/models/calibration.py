"""Calibrated class probabilities for every classifier, fitted where they cannot leak.

A classifier whose ``calibration`` is not ``"none"`` holds out an inner validation split of its training side,
grouped as the protocol is (sessions, experiments, source images), and fits a map from its raw probabilities to
calibrated ones on it:

- ``temperature``: one temperature T over the log-probabilities, ``softmax(log p / T)`` — on a model whose
  probabilities are a softmax (trees, MLPs, nets, the SVM's decision values) that is temperature scaling of its
  logits (Guo et al., ICML 2017). It changes no answer, only how sure each answer is.
- ``isotonic``: a monotone map per class of its one-vs-rest probability (Zadrozny & Elkan, KDD 2002), the result
  normalised over the classes, as scikit-learn's ``CalibratedClassifierCV`` does; it can change an answer.

A net calibrates on the validation split it holds out of its training: its own where it has one (early stopping),
else one of :data:`.splits.CALIBRATION_FRACTION` (which then also picks its best epoch): training a net twice would double
the costliest fits. Any other model is fitted on each of :data:`CALIBRATION_FOLDS` grouped folds of its training
side (the probes); the map is fitted on the probabilities each probe gives the fold it did not see, and the model
is then fitted once more on the whole training side, so its answers are those of the uncalibrated model. The map
is saved with the model and is inside its ONNX graph (:func:`deepterra.models.onnx_wrappers.calibrated_graph`).
"""

from __future__ import annotations

import numpy as np

from ..errors import DeepterraError
from .splits import grouped_folds

METHODS = ("none", "temperature", "isotonic")
#: What the studies calibrate with unless told otherwise: measured by ``python benchmarks/bench.py calibration``
#: (BENCHMARKS.md, "Calibrated probabilities").
DEFAULT = "temperature"
#: Grouped folds of the training side whose out-of-fold probabilities fit the map of a model that holds out no split
#: of its own: each probe is fitted without its fold's groups, so every training group is scored once by a model that
#: never saw it (k probe fits, then the one refit). Measured by ``python benchmarks/bench.py calibration``
#: (BENCHMARKS.md, "Calibration where groups are few").
CALIBRATION_FOLDS = 3
#: Probabilities are floored here before their log is taken to fit a temperature (a zero would be an infinite loss).
TINY = 1e-12
#: Weight of the raw probabilities added to the isotonic ones before normalising: a row every class map sends to 0
#: keeps the model's own order instead of dividing by zero.
ISOTONIC_FLOOR = 1e-9


def check_method(method: str) -> str:
    if method not in METHODS:
        raise DeepterraError(f"calibration {method!r}: expected one of {', '.join(METHODS)}")
    return method


def out_of_fold_proba(fit_probe, X, y, folds) -> tuple[np.ndarray, np.ndarray]:
    """(indices, probabilities): each fold's validation side answered by ``fit_probe(train_indices)``, a model
    fitted without it (its ``raw_proba``). A sample whose class its probe never saw is left out: the probe gives
    it probability 0, which the model fitted on everything would not."""
    val, proba = [], []
    for tr, v in folds:
        v = v[np.isin(y[v], y[tr])] if np.asarray(y).ndim == 1 else v
        if len(v):
            val.append(v)
            proba.append(fit_probe(tr).raw_proba(X[v]))
    if not val:
        return np.zeros(0, int), np.zeros((0, 0))
    return np.concatenate(val), np.concatenate(proba)


def fit_temperature(logits, y) -> float:
    """The softmax temperature that minimises the negative log-likelihood of held-out logits (Guo et al.,
    "On Calibration of Modern Neural Networks", ICML 2017); fitted on log T, so T stays positive.
    Per-pixel logits (n, K, H, W) count every labelled pixel (labels outside 0..K-1 are unlabelled)."""
    import torch
    from torch import nn

    logits, y = torch.as_tensor(logits), torch.as_tensor(y)
    log_t = torch.zeros(1, dtype=torch.float64, requires_grad=True)
    if logits.ndim > 2:
        logits, y = logits.movedim(1, -1).reshape(-1, logits.shape[1]), y.reshape(-1)
        keep = (y >= 0) & (y < logits.shape[1])
        logits, y = logits[keep], y[keep]
    logits, y = logits.double(), y.long()
    if not len(y):
        return 1.0
    opt = torch.optim.LBFGS([log_t], lr=0.1, max_iter=100, line_search_fn="strong_wolfe")

    def nll():
        opt.zero_grad()
        loss = nn.functional.cross_entropy(logits / log_t.exp(), y)
        loss.backward()
        return loss

    opt.step(nll)
    return float(log_t.detach().exp().clamp(0.05, 20.0))


class Temperature:
    """``softmax(log p / T)``; a class the model gives probability 0 (one its training side lacked) keeps 0."""

    method = "temperature"

    def __init__(self, temperature: float = 1.0):
        self.temperature = float(temperature)

    def fit(self, proba: np.ndarray, y: np.ndarray) -> Temperature:
        self.temperature = fit_temperature(np.log(np.maximum(proba, TINY)), y)
        return self

    def transform(self, proba: np.ndarray) -> np.ndarray:
        with np.errstate(divide="ignore"):
            z = np.log(np.asarray(proba, float)) / self.temperature
        e = np.exp(z - z.max(axis=1, keepdims=True))
        return e / e.sum(axis=1, keepdims=True)

    def to_dict(self) -> dict:
        return {"method": self.method, "temperature": self.temperature}


class Isotonic:
    """A non-decreasing piecewise-linear map per class of its probability, fitted to whether the sample is of that
    class, then normalised over the classes. Kept as segments (``lower``, ``upper``, ``slope``; ``base`` the value
    below the first), the form the ONNX graph computes: ``base + sum(slope * (clip(p, lower, upper) - lower))``.
    A class the validation split lacks (or holds alone) keeps its probability (the identity map)."""

    method = "isotonic"
    floor = ISOTONIC_FLOOR  # the graph adds as much of the raw probabilities as the map does

    def __init__(self, base=None, lower=None, upper=None, slope=None):
        self.base, self.lower, self.upper, self.slope = (
            None if a is None else np.asarray(a, float) for a in (base, lower, upper, slope)
        )

    def fit(self, proba: np.ndarray, y: np.ndarray) -> Isotonic:
        from sklearn.isotonic import IsotonicRegression

        pieces = []
        for k in range(proba.shape[1]):
            target = (y == k).astype(float)
            if 0 < target.sum() < len(target):
                iso = IsotonicRegression(y_min=0.0, y_max=1.0, out_of_bounds="clip").fit(proba[:, k], target)
                x, v = iso.X_thresholds_, iso.y_thresholds_
            else:
                x, v = np.array([0.0, 1.0]), np.array([0.0, 1.0])
            pieces.append((v[0], x[:-1], x[1:], np.diff(v) / np.maximum(np.diff(x), TINY)))
        width = max(1, max(len(p[1]) for p in pieces))
        pad = lambda a: np.pad(a, (0, width - len(a)))  # noqa: E731  (empty segments: no contribution)
        self.base = np.array([p[0] for p in pieces])
        self.lower, self.upper, self.slope = (np.stack([pad(p[i]) for p in pieces]) for i in (1, 2, 3))
        return self

    def transform(self, proba: np.ndarray) -> np.ndarray:
        p = np.asarray(proba, float)
        clipped = np.minimum(np.maximum(p[:, :, None], self.lower), self.upper) - self.lower
        q = self.base + (clipped * self.slope).sum(axis=2) + ISOTONIC_FLOOR * p
        return q / q.sum(axis=1, keepdims=True)

    def to_dict(self) -> dict:
        return {
            "method": self.method,
            "base": self.base.tolist(),
            "lower": self.lower.tolist(),
            "upper": self.upper.tolist(),
            "slope": self.slope.tolist(),
        }


CALIBRATORS = {c.method: c for c in (Temperature, Isotonic)}


def calibrator_from_dict(doc: dict):
    """The calibrator a saved model or results document recorded."""
    if not isinstance(doc, dict) or doc.get("method") not in CALIBRATORS:
        raise DeepterraError(f"calibration {doc!r}: expected a method among {', '.join(CALIBRATORS)}")
    return CALIBRATORS[doc["method"]](**{k: v for k, v in doc.items() if k != "method"})


class CalibratedProbabilities:
    """The fit / predict_proba of a classifier whose probabilities may be calibrated (see the module). A model
    implements ``_fit_model`` and ``raw_proba``; ``calibration`` is how ``fit`` calibrates (set by the study that
    makes the model, ``"none"`` on a bare one) and ``calibrator_`` what it fitted."""

    calibration = "none"
    calibrator_ = None
    #: What the model does with its target: "classify", or "regress" for its registered regressor
    #: (:func:`.registry.register`); and whether it has such a regressor (a segmentation net classifies pixels only).
    task = "classify"
    regresses = True
    #: Whether the model holds out a validation split inside its own fit (a net, see ``validation_``), which then
    #: fits the calibration; otherwise probes are fitted on grouped folds, then the model on everything.
    holds_out_validation = False
    #: The feature-space unknown score a study attached (:func:`.novelty.attach_novelty`); None: 1 − top probability.
    novelty_ = None
    #: Whether the model learns its own feature space (a net: what its last layer reads); else its input is one.
    has_own_features = False

    def _fit_model(self, X, y, eval_set=None, groups=None):
        raise NotImplementedError

    def raw_proba(self, X) -> np.ndarray:
        raise NotImplementedError

    def _raw_graph(self):
        """The ONNX graph of :meth:`raw_proba` (and the label), or of a regressor's value; a model with its own
        features is also asked ``with_embedding=True``: its :meth:`embedding` as the output ``embedding``."""
        raise NotImplementedError

    @property
    def calibrates(self) -> bool:
        """Whether ``fit`` calibrates: a classifier whose ``calibration`` is not ``"none"``."""
        return check_method(self.calibration) != "none" and self.task != "regress"

    def fit(self, X, y, eval_set=None, groups=None):
        """Fit on (X, y) (``eval_set`` is scored each epoch for a net's history; ``groups`` keep every inner split
        leak-free), then calibrate as ``calibration`` says."""
        self.calibrator_ = None
        if not self.calibrates:
            return self._fit_model(X, y, eval_set, groups)
        X, y = np.asarray(X), np.asarray(y)
        groups = None if groups is None else np.asarray(groups)
        if self.holds_out_validation:  # a net: its validation split is held out of its training already
            self._fit_model(X, y, eval_set, groups)
            val = self.validation_
            proba = self.raw_proba(X[val])
        else:
            from sklearn.base import clone

            folds = grouped_folds(y, groups, CALIBRATION_FOLDS, self.random_state)
            val, proba = out_of_fold_proba(
                lambda tr: clone(self)._fit_model(X[tr], y[tr], groups=None if groups is None else groups[tr]),
                X,
                y,
                folds,
            )
            self._fit_model(X, y, eval_set, groups)
        if len(val):
            self.calibrator_ = CALIBRATORS[self.calibration]().fit(proba, y[val])
        return self

    def calibrated(self, proba: np.ndarray) -> np.ndarray:
        """Raw probabilities (:meth:`raw_proba`) as this model answers them."""
        return proba if self.calibrator_ is None else self.calibrator_.transform(proba)

    def check_fitted(self) -> None:
        """Refuse to answer before a fit (or a load): scikit-learn's NotFittedError, in one line."""
        if not hasattr(self, "input_shape_"):  # every fit and every load sets it
            from sklearn.exceptions import NotFittedError

            raise NotFittedError(f"{self.registry_name}: not fitted yet; call fit (or load a saved model) first")

    def predict_proba(self, X) -> np.ndarray:
        self.check_fitted()
        return self.calibrated(self.raw_proba(X))

    def embedding(self, X) -> np.ndarray | None:
        """The feature vectors the unknown score measures distances in: here the input itself, flattened."""
        return np.asarray(X).reshape(len(X), -1)

    def proba_and_embedding(self, X) -> tuple[np.ndarray, np.ndarray | None]:
        """:meth:`predict_proba` and :meth:`embedding` of the same samples (a net gives both in one pass)."""
        return self.predict_proba(X), self.embedding(X)

    def predict_unknown(self, X) -> tuple[np.ndarray, np.ndarray]:
        """(probabilities, unknown score): the feature-space score where the model keeps one (``novelty_``), else
        1 − the top probability."""
        from .novelty import unknown_score

        if self.novelty_ is None:
            proba = self.predict_proba(X)
            return proba, unknown_score(proba)
        proba, features = self.proba_and_embedding(X)
        return proba, self.novelty_.score(features)

    @property
    def unknown_threshold(self) -> float | None:
        """The unknown score above which the model calls a sample unknown, as its inner split chose it."""
        return None if self.novelty_ is None else self.novelty_.threshold

    def to_onnx(self):
        """One graph from the model's own input to its answer, as :meth:`predict_proba` gives it: the calibration
        inside (see :mod:`deepterra.models.onnx`), and the unknown score where the model keeps one."""
        return self.graph_with(self.novelty_)

    def graph_with(self, novelty):
        """:meth:`to_onnx`'s graph with the unknown score of ``novelty`` (a :class:`.novelty.NeighbourDistance` over
        this model's :meth:`embedding`; None: none), whichever the model keeps."""
        from .onnx import INPUT
        from .onnx_wrappers import calibrated_graph, novelty_graph

        if novelty is None:
            graph = self._raw_graph()
        elif self.has_own_features:
            graph = novelty_graph(self._raw_graph(with_embedding=True), "embedding", novelty)
        else:
            graph = novelty_graph(self._raw_graph(), INPUT, novelty)
        return graph if self.calibrator_ is None else calibrated_graph(graph, self.calibrator_)
