"""What the paper published, for side-by-side tables, and the plain-language reading of our numbers."""

from __future__ import annotations

from ..documents import StudyResults
from .figures import best_result

#: (study, model, input) -> accuracy the paper states in its text (Gonzalez & Iagnemma, Results section).
PAPER_ACCURACY = {
    ("slip", "svm", "filtered"): 0.83,
    ("slip", "cnn1d", "raw"): 0.88,
    ("terrain", "dnn", "hog"): 0.92,
    ("terrain", "mlp30", "hog"): 0.90,
    ("terrain", "cnn1", "raw"): 0.87,
    ("terrain", "cnn2", "raw"): 0.80,
    ("terrain", "dnn", "raw"): 0.65,
    ("terrain", "mlp15x15", "hog"): 0.24,
}
PAPER_NOTES = {
    ("terrain", "svm", "raw"): 'far below SVM-HOG ("drops more than 80 %")',
    ("slip", "svm", "raw"): "> 30 points below filtered",
    ("slip", "mlp", "raw"): "> 30 points below filtered",
}


def paper_figure(study: str, model: str, input: str) -> str:
    acc = PAPER_ACCURACY.get((study, model, input))
    if acc is not None:
        return f"{100 * acc:.0f} %"
    return PAPER_NOTES.get((study, model, input), "—")


def _acc(study: StudyResults, model: str, input: str) -> float | None:
    r = study.result(model, input)
    return None if r is None else r["accuracy_mean"]


def _pct(x: float) -> str:
    return f"{100 * x:.0f} %"


def reading(studies: list[StudyResults]) -> list[str]:
    """Sentences about where the paper's claims hold on this data, computed from the numbers."""
    out = []
    by = {(s.study, s.protocol["split"]): s for s in studies}
    for split in ("random", "grouped"):
        slip = by.get(("slip", split))
        if slip:
            majority = slip.majority
            gaps = {m: (_acc(slip, m, "filtered"), _acc(slip, m, "raw")) for m in ("svm", "mlp", "dnn", "cnn1d")}
            gaps = {m: abs(a - b) for m, (a, b) in gaps.items() if a is not None and b is not None}
            if gaps:
                deep = max(gaps.get("dnn", 0), gaps.get("cnn1d", 0))
                shallow = max(gaps.get("svm", 0), gaps.get("mlp", 0))
                insensitive, sensitive = deep < 0.05, shallow > 0.15
                verdict = (
                    "holds"
                    if insensitive and sensitive
                    else "holds only in part: the deep nets are insensitive, but so are SVM and MLP"
                    if insensitive
                    else "does not hold: the deep nets depend on the input form"
                )
                out.append(
                    f"Slip, {split} split: the paper finds deep nets insensitive to filtered vs raw inputs "
                    f"while SVM/MLP lose > 30 points on raw. Here the largest deep-net gap is "
                    f"{100 * deep:.1f} points and the largest SVM/MLP gap {100 * shallow:.1f} points: the "
                    f"claim {verdict} on {slip.dataset['name']}."
                )
            best = best_result(slip.results)
            out.append(
                f"Slip, {split} split: best is {best['model'].upper()} on {best['input']} inputs at "
                f"{_pct(best['accuracy_mean'])}, against {_pct(majority)} for always answering the most "
                f"common class{' — barely above it' if best['accuracy_mean'] < majority + 0.05 else ''}."
            )
        terr = by.get(("terrain", split))
        if terr:
            cnn = max(
                (a for a in (_acc(terr, "cnn1", "raw"), _acc(terr, "cnn2", "raw")) if a is not None), default=None
            )
            hog = max((r["accuracy_mean"] for r in terr.results if r["input"] == "hog"), default=None)
            if cnn is not None and hog is not None:
                close = cnn >= hog - 0.07
                chance = 1 / len(terr.classes)
                out.append(
                    f"Terrain, {split} split: the paper's CNNs on raw pixels come within ~5 points of the best "
                    f"HOG model (87 vs 92 %). Here the best CNN reaches {_pct(cnn)} and the best HOG model "
                    f"{_pct(hog)} (chance {_pct(chance)}): "
                    f"{'similar, as the paper says' if close else 'the CNNs fall behind'}."
                )
            a, b = _acc(terr, "svm", "hog"), _acc(terr, "svm", "raw")
            if a is not None and b is not None:
                out.append(
                    f"Terrain, {split} split: SVM on raw pixels {_pct(b)} vs on HOG {_pct(a)} — the paper's "
                    f"collapse of raw-pixel SVM {'is' if b < a - 0.2 else 'is not'} reproduced."
                )
            a, b = _acc(terr, "mlp30", "hog"), _acc(terr, "mlp15x15", "hog")
            if a is not None and b is not None:
                out.append(
                    f"Terrain, {split} split: MLP 15+15 {_pct(b)} vs MLP 30 {_pct(a)} (paper: 24 vs 90 %): "
                    f"{'the deeper narrow MLP is much worse here too' if b < a - 0.2 else 'no such collapse here'}."
                )
    for study in dict.fromkeys(s.study for s in studies):
        r, g = by.get((study, "random")), by.get((study, "grouped"))
        if r and g:
            drops = [
                (x["model"], x["input"], x["accuracy_mean"] - _acc(g, x["model"], x["input"]))
                for x in r.results
                if _acc(g, x["model"], x["input"]) is not None
            ]
            if drops:
                mean_drop = sum(d for *_, d in drops) / len(drops)
                out.append(
                    f"{study.capitalize()}: the leak-free grouped split scores {100 * abs(mean_drop):.1f} points "
                    f"{'below' if mean_drop > 0 else 'above'} the paper's random split on average — "
                    f"{'the random split flatters the models' if mean_drop > 0.02 else 'little leakage'}."
                )
    return out
