"""Wide cracks: the floor between the walls the segmenter sees, found in the depth image.

A segmenter trained on cracks marks what looks like one: dark, thin, with edges. The floor of
a spalled strip or a wide flat groove (15-25 mm) is lit like the surface around it, so only
its walls are marked (the wall that faces the light often not even that): two thin "cracks"
side by side, an outline, or one wall. The strokes then follow the walls and lay the paste
half beside the groove. The depth image tells floor from surface: the floor lies below the
surface around it, the space between two cracks or inside a corner does not.

:func:`fill_recesses` works on the mask's bounding window (padded by ``max_width_mm``):

1. the depth is averaged over a square of ``smooth_mm`` (normalised over valid pixels: the
   D435's per-pixel noise, 1-3 mm at 0.45 m, is as large as a shallow floor's depth), wider
   (up to three times) where the noise measured on the surface (step 2) needs it for the
   mean to be steady to a quarter of ``min_depth_mm``;
2. the surface is a quadratic in the pixel coordinates fitted to that depth away from the
   mask (grown by that square): on the largest set of points one plane holds within
   ``min_depth_mm`` (seeded RANSAC: the block's top face, not the table beside it nor the
   floors), refitted three times on the points within ``min_depth_mm`` of it;
3. a pixel is below the surface when it lies between ``min_depth_mm`` and ``max_depth_mm``
   below it (the table beside a block, 40 mm down, is not a floor);
4. a region of such pixels outside the mask is floor when it touches the mask, is at least
   ``min_width_mm`` across once cut where it lies less than half its median depth below
   the surface (the averaged wall's true place is where half the step is reached; what the
   averaging spread along a narrow crack's outline is a sliver, not a floor), lies below
   the ring of surface just around it (4 mm outside the mask and the other floors, by at
   least half its depth: the fit is not trusted far from the crack) and lies below by its
   own pixels' depth too (a narrow ridge between two deep grooves is low only on
   average); it is reported with its size and median depth;
5. holes of the mask so grown (any size) whose median depth below the surface is at least
   half ``min_depth_mm`` are floor too; an island of intact surface inside a closed crack
   is not.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from crackfill.errors import CrackfillError

__all__ = ["Recess", "fill_recesses", "MAX_WIDTH_MM", "MIN_DEPTH_MM", "MAX_DEPTH_MM",
           "MIN_WIDTH_MM", "SMOOTH_MM"]

#: How far beyond the marked pixels a floor is looked for (mm on the surface).
MAX_WIDTH_MM = 40.0
#: Least depth below the surface of a floor (mm).
MIN_DEPTH_MM = 1.0
#: Most depth below the surface of a floor (mm): deeper is something else (the table).
MAX_DEPTH_MM = 20.0
#: Narrowest region added (mm across): narrower ones are slivers along a crack's outline.
MIN_WIDTH_MM = 6.0
#: Side of the square the depth is averaged over (mm).
SMOOTH_MM = 4.0
_FIT_STEP = 4             # the surface is fitted on every 4th pixel of every 4th row
_RANSAC_TRIALS = 200
_RANSAC_SAMPLE = 2000     # points a trial is scored on
_RANSAC_SEED = 0
_RING_MM = 4.0            # width of the ring of surface a floor is checked against


@dataclass(frozen=True)
class Recess:
    """One region :func:`fill_recesses` added: its pixel count and median depth below the
    surface (mm)."""

    pixels: int
    depth_mm: float


def _window(mask: np.ndarray, pad: int) -> tuple[slice, slice]:
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    return (slice(max(rows[0] - pad, 0), min(rows[-1] + pad + 1, mask.shape[0])),
            slice(max(cols[0] - pad, 0), min(cols[-1] + pad + 1, mask.shape[1])))


def _averaged(depth: np.ndarray, valid: np.ndarray, size: int) -> np.ndarray:
    """Mean of the valid depth over a ``size`` px square around each pixel (NaN where fewer
    than half are valid)."""
    total = ndimage.uniform_filter(np.where(valid, depth, 0.0), size, mode="nearest")
    share = ndimage.uniform_filter(valid.astype(float), size, mode="nearest")
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(share > 0.5, total / share, np.nan)


def _surface(z: np.ndarray, use: np.ndarray, tolerance: float) -> np.ndarray | None:
    """The surface around the cracks: a quadratic in (row, col) through the largest set of
    points of ``z`` (where ``use``) that one plane holds within ``tolerance`` (seeded
    RANSAC), refitted on its points; None if too few. The block's top face is the largest
    plane near a crack; where the table is, the floors compare with the table and none is
    found (nothing is added rather than the wrong thing)."""
    rows, cols = np.nonzero(use)
    keep = (rows % _FIT_STEP == 0) & (cols % _FIT_STEP == 0)
    rows, cols = rows[keep], cols[keep]
    if rows.size < 12:
        return None
    scale = float(max(z.shape))
    r, c = rows / scale, cols / scale

    def terms(r, c):
        return np.column_stack([np.ones_like(r), r, c, r * r, r * c, c * c])

    A, b = terms(r, c), z[rows, cols]
    rng = np.random.default_rng(_RANSAC_SEED)
    # the trials are scored on a sample of the points (the largest plane wins on it too)
    sample = (rng.choice(b.size, _RANSAC_SAMPLE, replace=False) if b.size > _RANSAC_SAMPLE
              else np.arange(b.size))
    As, bs = A[sample, :3], b[sample]
    best, plane = -1, None
    for _ in range(_RANSAC_TRIALS):
        pick = rng.choice(bs.size, 3, replace=False)
        try:
            coef = np.linalg.solve(As[pick], bs[pick])
        except np.linalg.LinAlgError:
            continue
        fits = int((np.abs(As @ coef - bs) <= tolerance).sum())
        if fits > best:
            best, plane = fits, coef
    inlier = None if plane is None else np.abs(A[:, :3] @ plane - b) <= tolerance
    for _ in range(3):
        if inlier is None or inlier.sum() < 12:
            return None
        coef = np.linalg.lstsq(A[inlier], b[inlier], rcond=None)[0]
        inlier = np.abs(A @ coef - b) <= tolerance
    gr = (np.arange(z.shape[0]) / scale)[:, None]
    gc = (np.arange(z.shape[1]) / scale)[None, :]
    return (coef[0] + coef[1] * gr + coef[2] * gc + coef[3] * gr * gr + coef[4] * gr * gc
            + coef[5] * gc * gc)


def _opened(region: np.ndarray, radius: float) -> np.ndarray:
    """Morphological opening of ``region`` with a disc of ``radius`` px: what a disc that
    fits inside it covers."""
    core = ndimage.distance_transform_edt(np.pad(region, 1))[1:-1, 1:-1] > radius
    return region & (ndimage.distance_transform_edt(~core) <= radius)


def _lies_below(below: np.ndarray, region: np.ndarray, others: np.ndarray, ring: float,
                depth: float) -> bool:
    """Whether the surface just around ``region`` (a ring of ``ring`` px, leaving out
    ``others``: the mask and every floor) lies at least half ``depth`` above it: a check
    that does not trust the fitted surface far from the crack."""
    around = (ndimage.distance_transform_edt(~region) <= ring) & ~region & ~others
    values = below[around]
    values = values[np.isfinite(values)]
    return values.size > 0 and depth - float(np.median(values)) >= 0.5 * depth


def fill_recesses(mask, depth, *, px_per_mm: float, max_width_mm: float = MAX_WIDTH_MM,
                  min_depth_mm: float = MIN_DEPTH_MM, max_depth_mm: float = MAX_DEPTH_MM,
                  min_width_mm: float = MIN_WIDTH_MM, smooth_mm: float = SMOOTH_MM):
    """The crack mask with the floors beside its marked pixels added.

    Parameters
    ----------
    mask : (H, W) bool
        The segmenter's crack mask.
    depth : (H, W) float
        Depth along the optical axis, m, aligned to the mask; 0 or NaN where not measured.
        The camera looks at the surface from above (deeper is farther).
    px_per_mm : float
        The image's scale on the surface.
    max_width_mm, min_depth_mm, max_depth_mm, min_width_mm, smooth_mm : float
        See the module docstring.

    Returns
    -------
    mask : (H, W) bool
        A new array (the input when nothing was added).
    added : list of Recess
        The floors added, largest first (the holes filled in them are not listed).

    Examples
    --------
    The walls of a floor 2 mm below the surface marked on one side only (1 px per mm):

    >>> depth = np.full((80, 100), 0.45)
    >>> depth[30:50, 10:90] += 0.002
    >>> mask = np.zeros((80, 100), dtype=bool)
    >>> mask[29:31, 9:91] = True
    >>> filled, added = fill_recesses(mask, depth, px_per_mm=1.0)
    >>> bool(filled[32:48, 12:88].all()), bool(filled[55:].any()), round(added[0].depth_mm, 1)
    (True, False, 2.0)
    """
    m = np.asarray(mask, dtype=bool)
    d = np.asarray(depth, dtype=float)
    if m.ndim != 2 or d.shape != m.shape:
        raise CrackfillError(f"fill_recesses: mask {m.shape} and depth {d.shape} must be the "
                             "same 2-D size")
    if not px_per_mm > 0:
        raise CrackfillError(f"fill_recesses: px_per_mm = {px_per_mm}; give the image's scale "
                             "on the surface (> 0)")
    if not m.any():
        return m, []
    win = _window(m, int(np.ceil(max_width_mm * px_per_mm)))
    mw, dw = m[win], d[win]
    valid = np.isfinite(dw) & (dw > 0)
    size = max(int(round(smooth_mm * px_per_mm)) | 1, 3)
    z = _averaged(dw, valid, size)
    near = ndimage.maximum_filter(mw, size)
    surface = _surface(z, ~near & np.isfinite(z), min_depth_mm * 1e-3)
    if surface is None:
        return m, []
    # the sensor's noise on this surface sets how far to average: the mean over the square
    # must be steady to a quarter of min_depth_mm
    off = (dw - surface)[valid & ~near] * 1e3
    if off.size:
        noise = 1.4826 * float(np.median(np.abs(off - np.median(off))))
        wide = int(np.ceil(4.0 * noise / min_depth_mm)) | 1
        if wide > size:
            size = min(wide, 3 * size)
            z = _averaged(dw, valid, size)
    below = (z - surface) * 1e3                        # mm below the surface, NaN: no depth
    raw = (dw - surface) * 1e3                         # the same, each pixel's own
    with np.errstate(invalid="ignore"):
        floor = (below >= min_depth_mm) & (below <= max_depth_mm) & ~mw
    # each region touching the mask, where it lies at least half its median depth below the
    # surface (the averaging spreads a wall over the square: its true place is where half
    # the floor's depth is reached), without what is narrower than min_width_mm (the
    # averaging also spreads a narrow crack's walls: a sliver along its outline)
    labels, n = ndimage.label(floor, structure=np.ones((3, 3), dtype=bool))
    touching = np.zeros(n + 1, dtype=bool)
    touching[labels[ndimage.binary_dilation(mw) & floor]] = True
    touching[0] = False
    kept = np.flatnonzero(touching)
    depths = np.zeros(n + 1)
    if kept.size:
        mine = touching[labels]
        depths[kept] = ndimage.median(below[mine], labels[mine], kept)
    half = 0.5 * min_width_mm * px_per_mm
    region = _opened(touching[labels] & (below >= 0.5 * depths[labels]), half)
    labels, n = ndimage.label(region, structure=np.ones((3, 3), dtype=bool))
    near_mask = ndimage.distance_transform_edt(~mw) <= half + 2.0
    keep = np.zeros(n + 1, dtype=bool)
    keep[labels[near_mask & region]] = True
    keep[0] = False
    ring = max(_RING_MM * px_per_mm, 2.0)
    reach = int(np.ceil(ring)) + 1
    others = mw | floor
    added = []
    for k, box in enumerate(ndimage.find_objects(labels), start=1):
        if not keep[k]:
            continue
        box = tuple(slice(max(s.start - reach, 0), s.stop + reach) for s in box)
        mine = labels[box] == k
        depth = float(np.median(below[box][mine]))
        # a narrow ridge between two deep grooves is low only on average: its own pixels
        # lie at the surface
        own = raw[box][mine & valid[box]]
        if (own.size and float(np.median(own)) >= 0.5 * depth
                and _lies_below(below[box], mine, others[box], ring, depth)):
            added.append(Recess(pixels=int(mine.sum()), depth_mm=depth))
        else:
            keep[k] = False
    added_region = region & keep[labels]
    holes = _recessed_holes(mw | added_region, below, 0.5 * min_depth_mm)
    if not added and not holes.any():
        return m, []
    out = m.copy()
    out[win] |= added_region | holes
    return out, sorted(added, key=lambda r: -r.pixels)


def _recessed_holes(m: np.ndarray, below: np.ndarray, min_depth_mm: float) -> np.ndarray:
    """The holes of ``m`` (background not connected to the window's border) whose median
    depth below the surface is at least ``min_depth_mm``, of any size: a floor marked with
    gaps (by the segmenter, or where the depth noise dipped under the threshold). An island
    of intact surface inside a closed crack is at the surface level and stays a hole."""
    labels, n = ndimage.label(~m)
    inner = np.ones(n + 1, dtype=bool)
    inner[0] = False
    inner[np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]])] = False
    index = np.flatnonzero(inner)
    keep = np.zeros(n + 1, dtype=bool)
    if index.size:
        mine = inner[labels]                   # the medians over the holes' pixels only
        depths = np.atleast_1d(ndimage.median(np.nan_to_num(below[mine], nan=0.0),
                                              labels[mine], index))
        keep[index[depths >= min_depth_mm]] = True
    return keep[labels]
