"""Training precision: chosen from the hardware, refused where it is not native, recorded, and close to fp32."""

import json

import numpy as np
import pytest

from cli_helpers import run_cli
from deepterra.errors import DeepterraError
from deepterra.models import compute as prec
from deepterra.models import create


@pytest.fixture
def cpu_without_bf16(monkeypatch):
    monkeypatch.setattr(prec, "cpu_bf16", lambda: None)


@pytest.fixture
def cpu_with_amx(monkeypatch):
    monkeypatch.setattr(prec, "cpu_bf16", lambda: "AMX-BF16")


def test_auto_is_bf16_only_where_the_cpu_has_it_and_for_nets_it_speeds_up(cpu_with_amx):
    assert prec.resolve_precision("auto") == "bf16" and prec.resolve_precision("fp32") == "fp32"
    assert prec.resolve_precision("auto", pays=False) == "fp32" and prec.resolve_precision("bf16", pays=False) == "bf16"
    rng = np.random.default_rng(0)
    X, y = rng.standard_normal((60, 8, 4)).astype(np.float32), np.arange(60) % 2
    assert create("cnn1d", n_classes=2, epochs=1, precision="auto").fit(X, y).precision_ == "bf16"
    assert create("dnn", n_classes=2, epochs=1, precision="auto").fit(X, y).precision_ == "fp32"


def test_auto_falls_back_to_fp32_and_bf16_is_refused_without_it(cpu_without_bf16):
    assert prec.resolve_precision("auto") == "fp32"
    with pytest.raises(DeepterraError, match="precision bf16: this CPU lacks AMX-BF16 or AVX512-BF16"):
        prec.resolve_precision("bf16")
    with pytest.raises(DeepterraError, match="precision 'half': expected one of auto, fp32, bf16"):
        prec.resolve_precision("half")


def test_cpu_flags_are_read_from_cpuinfo(tmp_path, monkeypatch):
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nflags\t\t: fpu sse2 avx512f avx512_bf16\n")
    real = prec.Path

    monkeypatch.setattr(prec, "Path", lambda p: real(info) if p == "/proc/cpuinfo" else real(p))
    prec.cpu_bf16.cache_clear()
    try:
        assert prec.cpu_bf16() == "AVX512-BF16"
    finally:
        prec.cpu_bf16.cache_clear()


@pytest.mark.parametrize("name, shape", [("cnn1d", (16, 4)), ("cnn2", (24, 24))])
def test_bf16_training_lands_near_fp32(name, shape, cpu_with_amx):
    # where the CPU lacks bf16 the same autocast runs emulated: slower, the same numbers
    rng = np.random.default_rng(0)
    y = rng.integers(0, 3, 600)
    X = (rng.standard_normal((600, *shape)) + 1.5 * y.reshape(-1, *[1] * len(shape))).astype(np.float32)
    accs = {}
    for p in ("fp32", "bf16"):
        est = create(name, n_classes=3, epochs=4, batch_size=50, precision=p).fit(X[:400], y[:400])
        accs[p] = (est.predict(X[400:]) == y[400:]).mean()
    assert accs["fp32"] > 0.8 and abs(accs["bf16"] - accs["fp32"]) <= 0.05, accs


def test_results_record_the_precision_and_bf16_is_refused_before_work(
    log_folder, tmp_path, capsys, monkeypatch, cpu_without_bf16
):
    out = tmp_path / "r"
    code, _, err = run_cli(
        [
            "slip",
            "evaluate",
            "--data",
            log_folder,
            "--out",
            out,
            "--models",
            "dnn",
            "--inputs",
            "raw",
            "--runs",
            "1",
            "--epochs",
            "1",
            "--quiet",
        ],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    doc = json.loads((out / "results.json").read_text())
    assert doc["precision"] == "auto" and doc["results"][0]["precision"] == "fp32"  # what auto gave on this CPU
    code, _, err = run_cli(
        [
            "slip",
            "evaluate",
            "--data",
            log_folder,
            "--out",
            tmp_path / "b",
            "--models",
            "dnn",
            "--precision",
            "bf16",
            "--quiet",
        ],
        capsys,
        monkeypatch,
    )
    assert code == 2 and "lacks AMX-BF16" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "b").exists()
