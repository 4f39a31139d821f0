"""Models registered by name, so the CLI, the protocol and saved models all speak the same names."""

from __future__ import annotations

from ..errors import DeepterraError

REGISTRY: dict[str, type] = {}


def register(name: str):
    def deco(cls):
        cls.registry_name = name
        REGISTRY[name] = cls
        return cls

    return deco


#: Other names for registered models: the slip study calls its one-hidden-layer MLP ``mlp``.
ALIASES = {"mlp": "mlp30"}


def create(name: str, **params):
    """A new unfitted estimator; ``params`` override the paper's defaults."""
    name = ALIASES.get(name, name)
    if name not in REGISTRY:
        raise DeepterraError(f"unknown model {name!r}; expected one of {', '.join([*REGISTRY, *ALIASES])}")
    return REGISTRY[name](**params)
