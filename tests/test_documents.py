"""The results documents: what a run returns is what results.json holds; earlier documents load, later or foreign
ones are refused in one line."""

import json

import pytest

from cli_helpers import run_cli
from deepterra.documents import RESULTS_SCHEMA, Report, StudyResults
from deepterra.errors import DataError


def test_a_written_results_document_reads_back_as_the_run_returned_it(log_folder, tmp_path, capsys, monkeypatch):
    out = tmp_path / "ev"
    args = [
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
        "--no-learning-curve",
        "--quiet",
    ]
    code, _, err = run_cli([*args, "--inputs", "raw", "--target", "slip"], capsys, monkeypatch)
    assert code == 0, err
    raw = json.loads((out / "results.json").read_text())
    doc = StudyResults.read(out / "results.json")
    assert raw["schema"] == RESULTS_SCHEMA and doc.to_json() == raw  # nothing lost, nothing added
    assert doc.settings["target"] == "slip" and doc.settings["calibration"] == "temperature"
    assert doc.result("svm", "raw") == raw["results"][0] and doc.result("svm", "filtered") is None
    counts = raw["dataset"]["class_counts"]
    assert doc.majority == max(counts.values()) / sum(counts.values()) and doc.classes == list(counts)


def test_documents_of_earlier_versions_load_and_others_are_refused_in_one_line(tmp_path):
    old = {"study": "slip", "dataset": {"classes": ["a"]}, "protocol": {}, "inputs": {}, "results": [], "epochs": 3}
    doc = StudyResults.from_json(old)  # written before the schema was recorded: read as this version's
    assert doc.settings == {"epochs": 3} and doc.to_json() == {
        **old,
        "schema": RESULTS_SCHEMA,
        "wall_seconds": 0.0,
        "environment": {},
    }
    cases = [
        ({**old, "schema": RESULTS_SCHEMA + 1}, f"results schema {RESULTS_SCHEMA + 1}; this deepterra reads 0 to"),
        ({k: v for k, v in old.items() if k != "dataset"}, "no 'dataset': expected a deepterra results document"),
        ([1, 2], "a JSON list; expected a deepterra results document"),
        ({**old, "schema": "1"}, "results schema '1'"),
    ]
    for content, message in cases:
        path = tmp_path / "results.json"
        path.write_text(json.dumps(content))
        with pytest.raises(DataError, match=message) as exc:
            StudyResults.read(path)
        assert str(exc.value).startswith(str(path)) and "\n" not in str(exc.value)
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(DataError, match="invalid JSON"):
        StudyResults.read(tmp_path / "bad.json")
    report = {"studies": [old], "beyond": [], "profile": {}, "machine": {}, "versions": {}, "data": {}, "device": "cpu"}
    with pytest.raises(DataError, match="no 'seed'"):
        Report.from_json(report)
    loaded = Report.from_json({**report, "seed": 0, "wall_seconds": 1.0})
    assert loaded.precision == "fp32" and loaded.studies[0].study == "slip"
    assert Report.from_json(loaded.to_json()) == loaded
