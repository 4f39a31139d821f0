"""Learners behind one contract (scikit-learn's fit / predict / predict_proba), registered by name."""

from . import classical, nets, pretrained, segmentation  # noqa: F401  (registers the models)
from .registry import REGISTRY, create, register  # noqa: F401
