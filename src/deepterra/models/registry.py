"""Models registered by name, so the CLI, the protocol and saved models all speak the same names."""

from __future__ import annotations

import importlib

from ..errors import DeepterraError

REGISTRY: dict[str, type] = {}
#: The modules whose classes register themselves, imported on first need: a command line that only lists what the
#: studies run does not load PyTorch or scikit-learn.
MODULES = ("classical", "signal_nets", "image_nets", "pretrained", "segmentation")


def register(name: str):
    def deco(cls):
        cls.registry_name = name
        REGISTRY[name] = cls
        return cls

    return deco


#: Other names for registered models: the slip study calls its one-hidden-layer MLP ``mlp``.
ALIASES = {"mlp": "mlp30"}


def registered() -> dict[str, type]:
    """Every registered model by name."""
    for module in MODULES:
        importlib.import_module(f"{__package__}.{module}")
    return REGISTRY


def create(name: str, **params):
    """A new unfitted estimator; ``params`` override the paper's defaults."""
    registered()
    name = ALIASES.get(name, name)
    if name not in REGISTRY:
        raise DeepterraError(f"unknown model {name!r}; expected one of {', '.join([*REGISTRY, *ALIASES])}")
    return REGISTRY[name](**params)
