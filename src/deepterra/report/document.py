"""The reproduction report: ``report.md`` and a self-contained ``report.html`` (figures embedded)."""

from __future__ import annotations

import base64
import html
from pathlib import Path

from ..documents import MotionResults, Report, StudyResults
from .browser import PAGE_CHECK
from .paper import paper_figure, reading


def _mean(xs) -> float:
    return sum(xs) / len(xs) if xs else 0.0


def _pct(r: dict | None, key: str) -> str:
    return "—" if r is None or r.get(key) is None else f"{100 * r[key]:.1f} %"


def results_table(studies: list[StudyResults]) -> list[list[str]]:
    """Rows: study, model, input, ours (random split), ours (grouped split) with its balanced accuracy, macro-F1
    and majority baseline, paper, train s/run, test s/run."""
    by = {(s.study, s.protocol["split"]): s for s in studies}
    rows = []
    for study in dict.fromkeys(s.study for s in studies):
        pairs = []
        for split in ("random", "grouped"):
            for r in by[(study, split)].results if (study, split) in by else []:
                if (r["model"], r["input"]) not in pairs:
                    pairs.append((r["model"], r["input"]))
        for model, inp in pairs:
            cells, times = [], None
            for split in ("random", "grouped"):
                r = by[(study, split)].result(model, inp) if (study, split) in by else None
                cells.append("—" if r is None else f"{100 * r['accuracy_mean']:.1f} ± {100 * r['accuracy_std']:.1f} %")
                if r is not None and times is None:
                    times = (_mean(r["train_seconds"]), _mean(r["test_seconds"]))
            cells += [
                _pct(r, "balanced_accuracy_mean"),
                "—" if r is None else f"{r['macro_f1_mean']:.3f}",
                "—" if r is None else f"{100 * r['baseline']['accuracy']:.1f} %",
            ]
            rows.append(
                [
                    study,
                    model.upper(),
                    inp,
                    *cells,
                    paper_figure(study, model, inp),
                    f"{times[0]:.2f}" if times else "—",
                    f"{times[1]:.3f}" if times else "—",
                ]
            )
    return rows


HEADER = [
    "study",
    "model",
    "input",
    "ours, random split (paper's)",
    "ours, grouped split (leak-free)",
    "balanced acc. (grouped)",
    "macro-F1 (grouped)",
    "majority baseline (grouped)",
    "paper",
    "train s/run",
    "test s/run",
]
BEYOND_HEADER = [
    "model",
    "input",
    "accuracy",
    "balanced acc.",
    "macro-F1",
    "majority baseline",
    "ECE (before calibration)",
    "accuracy on the surest 50 %",
    "train s/run",
]


def beyond_table(study: StudyResults) -> list[list[str]]:
    """One row per (model, input) of a "beyond the paper" study, best accuracy first."""
    rows = []
    for r in sorted(study.results, key=lambda r: -r["accuracy_mean"]):
        rows.append(
            [
                r["model"].upper(),
                r["input"],
                f"{100 * r['accuracy_mean']:.1f} ± {100 * r['accuracy_std']:.1f} %",
                _pct(r, "balanced_accuracy_mean"),
                f"{r['macro_f1_mean']:.3f}",
                f"{100 * r['baseline']['accuracy']:.1f} %",
                ece_cell(r),
                _pct(r, "selective_0.5_mean"),
                f"{_mean(r['train_seconds']):.2f}",
            ]
        )
    for r in study.results:  # smoothed along each drive: a different answer, in rows of its own
        sm = (r.get("drives") or {}).get("smoothed")
        if sm:
            rows.append(
                [
                    r["model"].upper(),
                    f"{r['input']}, smoothed over {sm['seconds']:g} s",
                    f"{100 * sm['accuracy_mean']:.1f} ± {100 * sm['accuracy_std']:.1f} %",
                    f"{100 * sm['balanced_accuracy_mean']:.1f} %",
                    f"{sm['macro_f1_mean']:.3f}",
                    f"{100 * r['baseline']['accuracy']:.1f} %",
                    "—",
                    "—",
                    "—",
                ]
            )
    return rows


def motion_table(doc: MotionResults) -> tuple[list[str], list[list[str]]]:
    """A motion run's table: a row per model, its pooled median errors over the horizon with their change against
    the naive model (negative: smaller), its 90 % interval's coverage, then each terrain's two changes and the fit
    time."""
    terrains = list(dict.fromkeys(r["terrain"] for r in doc.results if r["terrain"] != "pooled"))
    header = [
        "model",
        "translation error (median; against naive)",
        "rotation error (median; against naive)",
        "90 % interval holds",
        *(f"{t}: translation / rotation against naive" for t in terrains),
        "fit s/fold",
    ]
    by = {(r["model"], r["terrain"]): r for r in doc.results}
    rows = []
    for model in dict.fromkeys(r["model"] for r in doc.results):
        pooled = by[(model, "pooled")]
        naive = model == doc.protocol["naive"]

        def cell(r, key, unit):
            gain = "" if naive or "translation_reduction" not in r else f" ({-100 * r[key + '_reduction']:+.1f} %)"
            return f"{r[key + '_error_median']:.3f} {unit}{gain}"

        rows.append(
            [
                f"{model} (naive)" if naive else model,
                cell(pooled, "translation", "m"),
                cell(pooled, "rotation", "rad"),
                _pct(pooled, "coverage_90"),
                *(
                    "—"
                    if naive or (model, t) not in by
                    else f"{-100 * by[(model, t)]['translation_reduction']:+.1f} / "
                    f"{-100 * by[(model, t)]['rotation_reduction']:+.1f} %"
                    for t in terrains
                ),
                f"{doc.timings.get(model, {}).get('fit_seconds', float('nan')):.1f}",
            ]
        )
    return header, rows


def section_table(doc: StudyResults | MotionResults) -> tuple[list[str], list[list[str]]]:
    """The header and rows of a "beyond the paper" section, by the document its study writes."""
    if isinstance(doc, MotionResults):
        return motion_table(doc)
    return BEYOND_HEADER, beyond_table(doc)


def ece_cell(result: dict) -> str:
    """A result's expected calibration error, and before calibration where the model calibrated: "0.031 (0.147)"."""
    if "ece_mean" not in result:
        return "—"
    before = result.get("ece_uncalibrated_mean")
    return f"{result['ece_mean']:.3f}" + ("" if before is None else f" ({before:.3f})")


def _md_table(header, rows) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _settings_rows(doc: Report) -> list[list[str]]:
    rows = [["profile", doc.profile["name"]]]
    rows += [[f"reduction: {k}", str(v)] for k, v in doc.profile["reductions"].items()]
    m = doc.machine
    rows += [
        ["CPU", f"{m['cpu']} ({m['cores']} cores)"],
        ["GPU", m["gpu"] or "none"],
        ["device", doc.device],
        ["training precision", doc.precision],
    ]
    rows += [[f"version: {k}", v] for k, v in doc.versions.items()]
    rows += [["seed", str(doc.seed)]]
    rows += [[f"data: {k}", f"{v['source']} (sha256 {v['sha256'][:16]}…)"] for k, v in doc.data.items()]
    rows += [["wall time", f"{doc.wall_seconds:.0f} s"]]
    return rows


def write_report(
    doc: Report,
    figures: list[tuple[str, Path]],
    out: Path,
    beyond: list[tuple[str, StudyResults | MotionResults]] = (),
    beyond_figures: list[tuple[str, Path]] = (),
) -> tuple[Path, Path]:
    """``figures``: (caption, PNG path) in display order; ``beyond``: (caption, results document) of each
    "beyond the paper" study, the caption written by the study. Returns the paths of report.md and report.html."""
    out = Path(out)
    rows = results_table(doc.studies)
    notes = reading(doc.studies)
    md = [
        "# DeepTerramechanics, reproduced by deepterra",
        "",
        "Every number below was produced by `deepterra reproduce`; the paper's figures are quoted from its text.",
        "",
        "## Results",
        "",
        _md_table(HEADER, rows),
        "",
        "## Reading",
        "",
    ]
    md += [f"- {n}" for n in notes]
    md += ["", "## Figures", ""]
    md += [f"### {cap}\n\n![{cap}]({p.relative_to(out).as_posix()})\n" for cap, p in figures]
    if beyond:
        md += ["## Beyond the paper", ""]
        for caption, s in beyond:
            md += [caption, "", _md_table(*section_table(s)), ""]
        md += [f"### {cap}\n\n![{cap}]({p.relative_to(out).as_posix()})\n" for cap, p in beyond_figures]
    md += ["## Settings and provenance", "", _md_table(["what", "value"], _settings_rows(doc)), ""]
    for s in doc.studies:
        ds = s.dataset
        md.append(
            f"- {s.study} ({s.protocol['split']} split): {ds['name']}, {ds['n_samples']} samples, "
            f"classes {', '.join(f'{k} {v}' for k, v in ds['class_counts'].items())}"
            + (f"; signals: {', '.join(f'{k} ← {v}' for k, v in ds['signals'].items())}" if "signals" in ds else "")
        )
    md_path = out / "report.md"
    md_path.write_text("\n".join(md) + "\n")

    def table(header, body):
        head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
        trs = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in body)
        return f"<table><thead><tr>{head}</tr></thead><tbody>{trs}</tbody></table>"

    def embed(figures):
        return "".join(
            f"<figure><img alt='{html.escape(cap)}' src='data:image/png;base64,"
            f"{base64.b64encode(p.read_bytes()).decode()}'><figcaption>{html.escape(cap)}</figcaption></figure>"
            for cap, p in figures
        )

    figs = embed(figures)
    beyond_html = ""
    if beyond:
        beyond_html = "<h2>Beyond the paper</h2>" + "".join(
            f"<p>{html.escape(caption)}</p>{table(*section_table(s))}" for caption, s in beyond
        )
        beyond_html += embed(beyond_figures)
    page = f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>DeepTerramechanics reproduced — deepterra</title>
<style>
body {{ font-family: system-ui, sans-serif; max-width: 1100px; margin: 2em auto; padding: 0 1em; color: #222; }}
table {{ border-collapse: collapse; margin: 1em 0; font-size: 0.9em; }}
th, td {{ border: 1px solid #ccc; padding: 0.3em 0.6em; text-align: left; }}
th {{ background: #f0f0f0; }}
figure {{ display: inline-block; margin: 0.5em; vertical-align: top; max-width: 48%; }}
figure img {{ max-width: 100%; }}
figcaption {{ font-size: 0.85em; color: #555; }}
</style>
{PAGE_CHECK}
</head><body>
<h1>DeepTerramechanics, reproduced by deepterra</h1>
<p>Every number below was produced by <code>deepterra reproduce</code>; the paper's figures are quoted from its text.</p>
<h2>Results</h2>{table(HEADER, rows)}
<h2>Reading</h2><ul>{"".join(f"<li>{html.escape(n)}</li>" for n in notes)}</ul>
<h2>Figures</h2>{figs}
{beyond_html}
<h2>Settings and provenance</h2>{table(["what", "value"], _settings_rows(doc))}
</body></html>
"""
    html_path = out / "report.html"
    html_path.write_text(page)
    return md_path, html_path
