"""The protocol's runs in local processes and on a Dask cluster: the same results as the serial run."""

import json

import numpy as np
import pytest

from cli_helpers import run_cli
from test_determinism import _without_timings

ARGS = ["--models", "svm,dnn", "--inputs", "window", "--runs", "2", "--epochs", "2", "--seed", "3",
        "--quiet"]


def _results(log_folder, out, capsys, monkeypatch, *extra):
    code, _, err = run_cli(["slip", "evaluate", "--data", log_folder, "--out", out, *ARGS, *extra], capsys, monkeypatch)
    assert code == 0, err
    return _without_timings(json.loads((out / "results.json").read_text()))["results"]


def test_jobs_and_a_dask_cluster_give_the_serial_results(log_folder, tmp_path, capsys, monkeypatch):
    distributed = pytest.importorskip("dask.distributed")
    serial = _results(log_folder, tmp_path / "serial", capsys, monkeypatch)
    assert _results(log_folder, tmp_path / "jobs", capsys, monkeypatch, "--jobs", "2") == serial
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        dask = _results(log_folder, tmp_path / "dask", capsys, monkeypatch, "--scheduler", cluster.scheduler_address)
    # the classical models give the same bytes; a net trained in a Dask worker the same predictions, with
    # probabilities that can differ in the 7th digit (seen once in CI), so ECE and losses only agree closely
    for mine, theirs in zip(dask, serial):
        if mine["model"] == "svm":
            assert mine == theirs
        else:
            assert mine["accuracies"] == theirs["accuracies"] and mine["confusion"] == theirs["confusion"]
            assert mine["runs"][0].keys() == theirs["runs"][0].keys()
            assert np.allclose([r["ece"] for r in mine["runs"]], [r["ece"] for r in theirs["runs"]], rtol=1e-5)


@pytest.mark.parametrize("extra, message", [(["--jobs", "0"], "--jobs 0: expected a whole number"),
                                            (["--scheduler", "tcp://127.0.0.1:9"], "cannot reach the Dask scheduler")])
def test_bad_jobs_and_unreachable_schedulers_are_refused_before_work(extra, message, log_folder, tmp_path, capsys,
                                                                     monkeypatch):
    if "--scheduler" in extra:
        pytest.importorskip("dask.distributed")
    code, _, err = run_cli(["slip", "evaluate", "--data", log_folder, "--out", tmp_path / "o", *ARGS, *extra],
                           capsys, monkeypatch)
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()
