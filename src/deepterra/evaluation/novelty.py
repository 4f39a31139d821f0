"""Scores of how unlike every known class a sample is, for telling terrain the model never saw from the rest.

Two kinds: from the answer, 1 − the top class probability (Hendrycks & Gimpel, ICLR 2017), which any
classifier gives; and from the input's feature space, the cosine distance to the k-th nearest known training
sample (Sun et al., "Out-of-Distribution Detection with Deep Nearest Neighbors", ICML 2022), which needs no
fitted density: on the frozen ImageNet embedding it finds a left-out terrain better than a class-conditional
Gaussian (Mahalanobis) does (BENCHMARKS.md).
"""

from __future__ import annotations

import numpy as np

#: Feature vectors longer than this get no feature-space score (raw pixels are no feature space).
MAX_FEATURES = 4096


def unknown_score(proba: np.ndarray) -> np.ndarray:
    """How unlike every known class a sample is: 1 − its top class probability."""
    return 1.0 - np.asarray(proba).max(axis=1)


def _unit(X: np.ndarray) -> np.ndarray:
    X = np.asarray(X, dtype=np.float64)
    return X / np.maximum(np.linalg.norm(X, axis=1, keepdims=True), 1e-12)


class NeighbourDistance:
    """1 − the cosine similarity to the ``k``-th nearest training sample (features L2-normalised, as given)."""

    name = "cosine distance to the 10th nearest known training sample"

    def __init__(self, k: int = 10):
        self.k = k

    def fit(self, X: np.ndarray) -> NeighbourDistance:
        self.train_ = _unit(X)
        return self

    def score(self, X: np.ndarray, chunk: int = 2048) -> np.ndarray:
        k = min(self.k, len(self.train_))
        out = [
            1.0 - np.partition(_unit(X[i : i + chunk]) @ self.train_.T, -k, axis=1)[:, -k]
            for i in range(0, len(X), chunk)
        ]
        return np.concatenate(out) if out else np.zeros(0)


def feature_space(X: np.ndarray) -> bool:
    """Whether the feature-space score applies: flat feature vectors of moderate length."""
    return np.ndim(X) == 2 and np.shape(X)[1] <= MAX_FEATURES
