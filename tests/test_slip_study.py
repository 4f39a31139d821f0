"""The slip study end to end through the CLI, on generated logs."""

import json

import numpy as np
import pandas as pd

from cli_helpers import run_cli
from conftest import make_log
from deepterra.data.mapping import LogMapping
from deepterra.data.tabular import load_logs


def test_evaluate_writes_results_and_figures(log_folder, tmp_path, capsys, monkeypatch):
    out = tmp_path / "ev"
    (out).mkdir()
    (out / "keep.txt").write_text("mine")
    code, _, err = run_cli(
        [
            "slip",
            "evaluate",
            "--data",
            log_folder,
            "--out",
            out,
            "--runs",
            "3",
            "--epochs",
            "2",
            "--models",
            "svm,mlp,dnn,cnn1d",
            "--inputs",
            "filtered,raw,window",
            "--no-learning-curve",
            "--quiet",
        ],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    res = json.loads((out / "results.json").read_text())
    assert res["study"] == "slip"
    assert set(res["dataset"]) >= {"name", "n_samples", "classes", "class_counts"}
    assert res["protocol"]["split"] == "grouped" and res["protocol"]["test_fractions"] == [0.3, 0.4, 0.5]
    assert len(res["results"]) == 12
    for r in res["results"]:
        assert set(r) >= {
            "model",
            "input",
            "accuracy_mean",
            "accuracy_std",
            "accuracies",
            "confusion",
            "train_seconds",
            "test_seconds",
            "history",
        }
        assert len(r["accuracies"]) == 3 and np.isclose(r["accuracy_mean"], np.mean(r["accuracies"]))
        assert np.array(r["confusion"]).sum() == sum(r["n_test"])
        assert (r["history"] is not None) == (r["model"] in ("dnn", "cnn1d"))
    assert sum(res["dataset"]["class_counts"].values()) == res["dataset"]["n_samples"]
    for fig in ("accuracy.png", "epochs.png", "confusion_svm_filtered.png", "confusion_cnn1d_window.png"):
        assert (out / fig).stat().st_size > 1000
    assert (out / "keep.txt").read_text() == "mine"


def test_random_split_is_the_papers(log_folder, tmp_path, capsys, monkeypatch):
    out = tmp_path / "ev"
    code, _, err = run_cli(
        [
            "slip",
            "evaluate",
            "--data",
            log_folder,
            "--out",
            out,
            "--runs",
            "2",
            "--models",
            "svm",
            "--split",
            "random",
            "--no-learning-curve",
            "--quiet",
        ],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    assert json.loads((out / "results.json").read_text())["protocol"]["split"] == "random"


def test_fit_score_predict_round_trip(log_folder, tmp_path, capsys, monkeypatch):
    model = tmp_path / "model"
    for name, inp in (("svm", "filtered"), ("cnn1d", "window")):
        code, _, err = run_cli(
            [
                "slip",
                "fit",
                "--data",
                log_folder,
                "--model",
                name,
                "--input",
                inp,
                "--epochs",
                "3",
                "--out",
                model,
                "--quiet",
            ],
            capsys,
            monkeypatch,
        )
        assert code == 0, err
        assert (model / "model.json").exists() and not list(model.glob("*.pkl"))
        code, out, err = run_cli(
            ["slip", "score", "--model", model, "--data", log_folder, "--json"], capsys, monkeypatch
        )
        assert code == 0, err
        res = json.loads(out)
        assert set(res) == {"accuracy", "confusion", "classes", "n"}
        assert res["classes"] == ["low", "moderate", "high"] and np.array(res["confusion"]).sum() == res["n"]
        assert res["accuracy"] > 0.5  # a learnable log; chance is about 1/3
    # predict works on a log without ground truth
    unlabelled = tmp_path / "unlabelled.csv"
    make_log(120, seed=9).drop(columns=["slip"]).to_csv(unlabelled, index=False)
    pred_file = tmp_path / "pred.csv"
    code, _, err = run_cli(
        ["slip", "predict", "--model", model, "--data", unlabelled, "--out", pred_file], capsys, monkeypatch
    )
    assert code == 0, err
    pred = pd.read_csv(pred_file)
    assert len(pred) == 120 and set(pred["class"]) <= {"low", "moderate", "high"}
    np.testing.assert_allclose(pred[["p_low", "p_moderate", "p_high"]].sum(axis=1), 1, atol=1e-3)


def test_column_mapping_from_toml_and_parquet(tmp_path):
    df = make_log(80).rename(columns={"time": "t_ms", "torque": "tau", "slip": "slip_pct"})
    df["t_ms"] *= 1000
    df["slip_pct"] *= 100
    df["trial"] = np.repeat(["a", "b"], 40)
    df.loc[40:, "t_ms"] -= df.loc[40, "t_ms"]  # each trial restarts its clock
    folder = tmp_path / "rig"
    folder.mkdir()
    df.to_parquet(folder / "rig.parquet")
    (folder / "deepterra.toml").write_text(
        '[log]\ntime = "t_ms"\ntime_unit = "ms"\nrun = "trial"\nslip = "slip_pct"\nslip_unit = "percent"\n'
        '[channels]\ntorque = "tau"\naccel_x = "accel_x"\ngyro_y = "gyro_y"\naccel_z = "accel_z"\n'
    )
    ds = load_logs(folder)
    assert [len(r) for r in ds.runs] == [40, 40]
    assert ds.runs[1].time[0] == 0 and np.isclose(ds.runs[0].time[1], 0.01)
    np.testing.assert_allclose(ds.runs[0].slip, make_log(80)["slip"][:40])
    same = load_logs(folder / "rig.parquet", LogMapping.from_toml(folder / "deepterra.toml"))
    assert len(same.runs) == 2


def test_version_and_what_made_a_result_are_recorded(log_folder, tmp_path, capsys, monkeypatch):
    """`deepterra --version`, and the versions that decide results in results.json and in a model folder."""
    from importlib import metadata

    import deepterra

    code, stdout, err = run_cli(["--version"], capsys, monkeypatch)
    assert code == 0, err
    assert stdout.startswith(f"deepterra {deepterra.__version__}")
    for package in ("torch", "scikit-learn", "numpy", "onnxruntime"):
        assert f"{package} {metadata.version(package)}" in stdout
    code, _, err = run_cli(
        [
            "slip",
            "evaluate",
            "--data",
            log_folder,
            "--out",
            tmp_path / "ev",
            "--runs",
            "1",
            "--models",
            "svm",
            "--inputs",
            "raw",
            "--no-learning-curve",
            "--quiet",
        ],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    env = json.loads((tmp_path / "ev" / "results.json").read_text())["environment"]
    code, _, err = run_cli(
        ["slip", "fit", "--data", log_folder, "--model", "svm", "--input", "raw", "--out", tmp_path / "m", "--quiet"],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    saved = json.loads((tmp_path / "m" / "model.json").read_text())["versions"]
    for found in (env, saved):
        assert found["deepterra"] == deepterra.__version__ and found["onnxruntime"] == metadata.version("onnxruntime")
        assert found["torch"] == metadata.version("torch") and "git_commit" in found


def test_label_step_and_window_by_hand(tmp_path, capsys, monkeypatch):
    import json

    import numpy as np

    from deepterra.data.signals import Run
    from deepterra.studies.slip import relabel, steps

    slip = np.array([0.1, 0.2, 0.9, np.nan, 0.5, 0.6, 0.7])
    cmd = np.array([1.0, 1.0, 1.0, 2.0, 2.0, 2.0, 2.0])
    run = Run("r", np.arange(7) * 0.1, {"cmd_speed": cmd, "torque": np.arange(7.0)}, slip)
    assert steps(run).tolist() == [0, 0, 0, 1, 1, 1, 1]
    np.testing.assert_allclose(relabel(slip, run, "step", 3), [0.2] * 3 + [0.6] * 4)
    # the median of the last 3 valid slips (fewer at the start; NaN left out)
    np.testing.assert_allclose(relabel(slip, run, "window", 3), [0.1, 0.15, 0.2, 0.55, 0.7, 0.55, 0.6])
    np.testing.assert_allclose(relabel(slip, run, "sample", 3), slip)
    # end to end: the results say which label the runs were scored on
    from conftest import make_log

    folder = tmp_path / "logs"
    folder.mkdir()
    for k in range(3):
        df = make_log(seed=k)
        df["cmd_speed"] = np.repeat([1.0, 2.0, 3.0, 4.0], len(df) // 4)  # half a slip swing each: high, low, …
        df.to_csv(folder / f"run{k}.csv", index=False)
    code, _, err = run_cli(
        [
            "slip",
            "evaluate",
            "--data",
            folder,
            "--out",
            tmp_path / "o",
            "--models",
            "gbm",
            "--inputs",
            "filtered",
            "--runs",
            "2",
            "--label",
            "step",
            "--no-learning-curve",
            "--quiet",
        ],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    doc = json.loads((tmp_path / "o" / "results.json").read_text())
    assert doc["label"] == "step" and doc["inputs"]["filtered"]["label"] == "step"
    code, _, err = run_cli(
        [
            "slip",
            "evaluate",
            "--data",
            folder,
            "--out",
            tmp_path / "p",
            "--label",
            "run",
            "--no-learning-curve",
            "--quiet",
        ],
        capsys,
        monkeypatch,
    )
    assert code == 2 and "--label 'run': expected one of sample, step, window" in err


def test_a_slip_model_saved_with_its_classes_as_a_dict_still_scores_and_exports(
    log_folder, tmp_path, capsys, monkeypatch
):
    """Earlier versions saved {names, thresholds} as the classes; every study now saves a list, the thresholds beside."""
    from deepterra.models.persist import MODEL_JSON, _doc_hash

    model = tmp_path / "m"
    code, _, err = run_cli(["slip", "fit", "--data", log_folder, "--out", model, "--quiet"], capsys, monkeypatch)
    assert code == 0, err
    doc = json.loads((model / MODEL_JSON).read_text())
    assert doc["meta"]["classes"] == ["low", "moderate", "high"] and doc["meta"]["thresholds"] == [0.3, 0.6]
    code, new, _ = run_cli(["slip", "score", "--model", model, "--data", log_folder, "--json"], capsys, monkeypatch)
    meta = doc["meta"]
    meta["classes"] = {"names": meta["classes"], "thresholds": meta.pop("thresholds")}
    doc["sha256"] = _doc_hash(doc)
    (model / MODEL_JSON).write_text(json.dumps(doc))
    code, old, err = run_cli(["slip", "score", "--model", model, "--data", log_folder, "--json"], capsys, monkeypatch)
    assert code == 0 and json.loads(old) == json.loads(new), err
    code, _, err = run_cli(["export", model, "--out", tmp_path / "m.onnx"], capsys, monkeypatch)
    assert code == 0, err
    code, again, err = run_cli(
        ["slip", "score", "--model", tmp_path / "m.onnx", "--data", log_folder, "--json"], capsys, monkeypatch
    )
    assert code == 0 and json.loads(again)["classes"] == ["low", "moderate", "high"], err
