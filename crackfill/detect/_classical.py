"""The classical backend: dark, thin, elongated structures by relative black-hat contrast.

The method, in the working image (the input scaled down so that its longest side is at most
:data:`WORK_SIZE` px; never scaled up):

1. Grey level (ITU-R 601 luma), lightly smoothed (:data:`BLUR_SIGMA`).
2. Illumination flattening and black-hat in one step: a grey closing with a disk of radius
   :data:`SE_RADIUS` estimates the local surface brightness (it fills every dark band narrower
   than the disk), and the relative darkness ``(closing - grey) / closing`` is the contrast of
   a crack against the surface around it, whatever the lighting.
3. The contrast is normalised by the image's own background statistics (median and MAD, with a
   floor :data:`NOISE_FLOOR`) into a z-score ``z``, mapped to ``prob = z / (z + Z_HIGH)`` in
   [0, 1): 0.5 is the default high hysteresis threshold (``z = Z_HIGH``).
4. Hysteresis (high ``threshold``, low ``threshold * LOW_RATIO``), then the holes a bright
   groove floor leaves inside a detected band (at most :data:`HOLE_RADIUS` px thick) are filled,
   and components that are not elongated (area / width^2 < :data:`MIN_ELONGATION`) or short
   (area / width < :data:`MIN_LENGTH`) are dropped; width is twice the largest inscribed radius.

``prob`` and ``mask`` are scaled back to the input size (bilinear).
"""

from __future__ import annotations

import cv2
import numpy as np
from skimage.filters import apply_hysteresis_threshold

WORK_SIZE = 1024
"""Longest side (px) of the working image; larger inputs are scaled down (INTER_AREA)."""
BLUR_SIGMA = 1.0
"""Gaussian smoothing of the grey image (working px)."""
SE_RADIUS = 18
"""Radius (working px) of the closing disk: dark bands up to ~2 * SE_RADIUS px wide are found
(the 15-45 px grooves of a 1920x1080 view from 0.45 m are 8-24 px at the working size)."""
Z_HIGH = 4.0
"""High hysteresis threshold as a z-score of the relative contrast (prob 0.5)."""
Z_LOW = 2.5
"""Low hysteresis threshold as a z-score of the relative contrast."""
LOW_RATIO = (Z_LOW / (Z_LOW + Z_HIGH)) / (Z_HIGH / (Z_HIGH + Z_HIGH))
"""Low threshold / high threshold in prob units (0.77; gives Z_LOW at the default 0.5)."""
NOISE_FLOOR = 0.03
"""Smallest background spread of the relative contrast used in the z-score: on a clean
surface a crack must be at least ``Z_HIGH * NOISE_FLOOR`` = 12 % darker than its surround."""
HOLE_RADIUS = 12.0
"""Holes inside the mask at most this thick (largest inscribed radius, working px) are filled:
a lit groove floor, not an island of surface enclosed by a crack."""
MIN_ELONGATION = 3.0
"""Smallest area / width^2 (about length / width) of a kept component."""
MIN_LENGTH = 10.0
"""Smallest area / width (about the length, working px) of a kept component."""
DEFAULT_THRESHOLD = 0.5


def relative_contrast(grey: np.ndarray) -> np.ndarray:
    """Relative black-hat: how much darker each pixel is than the closing (0 = not darker).

    Parameters
    ----------
    grey : (H, W) float32
        Grey levels (any positive scale).

    Returns
    -------
    (H, W) float32 in [0, 1]
    """
    if BLUR_SIGMA > 0:
        grey = cv2.GaussianBlur(grey, (0, 0), BLUR_SIGMA)
    disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * SE_RADIUS + 1, 2 * SE_RADIUS + 1))
    surface = cv2.morphologyEx(grey, cv2.MORPH_CLOSE, disk, borderType=cv2.BORDER_REPLICATE)
    return np.clip((surface - grey) / np.maximum(surface, 1.0), 0.0, 1.0).astype(np.float32)


def score(contrast: np.ndarray) -> np.ndarray:
    """Map relative contrast to a [0, 1) score by the image's background statistics."""
    med = float(np.median(contrast))
    spread = 1.4826 * float(np.median(np.abs(contrast - med)))
    z = np.maximum(contrast - med, 0.0) / max(spread, NOISE_FLOOR)
    return (z / (z + Z_HIGH)).astype(np.float32)


def _distance_inside(mask: np.ndarray) -> np.ndarray:
    """Euclidean distance (px) of each True pixel to the nearest False one (0 outside)."""
    return cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)


def _max_per_label(values: np.ndarray, labels: np.ndarray, n: int) -> np.ndarray:
    """Largest value per label 1..n (index 0 unused)."""
    inside = labels > 0
    out = np.zeros(n + 1, np.float64)
    np.maximum.at(out, labels[inside], values[inside])
    return out


def _fill_thin_holes(mask: np.ndarray) -> np.ndarray:
    n, holes = cv2.connectedComponents((~mask).astype(np.uint8), connectivity=4,
                                       ltype=cv2.CV_32S)
    if n <= 1:
        return mask
    # a "hole" touching the image border is the outside, never filled
    border = np.unique(np.concatenate([holes[0], holes[-1], holes[:, 0], holes[:, -1]]))
    candidate = np.ones(n, bool)
    candidate[border] = False
    candidate[0] = False
    if not candidate.any():
        return mask
    holes = np.where(candidate[holes], holes, 0)
    radius = _max_per_label(_distance_inside(holes > 0), holes, n - 1)
    fill = radius <= HOLE_RADIUS
    fill[0] = False
    return mask | fill[holes]


def _keep_elongated(mask: np.ndarray) -> np.ndarray:
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8,
                                                           ltype=cv2.CV_32S)
    if n <= 1:
        return mask
    area = stats[:, cv2.CC_STAT_AREA].astype(np.float64)
    width = 2.0 * _max_per_label(_distance_inside(mask), labels, n - 1)
    keep = (area >= MIN_ELONGATION * width**2) & (area >= MIN_LENGTH * width)
    keep[0] = False
    return keep[labels]


def segment(rgb: np.ndarray, threshold: float | None) -> tuple[np.ndarray, np.ndarray, float]:
    """Segment dark cracks; returns ``(prob, mask, threshold)`` at the size of ``rgb``.

    ``rgb`` is a validated (H, W, 3) uint8 RGB image; ``threshold`` the high hysteresis
    threshold in prob units (None: :data:`DEFAULT_THRESHOLD`).
    """
    high = DEFAULT_THRESHOLD if threshold is None else float(threshold)
    h, w = rgb.shape[:2]
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
    scale = min(1.0, WORK_SIZE / max(h, w))
    if scale < 1.0:
        size = (max(1, round(w * scale)), max(1, round(h * scale)))
        grey = cv2.resize(grey, size, interpolation=cv2.INTER_AREA)
    prob = score(relative_contrast(grey))
    mask = apply_hysteresis_threshold(prob, high * LOW_RATIO, high)
    mask = _keep_elongated(_fill_thin_holes(mask))
    if scale < 1.0:
        prob = cv2.resize(prob, (w, h), interpolation=cv2.INTER_LINEAR)
        mask = cv2.resize(mask.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR) >= 0.5
    return np.clip(prob, 0.0, 1.0).astype(np.float32), mask, high
