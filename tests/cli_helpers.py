"""Run the real ``deepterra`` entry point in-process, as a user's shell would; what a fresh one imports."""

from __future__ import annotations

import sys

import pytest

from deepterra.cli import main


def run_cli(args: list[str], capsys, monkeypatch) -> tuple[int, str, str]:
    monkeypatch.setattr(sys, "argv", ["deepterra", *map(str, args)])
    with pytest.raises(SystemExit) as exc:
        main()
        raise SystemExit(0)
    out = capsys.readouterr()
    return int(exc.value.code or 0), out.out, out.err


def heavy_imports_opening(folder) -> list[str]:
    """What a fresh Python imports of onnx (a second's import, for its data types), scikit-learn and PyTorch while it
    opens ``folder`` on its saved graph as the node does."""
    import subprocess

    code = (
        "import sys; from deepterra.app.models import open_model; "
        f"open_model({str(folder)!r}).online(compile=True); "
        "print(' '.join(m for m in ('onnx', 'sklearn', 'torch') if m in sys.modules))"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    return res.stdout.split()
