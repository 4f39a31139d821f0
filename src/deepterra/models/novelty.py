"""Scores of how unlike every known class a sample is, for telling terrain the model never saw from the rest, and
the one a saved model answers with.

Two kinds: from the answer, 1 − the top class probability (Hendrycks & Gimpel, ICLR 2017), which any classifier
gives; and from a feature space, the cosine distance to the k-th nearest known training sample (Sun et al.,
"Out-of-Distribution Detection with Deep Nearest Neighbors", ICML 2022), which needs no fitted density: on the frozen
ImageNet embedding it finds a left-out terrain better than a class-conditional Gaussian (Mahalanobis) does
(BENCHMARKS.md). The feature space is the input where it is a feature vector (``embed``, ``texture``, HOG), and a
net's own: what its last linear layer reads (the pooled features of a fine-tuned Lite0).

A classifier fitted by a study that keeps it (:func:`attach_novelty`) holds a :class:`NeighbourDistance` as
``novelty_``: the training samples' unit feature vectors (at most :data:`MAX_STORED`) and the threshold above which
a sample is called unknown, chosen on an inner validation split that never trained the model so that
:data:`FALSE_ALARM` of known terrain is called unknown. The model folder saves it in :data:`NOVELTY_FILE` (hashed
with the rest), the ONNX export computes it as its ``unknown_score`` output.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import DeepterraError

#: Feature vectors longer than this get no feature-space score (raw pixels are no feature space).
MAX_FEATURES = 4096
#: The share of known terrain a saved model's threshold calls unknown (on its inner validation split).
FALSE_ALARM = 0.05
#: Training samples a saved model keeps for the score (a seeded subset beyond it): 4,096 x 1,280 float32 is 21 MB.
MAX_STORED = 4096
NOVELTY_FILE = "novelty.safetensors"
FEATURE_SCORE = "cosine distance to the 10th nearest known training sample"
ANSWER_SCORE = "1 - max probability"


def unknown_score(proba: np.ndarray) -> np.ndarray:
    """How unlike every known class a sample is, from its answer: 1 − its top class probability."""
    return 1.0 - np.asarray(proba).max(axis=1)


def _unit(X: np.ndarray) -> np.ndarray:
    X = np.asarray(X, dtype=np.float32).reshape(len(X), -1)
    return X / np.maximum(np.linalg.norm(X, axis=1, keepdims=True), 1e-12)


def feature_space(X) -> bool:
    """Whether the feature-space score applies: flat feature vectors of moderate length."""
    return X is not None and np.ndim(X) == 2 and np.shape(X)[1] <= MAX_FEATURES


class NeighbourDistance:
    """1 − the cosine similarity to the ``k``-th nearest training sample (features L2-normalised, as given);
    ``threshold``: the score above which a sample is unknown (None: not chosen)."""

    name = FEATURE_SCORE

    def __init__(self, k: int = 10, threshold: float | None = None, false_alarm: float | None = None):
        self.k, self.threshold, self.false_alarm = k, threshold, false_alarm

    def fit(self, X: np.ndarray) -> NeighbourDistance:
        self.train_ = _unit(X)
        return self

    def score(self, X: np.ndarray, chunk: int = 2048) -> np.ndarray:
        k = min(self.k, len(self.train_))
        out = [
            1.0 - np.partition(_unit(X[i : i + chunk]) @ self.train_.T, -k, axis=1)[:, -k]
            for i in range(0, len(X), chunk)
        ]
        return np.concatenate(out).astype(float) if out else np.zeros(0)

    def to_dict(self) -> dict:
        return {
            "score": self.name,
            "k": self.k,
            "threshold": self.threshold,
            "false_alarm": self.false_alarm,
            "n_stored": int(len(self.train_)),
            "n_features": int(self.train_.shape[1]),
        }

    def save(self, folder: Path) -> None:
        from safetensors.numpy import save_file

        save_file({"train": np.ascontiguousarray(self.train_, np.float32)}, str(Path(folder) / NOVELTY_FILE))

    @classmethod
    def load(cls, folder: Path, doc: dict) -> NeighbourDistance:
        from safetensors.numpy import load_file

        novelty = cls(int(doc["k"]), doc.get("threshold"), doc.get("false_alarm"))
        novelty.train_ = load_file(str(Path(folder) / NOVELTY_FILE))["train"]
        return novelty


def threshold_at(known_scores: np.ndarray, false_alarm: float = FALSE_ALARM) -> float | None:
    """The score that ``false_alarm`` of known samples exceed (None without any)."""
    return float(np.quantile(known_scores, 1.0 - false_alarm)) if len(known_scores) else None


def attach_novelty(model, X, y, groups=None, seed: int = 0, false_alarm: float = FALSE_ALARM):
    """Give a fitted classifier its feature-space unknown score (``model.novelty_``), where it has a feature space.

    The threshold is chosen on an inner validation split the model's features never learnt from: a net's own held-out
    split (the one that picked its epoch and calibrated it), else for a feature-vector input (the same for every
    model) the grouped split calibration uses. A net without a held-out split keeps the score, without a threshold.
    The stored samples are then all training samples (a seeded subset beyond :data:`MAX_STORED`): distances to more
    samples are no larger, so the threshold errs to fewer false alarms. Returns the model."""
    from .splits import CALIBRATION_FRACTION, inner_split

    model.novelty_ = None
    if getattr(model, "task", "classify") != "classify":
        return model
    features = model.embedding(X)
    if not feature_space(features):
        return model
    y = np.asarray(y)
    val = getattr(model, "validation_", None)
    if val is None and not getattr(model, "has_own_features", False):
        _, val = inner_split(y, groups, CALIBRATION_FRACTION, seed)
    threshold = None
    if val is not None and len(val):
        train = np.setdiff1d(np.arange(len(y)), val)
        if len(train):
            inner = NeighbourDistance().fit(features[train])
            threshold = threshold_at(inner.score(features[val]), false_alarm)
    if len(features) > MAX_STORED:
        features = features[np.sort(np.random.default_rng(seed).choice(len(features), MAX_STORED, replace=False))]
    model.novelty_ = NeighbourDistance(threshold=threshold, false_alarm=false_alarm).fit(features)
    return model


#: ``unknown_above``'s value that means the threshold the model chose (:data:`FALSE_ALARM` on its inner split).
AUTO = "auto"


def unknown_threshold(unknown_above, model, where) -> float | None:
    """The unknown score above which ``model`` answers unknown: None (never), a number, or :data:`AUTO` (the
    threshold it keeps, refused in one line naming ``where`` if it keeps none)."""
    if unknown_above is None:
        return None
    if unknown_above == AUTO:
        threshold = model.unknown_threshold
        if threshold is None:
            raise DeepterraError(
                f"{where}: keeps no unknown-score threshold (saved without a feature space, or before it was kept); "
                "give --unknown-above a number, or refit the model",
                parameter="unknown_above",
            )
        return float(threshold)
    try:
        value = float(unknown_above)
    except (TypeError, ValueError):
        value = float("nan")
    if not value >= 0:
        raise DeepterraError(
            f"unknown_above {unknown_above}: expected a number >= 0 or '{AUTO}' (the model's own threshold)",
            parameter="unknown_above",
        )
    return value
