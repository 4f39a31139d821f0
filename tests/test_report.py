"""The reproduction report: its table, its reading, and how a real browser renders it."""

import base64
import os

import pytest

from deepterra.documents import Report, StudyResults
from deepterra.report.browser import check_in_browser, find_chromium
from deepterra.report.document import write_report
from deepterra.report.figures import accuracy_bars


def _study(name, split, accs):
    results = [
        {
            "model": m,
            "input": i,
            "accuracy_mean": a,
            "accuracy_std": 0.01,
            "accuracies": [a],
            "balanced_accuracy_mean": a - 0.05,
            "macro_f1_mean": a - 0.1,
            "ece_mean": 0.05,
            "baseline": {"accuracy": 0.5, "balanced_accuracy": 0.5, "macro_f1": 0.33},
            "confusion": [[5, 1], [1, 5]],
            "train_seconds": [1.0],
            "test_seconds": [0.1],
            "history": None,
        }
        for (m, i), a in accs.items()
    ]
    return {
        "study": name,
        "protocol": {"split": split, "runs": 1, "group": "session"},
        "results": results,
        "inputs": {"proprio": {"window": 32}},
        "dataset": {
            "name": f"{name}-data",
            "n_samples": 12,
            "classes": ["a", "b"],
            "class_counts": {"a": 6, "b": 6},
            "n_groups": 3,
        },
    }


@pytest.fixture
def report(tmp_path):
    slip_accs = {("svm", "filtered"): 0.8, ("svm", "raw"): 0.5, ("cnn1d", "filtered"): 0.85, ("cnn1d", "raw"): 0.84}
    terr_accs = {("svm", "hog"): 0.9, ("svm", "raw"): 0.3, ("cnn1", "raw"): 0.88}
    studies = [
        _study("slip", "random", slip_accs),
        _study("slip", "grouped", {k: v - 0.1 for k, v in slip_accs.items()}),
        _study("terrain", "random", terr_accs),
        _study("terrain", "grouped", terr_accs),
    ]
    fig = accuracy_bars(studies[0]["results"], "test", tmp_path / "acc.png", 0.5)
    beyond = [_study("slip", "grouped", {("gbm", "proprio"): 0.75, ("svm", "filtered"): 0.55})]
    doc = {
        "studies": studies,
        "beyond": beyond,
        "profile": {"name": "quick", "reductions": {"runs": "1"}},
        "machine": {"cpu": "test cpu", "cores": 2, "gpu": None},
        "versions": {"deepterra": "0"},
        "data": {"x": {"source": "here", "sha256": "ab" * 32}},
        "device": "cpu",
        "seed": 0,
        "wall_seconds": 1.0,
    }
    # a report document as earlier versions wrote it (no schema, no precision): it reads as this version's
    return write_report(
        Report.from_json(doc),
        [("Accuracy", fig)],
        tmp_path,
        [("Slip beyond the paper.", StudyResults.from_json(beyond[0]))],
    )


def test_report_tables_paper_figures_and_reading(report):
    md, page = report
    text = md.read_text()
    # grouped accuracy, then its balanced accuracy, macro-F1 and majority baseline, then the paper's figure
    assert "| slip | SVM | filtered | 80.0 ± 1.0 % | 70.0 ± 1.0 % | 65.0 % | 0.600 | 50.0 % | 83 % |" in text
    assert "| terrain | CNN1 | raw | 88.0 ± 1.0 % | 88.0 ± 1.0 % | 83.0 % | 0.780 | 50.0 % | 87 % |" in text
    beyond = text.split("## Beyond the paper")[1]
    assert beyond.index("| GBM | proprio | 75.0 ± 1.0 % | 70.0 % | 0.650 | 50.0 % | 0.050 |") < beyond.index("| SVM |")
    assert "the claim holds on" in text  # deep gap 1 point, SVM gap 30 points
    assert "collapse of raw-pixel SVM is reproduced" in text
    assert "10.0 points below the paper's random split" in text
    assert "data:image/png;base64," in page.read_text() and "http" not in page.read_text().split("<body>")[1]


def _need_chromium():
    if find_chromium() is None:
        if os.environ.get("CI") == "true":
            pytest.fail("Chromium is required under CI=true (.ci/run installs Debian's chromium)")
        pytest.skip("Chromium not installed (apt-get install chromium)")


def test_report_renders_in_chromium_without_broken_images(report):
    _need_chromium()
    _, page = report
    seen = check_in_browser(page)
    assert seen == {"images": 1, "broken_images": 0, "page_errors": []}


def test_browser_check_catches_a_broken_image(report):
    _need_chromium()
    _, page = report
    text = page.read_text()
    start = text.index("base64,") + len("base64,")
    page.write_text(text[:start] + base64.b64encode(b"not a png").decode() + text[text.index("'", start) :])
    seen = check_in_browser(page)
    assert seen["broken_images"] == 1
