"""The cleaned crack mask and its one-pixel skeleton: steps 1-3 of
:func:`crackfill.centerline.extract` up to the tracing.

:func:`clean` validates the mask (2-D, bool or 0/1) and smooths it: an opening and a
closing with a 3x3 cross smooth the outline (parts narrower than the opening, such as thin
crack tips, are kept), then holes of at most ``fill_holes_px`` pixels are filled.
:func:`skeleton` skeletonizes the cleaned mask (:func:`skimage.morphology.skeletonize`) and
thins the result to an 8-connected curve with no redundant pixels (``_thin_minimal``), the
curve that :mod:`crackfill.tracing` turns into a graph. ``_window`` is the part of the image
the graph is built on: the crack pixels' bounding box with a margin.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage
from skimage.morphology import skeletonize

from crackfill.errors import CrackfillError

__all__ = ["clean", "skeleton"]

_EIGHT = np.ones((3, 3), dtype=bool)
_CROSS = ndimage.generate_binary_structure(2, 1)
# ring of the 8 neighbours, clockwise from north: (d_row, d_col)
_RING = ((-1, 0), (-1, 1), (0, 1), (1, 1), (1, 0), (1, -1), (0, -1), (-1, -1))
_THIN_KEEP_PX = 6  # pixels cut by the opening that are kept: groups of at least this many


# ---- input checks ---------------------------------------------------------------------------

def _check_mask(mask) -> np.ndarray:
    arr = np.asarray(mask)
    if arr.ndim != 2:
        raise CrackfillError(f"centerline: mask must be a 2-D (H, W) image, got shape "
                             f"{arr.shape}; pass one crack mask per call")
    if arr.dtype == bool:
        return arr
    if not (np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)):
        raise CrackfillError(f"centerline: mask has dtype {arr.dtype}; pass a bool or 0/1 array")
    if arr.size and not np.all((arr == 0) | (arr == 1)):
        lo, hi = np.nanmin(arr), np.nanmax(arr)
        raise CrackfillError(f"centerline: mask has values other than 0 and 1 (range {lo:g} to "
                             f"{hi:g}); threshold it first, e.g. mask > 127 for a 0/255 image")
    return arr.astype(bool)


def _check_number(name: str, value, *, allow_none: bool = False) -> float | None:
    if value is None and allow_none:
        return None
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise CrackfillError(f"centerline: {name} = {value!r} is not a number; "
                             "give a length in pixels >= 0") from None
    if not np.isfinite(v) or v < 0:
        raise CrackfillError(f"centerline: {name} = {value!r}; give a finite length in "
                             "pixels >= 0")
    return v


# ---- cleaning -------------------------------------------------------------------------------

def _fill_holes(mask: np.ndarray, max_area: int) -> np.ndarray:
    """Fill background regions (4-connected) of at most ``max_area`` px not touching the
    border (like ``skimage.morphology.remove_small_holes(max_size=...)``)."""
    if max_area <= 0 or mask.all() or not mask.any():
        return mask
    labels, n = ndimage.label(~mask, structure=_CROSS)
    if n == 0:
        return mask
    sizes = np.bincount(labels.ravel(), minlength=n + 1)
    border = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    small = sizes <= max_area
    small[0] = False
    small[border] = False
    return mask | small[labels]


def clean(mask, *, fill_holes_px: int = 64) -> np.ndarray:
    """The mask the skeleton is taken from: smoothed outline, pinholes filled.

    An opening with a 3x3 cross removes protrusions of a few pixels (they would make spurs)
    but parts narrower than 3 px that it would cut are kept whole (groups of at least six
    pixels), so thin crack tips stay connected; a closing with the same cross fills
    one-pixel notches; then holes of at most ``fill_holes_px`` pixels are filled.

    Parameters
    ----------
    mask : (H, W) bool or 0/1 array
    fill_holes_px : int
        Largest hole area (px) that is filled; 0 fills none.

    Returns
    -------
    (H, W) bool
    """
    m = _check_mask(mask)
    holes = _check_number("fill_holes_px", fill_holes_px)
    if not m.any():
        return m.copy()
    opened = ndimage.binary_opening(m, structure=_CROSS)
    lost = m & ~opened
    if lost.any():
        labels, n = ndimage.label(lost, structure=_EIGHT)
        keep = np.bincount(labels.ravel(), minlength=n + 1) >= _THIN_KEEP_PX
        keep[0] = False
        opened |= keep[labels]
    closed = opened | ndimage.binary_closing(opened, structure=_CROSS)
    return _fill_holes(closed, int(round(holes)))


_WINDOW_MARGIN_PX = 4


def _window(m: np.ndarray) -> tuple[slice, slice] | None:
    """The part of the image the graph is built on: the crack pixels' bounding box,
    ``_WINDOW_MARGIN_PX`` more on each side, clipped to the image (None: no crack pixel).

    Cleaning, the distance transform and the skeleton are the same on it as on the whole
    image: cleaning reaches at most one pixel past the mask (a closing with a 3x3 cross), so
    the window's edge is background wherever it is not the image's own edge, and there a
    background region touching the window's edge joins the background beyond it, which
    reaches the image's edge (a hole touching the border is not filled either way); the
    distance to the nearest background pixel is never beyond that background edge; and the
    skeleton and the thinning are local, done in raster order, which a window keeps.
    ``tests/test_centerline.py`` compares both on random masks.
    """
    rows = np.flatnonzero(m.any(axis=1))
    if not len(rows):
        return None
    cols = np.flatnonzero(m.any(axis=0))
    H, W = m.shape
    k = _WINDOW_MARGIN_PX
    return (slice(max(int(rows[0]) - k, 0), min(int(rows[-1]) + k + 1, H)),
            slice(max(int(cols[0]) - k, 0), min(int(cols[-1]) + k + 1, W)))


# ---- skeleton ---------------------------------------------------------------------------------

def _ring_lut() -> np.ndarray:
    """For each 8-neighbourhood code: may the centre pixel go without changing topology?

    True when the centre is a simple point (one 8-component of foreground and one
    4-component of background, touching it, in its ring) and has three or more foreground
    neighbours, or two that are its 4-neighbours (the corner of an L). A pixel with two
    neighbours that touch each other otherwise ends a line and stays, so that removing one
    pixel never makes the next removable: ends are not eaten away.
    """
    lut = np.zeros(256, dtype=bool)
    for code in range(256):
        fg = [(code >> k) & 1 for k in range(8)]
        if sum(fg) < 2:
            continue

        def components(members, adjacent):
            parent = {k: k for k in members}

            def find(k):
                while parent[k] != k:
                    k = parent[k]
                return k

            for a in members:
                for b in members:
                    if a < b and adjacent(_RING[a], _RING[b]):
                        parent[find(a)] = find(b)
            return {k: find(k) for k in members}

        fg_k = [k for k in range(8) if fg[k]]
        bg_k = [k for k in range(8) if not fg[k]]
        fg_c = components(fg_k, lambda a, b: max(abs(a[0] - b[0]), abs(a[1] - b[1])) == 1)
        bg_c = components(bg_k, lambda a, b: abs(a[0] - b[0]) + abs(a[1] - b[1]) == 1)
        n_fg = len(set(fg_c.values()))
        n_bg = len({bg_c[k] for k in bg_k if k % 2 == 0})  # background 4-adjacent to centre
        corner = len(fg_k) == 2 and all(k % 2 == 0 for k in fg_k)   # the corner of an L
        lut[code] = n_fg == 1 and n_bg == 1 and (len(fg_k) >= 3 or corner)
    return lut


_REMOVABLE = _ring_lut()
_CODE_WEIGHTS = np.zeros((3, 3), dtype=np.int32)
for _k, (_dr, _dc) in enumerate(_RING):
    _CODE_WEIGHTS[1 + _dr, 1 + _dc] = 1 << _k


def _thin_minimal(sk: np.ndarray) -> np.ndarray:
    """Remove redundant pixels (staircase corners, 2x2 blocks) from a skeleton, one at a time,
    keeping its topology and its tips."""
    pad = np.pad(sk, 1)
    W = pad.shape[1]
    flat = pad.ravel()
    offsets = [dr * W + dc for dr, dc in _RING]
    while True:
        codes = ndimage.correlate(pad.astype(np.int32), _CODE_WEIGHTS, mode="constant")
        cand = np.flatnonzero(pad.ravel() & _REMOVABLE[codes.ravel()])
        removed = False
        for p in cand:
            code = 0
            for k, o in enumerate(offsets):
                if flat[p + o]:
                    code |= 1 << k
            if _REMOVABLE[code]:
                flat[p] = False
                removed = True
        if not removed:
            break
    return pad[1:-1, 1:-1]


def skeleton(mask, *, fill_holes_px: int = 64) -> np.ndarray:
    """One-pixel, 8-connected skeleton of the cleaned mask (the curve
    :func:`crackfill.centerline.extract` traces).

    Parameters
    ----------
    mask : (H, W) bool or 0/1 array
    fill_holes_px : int
        Largest hole area (px) filled before skeletonizing.

    Returns
    -------
    (H, W) bool
        No 2x2 block of pixels and no redundant corner (a pixel with three or more
        neighbours, or at the corner of an L, that could go without changing the topology).
    """
    cleaned = clean(mask, fill_holes_px=fill_holes_px)
    return _skeleton_of(cleaned)


def _skeleton_of(cleaned: np.ndarray) -> np.ndarray:
    if not cleaned.any():
        return cleaned.copy()
    return _thin_minimal(skeletonize(cleaned))
