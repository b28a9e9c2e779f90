"""Simulated RGB-D camera (Intel RealSense D435-like): colour with depth aligned to it.

:func:`render` ray-casts a specimen :class:`~crackfill.sim.specimen.Heightfield` from the TRUE
camera pose and returns what the camera would deliver (a colour image and a depth image along
the optical axis) plus the exact ground-truth crack mask.

Model
-----
* Pinhole colour camera with the OpenCV optical frame (z forward, x right, y down). A point
  ``(X, Y, Z)`` in the camera frame projects to ``u = fx X / Z + cx``, ``v = fy Y / Z + cy``;
  pixel ``(row v, col u)`` has its centre at integer ``(u, v)``, and its ray goes through it.
* The surface is the heightfield (bilinear between cells); off the grid it is the table at
  ``heightfield.table_z``. The block's vertical sides are one-cell steps of the raster.
* Depth is the camera z of the first hit. The stereo pair's second (right) imager sits at
  ``camera.depth_baseline`` along +x of the camera frame: a pixel whose hit point that imager
  cannot see (the segment to it passes below the surface) has no depth (0), which makes the
  holes a D435 shows beside groove walls and the block's sides.
* Appearance: Lambertian shading from a light next to the camera plus ambient light, normals
  from the heightfield gradient, ambient occlusion from the difference between blurred
  heightfields and the heightfield (darkens deep, narrow grooves), a procedural albedo texture
  (multi-scale noise and print lines along x) for the grey printed block, a muted blue-grey
  for filler (cells with ``fill > 0``) and a darker table.

How it is fast
--------------
Every ray is intersected with the plane of the top face (z = 0) and with the table plane.
Per heightfield (cached by ``id``; heightfields are immutable; a pristine one also by its
content, :mod:`crackfill.sim.cache`, for the next simulator of the station, and on disk for
the next run), distance rasters say how far each cell is from anything that is not flat top
face, or not flat table. A ray whose plane hit lies farther from such cells than the ray (or
the segment from the hit to the second imager) travels horizontally across the band of
heights of the heightfield is finished in closed form
(with a first-order correction for the surface roughness); so is a table ray that passes
nowhere over the bounding box of the block. Only the rest (near grooves, filler and the
block's edges, a few per cent of a top-down frame) is marched: jumps over tiles whose dilated
maximum height lies below the ray, sphere-tracing steps over flat table, steps of a cell over
cells whose neighbourhood lies below the ray, quarter-cell steps near the surface, then
bisection. The second imager's visibility is marched the same way, for those rays only.
"""

from __future__ import annotations

import weakref
from collections import OrderedDict
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.special import ndtri

from crackfill.errors import CrackfillError
from crackfill.geometry import check_transform
from crackfill.sim.cache import ByContent, disk_cached, surface_key

__all__ = ["render"]

_PAD = 2                 # cells of table added around the grid (makes off-grid lookups clip)
_TILE = 16               # cells per tile of the coarse max-height raster
_FINE_XY = 0.25          # cells: horizontal step of the fine march (hits)
_FINE_XY_OCCLUSION = 1.0 # cells: the same for the segment to the second imager
_FINE_DZ = 2e-3          # m: largest vertical step of the fine march
_BISECT = 12             # bisection iterations after a bracket is found
_OCCLUSION_TOL = 3e-5    # m: how far below the surface the segment to the 2nd imager must go
_FLAT_Z = 5e-4           # m: |z| above this on the top face is not "flat"
_FLAT_SLOPE = 0.2        # gradient above this is not "flat"
_MARGIN = 2.0            # cells subtracted from the distance rasters (stencils, rounding)

# materials
_BLOCK, _FILL, _TABLE, _VOID = 0, 1, 2, 3
_FILL_RGB = np.array([0.36, 0.44, 0.58])     # muted blue-grey, Play-Doh-like
_TABLE_RGB = np.array([0.16, 0.15, 0.14])    # dark bench top
_BLOCK_TINT = np.array([0.98, 1.0, 1.03])    # grey PLA, a hair cool

# lighting
_AMBIENT = 0.32
_DIRECT = 0.85
_LIGHT_OFFSET = np.array([0.04, -0.03, 0.0])  # m, light position in the camera frame
_EXPOSURE = 1.05
_GAMMA = 1.0 / 2.2
_LUT_SIZE = 4096
_LUT_MAX = 2.0


# --------------------------------------------------------------------------------------------
# Per-heightfield helper rasters


@dataclass(frozen=True, eq=False)
class _Rasters:
    """Rasters of a heightfield padded by ``_PAD`` table cells on each side (C order)."""

    x0: float               # x of column 0 of the padded grid, m
    y0: float
    cell: float
    rows: int
    cols: int
    table_z: float
    z_max: float            # highest surface point, m
    z_min_flat: float       # lowest point of the flat top face, m
    z: np.ndarray           # (rows*cols,) float32 heights
    gx: np.ndarray          # (rows*cols,) float32 dz/dx
    gy: np.ndarray          # (rows*cols,) float32 dz/dy
    crack: np.ndarray       # (rows*cols,) int16
    material: np.ndarray    # (rows*cols,) uint8
    ao: np.ndarray          # (rows, cols) float32 ambient occlusion, 0..1
    dist_top: np.ndarray    # (rows*cols,) float32: cells to the nearest non-flat-top cell
    dist_table: np.ndarray  # (rows*cols,) float32: cells to the nearest non-flat-table cell
    tile_max: np.ndarray    # (tile rows, tile cols) float32, max height over 3x3 tiles
    cell_max: np.ndarray    # (rows*cols,) float32: max of z over rows r-1..r+2, cols c-1..c+2
    box: tuple[float, float, float, float]  # x0, x1, y0, y1 (m) of all non-flat-table cells


_RASTERS: OrderedDict[int, tuple[weakref.ref, _Rasters]] = OrderedDict()
_TEXTURES: OrderedDict[tuple[int, int], tuple[weakref.ref, np.ndarray]] = OrderedDict()
_TABLE_TEXTURE: dict[int, np.ndarray] = {}
_CACHE_SIZE = 3
# the same, for a new heightfield equal to one seen before (a new simulator of a station),
# and on disk for the next run (crackfill.sim.cache: 0.5 s and 0.15 s on the default grid)
_RASTERS_BY_CONTENT = ByContent(2, disk="rasters")
_TEXTURES_BY_CONTENT = ByContent(2, disk="texture")


def _cached(cache: OrderedDict, key, heightfield, build):
    entry = cache.get(key)
    if entry is not None and entry[0]() is heightfield:
        cache.move_to_end(key)
        return entry[1]
    value = build()

    def forget(ref, key=key):  # drop the rasters as soon as the heightfield is gone
        if cache.get(key, (None,))[0] is ref:
            del cache[key]

    cache[key] = (weakref.ref(heightfield, forget), value)
    cache.move_to_end(key)
    while len(cache) > _CACHE_SIZE:
        cache.popitem(last=False)
    return value


def _rasters(hf) -> _Rasters:
    return _cached(_RASTERS, id(hf), hf,
                   lambda: _RASTERS_BY_CONTENT.get(surface_key(hf), lambda: _build_rasters(hf)))


def _build_rasters(hf) -> _Rasters:
    cell = float(hf.cell)
    table_z = float(hf.table_z)
    z = np.pad(np.asarray(hf.z, dtype=np.float32), _PAD, constant_values=table_z)
    crack = np.pad(np.asarray(hf.crack, dtype=np.int16), _PAD, constant_values=-1)
    rows, cols = z.shape
    if hf.fill is not None:
        filled = np.pad(np.asarray(hf.fill) > 0, _PAD, constant_values=False)
    else:
        filled = np.zeros_like(z, dtype=bool)
    table = (z <= table_z + 1e-7) & ~filled
    material = np.full(z.shape, _BLOCK, dtype=np.uint8)
    material[filled] = _FILL
    material[table] = _TABLE
    gy, gx = np.gradient(z, cell)
    gx = gx.astype(np.float32)
    gy = gy.astype(np.float32)
    slope = np.hypot(gx, gy)
    flat_top = (material == _BLOCK) & (crack < 0) & (np.abs(z) < _FLAT_Z) & (slope < _FLAT_SLOPE)
    flat_table = table & (gx == 0) & (gy == 0)
    dist_top = cv2.distanceTransform(flat_top.astype(np.uint8), cv2.DIST_L2,
                                     cv2.DIST_MASK_PRECISE)
    dist_table = cv2.distanceTransform(flat_table.astype(np.uint8), cv2.DIST_L2,
                                       cv2.DIST_MASK_PRECISE)
    # coarse max-height tiles, dilated by one tile so a jump of < 1 tile stays below them
    tr, tc = -(-rows // _TILE), -(-cols // _TILE)
    big = np.full((tr * _TILE, tc * _TILE), table_z, dtype=np.float32)
    big[:rows, :cols] = z
    tiles = big.reshape(tr, _TILE, tc, _TILE).max(axis=(1, 3))
    tile_max = cv2.dilate(tiles, np.ones((3, 3), np.uint8), borderType=cv2.BORDER_REPLICATE)
    z_min_flat = float(z[flat_top].min()) if flat_top.any() else 0.0
    # per cell: the highest bilinear height within one cell of any point of the cell
    m2 = np.maximum(np.maximum(z[:-1, :-1], z[1:, :-1]), np.maximum(z[:-1, 1:], z[1:, 1:]))
    m2 = np.pad(m2, ((0, 1), (0, 1)), mode="edge")
    cell_max = cv2.dilate(m2, np.ones((3, 3), np.uint8), borderType=cv2.BORDER_REPLICATE)
    rr = np.flatnonzero(~flat_table.all(axis=1))
    cc = np.flatnonzero(~flat_table.all(axis=0))
    if rr.size:
        lo_x = float(hf.x0) + (cc[0] - _PAD - _MARGIN) * cell
        hi_x = float(hf.x0) + (cc[-1] - _PAD + _MARGIN) * cell
        lo_y = float(hf.y0) + (rr[0] - _PAD - _MARGIN) * cell
        hi_y = float(hf.y0) + (rr[-1] - _PAD + _MARGIN) * cell
        box = (lo_x, hi_x, lo_y, hi_y)
    else:
        box = (np.inf, -np.inf, np.inf, -np.inf)
    return _Rasters(
        x0=float(hf.x0) - _PAD * cell, y0=float(hf.y0) - _PAD * cell, cell=cell,
        rows=rows, cols=cols, table_z=table_z, z_max=float(z.max()), z_min_flat=z_min_flat,
        z=z.ravel(), gx=gx.ravel(), gy=gy.ravel(), crack=crack.ravel(),
        material=material.ravel(), ao=_ambient_occlusion(z, cell, table),
        dist_top=dist_top.ravel(), dist_table=dist_table.ravel(), tile_max=tile_max,
        cell_max=cell_max.ravel(), box=box,
    )


def _blur(z: np.ndarray, sigma_cells: float) -> np.ndarray:
    """Gaussian blur with a large sigma via a downsampled copy (fast, smooth enough)."""
    rows, cols = z.shape
    f = max(1, int(sigma_cells / 3))
    small = cv2.resize(z, (max(cols // f, 1), max(rows // f, 1)), interpolation=cv2.INTER_AREA)
    small = cv2.GaussianBlur(small, (0, 0), sigma_cells / f, borderType=cv2.BORDER_REPLICATE)
    return cv2.resize(small, (cols, rows), interpolation=cv2.INTER_LINEAR)


def _ambient_occlusion(z: np.ndarray, cell: float, table: np.ndarray) -> np.ndarray:
    """0..1: how much of the sky a cell sees, from blurred-minus-height at three scales.

    In a V groove of wall slope ``k`` the blurred height exceeds the floor by about
    ``0.8 k sigma``, so deeper and narrower grooves get darker; next to the block the table
    gets a contact shadow.
    """
    loss = np.zeros(z.shape, dtype=np.float32)
    scales = (0.6e-3, 2e-3, 6e-3)
    for sigma in scales:
        excess = _blur(z, sigma / cell) - z
        loss += np.clip(excess / (1.5 * sigma), 0.0, 1.0)
    ao = 1.0 - 0.75 * loss / len(scales)
    ao[:_PAD] = ao[-_PAD:] = 1.0
    ao[:, :_PAD] = ao[:, -_PAD:] = 1.0
    return ao.astype(np.float32)


def _smooth_noise(rng: np.random.Generator, shape: tuple[int, int], scale_cells: float):
    """Zero-mean, unit-std noise of correlation length ~``scale_cells``, upsampled to shape."""
    rows, cols = shape
    step = max(scale_cells / 2.0, 1.0)
    sr, sc = int(np.ceil(rows / step)) + 4, int(np.ceil(cols / step)) + 4
    small = rng.standard_normal((sr, sc)).astype(np.float32)
    small = cv2.GaussianBlur(small, (0, 0), 1.0, borderType=cv2.BORDER_REFLECT)
    small /= small.std() + 1e-12
    if step > 1.0:
        small = cv2.resize(small, (int(sc * step), int(sr * step)),
                           interpolation=cv2.INTER_CUBIC)
    return small[:rows, :cols]


def _texture(hf, seed: int) -> np.ndarray:
    key = surface_key(hf)
    return _cached(_TEXTURES, (id(hf), seed), hf,
                   lambda: _TEXTURES_BY_CONTENT.get(None if key is None else (key, seed),
                                                    lambda: _build_texture(hf, seed)))


def _build_texture(hf, seed: int) -> np.ndarray:
    """Albedo modulation (around 1) times ambient occlusion, per padded cell (flat float32)."""
    r = _rasters(hf)
    rng = np.random.default_rng([seed, 0xC0FFEE])
    shape = (r.rows, r.cols)
    mm = 1e-3 / r.cell  # cells per mm
    block = (1.0 + 0.05 * _smooth_noise(rng, shape, 25 * mm)
             + 0.035 * _smooth_noise(rng, shape, 4 * mm)
             + 0.025 * _smooth_noise(rng, shape, 0.6 * mm))
    # print lines of the top layer along x (0.8 mm pitch, slightly wavy), fading on slopes
    y = np.arange(r.rows, dtype=np.float32) * r.cell
    wobble = 0.08e-3 * _smooth_noise(rng, (1, r.cols), 15 * mm)[0]
    phase = rng.uniform(0, 2 * np.pi)
    lines = np.sin((2 * np.pi / 0.8e-3) * (y[:, None] + wobble[None, :]) + phase)
    slope2 = (r.gx * r.gx + r.gy * r.gy).reshape(shape)
    block += 0.045 * lines / (1.0 + slope2 / 0.06)
    filler = 1.0 + 0.04 * _smooth_noise(rng, shape, 6 * mm) + 0.015 * _smooth_noise(rng, shape, mm)
    material = r.material.reshape(shape)
    tex = np.where(material == _FILL, filler, np.where(material == _TABLE, 1.0, block))
    return (tex * r.ao).astype(np.float32).ravel()


def _table_texture(seed: int) -> np.ndarray:
    """Periodic 1024 x 1024 texture of the table at 1 mm per texel, around 1 (flat float32);
    kept on disk too (0.3 s to build)."""
    if seed not in _TABLE_TEXTURE:
        tex = disk_cached("table-texture", (int(seed),), lambda: _build_table_texture(seed),
                          mapped=True)
        _TABLE_TEXTURE.clear()
        _TABLE_TEXTURE[seed] = tex
    return _TABLE_TEXTURE[seed]


def _build_table_texture(seed: int) -> np.ndarray:
    rng = np.random.default_rng([seed, 0x7AB1E])
    n = 1024
    tex = (1.0 + 0.10 * _periodic_noise(rng, n, 40.0) + 0.06 * _periodic_noise(rng, n, 6.0)
           + 0.04 * _periodic_noise(rng, n, 1.5))
    return tex.astype(np.float32).ravel()


def _periodic_noise(rng: np.random.Generator, n: int, sigma: float) -> np.ndarray:
    """Unit-std noise on an n x n torus, Gaussian-correlated over ``sigma`` texels."""
    k = np.fft.fftfreq(n)
    transfer = np.exp(-2.0 * (np.pi * sigma) ** 2 * (k[:, None] ** 2 + k[None, :] ** 2))
    noise = np.fft.ifft2(np.fft.fft2(rng.standard_normal((n, n))) * transfer).real
    return noise / (noise.std() + 1e-12)


# --------------------------------------------------------------------------------------------
# Lookups on the padded rasters


def _nearest(r: _Rasters, x, y):
    """Flat index of the padded cell nearest to (x, y), clipped to the padded grid."""
    c = np.rint((x - r.x0) * (1.0 / r.cell))
    rr = np.rint((y - r.y0) * (1.0 / r.cell))
    np.clip(c, 0, r.cols - 1, out=c)
    np.clip(rr, 0, r.rows - 1, out=rr)
    return rr.astype(np.int32) * r.cols + c.astype(np.int32)


def _surface_cell(r: _Rasters, P):
    """Cell that colours a hit point P (N, 3): the nearest one, except that a point on a
    cliff (the block's sides) above the table takes the highest corner of its cell."""
    i = _nearest(r, P[:, 0], P[:, 1])
    cliff = (r.material[i] == _TABLE) & (P[:, 2] > r.table_z + 1e-4)
    if cliff.any():
        c0 = np.clip(np.floor((P[cliff, 0] - r.x0) / r.cell), 0, r.cols - 2).astype(np.int64)
        r0 = np.clip(np.floor((P[cliff, 1] - r.y0) / r.cell), 0, r.rows - 2).astype(np.int64)
        corners = np.stack([r0 * r.cols + c0, r0 * r.cols + c0 + 1,
                            (r0 + 1) * r.cols + c0, (r0 + 1) * r.cols + c0 + 1], axis=1)
        best = np.argmax(r.z[corners], axis=1)
        i[cliff] = corners[np.arange(len(best)), best]
    return i


def _height(r: _Rasters, x, y):
    """Bilinear height (m) at (x, y); the table off the grid (float64 in, float64 out)."""
    fc = np.clip((x - r.x0) / r.cell, 0.0, r.cols - 1.0001)
    fr = np.clip((y - r.y0) / r.cell, 0.0, r.rows - 1.0001)
    c0 = fc.astype(np.int64)
    r0 = fr.astype(np.int64)
    tc = fc - c0
    tr = fr - r0
    i = r0 * r.cols + c0
    z = r.z
    a = z[i]
    b = z[i + 1]
    c = z[i + r.cols]
    d = z[i + r.cols + 1]
    top = a + (b - a) * tc
    bottom = c + (d - c) * tc
    return top + (bottom - top) * tr


def _tile_max(r: _Rasters, x, y):
    scale = 1.0 / (r.cell * _TILE)
    tr_, tc_ = r.tile_max.shape
    c = np.clip(((x - r.x0) * scale).astype(np.int64), 0, tc_ - 1)
    rr = np.clip(((y - r.y0) * scale).astype(np.int64), 0, tr_ - 1)
    return r.tile_max.ravel()[rr * tc_ + c]


# --------------------------------------------------------------------------------------------
# Marching


def _cell_max(r: _Rasters, x, y):
    c = np.clip(((x - r.x0) * (1.0 / r.cell)).astype(np.int64), 0, r.cols - 1)
    rr = np.clip(((y - r.y0) * (1.0 / r.cell)).astype(np.int64), 0, r.rows - 1)
    return r.cell_max[rr * r.cols + c]


def _march(r: _Rasters, O, D, t_start, t_end, *, occlusion: bool):
    """March rays ``O + t D`` (O, D: (N, 3) float64) over ``[t_start, t_end]``.

    Three step sizes: a jump of up to a tile while the ray stays above the tiles' maximum,
    a step of up to a cell while it stays above the cells' maximum (both safe: the ray cannot
    meet the surface), and otherwise a fine step that samples the surface at its end.

    Hit mode: returns the first t where the ray meets the surface (NaN if none), refined by
    bisection. Occlusion mode: returns True where the ray passes more than
    ``_OCCLUSION_TOL`` below the surface.
    """
    n = len(O)
    result = np.zeros(n, dtype=bool) if occlusion else np.full(n, np.nan)
    if n == 0:
        return result
    speed_xy = np.hypot(D[:, 0], D[:, 1])
    with np.errstate(divide="ignore"):
        step = _FINE_XY_OCCLUSION if occlusion else _FINE_XY
        dt_fine = np.minimum(step * r.cell / speed_xy, _FINE_DZ / np.abs(D[:, 2]))
        dt_tile = (_TILE - 1) * r.cell / speed_xy
        dt_cell = r.cell / speed_xy
    ids = np.arange(n)
    ox, oy, oz = O[:, 0].copy(), O[:, 1].copy(), O[:, 2].copy()
    dx, dy, dz = D[:, 0].copy(), D[:, 1].copy(), D[:, 2].copy()
    t = t_start.astype(float).copy()
    tend = t_end.astype(float).copy()
    f = oz + t * dz - _height(r, ox + t * dx, oy + t * dy)
    brackets = []  # (ids, ta, tb, fa, fb)

    def safe_dt(limit, pz, vz, M):
        """Longest step (<= limit) over which the ray stays above height M."""
        with np.errstate(divide="ignore", invalid="ignore"):
            dt_z = np.where(vz < 0, (pz - M) / -vz, np.where(pz >= M, np.inf, 0.0))
        return np.minimum(limit, dt_z)

    while ids.size:
        px, py, pz = ox + t * dx, oy + t * dy, oz + t * dz
        dt = safe_dt(dt_tile, pz, dz, _tile_max(r, px, py))
        # over flat table: any step that stays within the disk of flat table cells around
        # the point (and above the table) is safe - converges fast next to the block's sides
        clear = r.dist_table[_nearest(r, px, py)] - (_MARGIN + 1.0)
        np.maximum(dt, np.maximum(clear, 0.0) * r.cell / speed_xy, out=dt)
        small = dt < dt_cell
        if small.any():
            dt[small] = np.maximum(dt[small], safe_dt(dt_cell[small], pz[small], dz[small],
                                                      _cell_max(r, px[small], py[small])))
        fine = dt < dt_fine
        dt[fine] = dt_fine[fine]
        t_new = np.minimum(t + dt, tend)
        at_end = t_new >= tend
        check = fine | at_end
        f_new = np.ones_like(t_new)  # > 0: safe steps cannot reach the surface
        if check.any():
            tc = t_new[check]
            f_new[check] = oz[check] + tc * dz[check] - _height(
                r, ox[check] + tc * dx[check], oy[check] + tc * dy[check])
        if occlusion:
            hit = f_new < -_OCCLUSION_TOL
            result[ids[hit]] = True
        else:
            hit = f_new <= 0.0
            if hit.any():
                brackets.append((ids[hit], t[hit], t_new[hit], f[hit], f_new[hit]))
        keep = ~(hit | at_end)
        ids, t, f, tend = ids[keep], t_new[keep], f_new[keep], tend[keep]
        ox, oy, oz, dx, dy, dz = ox[keep], oy[keep], oz[keep], dx[keep], dy[keep], dz[keep]
        dt_fine, dt_tile, dt_cell = dt_fine[keep], dt_tile[keep], dt_cell[keep]
        speed_xy = speed_xy[keep]
    if occlusion or not brackets:
        return result
    bid = np.concatenate([b[0] for b in brackets])
    ta = np.concatenate([b[1] for b in brackets])
    tb = np.concatenate([b[2] for b in brackets])
    fa = np.concatenate([b[3] for b in brackets])
    fb = np.concatenate([b[4] for b in brackets])
    Ob, Db = O[bid], D[bid]
    for _ in range(_BISECT):
        tm = 0.5 * (ta + tb)
        fm = Ob[:, 2] + tm * Db[:, 2] - _height(r, Ob[:, 0] + tm * Db[:, 0],
                                                 Ob[:, 1] + tm * Db[:, 1])
        below = fm <= 0.0
        tb = np.where(below, tm, tb)
        fb = np.where(below, fm, fb)
        ta = np.where(below, ta, tm)
        fa = np.where(below, fa, fm)
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.where(fa - fb > 0, fa / (fa - fb), 1.0)
    result[bid] = ta + (tb - ta) * np.clip(frac, 0.0, 1.0)
    return result


# --------------------------------------------------------------------------------------------
# Rendering


def _crosses_box(box, ax, ay, ux, uy, s_max):
    """True where the segment ``a + s u``, ``s in [0, s_max]``, meets the box (x0, x1, y0, y1)."""
    lo = np.zeros(ax.shape, dtype=np.float64)
    hi = np.asarray(s_max, dtype=np.float64).copy()
    for a, u, b0, b1 in ((ax, ux, box[0], box[1]), (ay, uy, box[2], box[3])):
        a = a.astype(np.float64)
        u = u.astype(np.float64)
        still = np.abs(u) < 1e-12
        with np.errstate(divide="ignore", invalid="ignore"):
            s0 = (b0 - a) / np.where(still, 1.0, u)
            s1 = (b1 - a) / np.where(still, 1.0, u)
        inside = (a >= b0) & (a <= b1)
        lo = np.where(still, np.where(inside, lo, np.inf), np.maximum(lo, np.minimum(s0, s1)))
        hi = np.where(still, hi, np.minimum(hi, np.maximum(s0, s1)))
    return lo <= hi


def _check_inputs(heightfield, T_specimen_camera, camera):
    for attr in ("z", "crack", "x0", "y0", "cell", "table_z"):
        if not hasattr(heightfield, attr):
            raise CrackfillError(
                "render: heightfield must be a crackfill.sim.specimen.Heightfield "
                "(from Specimen.heightfield()); got " + type(heightfield).__name__)
    try:
        T = check_transform(T_specimen_camera, "T_specimen_camera")
    except ValueError as exc:
        raise CrackfillError(f"render: {exc}; give the camera pose as a 4x4 rigid "
                             "transform in the specimen frame") from None
    for attr in ("width", "height", "fx", "fy", "cx", "cy"):
        if not hasattr(camera, attr):
            raise CrackfillError("render: camera must be a crackfill.station.Camera; got "
                                 + type(camera).__name__)
    return T


def _check_above(T, r: _Rasters):
    if T[2, 3] <= r.z_max:
        raise CrackfillError(
            f"render: the camera is at z = {T[2, 3]:.4f} m in the specimen frame, not above "
            "the specimen; place it above the top face (z > 0), looking down")


def render(heightfield, T_specimen_camera, camera, *, albedo: float = 0.55,
           texture_seed: int = 0, rng: np.random.Generator | None = None, noise: bool = True):
    """Render the colour image, depth image and exact crack mask a D435 would see.

    Parameters
    ----------
    heightfield : crackfill.sim.specimen.Heightfield
        The specimen surface (treated as immutable: helper rasters are cached by its id).
    T_specimen_camera : (4, 4) array
        TRUE pose of the colour camera's optical frame (z forward, x right, y down) in the
        specimen frame, m.
    camera : crackfill.station.Camera
        Intrinsics (``width``, ``height``, ``fx``, ``fy``, ``cx``, ``cy``) and the depth model
        (``depth_baseline``, ``depth_rms(z)``, ``depth_bias``, ``depth_min``, ``depth_max``).
    albedo : float
        Diffuse reflectance of the printed block, 0..1.
    texture_seed : int
        Seed of the procedural surface texture (a property of the physical block).
    rng : numpy.random.Generator or None
        Source of sensor noise; None renders without noise whatever ``noise`` says.
    noise : bool
        Add colour noise (a few grey levels) and depth noise (sigma ``camera.depth_rms(z)``,
        then the relative bias ``camera.depth_bias``).

    Returns
    -------
    rgb : (H, W, 3) uint8
        Colour image, rows top to bottom.
    depth : (H, W) float32
        Depth along the optical axis (camera z), m; 0 where there is no measurement (nothing
        hit, hidden from the second imager, or outside ``[depth_min, depth_max]``).
    crack_mask : (H, W) bool
        Pixels whose ray first hits a groove cell (``heightfield.crack >= 0``).
    """
    T = _check_inputs(heightfield, T_specimen_camera, camera)
    if not 0.0 < albedo <= 1.0:
        raise CrackfillError(f"render: albedo = {albedo:g}; give a reflectance in (0, 1]")
    r = _rasters(heightfield)
    _check_above(T, r)
    tex = _texture(heightfield, int(texture_seed))
    H, W = int(camera.height), int(camera.width)
    R = T[:3, :3]
    C = T[:3, 3]
    f32 = np.float32

    # ray directions D = R @ [xn, yn, 1] (unit camera-z component: t is the depth)
    xn = ((np.arange(W) - camera.cx) / camera.fx).astype(f32)
    yn = ((np.arange(H) - camera.cy) / camera.fy).astype(f32)
    D = [(xn[None, :] * f32(R[k, 0]) + (yn * f32(R[k, 1]) + f32(R[k, 2]))[:, None]).ravel()
         for k in range(3)]
    Dx, Dy, Dz = D
    down = Dz < -1e-9
    inv_dz = np.where(down, 1.0 / np.where(down, Dz, f32(-1.0)), f32(0.0)).astype(f32)
    Cx, Cy, Cz = (f32(v) for v in C)
    dxy = np.sqrt(Dx * Dx + Dy * Dy)

    # bound on how far (horizontally, per m of height) the ray or the segment from its hit to
    # the second imager travels: (t|Dxy| + b_xy) / (t|Dz| - |b_z|)
    b = camera.depth_baseline * R[:, 0]
    b_xy, b_z = f32(np.hypot(b[0], b[1])), f32(abs(b[2]))

    def spread(t):
        den = t * -Dz - b_z
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(den > 0, (t * dxy + b_xy) / den, f32(np.inf))

    inv_cell = f32(1.0 / r.cell)
    # plane of the top face
    t0 = -Cz * inv_dz
    x_0, y_0 = Cx + t0 * Dx, Cy + t0 * Dy
    i0 = _nearest(r, x_0, y_0)
    reach_top = f32(r.z_max - r.z_min_flat) * inv_cell * spread(t0)
    top_ok = down & (r.dist_top[i0] - f32(_MARGIN) > reach_top)
    # table plane
    tt = f32(r.table_z - Cz) * inv_dz
    x_t, y_t = Cx + tt * Dx, Cy + tt * Dy
    ct = (x_t - f32(r.x0)) * inv_cell
    rt = (y_t - f32(r.y0)) * inv_cell
    ct_c = np.clip(ct, 0, r.cols - 1)
    rt_c = np.clip(rt, 0, r.rows - 1)
    it = np.rint(rt_c).astype(np.int32) * r.cols + np.rint(ct_c).astype(np.int32)
    off = np.hypot(ct - ct_c, rt - rt_c)  # cells outside the padded grid
    d_table = np.sqrt(off * off + r.dist_table[it] ** 2)
    reach_table = f32(r.z_max - r.table_z) * inv_cell * spread(tt)
    table_ok = down & ~top_ok & (d_table - f32(_MARGIN) > reach_table)
    # the rest of the table: neither the ray (from the top of the band down to the table)
    # nor the segment to the second imager passes over the box of non-flat-table cells
    cand = np.flatnonzero(down & ~top_ok & ~table_ok)
    if cand.size:
        C2 = C + camera.depth_baseline * R[:, 0]
        t_a = (r.z_max - C[2]) * inv_dz[cand]
        ray_x = _crosses_box(r.box, Cx + t_a * Dx[cand], Cy + t_a * Dy[cand], Dx[cand],
                             Dy[cand], tt[cand] - t_a)
        lift = (r.z_max - r.table_z) / max(C2[2] - r.table_z, 1e-9)
        ux, uy = f32(C2[0]) - x_t[cand], f32(C2[1]) - y_t[cand]
        two_x = _crosses_box(r.box, x_t[cand], y_t[cand], ux, uy, np.full(cand.size, lift))
        table_ok[cand[~ray_x & ~two_x]] = True

    # closed form on flat top face / table: first-order correction for the local height
    idx = np.where(top_ok, i0, it)
    gx, gy = r.gx[idx], r.gy[idx]
    t_ref = np.where(top_ok, t0, tt)
    z_ref = np.where(top_ok, f32(0.0), f32(r.table_z))
    px, py = Cx + t_ref * Dx, Cy + t_ref * Dy
    cxc = f32(r.x0) + (idx % r.cols).astype(f32) * f32(r.cell)
    cyc = f32(r.y0) + (idx // r.cols).astype(f32) * f32(r.cell)
    h0 = r.z[idx] + gx * (px - cxc) + gy * (py - cyc) - z_ref
    t = t_ref + h0 / (Dz - gx * Dx - gy * Dy)
    visible = np.ones(H * W, dtype=bool)
    hit = top_ok | table_ok
    mask = np.zeros(H * W, dtype=bool)

    # everything else is marched
    sel = np.flatnonzero(down & ~hit)
    n_march = sel.size
    if n_march:
        Dm = np.column_stack([Dx[sel], Dy[sel], Dz[sel]]).astype(np.float64)
        Om = np.broadcast_to(C.astype(np.float64), Dm.shape)
        t_s = np.maximum((r.z_max + 1e-6 - C[2]) / Dm[:, 2], 0.0)
        t_e = (r.table_z - C[2]) / Dm[:, 2]
        th = _march(r, Om, Dm, t_s, t_e, occlusion=False)
        ok = np.isfinite(th)
        sel, th, Dm = sel[ok], th[ok], Dm[ok]
        P = C + th[:, None] * Dm
        # visibility from the second imager
        C2 = C + camera.depth_baseline * R[:, 0]
        D2 = C2 - P
        up = D2[:, 2] > 0
        s_end = np.where(up, (r.z_max + 1e-6 - P[:, 2]) / np.where(up, D2[:, 2], 1.0), 0.0)
        with np.errstate(divide="ignore"):
            s_start = np.minimum(0.5 * r.cell / np.hypot(D2[:, 0], D2[:, 1]),
                                 0.1 * s_end)
        occluded = _march(r, P, D2, s_start, np.maximum(s_end, s_start), occlusion=True)
        ip = _surface_cell(r, P)
        t[sel] = th
        idx[sel] = ip
        gx[sel], gy[sel] = r.gx[ip], r.gy[ip]
        hit[sel] = True
        visible[sel] = ~occluded
        mask[sel] = r.crack[ip] >= 0

    t = np.where(hit, t, f32(0.0))
    # ---- appearance
    material = r.material[idx]
    material[~hit] = _VOID
    base = tex[idx]
    if n_march:  # the block's sides (a one-cell cliff in the raster): darker toward the table
        steep = np.abs(r.gx[ip]) + np.abs(r.gy[ip]) > 5.0
        if steep.any():
            up = np.clip((P[steep, 2] - r.table_z) / max(-r.table_z, 1e-6), 0.0, 1.0)
            base[sel[steep]] *= (0.7 + 0.3 * up).astype(f32)
    hx, hy, hz = Cx + t * Dx, Cy + t * Dy, Cz + t * Dz
    is_table = material == _TABLE
    if is_table.any():  # periodic 1 mm table texture, indexed by the hit point
        tile = _table_texture(int(texture_seed))
        tc_ = (hx * f32(1000.0) + f32(65536.0)).astype(np.int32) & 1023
        tr_ = (hy * f32(1000.0) + f32(65536.0)).astype(np.int32) & 1023
        base *= np.where(is_table, tile[(tr_ << 10) | tc_], f32(1.0))
    L = C + R @ _LIGHT_OFFSET
    lx, ly, lz = f32(L[0]) - hx, f32(L[1]) - hy, f32(L[2]) - hz
    r2 = lx * lx + ly * ly + lz * lz
    ndotl = (lz - gx * lx - gy * ly) / np.sqrt((gx * gx + gy * gy + f32(1.0)) * r2)
    is_fill = material == _FILL
    if is_fill.any():  # filler: matte, softer terminator (wrapped Lambert)
        ndotl[is_fill] = (ndotl[is_fill] + f32(0.3)) / f32(1.3)
    np.maximum(ndotl, 0.0, out=ndotl)
    ref = max(float(C[2]), 0.05) ** 2
    falloff = np.minimum(f32(ref) / r2, f32(2.0))
    shade = base * (f32(_AMBIENT) + f32(_DIRECT) * ndotl * falloff)
    shade *= _vignette(camera)
    # linear shade -> sRGB-ish levels through one table per material and channel
    np.multiply(shade, f32((_LUT_SIZE - 1) / _LUT_MAX), out=shade)
    np.clip(shade, 0, _LUT_SIZE - 1, out=shade)
    key = material.astype(np.int32) * _LUT_SIZE + shade.astype(np.int32)
    rgb = np.stack([np.take(lut, key) for lut in _colour_luts(float(albedo))], axis=-1)

    # ---- depth
    depth = np.where(hit & visible, t, f32(0.0)).astype(f32)
    if noise and rng is not None:
        valid = depth > 0
        zn = rng.standard_normal(H * W, dtype=np.float32)
        sigma = np.asarray(camera.depth_rms(depth), dtype=f32)
        depth = np.where(valid, (depth + zn * sigma) * f32(1.0 + camera.depth_bias), f32(0.0))
        # colour noise: quantised Gaussian of _RGB_NOISE grey levels per channel
        levels = _NOISE_LUT[np.frombuffer(rng.bytes(rgb.size), dtype=np.uint8)]
        levels += rgb.reshape(-1)
        np.clip(levels, 0, 255, out=levels)
        rgb = levels.astype(np.uint8)
    depth[(depth < camera.depth_min) | (depth > camera.depth_max)] = 0.0
    return rgb.reshape(H, W, 3), depth.reshape(H, W), mask.reshape(H, W)


_RGB_NOISE = 2.2  # grey levels, 1 sigma
_NOISE_LUT = np.round(_RGB_NOISE * ndtri((np.arange(256) + 0.5) / 256.0)).astype(np.int16)
_LUTS: dict[float, list[np.ndarray]] = {}
_VIGNETTE: dict[tuple, np.ndarray] = {}


def _colour_luts(albedo: float) -> list[np.ndarray]:
    """Per channel: uint8 level for (material * _LUT_SIZE + quantised linear shade)."""
    if albedo not in _LUTS:
        colours = np.array([_BLOCK_TINT * albedo, _FILL_RGB, _TABLE_RGB, np.zeros(3)])
        level = np.linspace(0.0, _LUT_MAX, _LUT_SIZE)
        lin = np.clip(colours[:, None, :] * level[None, :, None], 0.0, 1.0)  # (4, LUT, 3)
        srgb = np.round(255.0 * lin ** _GAMMA).astype(np.uint8)
        if len(_LUTS) > 8:
            _LUTS.clear()
        _LUTS[albedo] = [np.ascontiguousarray(srgb[:, :, c].ravel()) for c in range(3)]
    return _LUTS[albedo]


def _vignette(camera) -> np.ndarray:
    """Exposure times a mild radial fall-off of the lens, (H*W,) float32."""
    key = (camera.width, camera.height, camera.fx, camera.fy, camera.cx, camera.cy)
    if key not in _VIGNETTE:
        xn = (np.arange(camera.width) - camera.cx) / camera.fx
        yn = (np.arange(camera.height) - camera.cy) / camera.fy
        v = _EXPOSURE / (1.0 + 0.12 * (xn[None, :] ** 2 + yn[:, None] ** 2))
        if len(_VIGNETTE) > 4:
            _VIGNETTE.clear()
        _VIGNETTE[key] = v.astype(np.float32).ravel()
    return _VIGNETTE[key]


# --------------------------------------------------------------------------------------------
# Benchmark
