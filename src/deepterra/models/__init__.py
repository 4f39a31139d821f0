"""Learners behind one contract (scikit-learn's fit / predict / predict_proba), registered by name; their modules
load on first use (:func:`registered`)."""

from .registry import REGISTRY, create, register, registered  # noqa: F401
