"""The protocol's runs in local processes and on a Dask cluster: the same results as the serial run."""

import json

import numpy as np
import pytest

from cli_helpers import run_cli
from deepterra.evaluation.runner import DASK_PROBABILITY_BOUND, Runner
from test_determinism import _without_timings

ARGS = [
    "--models",
    "svm,dnn",
    "--inputs",
    "window",
    "--runs",
    "2",
    "--epochs",
    "2",
    "--seed",
    "3",
    "--no-learning-curve",
]
ARGS += ["--calibration", "none", "--quiet"]  # the SVM's probe fits: not what is compared here


def _results(log_folder, out, capsys, monkeypatch, *extra):
    code, _, err = run_cli(["slip", "evaluate", "--data", log_folder, "--out", out, *ARGS, *extra], capsys, monkeypatch)
    assert code == 0, err
    return _without_timings(json.loads((out / "results.json").read_text()))["results"]


def _net_probabilities(seed: int) -> np.ndarray:
    """A DNN and a CNN-1D fitted on fixed windows in whatever process runs this: their probabilities."""
    from deepterra.models import create

    rng = np.random.default_rng(seed)
    X = rng.standard_normal((400, 4, 32)).astype(np.float32)
    y = (X[:, 0, :8].mean(1) > 0).astype(int) + (X[:, 1].std(1) > 1)
    return np.stack(
        [create(name, n_classes=3, epochs=2, random_state=seed).fit(X, y).predict_proba(X) for name in ("dnn", "cnn1d")]
    )


def test_jobs_and_a_dask_cluster_give_the_serial_results(log_folder, tmp_path, capsys, monkeypatch):
    distributed = pytest.importorskip("dask.distributed")
    serial = _results(log_folder, tmp_path / "serial", capsys, monkeypatch)
    assert _results(log_folder, tmp_path / "jobs", capsys, monkeypatch, "--jobs", "2") == serial
    probabilities = list(Runner().map(_net_probabilities, range(2)))
    with Runner(jobs=2) as runner:  # local processes: the same bytes
        assert all(np.array_equal(a, b) for a, b in zip(runner.map(_net_probabilities, range(2)), probabilities))
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        dask = _results(log_folder, tmp_path / "dask", capsys, monkeypatch, "--scheduler", cluster.scheduler_address)
        with Runner(scheduler=cluster.scheduler_address) as runner:
            in_workers = list(runner.map(_net_probabilities, range(2)))
    # a net's probabilities from a Dask worker: within the bound the README gives (equal bytes on the machines measured so far)
    gap = max(float(np.abs(a - b).max()) for a, b in zip(in_workers, probabilities))
    assert gap <= DASK_PROBABILITY_BOUND, f"a net's probabilities from a Dask worker differ by {gap:.2e}"
    # the classical models give the same bytes; the nets the same predictions and ECE within the bound
    for mine, theirs in zip(dask, serial):
        if mine["model"] == "svm":
            assert mine == theirs
        else:
            assert mine["accuracies"] == theirs["accuracies"] and mine["confusion"] == theirs["confusion"]
            assert mine["runs"][0].keys() == theirs["runs"][0].keys()
            assert np.allclose(
                [r["ece"] for r in mine["runs"]],
                [r["ece"] for r in theirs["runs"]],
                rtol=0,
                atol=DASK_PROBABILITY_BOUND,
            )


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--jobs", "0"], "--jobs 0: expected a whole number"),
        (["--scheduler", "tcp://127.0.0.1:9"], "cannot reach the Dask scheduler"),
    ],
)
def test_bad_jobs_and_unreachable_schedulers_are_refused_before_work(
    extra, message, log_folder, tmp_path, capsys, monkeypatch
):
    if "--scheduler" in extra:
        pytest.importorskip("dask.distributed")
    code, _, err = run_cli(
        ["slip", "evaluate", "--data", log_folder, "--out", tmp_path / "o", *ARGS, *extra], capsys, monkeypatch
    )
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_jobs_run_after_a_report_drew_its_figures_in_the_same_process():
    from deepterra.app.reproduce import _figure_pool

    with _figure_pool(2) as pool:  # what reproduce draws its figures in
        assert pool.submit(abs, -3).result() == 3
    with Runner(jobs=2) as runner:  # joblib's loky pool, which a pool made outside it had broken
        assert list(runner.map(abs, [-1, -2, 3])) == [1, 2, 3]
