"""``deepterra data fetch`` and ``deepterra data check``: the public data sets from their upstream repositories,
each file pinned to a commit and a SHA-256 (``upstream.tsv.gz``, the team's ``SOURCES.tsv``), written in the layout
the loaders read.

``OUT/.upstream/<owner>/<repo>/<commit>/<path>`` keeps every upstream file in the raw-file layout (so a fetched
root can itself serve as a mirror); ``OUT/<set>/`` holds the converted set (``OUT/drive``, ``OUT/borealtc``, …);
``OUT/.fetched/<set>.tsv`` records each converted file's SHA-256, which ``check`` verifies. Downloads go to a
temporary name and are renamed once their hash matches (pooch); a rerun fetches only what is missing or corrupt.
"""

from __future__ import annotations

import csv
import gzip
import hashlib
import io
import os
import shutil
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import DeepterraError
from ..paths import atomic_open, sha256_file, staged_dir

BASE_URL = "https://raw.githubusercontent.com"
MIRROR_ENV = "DEEPTERRA_MIRROR"
UPSTREAM = ".upstream"
RECORDS = ".fetched"
REGISTRY = Path(__file__).with_name("upstream.tsv.gz")


@dataclass(frozen=True)
class Upstream:
    """One upstream file: its set, where it lives (repository, commit, path), its size and SHA-256."""

    set: str
    repo: str
    commit: str
    path: str
    size: int
    sha256: str

    @property
    def key(self) -> str:
        """Its place in the raw-file layout, below a base URL or ``OUT/.upstream``."""
        return f"{self.repo}/{self.commit}/{self.path}"


def registry(names: list[str] | None = None) -> list[Upstream]:
    """The registry's files, of the sets ``names`` (all by default)."""
    with gzip.open(REGISTRY, "rt", encoding="utf-8") as fh:
        rows = [r for r in csv.reader(fh, delimiter="\t") if r and not r[0].startswith("#")]
    files = [Upstream(s, repo, commit, path, int(size), sha) for s, repo, commit, path, size, sha in rows[1:]]
    return [f for f in files if names is None or f.set in names]


def write_registry(files: list[Upstream], path: Path) -> Path:
    """``files`` as a registry :func:`registry` reads (a mirror's own, for instance)."""
    with gzip.open(path, "wt", encoding="utf-8") as fh:
        fh.write("set\trepo\tcommit\tpath\tbytes\tsha256\n")
        fh.writelines(f"{f.set}\t{f.repo}\t{f.commit}\t{f.path}\t{f.size}\t{f.sha256}\n" for f in files)
    return Path(path)


def _intact(path: Path, file: Upstream) -> bool:
    return path.is_file() and path.stat().st_size == file.size and sha256_file(path) == file.sha256


class _FileProgress:
    """pooch's progress-bar protocol (``total``, ``update``, ``reset``, ``close``) for one file, added to the
    fetch's one bar of bytes."""

    def __init__(self, bar, task):
        self.bar, self.task, self.total, self.shown = bar, task, 0, 0

    def update(self, n):
        self.shown += n
        self.bar.update(self.task, advance=n)

    def reset(self):
        self.bar.update(self.task, advance=-self.shown)
        self.shown = 0

    def close(self):
        pass


def download(files: list[Upstream], root: Path, base: str, workers: int = 8, bar=None) -> int:
    """Every file not already intact under ``root/.upstream``, from ``base`` in the raw-file layout, ``workers``
    at a time; the number downloaded. One line naming the file for an unreachable URL, a hash that differs or a
    disk that is full; a file is in place only once its hash matched."""
    import pooch
    import requests

    if not isinstance(workers, int) or workers < 1:
        raise DeepterraError(
            f"workers {workers}: expected a whole number of downloads at a time, 1 or more", parameter="workers"
        )
    pooch.get_logger().setLevel("WARNING")
    missing = [f for f in files if not _intact(root / UPSTREAM / f.key, f)]
    size = sum(f.size for f in missing)
    what = f"downloading {', '.join(sorted({f.set for f in missing}))}"
    task = bar.add_task(what, total=size, step=max(1, size // 20)) if bar and missing else None

    def one(file: Upstream) -> None:
        target = root / UPSTREAM / file.key
        url = f"{base.rstrip('/')}/{file.key}"
        progress = _FileProgress(bar, task) if bar else False
        try:
            pooch.retrieve(
                url,
                known_hash=f"sha256:{file.sha256}",
                fname=target.name,
                path=target.parent,
                downloader=pooch.HTTPDownloader(progressbar=progress, timeout=60),
                progressbar=False,
            )
        except requests.RequestException as exc:
            raise DeepterraError(f"{url}: cannot download ({type(exc).__name__}: {exc})") from None
        except ValueError as exc:  # pooch: the downloaded file's hash is not the registry's (or a malformed URL)
            if "hash" not in str(exc):
                raise DeepterraError(f"{url}: cannot download ({exc})") from None
            raise DeepterraError(
                f"{url}: the SHA-256 differs from the registry's {file.sha256} ({file.set}); nothing kept"
            ) from None
        except OSError as exc:
            raise DeepterraError(f"{target}: cannot write ({exc.strerror or exc})") from None

    with ThreadPoolExecutor(workers) as pool:
        futures = [pool.submit(one, f) for f in missing]
        try:
            for future in futures:
                future.result()
        except BaseException:  # the first failure ends the fetch: what is still queued is not started
            pool.shutdown(cancel_futures=True)
            raise
    return len(missing)


# --- conversions: the upstream files of a set into the layout its loader reads ---------------------------------------


def _gzip_bytes(data: bytes) -> bytes:
    buf = io.BytesIO()
    with gzip.GzipFile(fileobj=buf, mode="wb", mtime=0) as fh:  # no time stamp: the same bytes on every fetch
        fh.write(data)
    return buf.getvalue()


def _write(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)


def _git_blob(data: bytes) -> str:
    return hashlib.sha1(b"blob %d\0" % len(data) + data).hexdigest()


def drive_table(df):
    """DRIVE's pickled columns as the CSV holds them: text columns that are numbers (the raw logs pickle them as
    strings) as floats, empty text as missing, anything else as it is."""
    import pandas as pd

    out = {}
    for name in df.columns:
        col = df[name]
        if col.dtype.kind not in "fiub":
            try:
                col = pd.Series(np.array([np.nan if v in ("", None) else float(v) for v in col], dtype=float))
            except (TypeError, ValueError):
                pass
        out[name] = col
    return pd.DataFrame(out, columns=list(df.columns))


def _drive(src: Path, files: list[Upstream], stage: Path) -> None:
    from .safe_pickle import load_dataframe

    manifest = ["file,blob,session,terrain,kind,rows,cols,has_current"]
    for f in files:
        path = src / f.key
        if f.path == "LICENSE":
            shutil.copyfile(path, stage / "LICENSE")
            continue
        parts = f.path.split("/")  # calib_data/<session>/[model_training_datasets/]<kind>.pkl
        session, kind = parts[1], Path(parts[-1]).stem
        terrain = session.split("_")[2] if session.startswith("warthog_wheels_") else session
        df = drive_table(load_dataframe(path))
        name = f"{session}__{kind}.csv.gz"
        _write(stage / name, _gzip_bytes(df.to_csv(index=False).encode()))
        manifest.append(
            f"{name},{_git_blob(path.read_bytes())[:8]},{session},{terrain},{kind},{len(df)},"
            f"{len(df.columns)},{'left_wheel_current' in df.columns}"
        )
    rows = sorted(manifest[1:], key=lambda row: row.split(",")[1])  # by blob, as the team's copy lists them
    _write(stage / "manifest.csv", ("\n".join(manifest[:1] + rows) + "\n").encode())


BOREALTC_TERRAINS = ("ASPHALT", "FLOORING", "ICE", "SANDY_LOAM", "SNOW")  # MIXED/ holds no one terrain: no label


BOREALTC_README = "data/borealtc/README.md"


def _borealtc_stream(f: Upstream) -> tuple[str, str, str] | None:
    """(terrain, experiment, imu or pro) of a BorealTC stream file, ``data/borealtc/<TERRAIN>/<kind>_<NN>.csv``."""
    parts = f.path.split("/")
    if len(parts) == 4 and parts[:2] == ["data", "borealtc"] and parts[3][:4] in ("imu_", "pro_"):
        return parts[2], parts[3][4:-4], parts[3][:3]
    return None


def _borealtc(src: Path, files: list[Upstream], stage: Path) -> None:
    pairs: dict[tuple[str, str], dict] = {}
    for f in files:
        path = src / f.key
        if f.path == "LICENSE":
            shutil.copyfile(path, stage / "LICENSE")
        elif f.path == BOREALTC_README:
            shutil.copyfile(path, stage / "README.upstream.md")
        elif (stream := _borealtc_stream(f)) and stream[0] in BOREALTC_TERRAINS:
            terrain, experiment, kind = stream
            data = path.read_bytes()
            name = f"{terrain}/{Path(f.path).name}.gz"
            _write(stage / name, _gzip_bytes(data))
            rows = max(0, data.count(b"\n") - 1 + (0 if data.endswith(b"\n") else 1))
            pairs.setdefault((terrain, experiment), {})[kind] = (name, rows)
    lines = ["terrain,experiment,imu,pro,imu_rows,pro_rows"]
    for (terrain, exp), kinds in sorted(pairs.items()):
        if {"imu", "pro"} <= set(kinds):
            lines.append(f"{terrain},{exp},{kinds['imu'][0]},{kinds['pro'][0]},{kinds['imu'][1]},{kinds['pro'][1]}")
    _write(stage / "manifest.csv", ("\n".join(lines) + "\n").encode())


def _native(strip: str = "") -> Callable:
    """Files as the repository holds them, below ``strip``."""

    def convert(src: Path, files: list[Upstream], stage: Path) -> None:
        for f in files:
            rel = f.path[len(strip) :] if strip and f.path.startswith(strip) else f.path
            (stage / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src / f.key, stage / rel)

    return convert


PAVEMENT_SIDE = 256  # px: larger photos are scaled down to this shorter side (the set's own copy does the same)


def _deep_pavements(src: Path, files: list[Upstream], stage: Path) -> None:
    from PIL import Image

    scaled = ["file,orig_width,orig_height,width,height"]
    _native("dataset/")(src, files, stage)
    for f in files:
        rel = f.path[len("dataset/") :]
        if not f.path.startswith("dataset/") or not rel.lower().endswith(".png"):
            continue
        with Image.open(stage / rel) as img:
            w, h = img.size
            if min(w, h) <= PAVEMENT_SIDE:
                continue
            k = PAVEMENT_SIDE / min(w, h)
            small = img.resize((round(w * k), round(h * k)), Image.Resampling.LANCZOS)
        small.save(stage / rel)
        scaled.append(f"{rel},{w},{h},{small.width},{small.height}")
    _write(stage / "downscaled.csv", ("\n".join(scaled) + "\n").encode())


def _ai4mars(src: Path, files: list[Upstream], stage: Path) -> None:
    from .safe_pickle import safe_load

    by_path = {f.path: src / f.key for f in files}
    split_file = by_path.get(AI4MARS_SPLIT)
    if split_file is None:
        raise DeepterraError(f"ai4mars: the registry lacks {AI4MARS_SPLIT}")
    split = safe_load(split_file)
    if not isinstance(split, dict) or not {"train_ids", "val_ids"} <= set(split):
        raise DeepterraError(f"{split_file}: expected a dict with train_ids and val_ids")
    rows = ["id,image,mask,split"]
    (stage / "images").mkdir()
    (stage / "masks").mkdir()
    for part in ("train", "val"):
        for image_id in split[f"{part}_ids"]:
            image, mask = by_path.get(f"data/images_256/{image_id}.jpg"), by_path.get(f"data/masks_256/{image_id}.png")
            if image is None or mask is None:
                continue
            shutil.copyfile(image, stage / "images" / image.name)
            shutil.copyfile(mask, stage / "masks" / mask.name)
            rows.append(f"{image_id},images/{image.name},masks/{mask.name},{part}")
    body = rows[:1] + sorted(rows[1:])
    _write(stage / "manifest.csv", ("\n".join(body) + "\n").encode())


# --- the team's subsets: fixed draws, so that a fetched root holds what ../shared/data holds -------------------------


def _draw(items: list[str], k: int, tag: str) -> set[str]:
    """The ``k`` items with the smallest ``sha256("deepterra:<tag>:<item>")``: the team's rule for its copies."""
    return set(sorted(items, key=lambda i: hashlib.sha256(f"deepterra:{tag}:{i}".encode()).hexdigest())[:k])


def _by(files: list[Upstream], keep: Callable[[Upstream], bool]) -> list[Upstream]:
    return [f for f in files if keep(f)]


def _ai4mars_subset(files, root):
    """3,600 of the 6,000 training-pool images (with their masks)."""
    from .safe_pickle import safe_load

    split = safe_load(root / next(f.key for f in files if f.path == AI4MARS_SPLIT))
    chosen = _draw(list(split["train_ids"]) + list(split["val_ids"]), 3600, "ai4mars")
    return _by(files, lambda f: not f.path.startswith("data/") or Path(f.path).stem in chosen)


def _pavements_subset(files, root):
    """150 images of each class's 500."""
    classes: dict[str, list[str]] = {}
    for f in files:
        if f.path.startswith("dataset/"):
            classes.setdefault(f.path.split("/")[1], []).append(Path(f.path).name)
    chosen = {(c, n) for c, names in classes.items() for n in _draw(names, 150, f"deep-pavements:{c}")}
    return _by(files, lambda f: not f.path.startswith("dataset/") or tuple(f.path.split("/")[1:3]) in chosen)


def _cmu_subset(files, root):
    """24 of the 498 trial files (the ``gr*`` folders); everything else."""
    trials = [f.path for f in files if f.path.count("/") > 1 and f.path.split("/")[1].startswith("gr")]
    chosen = _draw(trials, 24, "cmu")
    return _by(files, lambda f: f.path not in trials or f.path in chosen)


def _borealtc_subset(files, root):
    """Three in four of each terrain's experiments (both files of each), the licence and the README."""
    experiments: dict[str, set[str]] = {}
    for stream in filter(None, map(_borealtc_stream, files)):
        experiments.setdefault(stream[0], set()).add(f"{stream[0]}/{stream[1]}")
    chosen = set().union(*(_draw(list(exps), round(0.75 * len(exps)), "borealtc") for exps in experiments.values()))
    return _by(
        files,
        lambda f: f"{s[0]}/{s[1]}" in chosen if (s := _borealtc_stream(f)) else f.path in ("LICENSE", BOREALTC_README),
    )


@dataclass(frozen=True)
class PublicSet:
    name: str
    licence: str
    convert: Callable[[Path, list[Upstream], Path], None]
    #: ``--subset team``: the files of the team's copy, from all the registry's and what ``index`` fetched first
    subset: Callable[[list[Upstream], Path], list[Upstream]] | None = None
    index: tuple[str, ...] = ()


AI4MARS_SPLIT = "processed/split_indices_msl6k.pkl"
SUBSETS = ("all", "team")

SETS = {
    s.name: s
    for s in (
        PublicSet("drive", "BSD-3-Clause (norlab-ulaval/DRIVE)", _drive),
        PublicSet("borealtc", "CC0 1.0 (norlab-ulaval/BorealTC)", _borealtc, _borealtc_subset),
        PublicSet(
            "ai4mars",
            "no licence file in the source repository (UnDauphin/ai4mars_DL-v3; AI4Mars, NASA/JPL)",
            _ai4mars,
            _ai4mars_subset,
            (AI4MARS_SPLIT,),
        ),
        PublicSet(
            "deep-pavements",
            "MIT (kauevestena/deep_pavements_dataset; images CC-compatible per its README)",
            _deep_pavements,
            _pavements_subset,
        ),
        PublicSet("cmu-single-wheel", "MIT (robomechanics/3d-terramechanics)", _native(), _cmu_subset),
    )
}


def set_names(names: list[str]) -> list[str]:
    """``names`` checked against :data:`SETS` (``all`` for every set)."""
    if "all" in names:
        return list(SETS)
    unknown = [n for n in names if n not in SETS]
    if unknown or not names:
        raise DeepterraError(f"{', '.join(unknown) or 'no set'}: expected data sets among {', '.join(SETS)} or all")
    return list(dict.fromkeys(names))


def mirror_url(mirror: str | None) -> str:
    return mirror or os.environ.get(MIRROR_ENV) or BASE_URL


def _record(root: Path, name: str) -> Path:
    return root / RECORDS / f"{name}.tsv"


def fetch(
    names: list[str], out: Path, mirror: str | None = None, workers: int = 8, bar=None, subset: str = "all"
) -> list[dict]:
    """Download (what is missing or corrupt) and convert each set into ``out/<set>``; a summary row per set.
    ``subset="team"``: only the files of the team's copies (``../shared/data``; drive has no subset)."""
    if subset not in SUBSETS:
        raise DeepterraError(f"subset {subset!r}: expected one of {', '.join(SUBSETS)}", parameter="subset")
    out, base = Path(out), mirror_url(mirror)
    summary = []
    for name in set_names(names):
        files, kind = registry([name]), SETS[name]
        fetched = download([f for f in files if f.path in kind.index], out, base, workers, bar)
        if subset == "team" and kind.subset is not None:
            files = kind.subset(files, out / UPSTREAM)
        fetched += download(files, out, base, workers, bar)
        target = out / name
        try:
            written = _convert(kind, files, out, target)
        except OSError as exc:  # a full disk, a folder not writable: nothing of the set is left half-written
            raise DeepterraError(f"{exc.filename or target}: cannot write ({exc.strerror or exc})") from None
        summary.append(
            {
                "set": name,
                "upstream_files": len(files),
                "downloaded": fetched,
                "files": len(written),
                "bytes": sum(size for _, size, _ in written),
                "licence": kind.licence,
                "folder": str(target),
            }
        )
    return summary


def _convert(kind: PublicSet, files: list[Upstream], out: Path, target: Path) -> list[tuple[str, int, str]]:
    """``kind``'s conversion staged beside ``target`` and moved in whole, with the record check reads."""
    with staged_dir(target) as stage:
        kind.convert(out / UPSTREAM, files, stage)
        written = [
            (str(p.relative_to(stage)), p.stat().st_size, sha256_file(p))
            for p in sorted(stage.rglob("*"))
            if p.is_file()
        ]
        with atomic_open(_record(out, kind.name)) as fh:  # what check verifies: the upstream files, then ours
            fh.write("where\tpath\tbytes\tsha256\n")
            fh.writelines(f"upstream\t{f.key}\t{f.size}\t{f.sha256}\n" for f in files)
            fh.writelines(f"converted\t{rel}\t{size}\t{digest}\n" for rel, size, digest in written)
    return written


def check(root: Path, names: list[str] | None = None) -> list[str]:
    """What is wrong with a fetched data root, one line each: upstream files missing or corrupt against the
    registry, converted files missing, extra or corrupt against what ``fetch`` recorded."""
    root = Path(root)
    names = set_names(names) if names else [n for n in SETS if _record(root, n).exists()]
    if not names:
        raise DeepterraError(
            f"{root}: no fetched data sets here (expected {RECORDS}/<set>.tsv; run deepterra data fetch)"
        )
    problems = []
    for name in names:
        record = _record(root, name)
        if not record.exists():
            problems.append(f"{record}: missing (not fetched)")
            continue
        with open(record, newline="") as fh:
            rows = list(csv.DictReader(fh, delimiter="\t"))
        pinned = {f.key: f for f in registry([name])}
        for r in (r for r in rows if r["where"] == "upstream"):
            path, file = root / UPSTREAM / r["path"], pinned.get(r["path"])
            if file is None:
                problems.append(f"{path}: not in the registry of {name}")
            elif not path.is_file():
                problems.append(f"{path}: missing (upstream, {name})")
            elif not _intact(path, file):
                problems.append(f"{path}: corrupt (its SHA-256 is not the registry's)")
        recorded = {r["path"]: r for r in rows if r["where"] == "converted"}
        folder = root / name
        present = {str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file()} if folder.exists() else set()
        for rel, r in sorted(recorded.items()):
            if rel not in present:
                problems.append(f"{folder / rel}: missing")
            elif sha256_file(folder / rel) != r["sha256"]:
                problems.append(f"{folder / rel}: corrupt (differs from what fetch wrote)")
        problems += [f"{folder / rel}: extra (not written by fetch)" for rel in sorted(present - set(recorded))]
    return problems
