"""What made a result: deepterra's version and git commit, and the versions of the packages that decide results.
Recorded in every results.json and model folder, and printed by ``deepterra --version``."""

from __future__ import annotations

import os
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


def machine() -> dict:
    """The CPU (its model name where Linux tells it), its cores, the GPU PyTorch sees and the platform."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import torch

    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else None
    return {"cpu": cpu, "cores": os.cpu_count(), "gpu": gpu, "platform": platform.platform()}


def environment() -> dict:
    """:func:`versions` and the machine (its CPU, the platform)."""
    found = machine()
    return {**versions(), "machine": found["cpu"], "platform": found["platform"]}
