"""What made a result: deepterra's version and git commit, and the versions of the packages that decide results.
Recorded in every results.json and model folder, and printed by ``deepterra --version``."""

from __future__ import annotations

import platform
import subprocess
from functools import lru_cache
from importlib import metadata
from pathlib import Path

from . import __version__

#: The packages whose versions decide what a model learns or answers.
PACKAGES = ("torch", "scikit-learn", "numpy", "onnxruntime")


@lru_cache(maxsize=1)
def git_commit() -> str | None:
    """The commit of the checkout deepterra runs from (an editable install), or None (an installed wheel, no git)."""
    here = Path(__file__).resolve().parent
    try:
        done = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    if done.returncode != 0:
        return None
    dirty = subprocess.run(
        ["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no", "--", "."],
        capture_output=True,
        text=True,
        timeout=5,
    ).stdout.strip()
    return done.stdout.strip() + ("-dirty" if dirty else "")


def versions() -> dict:
    """deepterra's version and commit, Python's, and each of :data:`PACKAGES` (None where not installed)."""
    out = {"deepterra": __version__, "git_commit": git_commit(), "python": platform.python_version()}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def environment() -> dict:
    """:func:`versions` and the machine."""
    return {**versions(), "machine": platform.processor() or platform.machine(), "platform": platform.platform()}
