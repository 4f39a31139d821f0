"""Figures of a study's results: the paper's accuracy bars, confusion matrices and accuracy per epoch; beyond
the paper, accuracy against training time, the reliability of the class probabilities, selective prediction
(accuracy against coverage) and the answers along each held-out drive; a motion run's errors per terrain and its
predicted paths."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..documents import MotionResults, StudyResults  # noqa: E402

_COLOURS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b"]


def _slug(*parts: str) -> str:
    return "_".join(p.replace(" ", "-").replace("/", "-") for p in parts)


def accuracy_bars(results: list[dict], title: str, path: Path, majority: float | None = None) -> Path:
    """Mean accuracy per model, one bar per input, std error bars (the paper's Figs. slipPerformance a /
    imagePerformance a). ``majority``: the share of the largest class, drawn as the always-guess-it baseline."""
    models = list(dict.fromkeys(r["model"] for r in results))
    inputs = list(dict.fromkeys(r["input"] for r in results))
    width = 0.8 / len(inputs)
    fig, ax = plt.subplots(figsize=(max(5.0, 1.3 * len(models) + 2), 4.6), layout="constrained")
    for j, inp in enumerate(inputs):
        for i, m in enumerate(models):
            r = next((r for r in results if r["model"] == m and r["input"] == inp), None)
            if r is None:
                continue
            x = i + (j - (len(inputs) - 1) / 2) * width
            ax.bar(
                x,
                100 * r["accuracy_mean"],
                width,
                yerr=100 * r["accuracy_std"],
                capsize=3,
                color=_COLOURS[j % len(_COLOURS)],
                label=inp if i == 0 or m == models[0] else None,
            )
            ax.text(
                x,
                100 * (r["accuracy_mean"] + r["accuracy_std"]) + 1.5,
                f"{100 * r['accuracy_mean']:.0f}",
                ha="center",
                fontsize=8,
            )
    if majority is not None:
        ax.axhline(100 * majority, color="grey", ls="--", lw=1, label=f"majority class ({100 * majority:.0f}%)")
    handles, labels = ax.get_legend_handles_labels()
    uniq = dict(zip(labels, handles))
    ax.legend(uniq.values(), uniq.keys(), loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=len(uniq), frameon=False)
    ax.set_xticks(range(len(models)), [m.upper() for m in models])
    ax.set_ylabel("accuracy [%] (mean ± std over runs)")
    ax.set_ylim(0, 105)
    ax.set_title(title, fontsize=10)
    ax.grid(axis="y", alpha=0.3)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def confusion_matrix_figure(result: dict, class_names: list[str], title: str, path: Path) -> Path:
    """Row-normalised confusion matrix summed over runs, cells show % of the true class and counts."""
    cm = np.asarray(result["confusion"], dtype=float)
    rows = cm.sum(1, keepdims=True)
    pct = np.divide(100 * cm, rows, out=np.zeros_like(cm), where=rows > 0)
    k = len(class_names)
    size = 2.2 + 0.55 * k
    fig, ax = plt.subplots(figsize=(size + 1.4, size), layout="constrained")
    im = ax.imshow(pct, cmap="Blues", vmin=0, vmax=100)
    for i in range(k):
        for j in range(k):
            ax.text(
                j,
                i,
                f"{pct[i, j]:.0f}%\n{int(cm[i, j])}",
                ha="center",
                va="center",
                fontsize=7 if k > 5 else 9,
                color="white" if pct[i, j] > 55 else "black",
            )
    ax.set_xticks(range(k), class_names, rotation=45 if k > 3 else 0, ha="right" if k > 3 else "center")
    ax.set_yticks(range(k), class_names)
    ax.set_xlabel("predicted class")
    ax.set_ylabel("true class")
    ax.set_title(title, fontsize=10)
    fig.colorbar(im, ax=ax, fraction=0.046, label="% of true class")
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def epochs_figure(results: list[dict], title: str, path: Path) -> Path | None:
    """Test (and train) accuracy per epoch, mean ± std over runs, for every neural net (Fig. imageEpochs)."""
    curves = [r for r in results if r.get("history")]
    if not curves:
        return None
    metric = "mae" if "train_mae" in curves[0]["history"] else "accuracy"
    scale = 1.0 if metric == "mae" else 100.0
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for n, r in enumerate(curves):
        h, c = r["history"], _COLOURS[n % len(_COLOURS)] if n < len(_COLOURS) else None
        ep = np.asarray(h["epoch"])
        key = f"test_{metric}" if f"test_{metric}" in h else f"train_{metric}"
        mean, std = scale * np.asarray(h[key]), scale * np.asarray(h[f"{key}_std"])
        (line,) = ax.plot(ep, mean, color=c, label=f"{r['model'].upper()} ({r['input']}), test")
        ax.fill_between(ep, mean - std, mean + std, color=line.get_color(), alpha=0.15)
        ax.plot(ep, scale * np.asarray(h[f"train_{metric}"]), color=line.get_color(), ls=":", lw=1)
    ax.set_xlabel("epoch")
    ax.set_ylabel("mean absolute error of slip (dotted: train)" if metric == "mae" else "accuracy [%] (dotted: train)")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


#: Models a reliability figure draws, the most accurate first: more lines than this read as noise (the tables give
#: every model's ECE).
RELIABILITY_CURVES = 6


def reliability_figure(results: list[dict], title: str, path: Path) -> Path | None:
    """Accuracy against confidence (the top class's probability) in ten bins, summed over runs, for the
    :data:`RELIABILITY_CURVES` most accurate models; the diagonal is perfect calibration. Where the models calibrate,
    a panel before calibration stands beside the one after; the legends give each expected calibration error."""
    curves = sorted((r for r in results if r.get("reliability")), key=lambda r: -r["accuracy_mean"])
    if not curves:
        return None
    curves = curves[:RELIABILITY_CURVES]
    panels = [("after calibration", "reliability", "ece_mean")]
    if any(r.get("uncalibrated_reliability") for r in curves):
        panels.insert(0, ("before calibration", "uncalibrated_reliability", "ece_uncalibrated_mean"))
    fig, axes = plt.subplots(1, len(panels), figsize=(5.2 * len(panels), 5.0), layout="constrained", squeeze=False)
    for ax, (label, key, ece) in zip(axes[0], panels):
        ax.plot([0, 1], [0, 1], color="grey", ls="--", lw=1, label="perfectly calibrated")
        for n, r in enumerate(curves):
            rel = r.get(key) or r["reliability"]  # a model that did not calibrate: the same either side
            conf, acc, size = _reliability_curve(rel)
            ax.plot(
                conf,
                acc,
                marker="o",
                ms=size,
                color=_COLOURS[n % len(_COLOURS)] if n < len(_COLOURS) else None,
                label=f"{r['model'].upper()} ({r['input']}), ECE {r.get(ece, r['ece_mean']):.3f}",
            )
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
        ax.set_xlabel("confidence (probability of the predicted class)")
        ax.set_ylabel("accuracy of those predictions")
        if len(panels) > 1:
            ax.set_title(label, fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")
    fig.suptitle(
        title + (f" — the {len(curves)} most accurate models" if len(results) > len(curves) else ""), fontsize=10
    )
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _reliability_curve(rel: dict) -> tuple[np.ndarray, np.ndarray, float]:
    """(mean confidence, accuracy) of each used bin of a pooled reliability histogram, and a marker size."""
    count = np.asarray(rel["count"], float)
    used = count > 0
    conf = np.asarray(rel["confidence"])[used] / count[used]
    return conf, np.asarray(rel["correct"])[used] / count[used], 3 + 5 * np.sqrt(count[used] / count.max()).mean()


def _finish(fig, ax, title: str, path: Path, legend: str) -> Path:
    """Title, grid and legend (at ``legend``), written to ``path``."""
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc=legend)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def selective_figure(results: list[dict], title: str, path: Path) -> Path | None:
    """Accuracy of the answers a model is surest of against the share it answers (coverage), the mean over runs:
    the risk-coverage view of selective prediction; the legend gives the accuracy on the surest half."""
    curves = [r for r in results if r.get("risk_coverage")]
    if not curves:
        return None
    fig, ax = plt.subplots(figsize=(5.6, 4.6), layout="constrained")
    for n, r in enumerate(curves):
        rc = r["risk_coverage"]
        ax.plot(
            rc["coverage"],
            100 * np.asarray(rc["accuracy"]),
            marker="o",
            ms=3,
            color=_COLOURS[n % len(_COLOURS)] if n < len(_COLOURS) else None,
            label=f"{r['model'].upper()} ({r['input']}), surest 50 %: {100 * r['selective_accuracy']['0.5']:.1f} %",
        )
    ax.set_xlim(0, 1.02)
    ax.set_xlabel("coverage (share of the test samples answered, surest first)")
    ax.set_ylabel("accuracy of the answers given [%] (mean over runs)")
    return _finish(fig, ax, title, path, "lower left")


def accuracy_time_figure(results: list[dict], title: str, path: Path, majority: float | None = None) -> Path:
    """Mean accuracy against mean training time per run (log scale), one point per (model, input) with its std as
    error bars — a marker per model, a colour per input: what each point of accuracy costs to train."""
    from matplotlib.ticker import FuncFormatter, NullFormatter

    inputs = list(dict.fromkeys(r["input"] for r in results))
    models = list(dict.fromkeys(r["model"] for r in results))
    markers = "osD^vPX*h<>p"
    fig, ax = plt.subplots(figsize=(7.6, 4.6), layout="constrained")
    for r in results:
        seconds = max(float(np.mean(r["train_seconds"])), 1e-3)
        ax.errorbar(
            seconds,
            100 * r["accuracy_mean"],
            yerr=100 * r["accuracy_std"],
            capsize=3,
            ms=7,
            fmt=markers[models.index(r["model"]) % len(markers)],
            color=_COLOURS[inputs.index(r["input"]) % len(_COLOURS)],
            label=f"{r['model'].upper()} · {r['input']} ({100 * r['accuracy_mean']:.0f} %)",
        )
    if majority is not None:
        ax.axhline(100 * majority, color="grey", ls="--", lw=1, label=f"majority class ({100 * majority:.0f} %)")
    ax.set_xscale("log")
    ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5), frameon=False)
    ax.set_xlabel("training time per run [s] (log scale)")
    ax.set_ylabel("accuracy [%] (mean ± std over runs)")
    ax.set_ylim(0, 100)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3, which="both")
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def drives_figure(result: dict, class_names: list[str], stride_seconds: float, title: str, path: Path) -> Path | None:
    """One strip per held-out drive, its windows' predicted classes in time order (the first run that held it out),
    beside a block in its true class; drives sorted by class, then accuracy (over every run that held it out), so
    the drives that fail stand out."""
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    drives = (result.get("drives") or {}).get("per_group")
    if not drives:
        return None
    order = sorted(drives, key=lambda g: (drives[g]["class"], drives[g]["accuracy"]))
    colours = [plt.get_cmap("tab10")(i % 10) for i in range(len(class_names))]
    cmap = ListedColormap(colours)
    longest = max(len(drives[g]["pred"]) for g in order) * stride_seconds
    fig, ax = plt.subplots(figsize=(9.0, 1.2 + 0.22 * len(order)), layout="constrained")
    pad = 0.03 * longest
    for row, g in enumerate(order):
        d = drives[g]
        pred = np.asarray(d["pred"])[None, :]
        ax.imshow(
            pred,
            cmap=cmap,
            vmin=-0.5,
            vmax=len(class_names) - 0.5,
            aspect="auto",
            interpolation="nearest",
            extent=(0, len(d["pred"]) * stride_seconds, row + 0.4, row - 0.4),
        )
        ax.add_patch(plt.Rectangle((-2.2 * pad, row - 0.4), 1.6 * pad, 0.8, color=colours[d["class"]]))
        ax.text(longest + pad, row, f"{100 * d['accuracy']:.0f} %", va="center", fontsize=7)
    ax.set_xlim(-2.4 * pad, longest + 4 * pad)
    ax.set_ylim(len(order) - 0.5, -0.5)
    ax.set_yticks(range(len(order)), order, fontsize=7)
    ax.set_xlabel("time along the drive [s] (block at left: the true terrain; right: accuracy over its runs)")
    ax.set_title(title, fontsize=10)
    ax.legend(
        handles=[Patch(color=c, label=n) for c, n in zip(colours, class_names)],
        fontsize=7,
        ncol=len(class_names),
        loc="upper center",
        bbox_to_anchor=(0.5, -0.6 / max(len(order), 4) - 0.08),
        frameon=False,
    )
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def learning_curve_figure(curve: dict, title: str, path: Path) -> Path | None:
    """Accuracy (mean ± std over the grouped folds) against the minutes of recording, or where the data hold no
    times the groups, the model trains on, beside the majority class of the same training samples: whether more
    logging helps."""
    points = curve.get("points") or []
    if not points:
        return None
    minutes = np.array([np.nan if p["minutes_mean"] is None else p["minutes_mean"] for p in points])
    by_time = bool(np.isfinite(minutes).all() and minutes.min() > 0)
    x = minutes if by_time else np.array([p["groups_mean"] for p in points])
    fig, ax = plt.subplots(figsize=(6.0, 4.2), layout="constrained")
    for key, colour, label in (
        ("accuracy", _COLOURS[0], "accuracy"),
        ("balanced_accuracy", _COLOURS[1], "balanced accuracy"),
    ):
        mean = 100 * np.array([p[f"{key}_mean"] for p in points])
        std = 100 * np.array([p[f"{key}_std"] for p in points])
        ax.plot(x, mean, marker="o", color=colour, label=f"{label} (last: {mean[-1]:.1f} %)")
        ax.fill_between(x, mean - std, mean + std, color=colour, alpha=0.15)
    majority = 100 * np.array([p["majority_accuracy_mean"] for p in points])
    ax.plot(x, majority, color="grey", ls="--", lw=1, label="majority class")
    from matplotlib.ticker import FixedLocator, FuncFormatter, NullFormatter

    ax.set_xscale("log")
    ax.xaxis.set_major_locator(FixedLocator(x))
    ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:.3g}"))
    ax.xaxis.set_minor_formatter(NullFormatter())
    unit = curve.get("unit", "groups")
    ax.set_xlabel(f"minutes the training {unit} span (log scale)" if by_time else f"training {unit} (log scale)")
    ax.set_ylabel(f"accuracy [%], held-out {unit}\n(mean ± std over {curve['folds']} grouped folds)")
    ax.set_ylim(0, 100)
    return _finish(fig, ax, title, path, "lower right")


def best_result(results: list[dict]) -> dict:
    """The (model, input) with the highest mean accuracy."""
    return max(results, key=lambda r: r["accuracy_mean"])


def study_figures(study: StudyResults, folder: Path) -> list[Path]:
    """Every figure of one study's results, written into ``folder``."""
    folder = Path(folder)
    results, names, split = study.results, study.classes, study.protocol["split"]
    label = f"{study.study} on {study.dataset['name']}, {split} split, {study.protocol['runs']} runs"
    majority = study.majority if sum(study.dataset["class_counts"].values()) else None
    paths = [
        accuracy_bars(results, f"Accuracy — {label}", folder / "accuracy.png", majority),
        accuracy_time_figure(
            results, f"Accuracy against training time — {label}", folder / "accuracy_vs_training_time.png", majority
        ),
    ]
    for r in results:
        paths.append(
            confusion_matrix_figure(
                r,
                names,
                f"{r['model'].upper()} ({r['input']}) — {100 * r['accuracy_mean']:.1f}% — {split} split",
                folder / f"confusion_{_slug(r['model'], r['input'])}.png",
            )
        )
    ep = epochs_figure(results, f"Learning curves — {label}", folder / "epochs.png")
    rel = reliability_figure(results, f"Reliability — {label}", folder / "reliability.png")
    selective = selective_figure(results, f"Selective prediction — {label}", folder / "selective.png")
    best = best_result(results)
    drives = (
        drives_figure(
            best,
            names,
            study.dataset.get("stride_seconds", 1.0),
            f"Per drive: {best['model'].upper()} ({best['input']}), predicted terrain along each held-out "
            f"drive — {label}",
            folder / "drives.png",
        )
        if best.get("drives")
        else None
    )
    curve = (
        learning_curve_figure(
            study.learning_curve,
            f"What more data buys: {study.learning_curve['model'].upper()} ({study.learning_curve['input']}) — "
            f"{study.dataset['name']}",
            folder / "learning_curve.png",
        )
        if study.learning_curve
        else None
    )
    return paths + [p for p in (ep, rel, selective, drives, curve) if p]


def motion_figures(doc: MotionResults, folder: Path) -> list[Path]:
    """A motion run's figures: the median errors per terrain and model (``errors.png``, the naive model's
    beside), and a few windows' predicted paths against the true one (``paths.png``)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    models = list(dict.fromkeys(r["model"] for r in doc.results))
    terrains = list(dict.fromkeys(r["terrain"] for r in doc.results))
    width = 0.8 / len(models)
    fig, axes = plt.subplots(1, 2, figsize=(max(8.0, 1.6 * len(terrains) + 4), 4.2), layout="constrained")
    for ax, key, unit in zip(axes, ("translation_error_median", "rotation_error_median"), ("m", "rad")):
        for j, m in enumerate(models):
            vals = [next(r[key] for r in doc.results if r["model"] == m and r["terrain"] == t) for t in terrains]
            x = np.arange(len(terrains)) + (j - (len(models) - 1) / 2) * width
            ax.bar(x, vals, width, color=_COLOURS[j % len(_COLOURS)], label=m)
        ax.set_xticks(range(len(terrains)), terrains)
        ax.set_ylabel(f"median {key.split('_')[0]} error [{unit}] over the horizon")
    axes[0].legend(frameon=False, fontsize=8)
    fig.suptitle(f"Motion, protocol {doc.protocol['name']}: {doc.dataset['name']}, {doc.protocol['n_tested']} windows")
    errors = folder / "errors.png"
    fig.savefig(errors, dpi=110)
    plt.close(fig)

    true = doc.examples["true"]
    cols = max(1, min(3, len(true)))
    rows = int(np.ceil(len(true) / cols)) or 1
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.4 * rows), layout="constrained", squeeze=False)
    for k, ax in enumerate(axes.ravel()):
        if k >= len(true):
            ax.axis("off")
            continue
        ax.plot(true[k, :, 0], true[k, :, 1], color="black", lw=2.2, label="true (ICP)")
        for j, m in enumerate(models):
            p = doc.examples[m][k]
            ax.plot(
                p[:, 0], p[:, 1], color=_COLOURS[j % len(_COLOURS)], lw=1.2, ls="--" if m == "idd" else "-", label=m
            )
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(doc.examples["terrain"][k], fontsize=9)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    axes[0, 0].legend(frameon=False, fontsize=7)
    fig.suptitle(f"Predicted against true paths, {doc.dataset['horizon_s']:g} s windows")
    paths = folder / "paths.png"
    fig.savefig(paths, dpi=110)
    plt.close(fig)
    curve = motion_curve_figure(doc.learning_curve, doc.dataset["name"], folder / "learning_curve.png")
    return [errors, paths, *([curve] if curve else [])]


def motion_curve_figure(curve: dict, name: str, path: Path) -> Path | None:
    """The motion model's median errors (mean ± std over the grouped folds) against the minutes of windows it
    trains on, the naive model's beside: whether more driving helps."""
    points = curve.get("points") if curve else None
    if not points:
        return None
    from matplotlib.ticker import FixedLocator, FuncFormatter, NullFormatter

    x = np.array([p["minutes_mean"] for p in points])
    fig, axes = plt.subplots(1, 2, figsize=(9.0, 3.8), layout="constrained")
    for ax, key, unit in zip(axes, ("translation", "rotation"), ("m", "rad")):
        mean = np.array([p[f"{key}_error_median_mean"] for p in points])
        std = np.array([p[f"{key}_error_median_std"] for p in points])
        naive = np.array([p[f"naive_{key}_error_median_mean"] for p in points])
        ax.plot(x, mean, marker="o", color=_COLOURS[0], label=f"{curve['model']} (last: {mean[-1]:.3f} {unit})")
        ax.fill_between(x, mean - std, mean + std, color=_COLOURS[0], alpha=0.15)
        ax.plot(x, naive, color="grey", ls="--", lw=1, label="naive (ideal drive of the commands)")
        ax.set_xscale("log")
        ax.xaxis.set_major_locator(FixedLocator(x))
        ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:.3g}"))
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel("minutes of driving it trains on (log scale)")
        ax.set_ylabel(f"median {key} error [{unit}], held-out {curve['unit'].split(' (')[0]}")
        ax.set_ylim(0, None)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"What more driving buys — {name} ({curve['folds']} grouped folds)", fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def draw_figures(doc: StudyResults | MotionResults, folder: Path) -> list[Path]:
    """Every figure of one run's results document into ``folder``, by the document its study writes."""
    return motion_figures(doc, folder) if isinstance(doc, MotionResults) else study_figures(doc, folder)
