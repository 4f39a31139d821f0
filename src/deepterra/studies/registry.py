"""The studies there are: deepterra's own and those of installed packages, each registered by its module
(:func:`deepterra.studies.base.register_study`). Only this module imports every study, so a study's module never
imports its siblings' registry."""

from __future__ import annotations

import functools

from ..errors import DeepterraError
from . import motion, proprio, slip, terrain, terrain_map  # noqa: F401  (each module registers its study)
from .base import STUDIES, Study

#: The entry-point group through which an installed package adds its studies: each entry names a module that
#: registers one (``[project.entry-points."deepterra.studies"] roughness = "mypkg.roughness"``).
ENTRY_POINTS = "deepterra.studies"


@functools.cache
def _load_plugins() -> None:
    """Import the module of every installed study, once a process; one that fails is left out with a warning line
    naming it (deepterra's own studies and commands still work)."""
    import warnings
    from importlib.metadata import entry_points

    from ..errors import DeepterraWarning

    for entry in entry_points(group=ENTRY_POINTS):
        try:
            entry.load()
        except Exception as exc:  # whatever a plugin raises: named in one line, not a traceback
            warnings.warn(
                DeepterraWarning(
                    f"study plugin {entry.name} ({entry.value}) left out: cannot be loaded ({type(exc).__name__}: {exc})"
                )
            )


def load_studies() -> dict[str, type[Study]]:
    """The registry with the built-in studies in it, and those of installed packages (:data:`ENTRY_POINTS`), in the
    order the report shows them: the built-in ones first."""

    _load_plugins()
    order = ("slip", "terrain", "proprio", "terrain-map", "motion")
    return {n: STUDIES[n] for n in sorted(STUDIES, key=lambda n: order.index(n) if n in order else len(order))}


def get_study(name: str, **config) -> Study:
    """A registered study, configured."""
    studies = load_studies()
    if name not in studies:
        raise DeepterraError(f"unknown study {name!r}; expected one of {', '.join(studies)}")
    return studies[name](**config)
