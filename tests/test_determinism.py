"""Same seed, same bytes: two runs give byte-identical results.json apart from the timings, kept in their own
fields (train_seconds, test_seconds, wall_seconds)."""

import json

from cli_helpers import run_cli

TIMINGS = {"train_seconds", "test_seconds", "wall_seconds"}


def _without_timings(value):
    if isinstance(value, dict):
        return {k: _without_timings(v) for k, v in value.items() if k not in TIMINGS}
    if isinstance(value, list):
        return [_without_timings(v) for v in value]
    return value


def test_two_runs_with_one_seed_write_the_same_results(log_folder, tmp_path, capsys, monkeypatch):
    texts = []
    for k in range(2):
        out = tmp_path / f"r{k}"
        code, _, err = run_cli(
            [
                "slip",
                "evaluate",
                "--data",
                log_folder,
                "--out",
                out,
                "--models",
                "svm,gbm,cnn1d,tcn",  # two of scikit-learn's, two nets (one trainer serves every net)
                "--inputs",
                "window",  # every model reads it: the grid of one input halves the fits
                "--runs",
                "2",
                "--epochs",
                "2",
                "--seed",
                "7",
                "--no-learning-curve",
                "--quiet",
            ],
            capsys,
            monkeypatch,
        )
        assert code == 0, err
        texts.append((out / "results.json").read_text())
    a, b = (_without_timings(json.loads(t)) for t in texts)
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
    # and a different seed does change the runs (the comparison above can fail)
    out = tmp_path / "other"
    code, _, err = run_cli(
        [
            "slip",
            "evaluate",
            "--data",
            log_folder,
            "--out",
            out,
            "--models",
            "cnn1d",
            "--inputs",
            "window",
            "--runs",
            "2",
            "--epochs",
            "2",
            "--seed",
            "8",
            "--no-learning-curve",
            "--quiet",
        ],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    other = _without_timings(json.loads((out / "results.json").read_text()))["results"][0]
    mine = next(r for r in a["results"] if r["model"] == "cnn1d" and r["input"] == "window")
    assert other["runs"] != mine["runs"]
