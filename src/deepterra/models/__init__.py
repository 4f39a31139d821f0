"""Learners behind one contract (scikit-learn's fit / predict / predict_proba), registered by name."""

from .registry import REGISTRY, create, register  # noqa: F401
from . import classical, nets, pretrained, segmentation  # noqa: F401  (registers the models)
