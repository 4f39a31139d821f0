"""Bad logs get one line naming the file and what was expected, exit code 2, and no output."""

import gzip
import json

import pytest

from cli_helpers import run_cli
from conftest import make_log


def _write(folder, name, text):
    folder.mkdir(exist_ok=True)
    (folder / name).write_text(text)
    return folder


def _cases(tmp_path):
    good = make_log(50)
    d = {}
    d["missing column"] = (good.drop(columns=["accel_z"]), "accel_z")
    nan = good.copy()
    nan.loc[7, "torque"] = float("nan")
    d["nan"] = (nan, "row 9, column 'torque'")
    inf = good.copy()
    inf.loc[3, "accel_x"] = float("inf")
    d["inf"] = (inf, "row 5, column 'accel_x'")
    back = good.copy()
    back.loc[10, "time"] = back.loc[8, "time"]
    d["time goes back"] = (back, "does not increase")
    noslip = good.copy()
    noslip["slip"] = -0.5
    d["no valid slip"] = (noslip, "no sample with valid slip")
    percent = good.copy()
    percent["slip"] = 100 * percent["slip"]
    d["slip in percent"] = (percent, 'percent? set slip_unit = "percent"')
    twice = good.rename(columns={"gyro_y": "accel_x"})
    d["a column twice"] = (twice, "column 'accel_x' appears twice in the header")
    cased = good.rename(columns={"gyro_y": " Accel_X"})
    d["two columns by case"] = (cased, "columns 'accel_x' and ' Accel_X' differ only in case or spaces")
    return d


@pytest.mark.parametrize(
    "case",
    [
        "missing column",
        "nan",
        "inf",
        "time goes back",
        "no valid slip",
        "slip in percent",
        "a column twice",
        "two columns by case",
        "empty",
        "delimiter",
        "garbled gzip",
    ],
)
def test_bad_log_is_one_line_exit_2_no_output(case, tmp_path, capsys, monkeypatch):
    folder = tmp_path / "logs"
    folder.mkdir()
    if case == "empty":
        (folder / "run.csv").write_text("")
        expect = "empty file"
    elif case == "delimiter":
        make_log(30).to_csv(folder / "run.csv", sep=";", index=False)
        expect = "found ';'"
    elif case == "garbled gzip":
        (folder / "run.csv.gz").write_bytes(gzip.compress(b"time,torque\n1,2\n")[:12])
        expect = "run.csv.gz"
    else:
        df, expect = _cases(tmp_path)[case]
        df.to_csv(folder / "run.csv", index=False)
    out = tmp_path / "out"
    code, stdout, err = run_cli(
        ["slip", "evaluate", "--data", folder, "--out", out, "--runs", "1", "--quiet"], capsys, monkeypatch
    )
    assert code == 2
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert "run.csv" in lines[0] and expect in lines[0]
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if "staging" in p.name]


def test_slip_partly_outside_0_1_is_dropped_with_a_warning_line(tmp_path, capsys, monkeypatch):
    folder = tmp_path / "logs"
    folder.mkdir()
    for k in range(3):
        log = make_log(seed=k)
        log.loc[:39, "slip"] = 1.2  # 40 of 400 samples
        log.to_csv(folder / f"run{k}.csv", index=False)
    out = tmp_path / "out"
    code, _, err = run_cli(
        [
            "slip",
            "evaluate",
            "--data",
            folder,
            "--out",
            out,
            "--models",
            "svm",
            "--inputs",
            "raw",
            "--runs",
            "1",
            "--quiet",
        ],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    warned = [line for line in err.splitlines() if line.startswith("deepterra: warning:")]
    assert len(warned) == 1 and "dropped 120 samples (10.0 %) with slip outside [0, 1]" in warned[0], err
    notes = json.loads((out / "results.json").read_text())["dataset"]["notes"]
    assert any("dropped 120 samples (10.0 %)" in n for n in notes)


def test_two_roles_mapped_to_one_column_are_refused(log_folder, tmp_path, capsys, monkeypatch):
    (log_folder / "deepterra.toml").write_text('[channels]\ntorque = "torque"\naccel_x = "torque"\n')
    code, _, err = run_cli(
        ["slip", "evaluate", "--data", log_folder, "--out", tmp_path / "o", "--runs", "1", "--quiet"],
        capsys,
        monkeypatch,
    )
    assert code == 2 and "roles torque and accel_x both map to 'torque'" in err and len(err.strip().splitlines()) == 1


def test_unknown_model_and_input_are_named(log_folder, tmp_path, capsys, monkeypatch):
    for flag, value in (("--models", "svm,forest"), ("--inputs", "filtered,fft"), ("--split", "kfold")):
        code, _, err = run_cli(
            ["slip", "evaluate", "--data", log_folder, "--out", tmp_path / "o", flag, value], capsys, monkeypatch
        )
        assert code == 2 and value.split(",")[-1] in err


def test_missing_named_data_set_says_what_it_needs(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("DEEPTERRA_DATA", str(tmp_path / "nowhere"))
    code, _, err = run_cli(["slip", "evaluate", "--data", "drive", "--out", tmp_path / "o"], capsys, monkeypatch)
    assert code == 2 and "DEEPTERRA_DATA" in err


def test_a_second_run_on_the_same_out_is_refused_and_an_unwritable_out_reported(tmp_path, capsys, monkeypatch):
    from deepterra.paths import claim

    out = tmp_path / "out"
    args = [
        "slip",
        "evaluate",
        "--data",
        "sim",
        "--out",
        out,
        "--models",
        "svm",
        "--inputs",
        "raw",
        "--runs",
        "1",
        "--quiet",
    ]
    with claim(out):  # another run holds the folder
        code, _, err = run_cli(args, capsys, monkeypatch)
    assert code == 2 and "another deepterra run" in err and not out.exists()
    assert not list(tmp_path.glob(".*.lock"))  # released and removed
    blocked = tmp_path / "a-file"
    blocked.write_text("not a folder")
    code, _, err = run_cli(
        ["slip", "evaluate", "--data", "sim", "--out", blocked / "o", "--runs", "1", "--quiet"], capsys, monkeypatch
    )
    assert code == 2 and "cannot write here" in err and len(err.strip().splitlines()) == 1


def test_claiming_a_folder_removes_what_a_killed_run_left_half_written(tmp_path):
    from deepterra.paths import claim

    out = tmp_path / "out"
    (out / "runs").mkdir(parents=True)
    (out / "runs" / ".svm__raw__0.json.x1y2.tmp").write_text('{"half')  # atomic_open's temporary, cut short
    (tmp_path / ".out.staging.abc").mkdir()  # staged_dir's folder, never moved in
    (out / "data" / ".textures.staging.def").mkdir(parents=True)
    mine = [out / "notes.tmp", out / ".my-settings", out / "runs" / "svm__raw__0.json"]  # not names deepterra makes
    for p in mine:
        p.write_text("keep")
    with claim(out):
        pass
    assert not list(tmp_path.rglob("*staging*")) and not list(out.rglob(".*.tmp"))
    assert all(p.read_text() == "keep" for p in mine)
