"""Scores of how unlike every known class a sample is, for telling terrain the model never saw from the rest.

Two kinds: from the answer, 1 − the top class probability (Hendrycks & Gimpel, ICLR 2017), which any
classifier gives; and from the input's feature space, the Mahalanobis distance to the nearest known class
(Lee et al., "A Simple Unified Framework for Detecting Out-of-Distribution Samples", NeurIPS 2018): class means
and one shared covariance of the standardised training features, shrunk (Ledoit & Wolf 2004) so that a few
hundred samples of a 1,280-value embedding give a covariance that inverts.
"""

from __future__ import annotations

import numpy as np
from sklearn.covariance import LedoitWolf

#: Feature vectors longer than this get no feature-space score (raw pixels: a covariance of their size is no use).
MAX_FEATURES = 4096


def unknown_score(proba: np.ndarray) -> np.ndarray:
    """How unlike every known class a sample is: 1 − its top class probability."""
    return 1.0 - np.asarray(proba).max(axis=1)


class ClassDistance:
    """Squared Mahalanobis distance to the nearest class mean, with a shared shrunk covariance."""

    name = "Mahalanobis distance to the nearest known class (shared Ledoit-Wolf covariance)"

    def fit(self, X: np.ndarray, y: np.ndarray) -> "ClassDistance":
        X = np.asarray(X, dtype=np.float64)
        self.mean_, self.scale_ = X.mean(0), X.std(0) + 1e-8
        Z = (X - self.mean_) / self.scale_
        self.classes_ = np.unique(y)
        self.centres_ = np.stack([Z[y == c].mean(0) for c in self.classes_])
        within = Z - self.centres_[np.searchsorted(self.classes_, y)]
        self.precision_ = LedoitWolf(assume_centered=True).fit(within).precision_
        return self

    def score(self, X: np.ndarray) -> np.ndarray:
        Z = (np.asarray(X, dtype=np.float64) - self.mean_) / self.scale_
        d = Z[:, None, :] - self.centres_[None]  # (n, K, F)
        return np.einsum("nkf,fg,nkg->nk", d, self.precision_, d, optimize=True).min(axis=1)


def feature_space(X: np.ndarray) -> bool:
    """Whether the feature-space score applies: flat feature vectors of moderate length."""
    return np.ndim(X) == 2 and np.shape(X)[1] <= MAX_FEATURES
