"""Whole frames with per-pixel terrain labels, in the AI4Mars layout (Swan et al., CVPR Workshops 2021).

A folder holds ``manifest.csv`` (``id,image,mask[,split]``; paths relative to the folder), the images (any
format :func:`~deepterra.data.images.read_image` reads) and the masks: one byte per pixel, the class index
(``0`` soil, ``1`` bedrock, ``2`` sand, ``3`` big rock) or ``255`` for a pixel nobody labelled.

Groups for leak-free splits: a frame's camera and spacecraft-clock hour (overlapping views of one place share it).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from ..errors import DataError
from .images import BadImage, read_image

CLASSES = ("soil", "bedrock", "sand", "big rock")
UNLABELLED = 255
#: Frames smaller than this cannot pass the segmentation net's 16x downsampling with room for context.
MIN_SIDE = 32


def mars_group(image_id: str) -> str:
    """Camera and spacecraft-clock hour of an AI4Mars id (``NLA_397681586EDR…`` -> ``NLA-110467``)."""
    m = re.match(r"(NL[AB])_(\d{9})", image_id)
    return f"{m.group(1)}-{int(m.group(2)) // 3600}" if m else image_id


def read_mask(path: Path, shape: tuple[int, int], n_classes: int = len(CLASSES)) -> np.ndarray:
    """A label mask as uint8, checked against its frame's (height, width) and the known class values."""
    try:
        with Image.open(path) as im:
            mask = np.asarray(im.convert("L") if im.mode not in ("L", "P") else im)
    except (OSError, UnidentifiedImageError, ValueError) as exc:
        raise DataError(path, f"unreadable mask ({type(exc).__name__})") from None
    if mask.shape != tuple(shape):
        raise DataError(
            path, f"mask is {mask.shape[1]}x{mask.shape[0]} px, its image {shape[1]}x{shape[0]}: expected the same size"
        )
    bad = np.setdiff1d(np.unique(mask), [*range(n_classes), UNLABELLED])
    if bad.size:
        raise DataError(
            path,
            f"unknown class value(s) {', '.join(map(str, bad[:5]))}: expected 0..{n_classes - 1} "
            f"({', '.join(CLASSES[:n_classes])}) or {UNLABELLED} (unlabelled)",
        )
    return mask.astype(np.uint8)


def read_frame(path: Path, color: str = "gray") -> np.ndarray:
    """One camera frame as float32 in [0, 1], refused when smaller than :data:`MIN_SIDE`."""
    try:
        return read_image(path, color, min_side=MIN_SIDE).astype(np.float32)
    except BadImage as exc:
        raise DataError(path, str(exc)) from None


@dataclass
class FrameSet:
    """Frames (n, H, W[, 3]) float32, masks (n, H, W) uint8, ids and groups, from one folder."""

    images: np.ndarray
    masks: np.ndarray
    ids: list[str]
    groups: np.ndarray
    source: str
    split: str | None


def load_ai4mars(root: Path, split: str | None = "train", color: str = "gray") -> FrameSet:
    """The rows of ``manifest.csv`` whose ``split`` is ``split`` (every row when the column is absent or
    ``split`` is None). Every frame must have the size of the first."""
    root = Path(root)
    manifest = root / "manifest.csv"
    if not manifest.exists():
        raise DataError(root, "no manifest.csv: expected the AI4Mars layout (manifest.csv with id,image,mask)")
    from .tabular import read_manifest  # pandas: once there is a manifest to read

    m = read_manifest(manifest)
    missing = [c for c in ("id", "image", "mask") if c not in m.columns]
    if missing:
        raise DataError(manifest, f"missing column(s) {', '.join(missing)}: expected id,image,mask[,split]")
    inside = root.resolve()
    for k, row in enumerate(m.itertuples(), start=2):
        for col in ("id", "image", "mask"):
            value = getattr(row, col)
            if not value.strip():
                raise DataError(manifest, f"row {k}, column {col!r}: empty; expected a value")
            if col != "id" and not (root / value).resolve().is_relative_to(inside):
                raise DataError(
                    manifest,
                    f"row {k}, column {col!r}: {value!r} lies outside {root}; expected a path inside the data folder",
                )
    if split is not None and "split" in m.columns:
        m = m[m["split"] == split]
    if m.empty:
        raise DataError(manifest, f"no rows with split {split!r}")
    images, masks = [], []
    for row in m.itertuples():
        img = read_frame(root / row.image, color)
        if images and img.shape != images[0].shape:
            raise DataError(
                root / row.image,
                f"frame is {img.shape[1]}x{img.shape[0]} px: expected every frame "
                f"the size of the first, {images[0].shape[1]}x{images[0].shape[0]}",
            )
        images.append(img)
        masks.append(read_mask(root / row.mask, img.shape[:2]))
    return FrameSet(
        np.stack(images),
        np.stack(masks),
        m["id"].tolist(),
        np.array([mars_group(i) for i in m["id"]], dtype=object),
        str(root),
        split if "split" in m.columns else None,
    )
