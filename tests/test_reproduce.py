"""deepterra reproduce on the embedded defaults, with a tiny profile: outputs, resuming, refusing."""

import json

import pytest

from cli_helpers import run_cli
from deepterra.app import reproduce as rp

TINY = dict(
    slip_runs=2,
    slip_epochs=1,
    slip_max_samples=600,
    terrain_runs=2,
    terrain_epochs=1,
    terrain_per_class=None,
    terrain_raw_size=16,
    terrain_batch=16,
    reductions={"test": "tiny"},
    slip_beyond_inputs=("filtered",),  # the paper's raw input runs in the paper's grid above
)


@pytest.fixture
def tiny(monkeypatch):
    prof = rp.Profile("quick", **TINY)
    monkeypatch.setitem(rp.PROFILES, "quick", prof)
    return prof


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """One uninterrupted run of the tiny profile, made once for the module: its folder, its results and the names of
    its stored runs as written, and a copy of those runs (a test that goes on to resume in the folder changes them)."""
    import shutil

    root = tmp_path_factory.mktemp("reproduce")
    out = root / "rep"
    with pytest.MonkeyPatch.context() as mp:
        mp.setitem(rp.PROFILES, "quick", rp.Profile("quick", **TINY))
        rp.reproduce(out=out, show_progress=False, warn=lambda m: None)  # the API's precision: fp32
    shutil.copytree(out / "runs", root / "runs")
    return out, (out / "results.json").read_text(), _runs(out), root / "runs"


def test_reproduce_writes_report_resumes_and_refuses(reference, tiny, capsys, monkeypatch):
    out = reference[0]
    doc = json.loads((out / "results.json").read_text())
    assert [(s["study"], s["protocol"]["split"]) for s in doc["studies"]] == [
        ("slip", "random"),
        ("slip", "grouped"),
        ("terrain", "random"),
        ("terrain", "grouped"),
    ]
    assert {"profile", "machine", "versions", "data"} <= set(doc)
    assert doc["studies"][0]["dataset"]["name"] == "single-wheel-sim"
    assert doc["studies"][2]["dataset"]["classes"] == ["brick", "grass", "gravel"]
    models = {(r["model"], r["input"]) for r in doc["studies"][2]["results"]}
    assert {("cnn1", "raw"), ("cnn2", "raw"), ("mlp15x15", "hog"), ("svm", "raw")} <= models
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") >= 8 and "Reading" in html
    md = (out / "report.md").read_text()
    assert "| slip | CNN1D | raw |" in md
    # beyond the paper: the paper's slip inputs against proprio, every model, split by session
    beyond = doc["beyond"][0]
    assert beyond["protocol"]["group"] == "session"
    assert {(r["model"], r["input"]) for r in beyond["results"]} >= {
        ("gbm", "proprio"),
        ("tcn", "proprio"),
        ("svm", "filtered"),
    }
    assert "## Beyond the paper" in md and "| GBM | proprio |" in md and "majority baseline" in md
    # ... and the terrain study's paper models against texture, the pretrained embedding, dtnet and lite0, calibrated
    # (the paper's comparison is not); a temperature changes no answer of a refitted classical model, so those score
    # as they do there (a net holds out its calibration split instead)
    images = doc["beyond"][1]
    assert images["study"] == "terrain" and images["protocol"]["split"] == "grouped"
    pairs = {(r["model"], r["input"]) for r in images["results"]}
    assert {
        ("dtnet", "raw"),
        ("svm", "texture"),
        ("cnn1", "raw"),
        ("svm", "hog"),
        ("logreg", "embed"),
        ("lite0", "raw"),
    } <= pairs
    assert images["inputs"]["embed"]["backbone"] == "lite0"
    assert {r["calibration"] for r in images["results"]} == {"temperature"} and all(
        "ece_uncalibrated_mean" in r for r in images["results"]
    )
    assert {r["calibration"] for s in doc["studies"] for r in s["results"]} == {"none"}
    paper = {(r["model"], r["input"]): r["accuracies"] for r in doc["studies"][3]["results"]}
    classical = [r for r in images["results"] if (r["model"], r["input"]) in paper and r["model"] in ("svm", "mlp30")]
    assert classical and all(r["accuracies"] == paper[(r["model"], r["input"])] for r in classical)
    assert "| DTNET | raw |" in md and "accuracy against training time" in md

    # an interrupted run resumes: finished runs are reused, not recomputed
    stored = sorted((out / "runs").rglob("*.json"))
    # (slip 8 pairs + terrain 8 pairs) x 2 runs x 2 splits, and beyond the paper 6 models x 2 inputs (TINY's) x 2
    # runs (slip) and 16 terrain pairs x 2 runs (the paper's 8 again, calibrated)
    assert len(stored) == 2 * (8 * 2) + 2 * (8 * 2) + 6 * 2 * 2 + 16 * 2
    victim = stored[0]
    record = json.loads(victim.read_text())
    record["metrics"]["accuracy"] = 0.123456
    victim.write_text(json.dumps(record))
    stored[1].unlink()
    code, _, err = run_cli(["reproduce", "--out", out, "--precision", "fp32", "--quiet"], capsys, monkeypatch)
    assert code == 0, err
    again = json.loads((out / "results.json").read_text())
    assert any(0.123456 in r["accuracies"] for s in again["studies"] + again["beyond"] for r in s["results"])
    assert stored[1].exists()

    # other settings in the same folder are refused, naming what differs
    monkeypatch.setitem(rp.PROFILES, "quick", rp.Profile(**{**tiny.__dict__, "slip_epochs": 2}))
    code, _, err = run_cli(["reproduce", "--out", out, "--precision", "fp32", "--quiet"], capsys, monkeypatch)
    assert code == 2 and "profile" in err and "other settings" in err


CHILD = f"""
import sys
from deepterra.app import reproduce as rp
rp.PROFILES["quick"] = rp.Profile("quick", **{TINY!r})
rp.reproduce(out=sys.argv[1], show_progress=False, warn=lambda m: None)
"""


def _runs(out):
    return (
        sorted(p.relative_to(out).as_posix() for p in (out / "runs").rglob("*.json")) if (out / "runs").exists() else []
    )


def _assert_same(a, b, where: str, path: str = "") -> None:
    """Equal documents, numbers to a relative 1e-5: a net's first fit in a fresh process (the resumed one) can differ
    from a later fit in the 7th digit (issue 26, item 4), which a float printed in full shows."""
    import math

    if isinstance(a, dict) and isinstance(b, dict):
        assert sorted(a) == sorted(b), f"{where}: keys of {path or 'the document'} differ"
        for k in a:
            _assert_same(a[k], b[k], where, f"{path}.{k}")
    elif isinstance(a, list) and isinstance(b, list):
        assert len(a) == len(b), f"{where}: lengths of {path} differ"
        for i, (x, y) in enumerate(zip(a, b)):
            _assert_same(x, y, where, f"{path}[{i}]")
    elif isinstance(a, float) or isinstance(b, float):
        assert math.isclose(a, b, rel_tol=1e-5, abs_tol=1e-9) or (a != a and b != b), f"{where}: {path} {a} != {b}"
    else:
        assert a == b, f"{where}: {path} {a!r} != {b!r}"


#: Runs the killed process has left to do: a random draw of the reference's, so that every kind of run (a net's, a
#: classical model's, either study's) can be the one cut off, at a fraction of a whole run's time.
TO_DO = 8


def test_a_run_killed_at_a_random_moment_resumes_to_the_same_results(reference, tmp_path):
    import random
    import shutil
    import signal
    import subprocess
    import sys
    import time

    from test_determinism import _without_timings

    script = tmp_path / "child.py"
    script.write_text(CHILD)
    killed = tmp_path / "killed"
    folder, reference_results, expected, runs = reference
    shutil.copytree(runs, killed / "runs")  # as a process killed earlier left it
    to_do = random.sample(expected, TO_DO)
    for run in to_do:
        (killed / run).unlink()
    kill_after = len(expected) - TO_DO + random.randint(1, TO_DO - 1)  # any moment must do; the message names it
    where = f"killed after {kill_after} runs, {', '.join(to_do)} to do"
    child = subprocess.Popen([sys.executable, script, killed])
    while len(_runs(killed)) < kill_after and child.poll() is None:
        time.sleep(0.05)
    child.send_signal(signal.SIGKILL)
    child.wait()
    assert not (killed / "results.json").exists(), f"{where}, yet finished"
    subprocess.run([sys.executable, script, killed], check=True, timeout=600)  # the same --out: resumes
    assert _runs(killed) == expected, where  # none lost, none counted twice
    # the embedded terrain default is built under each --out: its path is the one difference allowed
    a, b = (
        _without_timings(json.loads(text.replace(str(d), "OUT")))
        for d, text in ((folder, reference_results), (killed, (killed / "results.json").read_text()))
    )
    _assert_same(a, b, where)
    assert not list(killed.parent.glob(".killed.staging.*")) and not list(killed.rglob("*.tmp"))


def test_the_cpu_estimate_times_the_image_cnns_on_the_profiles_shapes():
    tiny = rp.Profile(
        "tiny",
        slip_runs=1,
        slip_epochs=1,
        slip_max_samples=10,
        terrain_runs=1,
        terrain_epochs=2,
        terrain_per_class=2,
        terrain_raw_size=16,
        terrain_batch=4,
    )
    hours = rp.estimate_hours(tiny, "fp32")
    assert 0 < hours < 0.01  # two tiny CNN runs per split: seconds, not hours
