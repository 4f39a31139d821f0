"""``deepterra data fetch`` from a loopback mirror, timed, and what it writes compared with ``../shared/data``.

    python benchmarks/bench.py fetch [--json]

The mirror is built in a temporary folder from the team's copies (``$DEEPTERRA_DATA`` or ``../shared/data``): every
registry file of the team's subset whose bytes can be recovered from them, checked against the registry's SHA-256
(AI4Mars images and masks as they are, BorealTC's CSVs un-gzipped, deep-pavements' images not scaled down, the CMU
files as they are, every DRIVE pickle, at its own commit, in ``upstream-samples/``). It is served on 127.0.0.1 with a registry
of those files alone, and ``fetch`` takes all of them (the draw is made here, once: drawn again from the smaller
registry it would take three in four of what is left), eight downloads at a time, into an empty root; and each converted set is compared, file by
file, with the team's: equal bytes, equal content (gzip's header aside), differing, and files on one side only.
"""

from __future__ import annotations

import functools
import gzip
import hashlib
import http.server
import json
import os
import tempfile
import threading
import time
from pathlib import Path

from deepterra.data import fetch as fx


class _Quiet(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args):
        pass


def _shared() -> Path:
    return Path(os.environ.get("DEEPTERRA_DATA") or Path(__file__).resolve().parents[2] / "shared" / "data")


def _team_bytes(shared: Path, f: fx.Upstream) -> bytes | None:
    """The upstream bytes of ``f`` as far as the team's copy keeps them."""
    candidates = [shared / "upstream-samples" / f.key]
    name = Path(f.path).name
    if f.set == "ai4mars":
        candidates.append(shared / "ai4mars" / ("images" if "/images_256/" in f.path else "masks") / name)
    elif f.set == "deep-pavements":
        candidates.append(shared / "deep-pavements" / f.path.removeprefix("dataset/"))
    elif f.set == "cmu-single-wheel":
        candidates.append(shared / "cmu-single-wheel" / f.path)
    elif f.set == "borealtc":
        rel = f.path.removeprefix("data/borealtc/")
        candidates += [
            shared / "borealtc" / f"{rel}.gz",
            shared / "borealtc" / rel,
            shared / "borealtc" / "README.upstream.md" if name == "README.md" else shared / "-",
        ]
    elif f.set == "drive" and f.path == "LICENSE":
        candidates.append(shared / "drive" / "LICENSE")
    for path in candidates:
        if path.is_file():
            data = path.read_bytes()
            data = gzip.decompress(data) if path.suffix == ".gz" and not f.path.endswith(".gz") else data
            if hashlib.sha256(data).hexdigest() == f.sha256:
                return data
    return None


def _content(path: Path) -> bytes:
    data = path.read_bytes()
    return gzip.decompress(data) if path.suffix == ".gz" else data


def run(as_json: bool = False) -> dict:
    shared = _shared()
    with tempfile.TemporaryDirectory(prefix="deepterra-fetch-bench-") as tmp:
        tmp = Path(tmp)
        served, left, registry_sizes = [], {}, {}
        for name, kind in fx.SETS.items():
            files = fx.registry([name])
            index = [f for f in files if f.path in kind.index]
            for f in index:
                _place(tmp / "mirror", f, _team_bytes(shared, f))
            team = kind.subset(files, tmp / "mirror") if kind.subset else files
            registry_sizes[name] = {
                "all": (len(files), sum(f.size for f in files)),  # what the registry pins
                "team": (len(team), sum(f.size for f in team)),
            }
            for f in team:
                data = _team_bytes(shared, f)
                if data is None:
                    left[name] = left.get(name, 0) + 1
                    continue
                _place(tmp / "mirror", f, data)
                served.append(f)
        fx.REGISTRY = fx.write_registry(served, tmp / "registry.tsv.gz")
        server = http.server.ThreadingHTTPServer(
            ("127.0.0.1", 0), functools.partial(_Quiet, directory=str(tmp / "mirror"))
        )
        threading.Thread(target=server.serve_forever, daemon=True).start()
        try:
            t0 = time.perf_counter()
            summary = fx.fetch(
                list(fx.SETS), tmp / "root", mirror=f"http://127.0.0.1:{server.server_address[1]}", subset="all"
            )
            wall = time.perf_counter() - t0
            t0 = time.perf_counter()
            again = fx.fetch(
                list(fx.SETS), tmp / "root", mirror=f"http://127.0.0.1:{server.server_address[1]}", subset="all"
            )
            rerun = time.perf_counter() - t0
        finally:
            server.shutdown()
        compared = {name: _compare(tmp / "root" / name, shared / name) for name in fx.SETS}
    doc = {
        "wall_seconds": wall,
        "rerun_seconds": rerun,
        "rerun_downloaded": sum(r["downloaded"] for r in again),
        "sets": summary,
        "left_out_of_mirror": left,
        "compared_with_team_copy": compared,
        "registry": registry_sizes,
    }
    if as_json:
        print(json.dumps(doc, indent=2))
    else:
        print(
            f"fetch of the team's subset from a loopback mirror: {wall:.1f} s; a rerun {rerun:.1f} s, "
            f"{doc['rerun_downloaded']} files downloaded again"
        )
        print(
            "| set | files | MiB | upstream files served (left out: not recoverable from the team's copy) | "
            "equal bytes | equal content | differ | only fetched | only team's | licence |\n|---|---|---|---|---|---|---|---|---|---|"
        )
        for row in summary:
            c = compared[row["set"]]
            print(
                f"| {row['set']} | {row['files']:,} | {row['bytes'] / 2**20:.1f} | {row['upstream_files']:,} "
                f"({left.get(row['set'], 0):,}) | {c['equal_bytes']:,} | {c['equal_content']:,} | {c['differ']} "
                f"({', '.join(c['differ_examples'])}) | {c['only_fetched']:,} | {c['only_team']:,} | {row['licence']} |"
            )
        print("\n| set | registry: team's subset | registry: all |\n|---|---|---|")
        for name, r in registry_sizes.items():
            print(
                f"| {name} | {r['team'][0]:,} files, {r['team'][1] / 2**20:.1f} MiB | "
                f"{r['all'][0]:,} files, {r['all'][1] / 2**20:.1f} MiB |"
            )
    return doc


def _place(mirror: Path, f: fx.Upstream, data: bytes | None) -> None:
    if data is not None:
        (mirror / f.key).parent.mkdir(parents=True, exist_ok=True)
        (mirror / f.key).write_bytes(data)


def _compare(mine: Path, theirs: Path) -> dict:
    a = {str(p.relative_to(mine)) for p in mine.rglob("*") if p.is_file()}
    b = {str(p.relative_to(theirs)) for p in theirs.rglob("*") if p.is_file()}
    same_bytes = same_content = 0
    differ = []
    for rel in sorted(a & b):
        x, y = mine / rel, theirs / rel
        if x.read_bytes() == y.read_bytes():
            same_bytes += 1
        elif _content(x) == _content(y):
            same_content += 1
        else:
            differ.append(rel)
    return {
        "equal_bytes": same_bytes,
        "equal_content": same_content,
        "differ": len(differ),
        "differ_examples": differ[:3],
        "only_fetched": len(a - b),
        "only_team": len(b - a),
        "only_team_examples": sorted(b - a)[:3],
    }
