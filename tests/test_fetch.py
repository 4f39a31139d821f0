"""deepterra data fetch / check against a mirror the test serves on 127.0.0.1: the real upstream DRIVE pickles and
AI4Mars split (../shared/data/upstream-samples), and small files the test writes in the upstream layout."""

from __future__ import annotations

import functools
import hashlib
import http.server
import pickle
import re
import threading
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from cli_helpers import run_cli
from conftest import _shared
from deepterra.data import fetch as fetch_module

DRIVE_REPO, DRIVE_COMMIT = "norlab-ulaval/DRIVE", "7f5acd4db0ac604cae99d763bc34edba0efb2b2a"
SAMPLES = {  # the two real DRIVE pickles: session, kind
    ("warthog_wheels_asphalt_2024_9_20_8h13s12", "slip_dataset_all"),
    ("warthog_wheels_asphalt_2024_9_25_12h8s57", "raw_dataframe"),
}


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


class _Mirror:
    """A folder in the raw-file layout, served on 127.0.0.1, and the registry rows of what it holds."""

    def __init__(self, folder: Path):
        self.folder, self.rows = folder, []

    def add(self, set_name, repo, commit, path, data: bytes, registry_sha: str | None = None):
        target = self.folder / repo / commit / path
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(data)
        self.rows.append(fetch_module.Upstream(set_name, repo, commit, path, len(data), registry_sha or _sha(data)))

    def registry(self, path: Path) -> Path:
        return fetch_module.write_registry(self.rows, path)


class _QuietHandler(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args):
        pass


@pytest.fixture
def mirror(tmp_path, monkeypatch):
    samples = _shared("upstream-samples")
    m = _Mirror(tmp_path / "mirror")
    m.add("drive", DRIVE_REPO, DRIVE_COMMIT, "LICENSE", b"BSD-3-Clause, as upstream\n")
    for session, kind in sorted(SAMPLES):
        rel = f"calib_data/{session}/model_training_datasets/{kind}.pkl"
        m.add("drive", DRIVE_REPO, DRIVE_COMMIT, rel, (samples / DRIVE_REPO / DRIVE_COMMIT / rel).read_bytes())
    for terrain, exp in (("ICE", "00"), ("SNOW", "01")):
        rng = np.random.default_rng(int(exp))
        imu = pd.DataFrame(rng.standard_normal((50, 7)), columns=["time", "wx", "wy", "wz", "ax", "ay", "az"])
        pro = pd.DataFrame(rng.standard_normal((8, 5)), columns=["time", "curL", "curR", "velL", "velR"])
        imu["time"], pro["time"] = np.arange(50) * 0.01, np.arange(8) * 0.154
        for kind, df in (("imu", imu), ("pro", pro)):
            m.add(
                "borealtc",
                "norlab-ulaval/BorealTC",
                "fe64",
                f"data/borealtc/{terrain}/{kind}_{exp}.csv",
                df.to_csv(index=False).encode(),
            )
    handler = functools.partial(_QuietHandler, directory=str(m.folder))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    m.url = f"http://127.0.0.1:{server.server_address[1]}"
    monkeypatch.setattr(fetch_module, "REGISTRY", m.registry(tmp_path / "registry.tsv.gz"))
    yield m
    server.shutdown()


def _fetch(args, capsys, monkeypatch):
    return run_cli(["data", "fetch", *args, "--quiet"], capsys, monkeypatch)


def _assert_same_table(mine: pd.DataFrame, theirs: pd.DataFrame, name: str) -> None:
    """Numbers to the last bits the CSV round trip keeps (all at once: a slip table has 1,218 columns); text as text,
    a CSV's empty field as missing."""
    assert list(mine.columns) == list(theirs.columns) and mine.shape == theirs.shape, name
    numbers = [c for c in mine.columns if mine[c].dtype.kind == "f"]
    a, b = mine[numbers].to_numpy(float), theirs[numbers].to_numpy(float)
    close = np.isclose(a, b, rtol=1e-12, atol=0, equal_nan=True).all(axis=0)
    assert close.all(), f"{name}: {[c for c, ok in zip(numbers, close) if not ok][:5]} differ"
    text = lambda col: col.astype(object).where(col.notna(), "").astype(str)  # noqa: E731
    for col in (c for c in mine.columns if c not in numbers):
        assert text(mine[col]).equals(text(theirs[col])), f"{name}: {col}"


def test_fetch_converts_the_real_drive_pickles_to_the_csv_the_loader_reads(mirror, tmp_path, capsys, monkeypatch):
    out = tmp_path / "root"
    code, stdout, err = run_cli(  # with progress: stderr here is no terminal, so lines
        ["data", "fetch", "drive", "borealtc", "--out", out, "--mirror", mirror.url], capsys, monkeypatch
    )
    assert code == 0, err
    assert "licence: BSD-3-Clause" in stdout and "licence: CC0" in stdout
    lines = [ln for ln in err.splitlines() if ln.startswith("downloading drive: ")]
    size = sum(f.size for f in fetch_module.registry(["drive"])) / 2**20
    assert lines and all(
        re.fullmatch(rf"downloading drive: \d+\.\d of {size:.1f} MiB \(\d+ %\), [\d.]+ MiB/s", ln) for ln in lines
    ), lines
    assert lines[-1].startswith(f"downloading drive: {size:.1f} of {size:.1f} MiB (100 %)")
    assert any(ln.startswith("downloading borealtc: ") for ln in err.splitlines())
    shared = _shared("drive")
    for session, kind in SAMPLES:
        name = f"{session}__{kind}.csv.gz"
        _assert_same_table(pd.read_csv(out / "drive" / name), pd.read_csv(shared / name), name)
    manifest = pd.read_csv(out / "drive" / "manifest.csv")
    theirs = pd.read_csv(shared / "manifest.csv").set_index("file").loc[manifest["file"]]
    for col in ("blob", "session", "terrain", "kind", "rows", "cols", "has_current"):
        assert manifest[col].tolist() == theirs[col].tolist(), col
    from deepterra.data.drive import load_drive

    assert load_drive(out / "drive").runs  # the loader reads it as it reads the team's copy
    from deepterra.data.borealtc import load_borealtc

    boreal = pd.read_csv(out / "borealtc" / "manifest.csv")
    assert boreal[["terrain", "imu_rows", "pro_rows"]].values.tolist() == [["ICE", 50, 8], ["SNOW", 50, 8]]
    assert load_borealtc(out / "borealtc").runs
    code, stdout, err = run_cli(["data", "check", out], capsys, monkeypatch)
    assert code == 0 and "every file intact" in stdout, err


def test_every_upstream_drive_pickle_converts_to_the_teams_table_value_by_value():
    """All 32 pickles behind ../shared/data/drive, written upstream by several pandas versions (blocks rebuilt by
    new_block or by _unpickle_block), read by the allow-list unpickler as fetch reads them."""
    from deepterra.data.safe_pickle import load_dataframe

    samples, shared = _shared("upstream-samples") / DRIVE_REPO, _shared("drive")
    pickles = sorted(samples.glob("*/calib_data/**/*.pkl"))
    team = pd.read_csv(shared / "manifest.csv")
    assert len(pickles) == len(team) == 32
    names = {f"{p.relative_to(samples).parts[2]}__{p.stem}.csv.gz": p for p in pickles}
    assert sorted(names) == sorted(team["file"])  # the team's copy whole: no session left out
    for name, path in names.items():
        _assert_same_table(fetch_module.drive_table(load_dataframe(path)), pd.read_csv(shared / name), name)


def test_a_rerun_fetches_only_what_is_missing_or_corrupt_and_check_names_it(mirror, tmp_path, capsys, monkeypatch):
    out = tmp_path / "root"
    assert _fetch(["drive", "--out", out, "--mirror", mirror.url], capsys, monkeypatch)[0] == 0
    code, stdout, _ = _fetch(["drive", "--out", out, "--mirror", mirror.url], capsys, monkeypatch)
    assert code == 0 and "(0 of 3 upstream files downloaded)" in stdout
    upstream = out / ".upstream" / DRIVE_REPO / DRIVE_COMMIT / "LICENSE"
    upstream.write_bytes(b"edited")
    converted = next((out / "drive").glob("*raw_dataframe.csv.gz"))
    converted.write_bytes(b"edited")
    (out / "drive" / "stray.csv").write_text("x\n")
    code, _, err = run_cli(["data", "check", out], capsys, monkeypatch)
    lines = err.strip().splitlines()
    assert code == 2 and any(str(upstream) in ln and "corrupt" in ln for ln in lines)
    assert any(converted.name in ln and "corrupt" in ln for ln in lines) and any(
        "stray.csv: extra" in ln for ln in lines
    )
    code, stdout, _ = _fetch(["drive", "--out", out, "--mirror", mirror.url], capsys, monkeypatch)
    assert code == 0 and "(1 of 3 upstream files downloaded)" in stdout
    assert pd.read_csv(converted).shape == (3300, 26)


def test_a_hash_mismatch_or_an_unreachable_mirror_is_one_line_and_leaves_nothing(mirror, tmp_path, capsys, monkeypatch):
    mirror.add(
        "cmu-single-wheel",
        "robomechanics/3d-terramechanics",
        "55a6",
        "license.txt.txt",
        b"MIT\n",
        registry_sha="0" * 64,
    )
    monkeypatch.setattr(fetch_module, "REGISTRY", mirror.registry(tmp_path / "registry.tsv.gz"))
    out = tmp_path / "root"
    code, _, err = _fetch(["cmu-single-wheel", "--out", out, "--mirror", mirror.url], capsys, monkeypatch)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "license.txt.txt" in err and "SHA-256" in err
    assert not [p for p in out.rglob("*") if p.is_file()] if out.exists() else True
    monkeypatch.setenv("DEEPTERRA_MIRROR", "http://127.0.0.1:9")  # the mirror's variable; nothing listens there
    code, _, err = _fetch(["drive", "--out", out], capsys, monkeypatch)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "127.0.0.1:9" in err and "cannot download" in err
    assert not (out / "drive").exists()
    code, _, err = _fetch(["mars", "--out", out], capsys, monkeypatch)
    assert code == 2 and "mars: expected data sets among drive" in err


class _Evil:
    def __reduce__(self):
        import os

        return (os.system, ("echo pwned > /dev/null",))


def test_a_pickle_naming_a_global_off_the_allow_list_is_refused_naming_it(tmp_path):
    from deepterra.data.safe_pickle import load_dataframe, safe_load
    from deepterra.errors import DeepterraError

    evil = tmp_path / "evil.pkl"
    evil.write_bytes(pickle.dumps(_Evil()))
    with pytest.raises(DeepterraError, match=r"evil\.pkl: .*global (posix|os)\.system, which is not on the allow-list"):
        safe_load(evil)
    plain = tmp_path / "plain.pkl"
    plain.write_bytes(pickle.dumps({"train_ids": ["a", "b"], "seed": 42}))
    assert safe_load(plain) == {"train_ids": ["a", "b"], "seed": 42}
    frame = tmp_path / "frame.pkl"  # this pandas' own pickle of a mixed frame reads back the same
    df = pd.DataFrame({"a": np.arange(5.0), "b": list("vwxyz"), "c": np.arange(5)})
    df.to_pickle(frame)
    try:
        back = load_dataframe(frame)
    except DeepterraError as exc:  # a newer pandas may pickle with names off the list: refused, not run
        assert "allow-list" in str(exc)
    else:
        assert back["a"].tolist() == df["a"].tolist() and back["b"].astype(str).tolist() == df["b"].tolist()


def test_the_packaged_registry_covers_every_set_with_pinned_hashes():
    files = fetch_module.registry()
    assert {f.set for f in files} == set(fetch_module.SETS)
    assert all(len(f.commit) == 40 and len(f.sha256) == 64 and f.size > 0 for f in files)
    assert len({(f.repo, f.commit, f.path) for f in files}) == len(files)


def _png(size, seed) -> bytes:
    import io

    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.random.default_rng(seed).integers(0, 255, (*size, 3), dtype=np.uint8)).save(buf, "PNG")
    return buf.getvalue()


def test_the_team_subset_draws_the_shared_images_and_the_image_sets_get_their_layout(
    mirror, tmp_path, capsys, monkeypatch
):
    repo, commit = "UnDauphin/ai4mars_DL-v3", "5b34ae3189392984602e6515cf3e9f998fbe9693"
    split = (_shared("upstream-samples") / repo / commit / fetch_module.AI4MARS_SPLIT).read_bytes()
    mirror.add("ai4mars", repo, commit, fetch_module.AI4MARS_SPLIT, split)
    shared = pd.read_csv(_shared("ai4mars") / "manifest.csv").set_index("id")
    from deepterra.data.safe_pickle import safe_load

    pool = safe_load(_shared("upstream-samples") / repo / commit / fetch_module.AI4MARS_SPLIT)
    inside = [i for i in pool["train_ids"] + pool["val_ids"] if i in shared.index][:3]
    outside = [i for i in pool["train_ids"] + pool["val_ids"] if i not in shared.index][:2]
    for k, image_id in enumerate(inside + outside):
        mirror.add("ai4mars", repo, commit, f"data/images_256/{image_id}.jpg", _png((8, 8), k))
        mirror.add("ai4mars", repo, commit, f"data/masks_256/{image_id}.png", _png((8, 8), k + 10))
    pave = ("kauevestena/deep_pavements_dataset", "1733")
    mirror.add("deep-pavements", *pave, "LICENSE", b"MIT\n")
    mirror.add("deep-pavements", *pave, "dataset/gravel/big.png", _png((300, 400), 1))
    mirror.add("deep-pavements", *pave, "dataset/sett/small.png", _png((20, 30), 2))
    monkeypatch.setattr(fetch_module, "REGISTRY", mirror.registry(tmp_path / "registry.tsv.gz"))
    out = tmp_path / "root"
    code, _, err = _fetch(
        ["ai4mars", "deep-pavements", "--out", out, "--mirror", mirror.url, "--subset", "team"], capsys, monkeypatch
    )
    assert code == 0, err
    mine = pd.read_csv(out / "ai4mars" / "manifest.csv").set_index("id")
    assert sorted(mine.index) == sorted(inside)  # the team's draw: those in ../shared/data, and no other
    assert mine["split"].to_dict() == shared.loc[inside, "split"].to_dict()
    assert all((out / "ai4mars" / p).exists() for p in mine["image"].tolist() + mine["mask"].tolist())
    from PIL import Image

    with Image.open(out / "deep-pavements" / "gravel" / "big.png") as img:
        assert min(img.size) == fetch_module.PAVEMENT_SIDE
    assert pd.read_csv(out / "deep-pavements" / "downscaled.csv").values.tolist() == [
        ["gravel/big.png", 400, 300, 341, 256]
    ]
    assert run_cli(["data", "check", out], capsys, monkeypatch)[0] == 0
    code, _, err = _fetch(["ai4mars", "--out", out, "--subset", "some"], capsys, monkeypatch)
    assert code == 2 and "--subset 'some': expected one of all, team" in err
