"""Markdown tables from study results: ``python benchmarks/tables.py OUT_DIR [OUT_DIR …]`` (a study's folder, or
``deepterra reproduce``'s, which gives one table per study).

One row per (model, input) of each ``OUT_DIR/results.json`` (any study): accuracy, balanced accuracy and
macro-F1 with the majority baseline beside them, ECE, the open-set AUROCs and what the model's threshold finds where
they were measured, what ``auto`` chose in each run, regression errors
where the target was slip, per-group
rows for leave-one-out splits, and train seconds per run — the tables BENCHMARKS.md quotes.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from deepterra.documents import Report, StudyResults


def _pm(r: dict, key: str, scale: float = 100.0, digits: int = 1) -> str:
    mean, std = r.get(f"{key}_mean"), r.get(f"{key}_std")
    return "—" if mean is None else f"{scale * mean:.{digits}f} ± {scale * std:.{digits}f}"


def table(study: StudyResults) -> str:
    ds, pr = study.dataset, study.protocol
    regress = study.settings.get("target") == "slip"
    head = ["model", "input", "accuracy %", "balanced acc. %", "macro-F1", "majority %"]
    head += ["MAE", "RMSE", "R²"] if regress else ["ECE"]
    open_set = any(r.get("open_set") for r in study.results)
    head += ["unknown AUROC (1 − max p / feature distance)", "found / false alarms at the model's threshold %"] * (
        1 if open_set else 0
    )
    chooses = any(r.get("chosen") for r in study.results)
    head += ["chosen (runs)"] if chooses else []
    head += ["train s/run"]
    lines = [
        f"**{study.study} · {ds['name']} · {ds['n_samples']} samples · split {pr['split']}"
        + (f" by {pr['group']}" if pr.get("group") else "")
        + f" · {len(study.results[0]['accuracies'])} runs "
        f"· {study.wall_seconds:.0f} s**",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for r in sorted(study.results, key=lambda r: -r["accuracy_mean"]):
        row = [
            r["model"],
            r["input"],
            _pm(r, "accuracy"),
            _pm(r, "balanced_accuracy"),
            _pm(r, "macro_f1", 1, 3),
            f"{100 * r['baseline']['accuracy']:.1f}",
        ]
        row += [_pm(r, k, 1, 3) for k in ("mae", "rmse", "r2")] if regress else [_pm(r, "ece", 1, 3)]
        if open_set:
            o = r.get("open_set") or {}
            row += [
                f"{_pm(o, 'auroc', 1, 3)} / {_pm(o, 'feature_auroc', 1, 3)}",
                f"{_pm(o, 'detected', 100, 0)} / {_pm(o, 'false_alarm', 100, 0)}",
            ]
        if chooses:
            row += [", ".join(f"{c} {n}" for c, n in (r.get("chosen") or {}).items()) or "—"]
        row += [f"{sum(r['train_seconds']) / len(r['train_seconds']):.1f}"]
        lines.append("| " + " | ".join(row) + " |")
        for group, m in zip(r.get("held_out", []), r["runs"]):
            lines.append(
                f"| | held out: {group} | {100 * m['accuracy']:.1f} | {100 * m['balanced_accuracy']:.1f} | "
                f"{m['macro_f1']:.3f} | | | |" + (" | |" if regress else "")
            )
    return "\n".join(lines)


def studies_in(folder: Path) -> list[StudyResults]:
    """The study documents of a study's folder, or of a reproduce folder (every study of its report)."""
    path = Path(folder) / "results.json"
    if "studies" in json.loads(path.read_text()):
        report = Report.read(path)
        return [*report.studies, *report.beyond]
    return [StudyResults.read(path)]


if __name__ == "__main__":
    for folder in sys.argv[1:]:
        for study in studies_in(Path(folder)):
            print(table(study), end="\n\n")
