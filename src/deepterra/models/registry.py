"""Models registered by name, so the CLI, the protocol and saved models all speak the same names."""

from __future__ import annotations

import importlib
import sys

from ..errors import DeepterraError

REGISTRY: dict[str, type] = {}
#: Each registered model's regressor: the same model with one output fitted to a value (scikit-learn's
#: RegressorMixin: ``score`` is R², ``is_regressor`` holds); a model that only classifies has none.
REGRESSORS: dict[str, type] = {}
TASKS = ("classify", "regress", "motion")  # motion: a window's body velocities (models.motion)
#: The modules whose classes register themselves, imported on first need, in this order until the model asked for is
#: found: a command line that only lists what the studies run does not load PyTorch or scikit-learn, and a motion
#: model's folder (the robot's node) loads neither.
MODULES = ("motion", "motion_trees", "classical", "signal_nets", "image_nets", "pretrained", "segmentation", "auto")


def register(name: str):
    """Register a classifier under ``name``, and its regressor beside it (unless the model only classifies)."""

    def deco(cls):
        cls.registry_name = name
        REGISTRY[name] = cls
        if cls.regresses:
            REGRESSORS[name] = _regressor(cls)
        return cls

    return deco


def _regressor(cls: type) -> type:
    """``cls`` as a regressor, named after it (``SVMClassifier``: ``SVMRegressor``) in its module, so it pickles."""
    from sklearn.base import RegressorMixin

    stem = cls.__name__.removesuffix("Classifier").removesuffix("Model")
    name = f"{stem}Regressor"
    module = sys.modules[cls.__module__]
    if hasattr(module, name):
        raise RuntimeError(f"{cls.__module__}.{name} exists: rename {cls.__name__} to register its regressor")
    doc = f"{cls.__name__} as a regressor: one output fitted to a value by squared error (or the estimator's own)."
    reg = type(name, (RegressorMixin, cls), {"task": "regress", "__module__": cls.__module__, "__doc__": doc})
    setattr(module, name, reg)
    return reg


#: Other names for registered models: the slip study calls its one-hidden-layer MLP ``mlp``.
ALIASES = {"mlp": "mlp30"}


def registered() -> dict[str, type]:
    """Every registered model by name."""
    for module in MODULES:
        importlib.import_module(f"{__package__}.{module}")
    return REGISTRY


def create(name: str, task: str = "classify", **params):
    """A new unfitted estimator, the classifier or (``task="regress"``) the regressor; ``params`` override the
    paper's defaults."""
    name = ALIASES.get(name, name)
    for module in MODULES:
        if name in REGISTRY:
            break
        importlib.import_module(f"{__package__}.{module}")
    if name not in REGISTRY:
        raise DeepterraError(f"unknown model {name!r}; expected one of {', '.join([*REGISTRY, *ALIASES])}")
    if task not in TASKS:
        raise DeepterraError(f"task {task!r}: expected one of {', '.join(TASKS)}", parameter="task")
    if task == "regress" and name not in REGRESSORS:
        raise DeepterraError(f"model {name}: classifies only; expected a model that also regresses")
    return (REGRESSORS if task == "regress" else REGISTRY)[name](**params)
