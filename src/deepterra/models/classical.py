"""Classical learners (scikit-learn): RBF SVM and MLPs on flattened, standardised inputs; histogram gradient
boosting on window statistics. Each is a classifier, registered with a regressor of the same kind beside it."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import skops.io as sio
from sklearn.base import BaseEstimator, ClassifierMixin
from sklearn.calibration import CalibratedClassifierCV
from sklearn.ensemble import HistGradientBoostingClassifier, HistGradientBoostingRegressor
from sklearn.exceptions import ConvergenceWarning
from sklearn.linear_model import LogisticRegression, Ridge
from sklearn.neural_network import MLPClassifier, MLPRegressor
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler
from sklearn.svm import SVC, SVR

from ..errors import DeepterraError
from .calibration import CalibratedProbabilities
from .registry import register

#: Types skops may rebuild beyond its own default trust list (plain optimiser state, no code).
_TRUSTED = {
    "sklearn.neural_network._stochastic_optimizers.AdamOptimizer",
    "sklearn.neural_network._stochastic_optimizers.SGDOptimizer",
    "sklearn.calibration._CalibratedClassifier",
    "sklearn.calibration._SigmoidCalibration",
    # histogram gradient boosting: its bin edges, trees as arrays, and loss objects
    "sklearn.ensemble._hist_gradient_boosting.binning._BinMapper",
    "sklearn.ensemble._hist_gradient_boosting.predictor.TreePredictor",
    "sklearn._loss.link.Interval",
    "sklearn._loss.link.IdentityLink",
    "sklearn._loss.link.MultinomialLogit",
    "sklearn._loss.link.LogitLink",
    "sklearn._loss.loss.HalfMultinomialLoss",
    "sklearn._loss.loss.HalfSquaredError",
    "sklearn._loss.loss.HalfBinomialLoss",
    "sklearn._loss._loss.CyHalfMultinomialLoss",
    "sklearn._loss._loss.CyHalfSquaredError",
    "sklearn._loss._loss.CyHalfBinomialLoss",
}
ESTIMATOR_FILE = "estimator.skops"


class SklearnModel(CalibratedProbabilities, ClassifierMixin, BaseEstimator):
    """Features -> (standardise) -> a scikit-learn classifier or regressor. Classes are always
    0..n_classes-1, so a class missing from one training split still gets a (zero) probability column."""

    history_ = None
    scale = True  # standardise before the estimator (trees need not)

    def _estimator(self):
        raise NotImplementedError

    def features(self, X) -> np.ndarray:
        """What the estimator reads of ``X``: the model fitted on them answers as the one fitted on ``X`` (so a choice
        among inputs computes them once)."""
        return _flat(X)

    def _fit_model(self, X, y, eval_set=None, groups=None):
        """``eval_set`` and ``groups`` are for nets (history, inner validation split); these models need neither."""
        self.classes_ = np.arange(self.n_classes)
        self.input_shape_ = tuple(np.shape(X)[1:])
        steps = [StandardScaler()] if self.scale else []
        self.pipeline_ = make_pipeline(*steps, self._estimator())
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", (ConvergenceWarning, FutureWarning))
            self.pipeline_.fit(self.features(X), y)
        return self

    def raw_proba(self, X):
        if self.task == "regress":
            raise DeepterraError(f"{self.registry_name}: a regressor has no class probabilities")
        seen = self.pipeline_.classes_
        proba = np.zeros((len(X), self.n_classes))
        proba[:, seen] = self.pipeline_.predict_proba(self.features(X))
        return proba

    def predict(self, X):
        self.check_fitted()
        if self.task == "regress":
            return self.pipeline_.predict(self.features(X))
        return self.predict_proba(X).argmax(axis=1)

    def _raw_graph(self):
        """The graph from the model's own input to its raw answer (see :mod:`deepterra.models.onnx`)."""
        from .onnx_wrappers import chain

        classify = self.task != "regress"
        body = self._onnx_body(int(self.pipeline_.n_features_in_), classify)
        return chain(self._onnx_front(), body, self.pipeline_.classes_ if classify else None, self.n_classes)

    def _onnx_front(self):
        """The graph from the model's input to the estimator's features: flattened, as :meth:`features` does."""
        from .onnx_graphs import reshape_graph

        return reshape_graph(self.input_shape_)

    def _onnx_body(self, n_features: int, classify: bool):
        from .onnx_graphs import sklearn_graph

        return sklearn_graph(self.pipeline_, n_features, classify)

    def save_files(self, folder: Path) -> None:
        sio.dump(self.pipeline_, Path(folder) / ESTIMATOR_FILE)

    def load_files(self, folder: Path) -> None:
        self.pipeline_ = load_trusted(Path(folder) / ESTIMATOR_FILE)
        self.classes_ = np.arange(self.n_classes)


def load_trusted(path: Path):
    """A skops file of scikit-learn objects, refused in one line where it holds a type beyond the trusted ones."""
    untrusted = set(sio.get_untrusted_types(file=path))
    if untrusted - _TRUSTED:
        raise DeepterraError(f"{path}: refuses to load types {sorted(untrusted - _TRUSTED)}; not a deepterra model")
    return sio.load(path, trusted=sorted(untrusted))


def _flat(X):
    X = np.asarray(X)
    return X.reshape(len(X), -1)


@register("svm")
class SVMClassifier(SklearnModel):
    """RBF-kernel SVM (the paper's non-linear SVM).

    ``probability=True`` (for saved models): Platt-scaled probabilities fitted on internal folds, four
    SVM fits. ``probability=False`` (the protocol's, as the paper's scikit-learn SVC): one fit, classes by
    one-vs-one vote, and ``predict_proba`` gives a softmax of the one-vs-rest decision values, uncalibrated."""

    def __init__(
        self,
        n_classes: int = 3,
        C: float = 1.0,
        gamma: str | float = "scale",
        probability: bool = True,
        random_state: int = 0,
    ):
        self.n_classes, self.C, self.gamma, self.random_state = n_classes, C, gamma, random_state
        self.probability = probability

    def _estimator(self):
        if self.task == "regress":
            return SVR(kernel="rbf", C=self.C, gamma=self.gamma)
        svc = SVC(
            kernel="rbf", C=self.C, gamma=self.gamma, random_state=self.random_state, decision_function_shape="ovr"
        )
        return CalibratedClassifierCV(svc, ensemble=False, cv=3) if self.probability else svc

    def raw_proba(self, X):
        if self.probability or self.task == "regress":
            return super().raw_proba(X)
        seen = self.pipeline_.classes_
        d = np.atleast_2d(self.pipeline_.decision_function(_flat(X)))
        if len(seen) == 2:
            d = np.column_stack([-d[0], d[0]]) if d.shape[0] == 1 else np.column_stack([-d.ravel(), d.ravel()])
        e = np.exp(d - d.max(axis=1, keepdims=True))
        proba = np.zeros((len(X), self.n_classes))
        proba[:, seen] = e / e.sum(axis=1, keepdims=True)
        return proba

    def predict(self, X):
        if self.probability or self.task == "regress":
            return super().predict(X)
        self.check_fitted()
        return self.pipeline_.predict(_flat(X))

    def _onnx_body(self, n_features, classify):
        from .onnx_graphs import sklearn_graph

        return sklearn_graph(self.pipeline_, n_features, classify, softmax_of_scores=classify and not self.probability)


@register("mlp30")
class MLP30Model(SklearnModel):
    """Multi-layer perceptron: one hidden layer of 30 by default, learning rate 0.01 (the paper's).
    Registered also as ``mlp``, the slip study's name for it."""

    def __init__(
        self,
        n_classes: int = 3,
        hidden: tuple[int, ...] = (30,),
        learning_rate: float = 0.01,
        max_iter: int = 200,
        random_state: int = 0,
    ):
        self.n_classes, self.hidden, self.learning_rate = n_classes, tuple(hidden), learning_rate
        self.max_iter, self.random_state = max_iter, random_state

    def _estimator(self):
        kind = MLPRegressor if self.task == "regress" else MLPClassifier
        return kind(
            hidden_layer_sizes=self.hidden,
            learning_rate_init=self.learning_rate,
            max_iter=self.max_iter,
            random_state=self.random_state,
        )


@register("mlp15x15")
class MLP15x15Model(MLP30Model):
    """The paper's second image MLP: two hidden layers of 15, learning rate 0.01."""

    def __init__(
        self,
        n_classes: int = 3,
        hidden: tuple[int, ...] = (15, 15),
        learning_rate: float = 0.01,
        max_iter: int = 200,
        random_state: int = 0,
    ):
        super().__init__(n_classes, hidden, learning_rate, max_iter, random_state)


@register("logreg")
class LogisticModel(SklearnModel):
    """Multinomial logistic regression (L2-penalised, L-BFGS) on standardised features: the linear probe that reads
    a frozen embedding (``embed``); its regressor, ridge regression with penalty 1 / ``C``."""

    def __init__(self, n_classes: int = 3, C: float = 1.0, max_iter: int = 2000, random_state: int = 0):
        self.n_classes, self.C, self.max_iter, self.random_state = n_classes, C, max_iter, random_state

    def _estimator(self):
        if self.task == "regress":
            return Ridge(alpha=1 / self.C)
        return LogisticRegression(C=self.C, max_iter=self.max_iter, random_state=self.random_state)


def window_statistics(X, spectral_bands: int = 0) -> np.ndarray:
    """Per channel of (n, W, C) windows: mean, std, min, max, 10th/50th/90th percentiles, last value and
    last - first (the trend), and with ``spectral_bands`` the log energy of the mean-free window's spectrum
    (Hann-tapered) in that many equal bands (vibration: what a surface does to a moving robot);
    feature vectors (n, F) pass as they are. Computed in float64 and rounded to float32 once, so an exported graph
    that computes the same in float64 (:func:`deepterra.models.onnx.window_statistics_graph`) gives the same
    float32 values whatever its order of summation, and the trees take the same branches."""
    X = np.asarray(X, dtype=np.float32)
    if X.ndim == 2:
        return X
    if X.ndim != 3:
        raise DeepterraError(f"window statistics: expected (n, W, C) windows or (n, F) vectors, got shape {X.shape}")
    X = X.astype(np.float64)
    q = np.percentile(X, [10, 50, 90], axis=1)
    mean = X.mean(1)
    feats = [mean, X.std(1), X.min(1), X.max(1), *q, X[:, -1], X[:, -1] - X[:, 0]]
    if spectral_bands:
        taper = np.hanning(X.shape[1])[None, :, None]
        power = np.abs(np.fft.rfft((X - mean[:, None]) * taper, axis=1)) ** 2
        edges = np.linspace(1, power.shape[1], spectral_bands + 1).astype(int)  # skip the DC bin
        feats += [np.log1p(power[:, a : max(b, a + 1)].sum(1)) for a, b in zip(edges[:-1], edges[1:])]
    return np.concatenate(feats, axis=1).astype(np.float32)


@register("gbm")
class GBMModel(SklearnModel):
    """Histogram gradient boosting (scikit-learn) on window statistics: the project's tree model for signal
    windows. A fixed number of boosting rounds (no early stopping), so a seed gives the same model."""

    scale = False

    def __init__(
        self,
        n_classes: int = 3,
        max_iter: int = 300,
        learning_rate: float = 0.1,
        max_leaf_nodes: int = 31,
        l2_regularization: float = 1.0,
        spectral_bands: int = 0,
        random_state: int = 0,
    ):
        self.n_classes, self.max_iter, self.learning_rate = n_classes, max_iter, learning_rate
        self.max_leaf_nodes, self.l2_regularization = max_leaf_nodes, l2_regularization
        self.spectral_bands, self.random_state = spectral_bands, random_state

    def features(self, X):
        return window_statistics(X, self.spectral_bands)

    def _onnx_front(self):
        from .onnx_graphs import window_statistics_graph

        if len(self.input_shape_) != 2:
            return super()._onnx_front()  # feature vectors pass as they are
        return window_statistics_graph(*self.input_shape_, self.spectral_bands)

    def _onnx_body(self, n_features, classify):
        from .onnx_graphs import trees_graph

        return trees_graph(self.pipeline_[-1], n_features, classify)

    def _estimator(self):
        kind = HistGradientBoostingRegressor if self.task == "regress" else HistGradientBoostingClassifier
        return kind(
            max_iter=self.max_iter,
            learning_rate=self.learning_rate,
            max_leaf_nodes=self.max_leaf_nodes,
            l2_regularization=self.l2_regularization,
            early_stopping=False,
            random_state=self.random_state,
        )
