"""Terrain-classification inputs from images: HOG descriptors (Dalal & Triggs 2005), raw pixels, ``texture``,
a compact descriptor of what separates ground surfaces: micro-texture (local binary patterns), grey-level
co-occurrence, grey-level and gradient statistics, colour statistics, and the global orientation histogram, and
``embed``, the pooled features of a frozen ImageNet-pretrained EfficientNet-Lite0 (:mod:`.backbone`).

scikit-image and SciPy load inside the functions that compute features: the command line imports this module for
the names of the inputs."""

from __future__ import annotations

import numpy as np

from ..errors import DeepterraError

INPUTS = ("hog", "raw", "texture", "embed")

#: HOG settings, stated in every results file: 9 orientations, 16 x 16 px cells, 2 x 2-cell blocks,
#: L2-Hys block normalisation -> 1,764 values for a 128 x 128 image.
HOG = {"orientations": 9, "pixels_per_cell": (16, 16), "cells_per_block": (2, 2), "block_norm": "L2-Hys"}


def hog_features(images: np.ndarray) -> np.ndarray:
    """(n, F) HOG descriptors; RGB images are described on their luminance-like channel mean."""
    from skimage.feature import hog

    gray = images.mean(axis=-1) if images.ndim == 4 else images
    return np.stack([hog(img, **HOG, feature_vector=True) for img in gray]).astype(np.float32)


#: The ``texture`` descriptor's settings, stated in every results file (136 values per image).
TEXTURE = {
    # uniform rotation-invariant LBP histograms (Ojala et al. 2002), (points, radius), at full and half scale
    "lbp": [[8, 1], [16, 2], [24, 3]],
    "lbp_half_scale": [[8, 1], [16, 2]],
    # grey-level co-occurrence (Haralick 1973) on 32 levels, averaged over 4 directions, per distance
    "glcm_levels": 32,
    "glcm_distances": [1, 2, 4, 8],
    "glcm_properties": ["contrast", "dissimilarity", "homogeneity", "energy", "correlation"],
    "grey_percentiles": [5, 25, 50, 75, 95],
    "gradient_percentiles": [50, 90],
    "colour": "mean and std of R, G, B and of H, S, V (grey images: three equal channels)",
    "orientations": 9,
    "orientation_cell": 32,
}


def _lbp_histogram(grey8: np.ndarray, points: int, radius: int) -> np.ndarray:
    from skimage.feature import local_binary_pattern

    codes = local_binary_pattern(grey8, points, radius, method="uniform").astype(int)
    return np.bincount(codes.ravel(), minlength=points + 2) / codes.size


def _texture_vector(image: np.ndarray) -> np.ndarray:
    from scipy import stats
    from skimage.color import rgb2hsv
    from skimage.feature import graycomatrix, graycoprops, hog
    from skimage.transform import rescale

    rgb = image if image.ndim == 3 else np.repeat(image[..., None], 3, axis=2)
    grey = rgb.mean(axis=2)
    grey8 = np.round(grey * 255).astype(np.uint8)
    half8 = np.round(rescale(grey, 0.5, anti_aliasing=True) * 255).astype(np.uint8)
    parts = [_lbp_histogram(grey8, p, r) for p, r in TEXTURE["lbp"]]
    parts += [_lbp_histogram(half8, p, r) for p, r in TEXTURE["lbp_half_scale"]]
    v = grey.ravel()
    parts.append([v.mean(), v.std(), stats.skew(v), stats.kurtosis(v), *np.percentile(v, TEXTURE["grey_percentiles"])])
    gy, gx = np.gradient(grey)
    m = np.hypot(gx, gy).ravel()
    parts.append([m.mean(), m.std(), *np.percentile(m, TEXTURE["gradient_percentiles"])])
    levels = TEXTURE["glcm_levels"]
    glcm = graycomatrix(
        grey8 // (256 // levels),
        TEXTURE["glcm_distances"],
        [0, np.pi / 4, np.pi / 2, 3 * np.pi / 4],
        levels=levels,
        symmetric=True,
        normed=True,
    )
    parts += [graycoprops(glcm, prop).mean(axis=1) for prop in TEXTURE["glcm_properties"]]
    for space in (rgb, rgb2hsv(rgb)):
        flat = space.reshape(-1, 3)
        parts += [flat.mean(0), flat.std(0)]
    cell = TEXTURE["orientation_cell"]
    parts.append(
        hog(grey, orientations=TEXTURE["orientations"], pixels_per_cell=(cell, cell), cells_per_block=(1, 1))
        .reshape(-1, TEXTURE["orientations"])
        .mean(0)
    )
    return np.concatenate([np.ravel(np.asarray(p, dtype=np.float64)) for p in parts])


def texture_features(images: np.ndarray) -> np.ndarray:
    """(n, 136) texture descriptors of (n, H, W) grey or (n, H, W, 3) RGB images in [0, 1]; a flat image's
    undefined moments (skew, kurtosis, correlation) are 0."""
    return np.nan_to_num(np.stack([_texture_vector(img) for img in images])).astype(np.float32)


def raw_pixels(images: np.ndarray, size: int | None = None) -> np.ndarray:
    """Pixels in [0, 1], optionally downsampled to ``size`` (a documented CPU reduction for the CNNs)."""
    from skimage.transform import resize

    if size is None or size == images.shape[1]:
        return images.astype(np.float32)
    shape = (size, size) + images.shape[3:]
    return np.stack([resize(img, shape, anti_aliasing=True) for img in images]).astype(np.float32)


def image_inputs(images: np.ndarray, kind: str, raw_size: int | None = None) -> np.ndarray:
    if kind == "hog":
        return hog_features(images)
    if kind == "raw":
        return raw_pixels(images, raw_size)
    if kind == "texture":
        return texture_features(images)
    if kind == "embed":
        from .backbone import embed_features  # PyTorch: only this input needs it

        return embed_features(images)
    raise DeepterraError(f"unknown input {kind!r}; expected one of {', '.join(INPUTS)}")


def input_params(kind: str, raw_size: int | None, size: int) -> dict:
    if kind == "hog":
        return {k: list(v) if isinstance(v, tuple) else v for k, v in HOG.items()}
    if kind == "texture":
        return dict(TEXTURE)
    if kind == "embed":
        from .backbone import EMBED

        return dict(EMBED)
    return {"size": raw_size or size}
