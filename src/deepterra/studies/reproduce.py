"""``deepterra reproduce``: both studies of the paper, both splits, one report; then "beyond the paper":
the slip study's paper inputs against ``proprio`` (every proprioceptive channel) with the paper's models
and the project's (gbm, tcn), on the same data, under the split grouped by session; the terrain study's paper
models against the texture input, the frozen ImageNet embedding, dtnet and the fine-tuned ImageNet net (lite0) under
the grouped split (the paper models' runs are those of the paper section, reused); and, with BorealTC, terrain
from proprioception.

Resumable: each finished (study, split, model, input, run) is kept as a JSON file under
``OUT/runs/`` as it completes; a second call with the same ``OUT`` and the same settings reuses them,
and refuses, naming the difference, when the settings or data differ.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from .. import __version__
from ..errors import DeepterraError
from ..evaluation.protocol import TEST_FRACTIONS, RunRecord, RunStore
from ..evaluation.runner import Runner
from ..models import create
from ..models.calibration import DEFAULT as CALIBRATION
from ..models.compute import resolve_precision
from ..paths import claim, sha256_file, staged_dir, write_json_atomic
from ..provenance import versions
from ..report.document import write_report
from ..report.figures import accuracy_bars, confusion_matrix_figure, epochs_figure, study_figures
from . import proprio, slip, terrain
from .base import STUDIES, get_study
from .profiles import PROFILES, Profile

SPLITS = ("random", "grouped")
BEYOND_INPUTS = ("filtered", "raw", "proprio")
PAPER_TERRAIN_INPUTS = ("hog", "raw")
#: The paper's comparison runs its models as the paper did, on uncalibrated probabilities; the sections beyond it
#: calibrate (the studies' default).
PAPER_CALIBRATION = "none"
#: Terrain from proprioception in the report: the paper's SVM, BorealTC's CNN and the project's GBM.
PROPRIO_MODELS = ("svm", "mcs_cnn", "gbm")
#: The terrain-from-proprioception section also shows the answer smoothed along each drive over this span.
PROPRIO_SMOOTH = "5s"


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


def machine() -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import torch

    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else None
    return {"cpu": cpu, "cores": os.cpu_count(), "gpu": gpu, "platform": platform.platform()}


def textures_folder(out: Path, patch: int = 96) -> Path:
    """The embedded terrain default: scikit-image's grass, gravel and brick photos cut into patches."""
    from PIL import Image
    from skimage import data as skdata

    folder = Path(out)
    if (folder / "manifest.csv").exists():
        return folder
    rows = ["file,class,source,crop_box,group"]
    with staged_dir(folder) as stage:
        for name in ("brick", "grass", "gravel"):
            img = getattr(skdata, name)()
            (stage / name).mkdir()
            n = img.shape[0] // patch
            for r in range(n):
                for c in range(n):
                    box = (c * patch, r * patch, (c + 1) * patch, (r + 1) * patch)
                    stem = f"{name}_{r}_{c}"
                    Image.fromarray(img[box[1] : box[3], box[0] : box[2]]).save(stage / name / f"{stem}.png")
                    rows.append(f"{name}/{stem}.png,{name},skimage.data.{name},{' '.join(map(str, box))},{stem}")
        (stage / "manifest.csv").write_text("\n".join(rows) + "\n")
    return folder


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
    return seconds * profile.terrain_runs * len(SPLITS) / 3600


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
) -> dict:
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
) -> dict:
    if profile not in PROFILES:
        raise DeepterraError(f"--profile {profile!r}: expected one of {', '.join(PROFILES)}")
    if device not in ("cpu", "cuda"):
        raise DeepterraError(f"--device {device!r}: expected cpu or cuda")
    if device == "cuda":
        import torch

        if not torch.cuda.is_available():
            raise DeepterraError("--device cuda: no CUDA device is available to PyTorch here")
    prof = PROFILES[profile]
    cnn_precision = resolve_precision(precision, device)  # bf16 without the hardware: refused before any work
    Runner(jobs, scheduler)  # and --jobs 0
    out = Path(out)
    t0 = time.perf_counter()
    if profile == "paper" and device == "cpu":
        warn(
            f"warning: on this CPU the paper profile's image CNNs alone take about "
            f"{estimate_hours(prof, cnn_precision):.1f} h in {cnn_precision} (timed for an epoch); the whole profile "
            "takes longer. On a GPU (--device cuda), minutes. Continuing."
        )

    # Data: the public sets when given, the embedded defaults otherwise.
    provenance = {}
    if data is not None:
        data = Path(data)
        for sub in ("drive", "ai4mars", "deep-pavements"):
            if not (data / sub).exists():
                raise DeepterraError(
                    f"{data}: missing {sub}/ (expected the layout of the public data folder; see README)"
                )
        slip_data = data / "drive"
        provenance["drive"] = {"source": str(slip_data), "sha256": sha256_file(slip_data / "manifest.csv")}
        t11 = out / "data" / "terrain11"
        if not (t11 / "manifest.csv").exists():
            from ..data.terrain11 import build_terrain11

            build_terrain11(
                data / "ai4mars", data / "deep-pavements", t11, per_class=prof.terrain_per_class, seed=0, skip_bad=True
            )
        terrain_data, terrain_name = t11, "terrain11"
        provenance["ai4mars"] = {
            "source": str(data / "ai4mars"),
            "sha256": sha256_file(data / "ai4mars" / "manifest.csv"),
        }
        if (data / "borealtc").exists():
            provenance["borealtc"] = {
                "source": str(data / "borealtc"),
                "sha256": sha256_file(data / "borealtc" / "manifest.csv"),
            }
    else:
        slip_data = slip.SIMULATED
        provenance["single-wheel-sim"] = {
            "source": "deepterra data simulate single-wheel (mars-drift, msl, 10 runs, seed 0)",
            "sha256": hashlib.sha256(__version__.encode()).hexdigest(),
        }
        terrain_data, terrain_name = textures_folder(out / "data" / "textures"), "skimage-textures"
    provenance[terrain_name] = {"source": str(terrain_data), "sha256": sha256_file(terrain_data / "manifest.csv")}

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
                f"{out}: holds runs made with other settings ({', '.join(diff)} differ); use another --out or delete it"
            )
    write_json_atomic(settings_file, settings)

    common = {
        "device": device,
        "precision": precision,
        "show_progress": show_progress,
        "jobs": jobs,
        "scheduler": scheduler,
    }

    def slip_study(split, group, models, inputs, store, calibration):
        return slip.SlipStudy(split=split, group=group, max_samples=prof.slip_max_samples).run(
            slip_data,
            models=models,
            inputs=inputs,
            runs=prof.slip_runs,
            epochs=prof.slip_epochs,
            store=FileStore(out / "runs" / store),
            calibration=calibration,
            **common,
        )

    def terrain_study(split, models, inputs, store, calibration):
        return terrain.TerrainStudy(
            split=split, raw_size=prof.terrain_raw_size, skip_bad=True, name=terrain_name, batch_size=prof.terrain_batch
        ).run(
            terrain_data,
            models=models,
            inputs=inputs,
            runs=prof.terrain_runs,
            epochs=prof.terrain_epochs,
            store=FileStore(out / "runs" / store),
            calibration=calibration,
            **common,
        )

    studies = [
        slip_study(split, "run", slip.PAPER_MODELS, ("filtered", "raw"), f"slip-{split}", PAPER_CALIBRATION)
        for split in SPLITS
    ]
    studies += [
        terrain_study(split, terrain.PAPER_MODELS, PAPER_TERRAIN_INPUTS, f"terrain-{split}", PAPER_CALIBRATION)
        for split in SPLITS
    ]
    beyond = [
        slip_study("grouped", "session", slip.MODELS, BEYOND_INPUTS, "slip-beyond", CALIBRATION),
        terrain_study("grouped", terrain.MODELS, terrain.INPUTS, "terrain-beyond", CALIBRATION),
    ]
    if data is not None and (data / "borealtc").exists():
        beyond.append(
            proprio.ProprioStudy(max_samples=prof.proprio_max_samples, smooth=PROPRIO_SMOOTH).run(
                data / "borealtc",
                models=PROPRIO_MODELS,
                runs=prof.proprio_runs,
                store=FileStore(out / "runs" / "proprio"),
                **common,
            )
        )
    doc = {
        "studies": studies,
        "beyond": beyond,
        "profile": {"name": prof.name, "reductions": prof.reductions, **prof.__dict__},
        "machine": machine(),
        "versions": versions(),
        "data": provenance,
        "device": device,
        "precision": precision,
        "seed": 0,
        "wall_seconds": time.perf_counter() - t0,
    }
    with staged_dir(out) as stage:
        folder = stage / "figures"
        drawing = _draw_elsewhere(
            [(s, folder / f"{s['study']}-{s['protocol']['split']}") for s in studies]
            + [(s, folder / f"{s['study']}-beyond") for s in beyond]
        )
        figures = _figures(studies, folder)
        beyond_figures = _beyond_figures(beyond, [f.result() for f in drawing[len(studies) :]])
        for f in drawing[: len(studies)]:
            f.result()
        write_json_atomic(stage / "results.json", doc)
        write_report(doc, figures, stage, [(get_study(s["study"]).caption(s), s) for s in beyond], beyond_figures)
    return doc


def _figures(studies: list[dict], folder: Path) -> list[tuple[str, Path]]:
    """The paper's result figures, regenerated, in the order the paper shows them."""
    folder.mkdir(parents=True, exist_ok=True)
    by = {(s["study"], s["protocol"]["split"]): s for s in studies}
    figs = []

    def result(study, model, inp, split="random"):
        return next((r for r in by[(study, split)]["results"] if r["model"] == model and r["input"] == inp), None)

    for split in SPLITS:
        for name, title in ((n, cls.paper_title) for n, cls in STUDIES.items() if cls.paper_title):
            s = by[(name, split)]
            counts = list(s["dataset"]["class_counts"].values())
            p = accuracy_bars(
                s["results"],
                f"{title} — {s['dataset']['name']}, {split} split",
                folder / f"{name}_accuracy_{split}.png",
                max(counts) / sum(counts),
            )
            figs.append((f"{title} ({split} split)", p))
    for study, model, inp in (
        ("slip", "svm", "filtered"),
        ("slip", "cnn1d", "raw"),
        ("terrain", "dnn", "hog"),
        ("terrain", "cnn1", "raw"),
        ("terrain", "dnn", "raw"),
        ("terrain", "cnn2", "raw"),
    ):
        r = result(study, model, inp)
        if r is not None:
            names = by[(study, "random")]["dataset"]["classes"]
            cap = f"Confusion matrix: {model.upper()} ({inp}), {study}, random split"
            figs.append((cap, confusion_matrix_figure(r, names, cap, folder / f"{study}_confusion_{model}_{inp}.png")))
    curves = [
        dict(r, model=f"{r['model']} ({study})")
        for study, model in (("slip", "cnn1d"), ("terrain", "cnn1"))
        for r in [result(study, model, "raw")]
        if r is not None and r.get("history")
    ]
    p = epochs_figure(curves, "Accuracy vs epochs of the CNNs (raw inputs, random split)", folder / "cnn_epochs.png")
    if p:
        figs.append(("Accuracy vs epochs of the CNNs", p))
    return figs


def _draw_elsewhere(studies: list[tuple[dict, Path]]) -> list:
    """Every figure of every study (for the record, and the beyond-the-paper section's), each study's into its own
    folder, drawn in other processes while the caller draws the paper's: matplotlib draws on one core, and a report
    holds a hundred figures of a few tenths of a second each. Futures of each study's paths. (loky's processes:
    they start fresh, as the parent holds torch's thread pools, and unlike spawn's they do not rerun the caller's
    script.)"""
    from joblib.externals.loky import get_reusable_executor

    for _, sub in studies:
        sub.mkdir(parents=True, exist_ok=True)
    pool = get_reusable_executor(max_workers=max(1, min(os.cpu_count() or 1, len(studies))))
    return [pool.submit(study_figures, s, sub) for s, sub in studies]


def _beyond_figures(beyond: list[dict], drawn: list[list[Path]]) -> list[tuple[str, Path]]:
    """Accuracy bars and reliability of each "beyond the paper" study, from its figures as drawn."""
    figs = []
    for s, paths in zip(beyond, drawn):
        figs += get_study(s["study"]).report_figures(s, {p.name: p for p in paths})
    return figs
