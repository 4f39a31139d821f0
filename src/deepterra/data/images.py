"""Image data: reading any camera image as grayscale (or RGB) at a fixed size, and folder-per-class sets.

A data set folder holds one sub-folder per class; an optional ``manifest.csv`` (as written by
``deepterra data build terrain11``) gives each file's ``group`` (its source image), which the leak-free
split keeps on one side.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from ..errors import DataError, DeepterraError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff")
COLORS = ("gray", "rgb")
#: ``color=AUTO``: a folder is read in colour where its photos hold colour (:func:`folder_color`), else grey.
AUTO = "auto"
#: Images read a class folder to tell whether the folder is in colour.
COLOR_SAMPLE = 8
#: Mean distance of a pixel's channels from their grey (0-255) above which an image is in colour: a grey frame saved
#: as an RGB JPEG keeps its chroma noise well below it; a colour photo of grass, gravel or asphalt is far above.
COLOR_SPREAD = 2.0
MIN_SIDE = 32  # px: smaller images carry no texture worth upscaling to 128 px


class BadImage(Exception):
    """One unreadable image: the reason, to be listed with the others."""


def read_image(path: Path, color: str = "gray", min_side: int = MIN_SIDE) -> np.ndarray:
    """Float image in [0, 1]: (H, W) gray or (H, W, 3) RGB. 8/16-bit, gray/RGB/RGBA, palette all accepted."""
    path = Path(path)
    try:
        if path.stat().st_size == 0:
            raise BadImage("zero-byte file")
        with Image.open(path) as im:
            im.load()  # decodes fully: truncated files fail here
            if min(im.size) < min_side:
                raise BadImage(f"tiny: {im.size[0]}x{im.size[1]} px, expected at least {min_side} px a side")
            arr = to_float(im, color)
    except BadImage:
        raise
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
        raise BadImage(
            f"unreadable ({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else 'no detail'})"
        ) from None
    return arr


def in_color(path: Path) -> bool:
    """Whether an image holds colour (not grey, nor grey saved as RGB); an unreadable one counts as grey."""
    try:
        with Image.open(path) as im:
            if im.mode in ("1", "L", "LA", "I", "I;16", "I;16B", "I;16L", "F"):
                return False
            im.draft("RGB", (64, 64))  # a JPEG decodes at a fraction of its size: enough to see colour
            rgb = np.asarray(im.convert("RGB").resize((64, 64)), dtype=np.float64)
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError):
        return False
    return float(np.abs(rgb - rgb.mean(axis=2, keepdims=True)).mean()) > COLOR_SPREAD


def folder_color(files_per_class) -> str:
    """``rgb`` where any of a few images of any class (its image files, one list a class) holds colour (grey ones
    are then read as three equal channels), else ``gray``."""
    for files in files_per_class:
        step = max(1, len(files) // COLOR_SAMPLE)
        if any(in_color(p) for p in files[::step][:COLOR_SAMPLE]):
            return "rgb"
    return "gray"


def to_float(im: Image.Image, color: str) -> np.ndarray:
    """A decoded image as float in [0, 1], grey (H, W) or RGB (H, W, 3); transparency composited on black."""
    if im.mode in ("I;16", "I;16B", "I;16L", "I"):
        a = np.asarray(im, dtype=np.float64)
        a = a / (65535.0 if a.max() > 255 else 255.0)
        return a if color == "gray" else np.repeat(a[..., None], 3, axis=2)
    if im.mode == "F":
        a = np.asarray(im, dtype=np.float64)
        return np.clip(a, 0, 1) if color == "gray" else np.repeat(np.clip(a, 0, 1)[..., None], 3, axis=2)
    if im.mode in ("RGBA", "LA", "PA") or (im.mode == "P" and "transparency" in im.info):
        im = im.convert("RGBA")
        bg = Image.new("RGBA", im.size, (0, 0, 0, 255))  # composite transparency on black
        im = Image.alpha_composite(bg, im)
    im = im.convert("L" if color == "gray" else "RGB")
    return np.asarray(im, dtype=np.float64) / 255.0


def square_resize(img: np.ndarray, size: int) -> np.ndarray:
    """Centre-crop to a square (texture keeps its aspect), then resize with anti-aliasing."""
    from skimage.transform import resize  # scikit-image (and pandas, below) load where needed

    h, w = img.shape[:2]
    side = min(h, w)
    top, left = (h - side) // 2, (w - side) // 2
    crop = img[top : top + side, left : left + side]
    if side == size:
        return crop
    return resize(crop, (size, size) + crop.shape[2:], anti_aliasing=side > size, preserve_range=True)


def to_uint8(img: np.ndarray) -> np.ndarray:
    return np.clip(np.round(img * 255), 0, 255).astype(np.uint8)


@dataclass
class ImageDataset:
    """Images (n, size, size[, 3]) as float32 in [0, 1], class indices, class names, group ids, paths."""

    images: np.ndarray
    labels: np.ndarray
    classes: list[str]
    groups: np.ndarray
    paths: list[str]
    source: str = ""
    notes: list[str] = field(default_factory=list)
    skipped: int = 0
    color: str = "gray"  # how the images were read: gray, or rgb (three channels)

    @property
    def class_counts(self) -> dict[str, int]:
        return {c: int((self.labels == i).sum()) for i, c in enumerate(self.classes)}


def image_files(folder: Path) -> list[Path]:
    return sorted(p for p in Path(folder).iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)


#: Bad images a refusal names; the rest are counted.
NAMED_BAD = 5


def report_bad(bad: list[tuple[Path, str]], skip_bad: bool, where: Path) -> None:
    """Fail, in one line naming the first bad files and counting the rest, unless skipping is asked for."""
    if bad and not skip_bad:
        named = "; ".join(f"{p}: {why}" for p, why in bad[:NAMED_BAD])
        more = f"; and {len(bad) - NAMED_BAD} more" if len(bad) > NAMED_BAD else ""
        raise DeepterraError(
            f"{where}: {len(bad)} bad image(s) (skip_bad skips them): {named}{more}", parameter="skip_bad"
        )


def load_image_folder(
    root: Path,
    size: int = 128,
    color: str = "gray",
    skip_bad: bool = False,
    classes: list[str] | None = None,
    min_side: int = MIN_SIDE,
) -> ImageDataset:
    """Every image under ``root/<class>/``; ``classes`` fixes the class order (e.g. a model's); ``color``: gray, rgb,
    or auto (:func:`folder_color`)."""
    root = Path(root)
    if not root.is_dir():
        raise DataError(root, "not a folder: expected one sub-folder of images per class")
    if color not in (*COLORS, AUTO):
        raise DeepterraError(f"color {color!r}: expected one of {', '.join((*COLORS, AUTO))}", parameter="color")
    folders = sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
    files = {p.name: image_files(p) for p in folders}  # listed once: the checks, the colour and the reading
    empty = [p.name for p in folders if not files[p.name]]
    if empty and len(empty) < len(folders):
        more = f" (and {len(empty) - 1} more)" if len(empty) > 1 else ""
        raise DataError(
            root / empty[0],
            f"class folder without images (.png, .jpg, .tif){more}: expected at least "
            "one image per class, or remove the folder",
        )
    found = [p.name for p in folders if p.name not in empty]
    if not found:
        raise DataError(root, "no class folders with images (.png, .jpg, .tif) inside")
    if color == AUTO:
        color = folder_color(files[name] for name in found)
        if color == "rgb":  # not the paper's grey: said where it is chosen
            import warnings

            from ..errors import DeepterraWarning

            warnings.warn(
                DeepterraWarning(
                    f"{root}: colour photos, so read in colour (color rgb, chosen by auto); gray reads them grey, "
                    "as the paper did",
                    parameter="color",
                )
            )
    names = list(classes) if classes else found
    unknown = [c for c in found if c not in names]
    if unknown:
        raise DataError(
            root, f"class folder(s) {', '.join(unknown)} unknown to the model, which knows {', '.join(names)}"
        )
    groups_of = {}
    manifest = root / "manifest.csv"
    if manifest.exists():
        import pandas as pd

        m = pd.read_csv(manifest)
        if {"file", "group"} <= set(m.columns):
            groups_of = dict(zip(m["file"], m["group"].astype(str)))
    images, labels, groups, paths, bad = [], [], [], [], []
    for name in found:
        for p in files[name]:
            try:
                img = read_image(p, color, min_side)
            except BadImage as exc:
                bad.append((p, str(exc)))
                continue
            images.append(square_resize(img, size).astype(np.float32))
            labels.append(names.index(name))
            rel = f"{name}/{p.name}"
            groups.append(groups_of.get(rel, rel))
            paths.append(str(p))
    report_bad(bad, skip_bad, root)
    if not images:
        raise DataError(root, "no readable images")
    return ImageDataset(
        np.stack(images),
        np.array(labels),
        names,
        np.array(groups, dtype=object),
        paths,
        source=str(root),
        skipped=len(bad),
        color=color,
    )
