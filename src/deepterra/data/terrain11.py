"""The terrain-11 benchmark: the paper's eleven-class image study rebuilt from public images.

Mars (AI4Mars, Curiosity NAVCAM, Swan et al. 2021): each 256 px image is cut into its four quadrants
(the same ground footprint at any resolution, resized to 128 px); a crop is kept when >= 70 % of its
pixels are labelled, and classed by the labelled pixels: ``mars-sand`` (the paper's "mars clean"),
sand >= 90 %; ``mars-soil`` ("mars rocks"), soil >= 90 %; ``mars-bedrock`` ("mars boulders"),
bedrock + big rock >= 90 %.  Earth (deep-pavements, street-level ground photos): asphalt, cobblestone,
compacted, grass, gravel, ground, paving stones, sett.

Groups for the leak-free split: a Mars crop's group is its camera and spacecraft-clock hour
(overlapping views of one place share it); an Earth image is its own group.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pandas as pd
from PIL import Image

from ..errors import DataError, DeepterraError
from ..paths import staged_dir
from .ai4mars import UNLABELLED, mars_group
from .images import COLORS, BadImage, image_files, read_image, report_bad, square_resize, to_uint8

MARS_CLASSES = {"mars-sand": (2,), "mars-soil": (0,), "mars-bedrock": (1, 3)}
EARTH_CLASSES = {
    "asphalt": "asphalt",
    "cobblestone": "cobblestone",
    "compacted": "compacted",
    "grass": "grass",
    "gravel": "gravel",
    "ground": "ground",
    "paving-stones": "paving stones",
    "sett": "sett",
}
CLASSES = list(MARS_CLASSES) + list(EARTH_CLASSES)
MIN_LABELLED = 0.70
PURITY = 0.90
SIZE = 128


def mars_candidates(ai4mars: Path, bad: list) -> list[dict]:
    """Every quadrant crop of every AI4Mars image that passes the label rules."""
    manifest = Path(ai4mars) / "manifest.csv"
    if not manifest.exists():
        raise DataError(manifest, "missing: expected the AI4Mars manifest (id,image,mask,split)")
    m = pd.read_csv(manifest)
    for col in ("id", "image", "mask"):
        if col not in m.columns:
            raise DataError(manifest, f"missing column {col!r}")
    out = []
    for row in m.sort_values("id").itertuples():
        mask_path = Path(ai4mars) / row.mask
        try:
            with Image.open(mask_path) as im:
                mask = np.asarray(im.convert("L"))
        except (OSError, ValueError) as exc:
            bad.append((mask_path, f"unreadable mask ({type(exc).__name__})"))
            continue
        h, w = mask.shape
        for q, (top, left) in enumerate(((0, 0), (0, w // 2), (h // 2, 0), (h // 2, w // 2))):
            crop = mask[top : top + h // 2, left : left + w // 2]
            labelled = crop != UNLABELLED
            if labelled.mean() < MIN_LABELLED:
                continue
            frac = {k: float((crop[labelled] == k).mean()) for k in range(4)}
            for name, codes in MARS_CLASSES.items():
                if sum(frac[c] for c in codes) >= PURITY:
                    out.append(
                        {
                            "class": name,
                            "source": f"ai4mars/{row.image}",
                            "path": Path(ai4mars) / row.image,
                            "box": (left, top, left + w // 2, top + h // 2),
                            "group": mars_group(row.id),
                            "soil": frac[0],
                            "bedrock": frac[1],
                            "sand": frac[2],
                            "big_rock": frac[3],
                            "labelled": float(labelled.mean()),
                            "stem": f"{row.id}_q{q}",
                        }
                    )
    return out


def earth_candidates(pavements: Path) -> list[dict]:
    out = []
    for name, folder in EARTH_CLASSES.items():
        d = Path(pavements) / folder
        if not d.is_dir():
            raise DataError(d, f"missing: expected deep-pavements class folder {folder!r}")
        for p in image_files(d):
            out.append(
                {
                    "class": name,
                    "source": f"deep-pavements/{folder}/{p.name}",
                    "path": p,
                    "box": None,
                    "group": f"pavements/{folder}/{p.stem}",
                    "stem": p.stem,
                }
            )
    return out


def _pool(cands: list[dict], name: str, seed: int) -> list[dict]:
    """A class's candidates in a seeded hash order: the draw does not depend on file-system order."""
    pool = sorted(
        (c for c in cands if c["class"] == name),
        key=lambda c: hashlib.sha256(f"{seed}:{c['source']}:{c['box']}".encode()).hexdigest(),
    )
    if not pool:
        raise DeepterraError(f"terrain11: no candidate images for class {name}")
    return pool


def build_terrain11(
    ai4mars: Path,
    pavements: Path,
    out: Path,
    per_class: int | None = 100,
    seed: int = 0,
    skip_bad: bool = False,
    on_image=None,
    color: str = "gray",
) -> dict:
    """Write ``out/<class>/*.png`` (128 px, grayscale as the paper, or ``color="rgb"``: the Earth photos keep
    their colour, the grey NAVCAM frames become three equal channels), ``manifest.csv`` and ``contact_sheet.png``.

    Per class, candidates are read in seeded order until ``per_class`` good ones are in; a bad file
    is listed (and, with ``skip_bad``, replaced by the next candidate). The draw does not depend on colour."""
    if color not in COLORS:
        raise DeepterraError(f"color {color!r}: expected one of {', '.join(COLORS)}", parameter="color")
    bad: list = []
    cands = mars_candidates(ai4mars, bad) + earth_candidates(pavements)
    rows, images = [], {}
    for name in CLASSES:
        taken = 0
        for c in _pool(cands, name, seed):
            if per_class is not None and taken >= per_class:
                break
            try:
                img = read_image(c["path"], color)
            except BadImage as exc:
                bad.append((c["path"], str(exc)))
                continue
            if c["box"] is not None:
                left, top, right, bottom = c["box"]
                img = img[top:bottom, left:right]
            images[(name, c["stem"])] = to_uint8(square_resize(img, SIZE))
            rows.append(
                {
                    "file": f"{name}/{c['stem']}.png",
                    "class": name,
                    "source": c["source"],
                    "crop_box": "" if c["box"] is None else " ".join(map(str, c["box"])),
                    "group": c["group"],
                    **{k: round(c[k], 4) for k in ("labelled", "soil", "bedrock", "sand", "big_rock") if k in c},
                }
            )
            taken += 1
            if on_image:
                on_image()
    report_bad(bad, skip_bad, Path(pavements).parent)
    manifest = pd.DataFrame(rows).sort_values("file", kind="stable")
    with staged_dir(Path(out)) as stage:
        for (cls, stem), arr in images.items():
            (stage / cls).mkdir(exist_ok=True)
            Image.fromarray(arr).save(stage / cls / f"{stem}.png", optimize=False)
        manifest.to_csv(stage / "manifest.csv", index=False, float_format="%.4f")
        contact_sheet(images, stage / "contact_sheet.png")
    counts = manifest["class"].value_counts().reindex(CLASSES, fill_value=0).to_dict()
    return {
        "n_images": len(manifest),
        "class_counts": {k: int(v) for k, v in counts.items()},
        "skipped_bad": len(bad),
        "seed": seed,
        "per_class": per_class,
        "color": color,
    }


def contact_sheet(images: dict, path: Path, per_row: int = 8, thumb: int = 64) -> None:
    """One row per class, the first ``per_row`` images of each, labelled."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    classes = list(dict.fromkeys(cls for cls, _ in images))
    fig, axes = plt.subplots(len(classes), per_row, figsize=(per_row * 1.0, len(classes) * 1.05))
    axes = np.atleast_2d(axes)
    for i, cls in enumerate(classes):
        arrs = [a for (c, _), a in images.items() if c == cls][:per_row]
        for j in range(per_row):
            ax = axes[i, j]
            ax.axis("off")
            if j < len(arrs):
                ax.imshow(arrs[j], cmap="gray", vmin=0, vmax=255)
        axes[i, 0].text(-8, 64, cls, ha="right", va="center", fontsize=8)
    fig.subplots_adjust(left=0.14, right=0.99, top=0.99, bottom=0.01, wspace=0.04, hspace=0.06)
    fig.savefig(path, dpi=80, metadata={"Software": None})
    plt.close(fig)
