"""``deepterra reproduce``: every registered study's sections (:meth:`deepterra.studies.base.Study.sections`) run,
then one report. The paper's two studies give its comparison — both splits, uncalibrated — and each study its
"beyond the paper" section: the slip study's paper inputs against ``proprio`` with every model, split by session;
the terrain study's paper models against texture, the frozen ImageNet embedding, dtnet and the fine-tuned lite0,
split by source image; with BorealTC, terrain from proprioception; with DRIVE, slip ahead (the motion study's
paths, under the profile's protocols).

Resumable: each finished (study, split, model, input, run) is kept as a JSON file under
``OUT/runs/`` as it completes; a second call with the same ``OUT`` and the same settings reuses them,
and refuses, naming the difference, when the settings or data differ. (The motion study has no runs to keep: a
model fitted per fold, a few minutes a section; its sections run again.)
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

from .. import __version__
from ..documents import MotionResults, Report, StudyResults
from ..errors import DeepterraError
from ..evaluation.protocol import TEST_FRACTIONS, RunRecord, RunStore
from ..evaluation.runner import Runner
from ..models import create
from ..models.calibration import DEFAULT as CALIBRATION
from ..models.compute import resolve_precision
from ..paths import claim, staged_dir, write_json_atomic
from ..provenance import machine, versions
from ..report.document import write_report
from ..report.figures import accuracy_bars, confusion_matrix_figure, draw_figures, epochs_figure
from ..studies.base import PAPER_CALIBRATION, PAPER_SPLITS
from ..studies.options import RunOptions
from ..studies.profiles import PROFILES, Profile
from ..studies.registry import load_studies

__all__ = ["PROFILES", "Profile", "FileStore", "estimate_hours", "reproduce"]


class FileStore(RunStore):
    """Runs as ``OUT/runs/<study>-<split>/<model>__<input>__<run>.json``, written atomically."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)

    def _path(self, model, input, run):
        return self.folder / f"{model}__{input}__{run}.json"

    def get(self, model, input, run):
        p = self._path(model, input, run)
        return RunRecord.from_dict(json.loads(p.read_text())) if p.exists() else None

    def put(self, model, input, run, record):
        write_json_atomic(self._path(model, input, run), record.to_dict())


def estimate_hours(profile: Profile, precision: str = "fp32") -> float:
    """How long the profile's image CNNs alone take here, the bulk of it on a CPU: each timed through ``fit`` on
    two batches of the profile's shapes with their share of the per-epoch test curve (the quicker of epochs 2
    and 3: the first warms up, and one epoch alone swings by a third), then scaled to every run at the protocol's
    mean test fraction."""
    images = 11 * (profile.terrain_per_class or 100)
    n_train = round(images * (1 - np.mean(TEST_FRACTIONS)))
    probe = 2 * profile.terrain_batch
    X = np.random.default_rng(0).standard_normal(
        (probe, profile.terrain_raw_size, profile.terrain_raw_size), dtype=np.float32
    )
    y = np.arange(probe) % 11
    curve = X[: round(probe * (images - n_train) / n_train)]
    seconds = 0.0
    for name in ("cnn1", "cnn2"):
        stamps = []
        est = create(name, n_classes=11, epochs=3, batch_size=profile.terrain_batch, precision=precision)
        est.on_epoch = lambda e, n: stamps.append(time.perf_counter())
        est.fit(X, y, eval_set=(curve, y[: len(curve)]))
        seconds += min(np.diff(stamps)) * n_train / probe * profile.terrain_epochs
    return seconds * profile.terrain_runs * len(PAPER_SPLITS) / 3600


def reproduce(
    profile: str = "quick",
    data: Path | None = None,
    out: Path = Path("out/reproduce"),
    device: str = "cpu",
    show_progress: bool = True,
    warn=print,
    precision: str = "fp32",
    jobs: int = 1,
    scheduler: str | None = None,
) -> Report:
    """Both studies, both splits, the beyond-the-paper studies and the report into ``out``; the runs one at a
    time, in ``jobs`` processes or on a Dask ``scheduler`` (see :mod:`deepterra.evaluation.runner`)."""
    with claim(Path(out)):
        return _reproduce(profile, data, Path(out), device, show_progress, warn, precision, jobs, scheduler)


def _reproduce(
    profile: str,
    data: Path | None,
    out: Path,
    device: str,
    show_progress: bool,
    warn,
    precision: str,
    jobs: int,
    scheduler: str | None,
) -> Report:
    if profile not in PROFILES:
        raise DeepterraError(f"profile {profile!r}: expected one of {', '.join(PROFILES)}", parameter="profile")
    if device not in ("cpu", "cuda"):
        raise DeepterraError(f"device {device!r}: expected cpu or cuda", parameter="device")
    if device == "cuda":
        import torch

        if not torch.cuda.is_available():
            raise DeepterraError("device cuda: no CUDA device is available to PyTorch here", parameter="device")
    prof = PROFILES[profile]
    cnn_precision = resolve_precision(precision, device)  # bf16 without the hardware: refused before any work
    Runner(jobs, scheduler)  # and jobs 0
    out = Path(out)
    t0 = time.perf_counter()
    if profile == "paper" and device == "cpu":
        warn(
            f"warning: on this CPU the paper profile's image CNNs alone take about "
            f"{estimate_hours(prof, cnn_precision):.1f} h in {cnn_precision} (timed for an epoch); the whole profile "
            "takes longer. On a GPU (--device cuda), minutes. Continuing."
        )

    # Each study's sections: their data prepared and checked (the public sets when given, embedded defaults
    # otherwise) before any run.
    studies = load_studies()
    sections = [(name, section) for name, cls in studies.items() for section in cls.sections(prof, data, out)]
    provenance = {k: v for _, section in sections for k, v in section.provenance.items()}
    settings = {
        "deepterra": __version__,
        "profile": prof.__dict__,
        "device": device,
        "precision": precision,
        "data": provenance,
        "seed": 0,
        "calibration": {"paper": PAPER_CALIBRATION, "beyond": CALIBRATION},
    }
    settings_file = out / "settings.json"
    if settings_file.exists():
        old = json.loads(settings_file.read_text())
        if old != json.loads(json.dumps(settings)):
            diff = sorted(k for k in set(old) | set(settings) if old.get(k) != json.loads(json.dumps(settings)).get(k))
            raise DeepterraError(
                f"{out}: holds runs made with other settings ({', '.join(diff)} differ); write elsewhere or delete it"
            )
    write_json_atomic(settings_file, settings)

    # the learning curve is evaluate's answer on a user's data; the report compares models
    base = RunOptions(
        device=device,
        precision=precision,
        show_progress=show_progress,
        jobs=jobs,
        scheduler=scheduler,
        learning_curve=False,
    )
    paper, beyond, folders = [], [], []
    for name, section in sections:
        options = base.with_settings(
            runs=section.runs,
            epochs=section.epochs,
            store=FileStore(out / "runs" / section.store),
            **({} if section.calibration is None else {"calibration": section.calibration}),
        )
        doc = studies[name](**section.config).run(section.data, section.models, section.inputs, options)
        if section.paper:
            paper.append(doc)
        else:
            beyond.append(doc)
            folders.append(section.store)  # its figures' folder: a section's store is its own
    report = Report(
        studies=paper,
        beyond=beyond,
        profile={"name": prof.name, "reductions": prof.reductions, **prof.__dict__},
        machine=machine(),
        versions=versions(),
        data=provenance,
        device=device,
        precision=precision,
        seed=0,
        wall_seconds=time.perf_counter() - t0,
    )
    with staged_dir(out) as stage:
        folder = stage / "figures"
        each = [(s, folder / f"{s.study}-{s.protocol['split']}") for s in paper]
        each += [(s, folder / sub) for s, sub in zip(beyond, folders)]
        with _figure_pool(len(each)) as pool:
            drawing = _draw_elsewhere(pool, each)
            figures = _figures(paper, studies, folder)
            drawn = [f.result() for f in drawing[len(paper) :]]
            for f in drawing[: len(paper)]:
                f.result()
        beyond_figures = [
            fig
            for s, paths in zip(beyond, drawn)
            for fig in studies[s.study]().report_figures(s, {p.name: p for p in paths})
        ]
        write_json_atomic(stage / "results.json", report.to_json())
        captions = [(studies[s.study]().caption(s), s) for s in beyond]
        write_report(report, figures, stage, captions, beyond_figures)
    return report


def _figures(docs: list[StudyResults], studies: dict, folder: Path) -> list[tuple[str, Path]]:
    """The paper's result figures, regenerated, in the order the paper shows them: each paper study's accuracy by
    split, its confusion matrices, then the CNNs' accuracy against epochs (random split)."""
    folder.mkdir(parents=True, exist_ok=True)
    by = {(s.study, s.protocol["split"]): s for s in docs}
    studies = {name: cls for name, cls in studies.items() if cls.paper_title}
    figs = []

    def result(study, model, inp, split="random"):
        return by[(study, split)].result(model, inp)

    for split in PAPER_SPLITS:
        for name, cls in studies.items():
            s = by[(name, split)]
            p = accuracy_bars(
                s.results,
                f"{cls.paper_title} — {s.dataset['name']}, {split} split",
                folder / f"{name}_accuracy_{split}.png",
                s.majority,
            )
            figs.append((f"{cls.paper_title} ({split} split)", p))
    for study, cls in studies.items():
        for model, inp in cls.paper_confusions:
            r = result(study, model, inp)
            if r is not None:
                names = by[(study, "random")].classes
                cap = f"Confusion matrix: {model.upper()} ({inp}), {study}, random split"
                path = folder / f"{study}_confusion_{model}_{inp}.png"
                figs.append((cap, confusion_matrix_figure(r, names, cap, path)))
    curves = [
        dict(r, model=f"{r['model']} ({study})")
        for study, cls in studies.items()
        if cls.paper_curve
        for r in [result(study, *cls.paper_curve)]
        if r is not None and r.get("history")
    ]
    p = epochs_figure(curves, "Accuracy vs epochs of the CNNs (raw inputs, random split)", folder / "cnn_epochs.png")
    if p:
        figs.append(("Accuracy vs epochs of the CNNs", p))
    return figs


def _figure_pool(studies: int):
    """Processes to draw the studies' figures in: loky's (they start fresh, as the parent holds torch's thread
    pools, and unlike spawn's they do not rerun the caller's script), a pool of this report's own: joblib's
    ``Parallel`` (``--jobs``) keeps loky's one reusable pool, and one made outside it would break its next call in
    this process."""
    from joblib.externals.loky import ProcessPoolExecutor

    return ProcessPoolExecutor(max_workers=max(1, min(os.cpu_count() or 1, studies)))


def _draw_elsewhere(pool, studies: list[tuple[StudyResults | MotionResults, Path]]) -> list:
    """Every figure of every study (for the record, and the beyond-the-paper section's), each study's into its own
    folder, drawn in ``pool``'s processes while the caller draws the paper's: matplotlib draws on one core, and a
    report holds a hundred figures of a few tenths of a second each. Futures of each study's paths."""
    for _, sub in studies:
        sub.mkdir(parents=True, exist_ok=True)
    return [pool.submit(draw_figures, s, sub) for s, sub in studies]
