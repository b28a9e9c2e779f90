"""Crack specimens: the 3D-printed blocks of the paper, with exact ground truth.

A specimen is a block whose top face holds one or more grooves ("cracks"). Each crack has a
centreline in the top face (a polyline, or a smooth curve through the points), a width and a
depth that may vary along it (constant, taper, wave or listed values) and a cross-section
shape:

* ``V``: ``z(u) = -depth * (1 - 2|u| / width)``, area ``width * depth / 2``
* ``U``: ``z(u) = -depth * sqrt(1 - (2u / width)^2)`` (half ellipse), area ``pi/4 width depth``
* ``rect``: ``z(u) = -depth``, area ``width * depth``

where ``u`` is the signed distance from the centreline across the crack. Branches are cracks
that start on another crack; where grooves overlap the deeper one wins.

Specimen frame: origin at the centre of the top face, x along the block's length, y across,
z up out of the surface; the block spans ``z in [-size_z, 0]`` and stands on the table.

Ground truth is exact and lives only here (and in the simulator that owns a specimen): the
centreline, width, depth and cross-section area at any arc length. The pipeline's stages never
import this module.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.ndimage import gaussian_filter
from scipy.spatial import cKDTree

from crackfill import resources
from crackfill.errors import CrackfillError
from crackfill.schema import key, parse_section
from crackfill.sim.cache import adopt_key, disk_cached, surface_key

__all__ = [
    "Profile", "CrackSpec", "BlockSpec", "SpecimenSpec", "Specimen", "Heightfield",
    "load_specimen", "specimen_from_table", "SHAPES",
]

SHAPES = ("V", "U", "rect")
_SAMPLE_STEP = 5e-5  # m: centreline sampling used for distances (50 um)


# --------------------------------------------------------------------------------------------
# Profiles of width and depth along a crack


@dataclass(frozen=True)
class Profile:
    """A value along a crack as a function of the arc-length fraction ``t`` in [0, 1].

    ``kind`` is ``constant`` (``values = (v,)``), ``taper`` (``(start, end)``), ``wave``
    (``(mean, amplitude)`` and ``period`` in m of arc length) or ``values`` (evenly spaced from
    start to end, linear in between). Values are in m.
    """

    kind: str
    values: tuple[float, ...]
    period: float = 0.0

    def at(self, s, length: float) -> np.ndarray:
        """Value at arc length ``s`` (m, scalar or array) on a crack of ``length`` m."""
        s = np.asarray(s, dtype=float)
        t = np.clip(s / length, 0.0, 1.0) if length > 0 else np.zeros_like(s)
        if self.kind == "constant":
            return np.full_like(t, self.values[0])
        if self.kind == "taper":
            return self.values[0] + (self.values[1] - self.values[0]) * t
        if self.kind == "wave":
            mean, amplitude = self.values
            return mean + amplitude * np.sin(2.0 * math.pi * np.clip(s, 0, length) / self.period)
        grid = np.linspace(0.0, 1.0, len(self.values))
        return np.interp(t, grid, self.values)

    @property
    def minimum(self) -> float:
        if self.kind == "wave":
            return self.values[0] - abs(self.values[1])
        return min(self.values)

    @property
    def maximum(self) -> float:
        if self.kind == "wave":
            return self.values[0] + abs(self.values[1])
        return max(self.values)


def _positive(value, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
        raise ValueError(f"expected {what} > 0")
    return float(value)


def parse_profile(raw, scale: float) -> Profile:
    """Read ``12``, ``{ taper = [14, 6] }``, ``{ mean = 10, amplitude = 2, period_mm = 50 }``
    or ``{ values = [8, 10, 12, 9] }`` (file units; ``scale`` converts to m)."""
    expected = ("expected a number, { taper = [start, end] }, "
                "{ mean = m, amplitude = a, period_mm = p } or { values = [v1, v2, ...] }")
    if isinstance(raw, (int, float)) and not isinstance(raw, bool):
        return Profile("constant", (_positive(raw, "a value") * scale,))
    if not isinstance(raw, dict):
        raise ValueError(expected)
    keys = set(raw)
    if keys == {"taper"}:
        pair = raw["taper"]
        if not isinstance(pair, list) or len(pair) != 2:
            raise ValueError("taper needs [start, end]")
        return Profile("taper", tuple(_positive(v, "taper values") * scale for v in pair))
    if keys == {"mean", "amplitude", "period_mm"}:
        mean = _positive(raw["mean"], "mean")
        amplitude = raw["amplitude"]
        if isinstance(amplitude, bool) or not isinstance(amplitude, (int, float)):
            raise ValueError("amplitude must be a number")
        if abs(amplitude) >= mean:
            raise ValueError("wave amplitude must be smaller than its mean (values stay > 0)")
        period = _positive(raw["period_mm"], "period_mm") * 1e-3
        return Profile("wave", (mean * scale, float(amplitude) * scale), period)
    if keys == {"values"}:
        values = raw["values"]
        if not isinstance(values, list) or len(values) < 2:
            raise ValueError("values needs a list of at least two numbers")
        return Profile("values", tuple(_positive(v, "every value") * scale for v in values))
    raise ValueError(expected)


def _parse_centerline(raw, scale: float) -> np.ndarray:
    if (not isinstance(raw, list) or len(raw) < 2
            or not all(isinstance(p, list) and len(p) == 2 for p in raw)):
        raise ValueError("expected a list of at least two [x, y] points in mm")
    points = np.array(raw, dtype=float) * scale
    if not np.all(np.isfinite(points)):
        raise ValueError("points must be finite")
    if np.any(np.linalg.norm(np.diff(points, axis=0), axis=1) < 1e-6):
        raise ValueError("two consecutive points coincide")
    return points


# --------------------------------------------------------------------------------------------
# The specimen file


@dataclass(frozen=True, kw_only=True, eq=False)
class CrackSpec:
    id: str = key("id", doc="name of the crack, unique in the specimen")
    points: np.ndarray = key(
        "centerline_mm", doc="centreline points [x, y] in the top face, mm",
        parser=_parse_centerline,
    )
    smooth: bool = key(
        "smooth", doc="true: a smooth curve through the points; false: a polyline",
        default=False,
    )
    shape: str = key("shape", doc="cross-section shape", choices=SHAPES)
    width: Profile = key("width_mm", doc="groove width at the surface, mm", parser=parse_profile)
    depth: Profile = key("depth_mm", doc="groove depth below the surface, mm", parser=parse_profile)


@dataclass(frozen=True, kw_only=True)
class BlockSpec:
    size: tuple[float, ...] = key("size_mm", doc="block length, width, height in mm", length=3,
                                  gt=0.0)
    roughness: float = key(
        "roughness_um", doc="RMS height of the printed surface texture, um", default=20e-6, ge=0.0
    )
    roughness_scale: float = key(
        "roughness_scale_mm", doc="correlation length of the surface texture, mm", default=1e-3,
        gt=0.0,
    )
    albedo: float = key(
        "albedo", doc="diffuse reflectance of the surface, 0..1", default=0.55, gt=0.0, le=1.0
    )
    seed: int = key("seed", doc="seed of the surface texture (part of the physical block)",
                    default=0, ge=0)


@dataclass(frozen=True, kw_only=True, eq=False)
class SpecimenSpec:
    name: str = key("name", doc="specimen name")
    description: str = key("description", doc="one line for people", default="")
    block: BlockSpec = key("block", doc="the block")
    cracks: tuple[CrackSpec, ...] = key("crack", doc="the grooves, one [[crack]] table each")

    def validate(self):
        ids = [c.id for c in self.cracks]
        for i, crack_id in enumerate(ids):
            if ids.index(crack_id) != i:
                yield (f"crack[{i}].id", f"= {crack_id!r}: another crack has this id")
        half = np.array(self.block.size[:2]) / 2
        for i, crack in enumerate(self.cracks):
            margin = crack.width.maximum / 2
            if np.any(np.abs(crack.points) > half - margin):
                yield (f"crack[{i}].centerline_mm", "the groove must lie inside the top face "
                       f"(|x| < {half[0] * 1e3 - margin * 1e3:g} mm, |y| < "
                       f"{half[1] * 1e3 - margin * 1e3:g} mm with its half width)")
            if crack.depth.maximum >= self.block.size[2]:
                yield (f"crack[{i}].depth_mm", f"must be less than the block height "
                       f"{self.block.size[2] * 1e3:g} mm")


def load_specimen(path: str | Path) -> "Specimen":
    """Load a specimen file: a path, or the name of a shipped specimen (``"y_branch"``)."""
    path = resources.find_shipped(path, resources.specimens_dir(), "specimen")
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise CrackfillError(f"{path}: not valid TOML: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:  # a binary file, a folder, no permission
        raise CrackfillError(f"{path}: cannot read the specimen file: {exc}") from None
    raw.setdefault("name", path.stem)
    return Specimen(parse_section(SpecimenSpec, raw, source=path))


def specimen_from_table(raw: dict, *, source: str) -> "Specimen":
    """A specimen given inline (a station's ``[specimen.inline]`` table)."""
    raw = dict(raw)
    raw.setdefault("name", "inline")
    return Specimen(parse_section(SpecimenSpec, raw, source=source))


# --------------------------------------------------------------------------------------------
# Geometry and truth


@dataclass(frozen=True, eq=False)
class _Centerline:
    """A crack's centreline sampled every ~50 um: points, tangents, normals, arc lengths."""

    P: np.ndarray        # (N, 2) m
    tangent: np.ndarray  # (N, 2) unit
    normal: np.ndarray   # (N, 2) unit, tangent turned +90 deg (left of the direction of travel)
    s: np.ndarray        # (N,) m, arc length from the first point

    @property
    def length(self) -> float:
        return float(self.s[-1])


def _sample_centerline(points: np.ndarray, smooth: bool) -> _Centerline:
    chord = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    if smooth and len(points) >= 3:
        spline = CubicSpline(chord, points, bc_type="natural")
        t = np.linspace(0.0, chord[-1], max(int(chord[-1] / (_SAMPLE_STEP / 4)), 8) + 1)
        dense = spline(t)
    else:
        pieces = []
        for a, b in zip(points[:-1], points[1:]):
            n = max(int(np.ceil(np.linalg.norm(b - a) / _SAMPLE_STEP)), 1)
            pieces.append(a + (b - a) * (np.arange(n) / n)[:, None])
        pieces.append(points[-1:])
        dense = np.concatenate(pieces)
    seg = np.linalg.norm(np.diff(dense, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if smooth and len(points) >= 3:  # resample evenly in arc length
        s_even = np.linspace(0.0, s[-1], max(int(np.ceil(s[-1] / _SAMPLE_STEP)), 1) + 1)
        dense = np.column_stack([np.interp(s_even, s, dense[:, k]) for k in range(2)])
        s = s_even
    tangent = np.gradient(dense, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normal = np.column_stack([-tangent[:, 1], tangent[:, 0]])
    return _Centerline(dense, tangent, normal, s)


def groove_height(u, width, depth, shape: str) -> np.ndarray:
    """Height (<= 0, m) of the groove floor at cross offset ``u``; 0 outside ``|u| < w/2``."""
    u = np.asarray(u, dtype=float)
    r = np.abs(u) / (0.5 * np.asarray(width, dtype=float))
    inside = r < 1.0
    if shape == "V":
        z = -depth * (1.0 - r)
    elif shape == "U":
        z = -depth * np.sqrt(np.clip(1.0 - r * r, 0.0, 1.0))
    elif shape == "rect":
        z = -depth * np.ones_like(r)
    else:
        raise ValueError(f"unknown groove shape {shape!r}; expected one of {SHAPES}")
    return np.where(inside, z, 0.0)


def section_area(width, depth, shape: str) -> np.ndarray:
    """Cross-section area (m^2) of a groove of ``width`` and ``depth`` (m)."""
    factor = {"V": 0.5, "U": math.pi / 4.0, "rect": 1.0}[shape]
    return factor * np.asarray(width, dtype=float) * np.asarray(depth, dtype=float)


@dataclass(frozen=True, eq=False)
class Heightfield:
    """Surface height on a regular grid in the specimen frame, with the crack under each cell.

    ``z[row, col]`` is the height (m) at ``x = x0 + col * cell``, ``y = y0 + row * cell``
    (rows along y). The grid covers the block and a margin of table around it (table cells
    at ``z = -size_z``). ``crack[row, col]`` is the index of the crack whose groove holds the
    cell (-1 for none) and ``s[row, col]`` the arc length along it (m). ``fill`` is the
    thickness (m) of filler material on each cell after a deposition (None before): ``z``
    already includes it; renderers colour those cells as filler.
    """

    x0: float
    y0: float
    cell: float
    z: np.ndarray
    crack: np.ndarray
    s: np.ndarray
    table_z: float
    fill: np.ndarray | None = None

    @property
    def shape(self) -> tuple[int, int]:
        return self.z.shape

    def coords(self) -> tuple[np.ndarray, np.ndarray]:
        """x (ncol,) and y (nrow,) of the cell centres, m."""
        rows, cols = self.z.shape
        return self.x0 + np.arange(cols) * self.cell, self.y0 + np.arange(rows) * self.cell

    def sample(self, x, y) -> np.ndarray:
        """Bilinear height at specimen-frame points (m); the table height off the grid."""
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        fc = (x - self.x0) / self.cell
        fr = (y - self.y0) / self.cell
        rows, cols = self.z.shape
        c0 = np.floor(fc).astype(np.int64)
        r0 = np.floor(fr).astype(np.int64)
        inside = (c0 >= 0) & (r0 >= 0) & (c0 < cols - 1) & (r0 < rows - 1)
        c0 = np.clip(c0, 0, cols - 2)
        r0 = np.clip(r0, 0, rows - 2)
        tc = np.clip(fc - c0, 0.0, 1.0)
        tr = np.clip(fr - r0, 0.0, 1.0)
        z = self.z
        top = z[r0, c0] * (1 - tc) + z[r0, c0 + 1] * tc
        bottom = z[r0 + 1, c0] * (1 - tc) + z[r0 + 1, c0 + 1] * tc
        value = top * (1 - tr) + bottom * tr
        return np.where(inside, value, self.table_z)

    def with_fill(self, fill: np.ndarray) -> "Heightfield":
        """The pristine grid with ``fill`` (m, >= 0 per cell) of material laid on top."""
        base = self.z if self.fill is None else self.z - self.fill
        return dataclasses.replace(self, z=(base + fill).astype(np.float32),
                                   fill=fill.astype(np.float32))


class Specimen:
    """A specimen with exact ground truth, built from a :class:`SpecimenSpec`.

    Examples
    --------
    >>> sp = load_specimen("straight_horizontal")
    >>> round(sp.length(0) * 1e3, 3)                     # mm
    160.0
    >>> round(float(sp.area(0, 0.08)) * 1e6, 3)          # mm^2 at mid-length
    54.0
    """

    def __init__(self, spec: SpecimenSpec):
        self.spec = spec
        self._lines = [_sample_centerline(c.points, c.smooth) for c in spec.cracks]
        self._heightfields: dict[tuple[float, float], Heightfield] = {}

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def size(self) -> np.ndarray:
        return np.array(self.spec.block.size)

    @property
    def n_cracks(self) -> int:
        return len(self.spec.cracks)

    def length(self, crack: int) -> float:
        """Arc length of a crack's centreline, m."""
        return self._lines[crack].length

    def centerline(self, crack: int, spacing: float | None = None) -> np.ndarray:
        """True centreline points (N, 3) in the specimen frame (z = 0, on the surface).

        With ``spacing`` (m), points every ``spacing`` of arc length including both ends;
        without, the dense internal sampling.
        """
        line = self._lines[crack]
        if spacing is None:
            P = line.P
        else:
            n = max(int(round(line.length / spacing)), 1)
            s = np.linspace(0.0, line.length, n + 1)
            P = np.column_stack([np.interp(s, line.s, line.P[:, 0]),
                                 np.interp(s, line.s, line.P[:, 1])])
        return np.column_stack([P, np.zeros(len(P))])

    def point_at(self, crack: int, s) -> tuple[np.ndarray, np.ndarray]:
        """Centreline point(s) (…, 3) and unit tangent(s) (…, 3) at arc length ``s`` (m)."""
        line = self._lines[crack]
        s = np.asarray(s, dtype=float)
        P = np.stack([np.interp(s, line.s, line.P[:, k]) for k in range(2)] + [np.zeros_like(s)],
                     axis=-1)
        t = np.stack([np.interp(s, line.s, line.tangent[:, k]) for k in range(2)]
                     + [np.zeros_like(s)], axis=-1)
        t /= np.linalg.norm(t, axis=-1, keepdims=True)
        return P, t

    def width(self, crack: int, s) -> np.ndarray:
        """True groove width (m) at arc length ``s`` (m)."""
        return self.spec.cracks[crack].width.at(s, self.length(crack))

    def depth(self, crack: int, s) -> np.ndarray:
        """True groove depth (m) at arc length ``s`` (m)."""
        return self.spec.cracks[crack].depth.at(s, self.length(crack))

    def area(self, crack: int, s) -> np.ndarray:
        """True cross-section area (m^2) perpendicular to the crack at arc length ``s``."""
        return section_area(self.width(crack, s), self.depth(crack, s),
                            self.spec.cracks[crack].shape)

    def nearest(self, P_specimen) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """For points (N, 2 or 3), the nearest crack: ``(crack, s, u, distance)``.

        ``s`` is the arc length of the foot point, ``u`` the signed offset across the crack
        (positive to the left of its direction) and ``distance`` the distance to the
        centreline, all in m.
        """
        P = np.atleast_2d(np.asarray(P_specimen, dtype=float))[:, :2]
        best = np.full(len(P), np.inf)
        crack = np.full(len(P), -1)
        s_out = np.zeros(len(P))
        u_out = np.zeros(len(P))
        for i, line in enumerate(self._lines):
            d, s, u = _project(line, P, np.inf)
            better = d < best
            best[better], crack[better] = d[better], i
            s_out[better], u_out[better] = s[better], u[better]
        return crack, s_out, u_out, best

    def surface_height(self, x, y) -> np.ndarray:
        """Exact height (m) of the top face at specimen-frame ``x``, ``y`` (m), no texture.

        ``x`` and ``y`` broadcast together; the result has their shape. The height is 0 on
        the flat top, the minimum over cracks of the groove floor inside grooves (square
        ends: nothing past the tips) and the table height ``-size_z`` outside the block.
        """
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        shape = np.broadcast(x, y).shape
        P = np.column_stack([np.broadcast_to(x, shape).ravel(), np.broadcast_to(y, shape).ravel()])
        z, _, _ = self._groove_floor(P)
        sx, sy, sz = self.spec.block.size
        z[(np.abs(P[:, 0]) > sx / 2) | (np.abs(P[:, 1]) > sy / 2)] = -sz
        return z.reshape(shape)

    def _groove_floor(self, P: np.ndarray):
        """Groove floor height (<= 0), crack index (-1 none) and arc length at points (N, 2).

        Where grooves overlap the deeper one wins; nothing past a crack's tips (square ends).
        """
        z = np.zeros(len(P))
        crack = np.full(len(P), -1, dtype=np.int16)
        s_out = np.zeros(len(P))
        for i, (spec, line) in enumerate(zip(self.spec.cracks, self._lines)):
            reach = spec.width.maximum / 2
            near = np.all((P >= line.P.min(axis=0) - reach) & (P <= line.P.max(axis=0) + reach),
                          axis=1)
            idx = np.flatnonzero(near)
            d, s, u = _project(line, P[idx], reach)
            hit = np.isfinite(d) & (s > 0.0) & (s < line.length)
            idx, s, u = idx[hit], s[hit], u[hit]
            mine = groove_height(u, self.width(i, s), self.depth(i, s), spec.shape)
            claim = mine < z[idx]
            z[idx[claim]] = mine[claim]
            crack[idx[claim]] = i
            s_out[idx[claim]] = s[claim]
        return z, crack, s_out

    def heightfield(self, cell: float = 1e-4, margin: float = 0.03) -> Heightfield:
        """The block's top face with its grooves and texture on a grid of ``cell`` m.

        Cached per ``(cell, margin)``: the specimen is a physical object and does not change.
        Also kept in the user's disk cache (:func:`crackfill.sim.cache.disk_cached`, mapped,
        with its content key), by the block, the grooves and the grid: the next simulator of
        the same specimen, in this process or the next, reads it (ms) instead of building it
        (1 s on the default grid).
        """
        cache_key = (cell, margin)
        if cache_key not in self._heightfields:
            inputs = (self.spec.block, tuple((c.points, c.smooth, c.shape, c.width, c.depth)
                                             for c in self.spec.cracks), float(cell),
                      float(margin))
            hf, content = disk_cached("heightfield", inputs,
                                      lambda: self._keyed_heightfield(cell, margin), mapped=True)
            adopt_key(hf, content)
            self._heightfields[cache_key] = hf
        return self._heightfields[cache_key]

    def _keyed_heightfield(self, cell: float, margin: float) -> tuple[Heightfield, bytes]:
        hf = self._build_heightfield(cell, margin)
        return hf, surface_key(hf)

    def _build_heightfield(self, cell: float, margin: float) -> Heightfield:
        sx, sy, sz = self.spec.block.size
        half_x, half_y = sx / 2 + margin, sy / 2 + margin
        cols = int(np.ceil(2 * half_x / cell)) + 1
        rows = int(np.ceil(2 * half_y / cell)) + 1
        x0, y0 = -half_x, -half_y
        x = x0 + np.arange(cols) * cell
        y = y0 + np.arange(rows) * cell
        X, Y = np.meshgrid(x, y)
        floor, crack_map, s_map = self._groove_floor(np.column_stack([X.ravel(), Y.ravel()]))
        floor = floor.reshape(rows, cols)
        crack_map = crack_map.reshape(rows, cols)
        s_map = s_map.reshape(rows, cols).astype(np.float32)
        z = floor + self._texture(rows, cols, cell)
        outside = (np.abs(x)[None, :] > sx / 2) | (np.abs(y)[:, None] > sy / 2)
        z[outside] = -sz
        crack_map[outside] = -1
        return Heightfield(x0, y0, cell, z.astype(np.float32), crack_map, s_map, -sz)

    def _texture(self, rows: int, cols: int, cell: float) -> np.ndarray:
        block = self.spec.block
        if block.roughness == 0:
            return np.zeros((rows, cols))
        rng = np.random.default_rng(block.seed)
        noise = gaussian_filter(rng.standard_normal((rows, cols)), block.roughness_scale / cell,
                                mode="wrap")
        return noise * (block.roughness / noise.std())


def _project(line: _Centerline, P: np.ndarray, reach: float):
    """Distance, arc length and signed cross offset of points P (N, 2) to a centreline.

    Points farther than ``reach`` get distance inf.
    """
    tree = cKDTree(line.P)
    d, k = tree.query(P, distance_upper_bound=reach + _SAMPLE_STEP)
    found = np.isfinite(d)
    k = np.where(found, k, 0)
    delta = P - line.P[k]
    along = np.einsum("ij,ij->i", delta, line.tangent[k])
    u = np.einsum("ij,ij->i", delta, line.normal[k])
    s = line.s[k] + along
    # at the tips, points beyond the end project past 0 or the length: keep that sign
    dist = np.where(found, np.hypot(along, u), np.inf)
    return dist, s, u
