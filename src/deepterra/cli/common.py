"""What the command modules share: list parsing, the log mapping and the results table."""

from __future__ import annotations

import sys


def log_mapping(config, pairs: list[str]):
    """The mapping ``--config`` and ``--map`` give, or None (the loader looks for a deepterra.toml)."""
    from ..data.mapping import LogMapping

    if config is None and not pairs:
        return None
    base = LogMapping.from_toml(config) if config else LogMapping()
    return base.with_pairs(pairs) if pairs else base


def csv_list(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def curve_line(curve: dict) -> str:
    """A learning curve in one line: accuracy at each share of the data, against the majority class."""
    cells = []
    for p in curve["points"]:
        minutes = p["minutes_mean"]
        amount = f"{minutes:.1f} min" if minutes is not None else f"{p['groups_mean']:.0f} {curve['unit']}"
        cells.append(f"{amount} {100 * p['accuracy_mean']:.1f} ± {100 * p['accuracy_std']:.1f} %")
    majority = 100 * curve["points"][-1]["majority_accuracy_mean"]
    return (
        f"learning curve of {curve['model']} ({curve['input']}), {curve['folds']} folds by {curve['unit']}: "
        + ", ".join(cells)
        + f" (majority {majority:.1f} %); see learning_curve.png"
    )


def print_table(study) -> None:
    """A study's results (:class:`deepterra.documents.StudyResults`) as a table on stderr."""
    from rich.console import Console
    from rich.table import Table

    from ..report.document import ece_cell

    ds, protocol, settings = study.dataset, study.protocol, study.settings
    regress = settings.get("target") == "slip"
    t = Table(
        title=f"{study.study} · {ds['name']} · {ds['n_samples']} samples · {protocol['split']} split"
        + (f" by {protocol['group']}" if protocol.get("group") else "")
        + (f" · nets in {settings['precision']}" if settings.get("precision") else "")
    )
    cols = ["model", "input", "accuracy", "balanced acc.", "macro-F1", "majority baseline"]
    cols += ["MAE", "R²"] if regress else ["ECE (before calibration)", "acc. on surest 50 %"]
    open_set = any(r.get("open_set") for r in study.results)
    unknown_cols = {
        "auroc_mean": "unknown AUROC (1 − max p)",
        "feature_auroc_mean": "unknown AUROC (feature distance)",
        "detected_mean": "left-out class found at the model's threshold",
        "false_alarm_mean": "known called unknown",
    }
    cols += list(unknown_cols.values()) if open_set else []
    for col in cols + ["train s/run", "test s/run"]:
        t.add_column(col)
    for r in study.results:
        row = [
            r["model"],
            r["input"],
            f"{100 * r['accuracy_mean']:.1f} ± {100 * r['accuracy_std']:.1f} %",
            f"{100 * r['balanced_accuracy_mean']:.1f} %",
            f"{r['macro_f1_mean']:.3f}",
            f"{100 * r['baseline']['accuracy']:.1f} %",
        ]
        row += (
            [f"{r['mae_mean']:.3f}", f"{r['r2_mean']:.2f}"]
            if regress
            else [ece_cell(r), f"{100 * r.get('selective_0.5_mean', float('nan')):.1f} %"]
        )
        if open_set:
            for key in unknown_cols:
                value = (r.get("open_set") or {}).get(key)
                row.append("—" if value is None else f"{value:.3f}" if "auroc" in key else f"{100 * value:.0f} %")
        t.add_row(
            *row,
            f"{sum(r['train_seconds']) / len(r['train_seconds']):.2f}",
            f"{sum(r['test_seconds']) / len(r['test_seconds']):.3f}",
        )
    for r in study.results:  # the answer smoothed along each drive: its own rows, never the window figures'
        sm = (r.get("drives") or {}).get("smoothed")
        if sm:
            t.add_row(
                r["model"],
                f"{r['input']} · smoothed {sm['seconds']:g} s",
                f"{100 * sm['accuracy_mean']:.1f} ± {100 * sm['accuracy_std']:.1f} %",
                f"{100 * sm['balanced_accuracy_mean']:.1f} %",
                f"{sm['macro_f1_mean']:.3f}",
                f"{100 * r['baseline']['accuracy']:.1f} %",
                *["—"] * (len(cols) - 4),
            )
    Console(file=sys.stderr).print(t)
