"""Where the public data sets live; TOML settings files read; atomic writing of outputs, and one run at a time per
output folder."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
import tomllib
from contextlib import contextmanager
from pathlib import Path

from .errors import DataError, DeepterraError


def sha256_file(path: Path) -> str:
    """The SHA-256 of a file's bytes, read a MiB at a time."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


DATA_ENV = "DEEPTERRA_DATA"


def data_root() -> Path | None:
    """The folder holding the public data sets (layout of the team's ``shared/data``).

    ``$DEEPTERRA_DATA`` wins; otherwise ``../shared/data`` next to the working directory
    or next to the source checkout. ``None`` when none exists.
    """
    env = os.environ.get(DATA_ENV)
    if env:
        return Path(env)
    here = Path(__file__).resolve()
    for base in (Path.cwd(), *here.parents):
        candidate = base.parent / "shared" / "data"
        if candidate.is_dir():
            return candidate
    return None


@contextmanager
def atomic_open(path: Path, newline: str | None = None, mode: str = "w"):
    """A file (text, or bytes with ``mode="wb"``) that appears at ``path`` whole, or not at all if the block fails."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode, newline=newline) as fh:
            yield fh
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_json_atomic(path: Path, obj) -> None:
    """Write JSON so a reader sees the old file or the whole new one, never half of it."""
    with atomic_open(path) as fh:
        json.dump(obj, fh, indent=2, allow_nan=False)
        fh.write("\n")


@contextmanager
def claim(out: Path):
    """Hold ``out`` for one run, checked before any work: refused when it cannot be written or another deepterra run
    holds it (an exclusive lock on ``.<name>.lock`` beside it, released when the process ends, even if killed;
    the file is removed when the run ends)."""
    import fcntl

    out = Path(out)
    lock = out.parent / f".{out.name}.lock"
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        fh = open(lock, "a")
    except OSError as exc:
        raise DeepterraError(f"{out}: cannot write here ({exc.strerror}); expected a writable folder") from None
    try:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise DeepterraError(
                f"{out}: another deepterra run is writing to this folder; wait for it to finish or write elsewhere"
            ) from None
        remove_leftovers(out)
        try:
            yield out
        finally:
            lock.unlink(missing_ok=True)  # still held: a run starting now opens a fresh file
    finally:
        fh.close()


def remove_leftovers(out: Path) -> None:
    """Remove what a killed run left half-written under ``out``: temporary files of :func:`atomic_open` and
    staging folders of :func:`staged_dir` (only names those two make, so nothing the user had goes)."""
    out = Path(out)
    stale = list(out.parent.glob(f".{out.name}.staging.*"))
    if out.is_dir():
        stale += [p for p in out.rglob(".*.staging.*") if p.is_dir()] + [p for p in out.rglob(".*.tmp") if p.is_file()]
    for p in stale:
        shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)


@contextmanager
def staged_dir(out: Path):
    """Yield an empty staging folder beside ``out``; on success its files move into ``out``.

    Files already in ``out`` that the job does not write are left alone; on failure
    ``out`` is untouched and the staging folder is removed.
    """
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.staging."))
    try:
        yield stage
        out.mkdir(parents=True, exist_ok=True)
        for item in sorted(stage.rglob("*")):
            target = out / item.relative_to(stage)
            if item.is_dir():
                target.mkdir(parents=True, exist_ok=True)
            else:
                target.parent.mkdir(parents=True, exist_ok=True)
                os.replace(item, target)
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def read_toml(path: Path, what: str) -> dict:
    """A TOML file's tables, or a one-line error naming the file (unreadable, not UTF-8, not TOML)."""
    try:
        return tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise DataError(
            path, f"cannot read the {what} ({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})"
        ) from None


def toml_table(cfg: dict, key: str, path: Path) -> dict:
    value = cfg.get(key, {})
    if not isinstance(value, dict):
        raise DataError(path, f"{key} = {value!r}: expected a [{key}] table")
    return dict(value)
