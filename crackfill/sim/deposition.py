"""Deposition: what the extruder lays down when the robot runs a trajectory.

The model, with the defaults of the station's ``[extruder]`` and ``[tool]`` tables:

* **Flow.** The digital output drives the volumetric flow ``Q`` through a dead time and a
  first-order lag, ``dQ/dt = (Q_run * cmd(t - dead_time) - Q) / lag`` (``dead_time_s = 0.2``,
  ``lag_s = 0.5``: paste in a hose takes a fraction of a second to build and release pressure,
  0.3-3 s is plausible). ``Q_run = flow * (1 + flow_cv * N(0, 1))`` is drawn once per run from
  ``rng`` and floored at ``0.2 * flow`` (the station's ``flow_mm3_s`` and ``flow_cv``; the
  simulator passes the paste's true flow, nominal x (1 + ``[sim] flow_error``)). The response
  is integrated exactly (piecewise exponentials between switches) and sampled every
  ``dt = 2 ms`` (the UR's 500 Hz).
  Within the run the flow wanders slowly by ``ripple`` (CV) with a correlation time
  ``ripple_time`` (``[sim] flow_ripple`` and ``flow_ripple_time_s``; 0 by default here).
  The program's end switches the output off; the simulation then runs on for
  ``dead_time + 14 lag`` (the flow has fallen below 1e-6 of Q_run) with the nozzle resting at
  its last position, so the paste that oozes after the stop is counted too.
* **Landing.** Each step's volume ``Q dt`` drops straight down (the nozzle height is ignored)
  and spreads evenly over a disc of the nozzle diameter (4 mm) centred on the TCP's xy at the
  middle of the step (bilinear at sub-cell positions, anti-aliased at the rim).
* **Grooves.** What lands on a groove cell runs to the bottom of that groove: it is pooled per
  0.5 mm of arc length and fills the groove's true cross-section from the floor up to a level
  ``L(s)``. What a bin's cross-section cannot hold becomes a bead above the top face, a parabola
  of width ``max(groove width, nozzle diameter)`` centred on the crack. Bins are independent:
  nothing is smoothed along the crack beyond what the disc footprint does.
* **Beside a groove** the paste slumps (a perfectly plastic, yield-stress layer). A layer ``h``
  thick on flat ground flows while the shear stress at its base, ``rho g h |grad h|``, exceeds
  the yield stress ``tau_y``; at rest ``h |grad h| <= L`` everywhere, with the yield length
  ``L = tau_y / (rho g)`` (:data:`YIELD_LENGTH`, 1 mm: about 15 Pa at 1500 kg/m^3, a runny
  paste; a parameter, not a measured value). Flowing until it stops leaves every slope at
  the limit: a strip of cross-section ``A`` becomes the Nye (1951) plastic profile
  ``h(u) = sqrt(2 L (w/2 - |u|))`` of width ``w = 2 (3 A / (4 sqrt(2 L)))^(2/3)`` and height
  ``sqrt(L w)`` (Table 1's 42-166 mm^2 at 20-6 mm/s: 16-40 mm wide, 4-6 mm tall) and a pile
  a dome of the same law. Each pass's layer (what landed beside the grooves, on the block)
  relaxes once the pass is laid: pairs of neighbouring cells (along x, y and both diagonals)
  trade the volume that makes ``|h_a^2 - h_b^2| / 2 <= L * distance``, which conserves volume
  exactly and never moves paste uphill. The sweeps run on a 0.8 mm grid, then on a 0.4 mm
  one starting from its result (at most 4000 sweeps each), until no pair exceeds its limit
  by more than 10 %; the result is refined to the heightfield's cell by limited linear
  slopes (volume exact, never negative). Beads come out within about 5 % of the Nye width
  and 3 % of its height in any direction (the eight directions make the rule nearly
  isotropic: a ridge at 22.5 deg to the grid is about 5 % narrower than one along it). The
  ground is taken flat
  (the texture and earlier fill are ignored); a groove edge and the block's edge are sinks:
  what flows over a groove edge runs into that groove (pooled per bin with what landed
  there), what flows over the block's edge falls on the table beside it. ``yield_length =
  inf`` turns slumping off (the layer stays where it lands, the disc of the nozzle). Off the
  block the paste falls on the table and stays there.
* **Bookkeeping** is exact: ``deposited_volume = volume_in_grooves + volume_above_grooves +
  volume_on_surface + volume_off_specimen``, and ``sum(fill) * cell**2`` holds all of it except
  what fell beyond the heightfield's grid (the table margin).

A second pass on a heightfield that already carries fill adds to it: the groove's previous
content (the old fill on its cells) is pooled with the new material per bin and solved again.
"""

from __future__ import annotations

import math
import numbers
import weakref
from dataclasses import dataclass

import numpy as np
from scipy.fft import irfftn, next_fast_len, rfftn

from crackfill.errors import CrackfillError
from crackfill.geometry import apply, check_transform, invert
from crackfill.sim.slump import YIELD_LENGTH, slump_surface
from crackfill.sim.specimen import Heightfield, Specimen, groove_height
from crackfill.trajectory import Trajectory

__all__ = ["Deposit", "deposit", "groove_floor"]

_BIN = 5e-4          # m: arc length pooled into one groove cross-section


_TAIL_LAGS = 14.0    # lags simulated after the stop: exp(-14) < 1e-6


_Q_FLOOR = 0.2       # Q_run never drops below this fraction of the nominal flow


_BISECT = 60         # bisection steps for the fill level (depth * 2**-60)


_NOISE = 1e-13       # FFT round-off below this fraction of the peak is set to zero


@dataclass(frozen=True, eq=False)
class Deposit:
    """The result of running a trajectory with the extruder.

    Attributes
    ----------
    heightfield : Heightfield
        The specimen's surface with the filler on it (``fill`` is the thickness map, m).
    deposited_volume : float
        Volume that left the nozzle, m^3 (the integral of ``q`` over ``t``).
    volume_in_grooves : float
        Part that ended inside the grooves' cross-sections (below the top face), m^3.
    volume_above_grooves : float
        Part that overflowed the grooves into beads above them, m^3.
    volume_on_surface : float
        Part that rests on the block's top face beside the grooves (after slumping), m^3.
    volume_off_specimen : float
        Part that fell beside the block (on the table, or beyond the grid), m^3.
    q_run : float
        This run's steady volumetric flow, m^3/s.
    t : (K,) float
        Times of the flow history, s (every ``dt`` from the trajectory's start).
    q : (K,) float
        Volumetric flow at those times, m^3/s.
    """

    heightfield: Heightfield
    deposited_volume: float
    volume_in_grooves: float
    volume_above_grooves: float
    volume_on_surface: float
    volume_off_specimen: float
    q_run: float
    t: np.ndarray
    q: np.ndarray


def _segment(Q0, F0, target, tau, lag):
    """Flow and cumulative volume ``tau`` s after a switch to ``target`` from ``Q0``, ``F0``."""
    if lag <= 0.0:
        return np.broadcast_to(target, np.shape(tau)).astype(float), F0 + target * tau
    decay = -np.expm1(-tau / lag)                      # 1 - exp(-tau / lag)
    Q = target + (Q0 - target) * (1.0 - decay)
    F = F0 + target * tau + (Q0 - target) * lag * decay
    return Q, F


def _flow(trajectory: Trajectory, q_run: float, dead: float, lag: float, dt: float,
          starve: tuple[int, float] | None = None):
    """Grid times (K,), flow at them (K,) and volume of each step (K-1,), exact.

    ``starve = (k, f)``: from the ``k``-th switch on (0 the first) to the next switch off the
    extruder drives only ``f`` of ``q_run``."""
    t0, t_end = float(trajectory.t[0]), float(trajectory.t[-1])
    stop = t_end + dead
    t_last = stop + _TAIL_LAGS * lag
    n = max(int(math.ceil((t_last - t0) / dt - 1e-9)), 1)
    grid = t0 + dt * np.arange(n + 1)
    # the command as the flow sees it: delayed, and off once the program has ended
    sw_t = trajectory.extruder_t + dead
    keep = sw_t < stop
    sw_t = np.append(sw_t[keep], stop)
    sw_on = np.append(trajectory.extruder_on[keep], False)
    drive = sw_on.astype(float)
    if starve is not None:
        rising = sw_on & ~np.concatenate([[False], sw_on[:-1]])
        period = np.cumsum(rising) - 1              # which on period each switch belongs to
        drive[sw_on & (period == starve[0])] = starve[1]
    before = sw_t <= t0
    on0 = bool(sw_on[before][-1]) if before.any() else False
    starts = np.concatenate([[t0], sw_t[~before]])
    d0 = drive[before][-1] if before.any() else 0.0
    target = q_run * np.concatenate([[d0 if on0 else 0.0], drive[~before]])
    Q_e = np.zeros(len(starts))                        # the extruder starts at rest
    F_e = np.zeros(len(starts))
    for k in range(1, len(starts)):
        Q, F = _segment(Q_e[k - 1], F_e[k - 1], target[k - 1], starts[k] - starts[k - 1], lag)
        Q_e[k], F_e[k] = float(Q), float(F)
    seg = np.searchsorted(starts, grid, side="right") - 1
    Q, F = _segment(Q_e[seg], F_e[seg], target[seg], grid - starts[seg], lag)
    dV = np.clip(np.diff(F), 0.0, None)
    return grid, np.asarray(Q, dtype=float), dV


def _wander(n: int, dt: float, cv: float, tau: float, rng: np.random.Generator) -> np.ndarray:
    """``max(0, 1 + cv * x)`` at ``n`` steps of ``dt``: ``x`` a stationary AR(1) sampling of a
    unit Ornstein-Uhlenbeck process with correlation time ``tau``."""
    a = math.exp(-dt / tau)
    noise = rng.standard_normal(n)
    return np.clip(1.0 + cv * _ar1(noise, a), 0.0, None)


def _ar1(noise: np.ndarray, a: float) -> np.ndarray:
    """``x[0] = noise[0]``, ``x[k] = a x[k-1] + sqrt(1 - a^2) noise[k]``: the first-order
    recursion scipy.signal.lfilter computes, in the same operations (the same bits), without
    importing scipy.signal (half a second of every run's start)."""
    if len(noise) == 0:
        return np.zeros(0)
    drive = (math.sqrt(1.0 - a * a) * noise[1:]).tolist()
    x = [float(noise[0])]
    for d in drive:                        # a loop in floats: ~0.2 us a step, 2 ms a second
        x.append(a * x[-1] + d)
    return np.array(x)


def _disc_kernel(radius_cells: float, oversample: int = 8) -> np.ndarray:
    """Share of a disc (radius in cells) over each cell of a square stencil; sums to 1."""
    half = int(math.ceil(radius_cells + 0.5))
    sub = (np.arange(oversample) + 0.5) / oversample - 0.5
    offsets = np.arange(-half, half + 1)
    fine = (offsets[:, None] + sub[None, :]).ravel()       # sub-sample coordinates
    inside = (fine[:, None] ** 2 + fine[None, :] ** 2) <= radius_cells ** 2
    n = len(offsets)
    cover = inside.reshape(n, oversample, n, oversample).sum(axis=(1, 3)).astype(float)
    if cover.sum() == 0:                                   # a nozzle far below one cell
        cover[half, half] = 1.0
    return cover / cover.sum()


def _convolve_full(image: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """The full linear convolution of two real 2D arrays by FFT: what
    ``scipy.signal.fftconvolve(image, kernel, mode="full")`` gives, to the bit (the same
    transform lengths, :func:`scipy.fft.next_fast_len`, and the same scipy.fft calls), without
    importing scipy.signal."""
    shape = [a + b - 1 for a, b in zip(image.shape, kernel.shape)]
    axes = [k for k in range(image.ndim) if image.shape[k] != 1 and kernel.shape[k] != 1]
    if not axes:                           # a length-1 axis broadcasts: no transform there
        return image * kernel
    size = [next_fast_len(shape[k], True) for k in axes]
    full = irfftn(rfftn(image, size, axes=axes) * rfftn(kernel, size, axes=axes), size,
                  axes=axes)
    # a C-ordered copy, as scipy's: numpy sums a strided view in another order
    return full[tuple(slice(n) for n in shape)].copy()


def _land(hf: Heightfield, x: np.ndarray, y: np.ndarray, dV: np.ndarray, radius: float):
    """Volume per grid cell, m^3: ``(row0, col0, window)`` on the grid (or None), and the
    volume that fell beyond the grid."""
    rows, cols = hf.shape
    kernel = _disc_kernel(radius / hf.cell)
    half = kernel.shape[0] // 2
    fr = (y - hf.y0) / hf.cell
    fc = (x - hf.x0) / hf.cell
    near = ((dV > 0) & (fr > -half - 2) & (fr < rows + half + 1)
            & (fc > -half - 2) & (fc < cols + half + 1))
    off_grid = float(dV[~near].sum())
    if not near.any():
        return None, off_grid
    fr, fc, v = fr[near], fc[near], dV[near]
    r0 = np.floor(fr).astype(np.int64)
    c0 = np.floor(fc).astype(np.int64)
    a = fr - r0
    b = fc - c0
    rlo, clo = int(r0.min()), int(c0.min())
    h = int(r0.max()) - rlo + 2
    w = int(c0.max()) - clo + 2
    idx = (r0 - rlo) * w + (c0 - clo)
    size = h * w
    img = (np.bincount(idx, v * (1 - a) * (1 - b), minlength=size)
           + np.bincount(idx + 1, v * (1 - a) * b, minlength=size)
           + np.bincount(idx + w, v * a * (1 - b), minlength=size)
           + np.bincount(idx + w + 1, v * a * b, minlength=size)).reshape(h, w)
    spread = _convolve_full(img, kernel)                   # origin (rlo - half, clo - half)
    spread[spread < _NOISE * spread.max()] = 0.0
    spread *= v.sum() / spread.sum()
    R0, C0 = rlo - half, clo - half
    g0, g1 = max(R0, 0), min(R0 + spread.shape[0], rows)
    k0, k1 = max(C0, 0), min(C0 + spread.shape[1], cols)
    if g0 >= g1 or k0 >= k1:
        return None, off_grid + float(v.sum())
    window = spread[g0 - R0:g1 - R0, k0 - C0:k1 - C0]
    off_grid += float(v.sum() - window.sum())
    return (g0, k0, window), max(off_grid, 0.0)


@dataclass(frozen=True, eq=False)
class _Grooves:
    crack_map: np.ndarray   # the heightfield's crack map this belongs to (identity check)
    flat: np.ndarray        # (G,) flat index of each groove cell
    bin: np.ndarray         # (G,) global bin of each groove cell
    u: np.ndarray           # (G,) signed offset across its crack, m
    g: np.ndarray           # (G,) true floor height (<= 0), m
    width: np.ndarray       # (G,) groove width at the cell, m
    bin_map: np.ndarray     # (rows, cols) int32 global bin, -1 off the grooves
    capacity: np.ndarray    # (B,) volume each bin holds below the top face, m^3
    offsets: np.ndarray     # (n_cracks + 1,) first global bin of each crack
    beads: dict             # nozzle diameter -> (flat, bin, weight) of the bead cells


_CACHE: "weakref.WeakKeyDictionary[Specimen, dict]" = weakref.WeakKeyDictionary()


def _n_bins(specimen: Specimen, i: int) -> int:
    return max(int(math.ceil(specimen.length(i) / _BIN - 1e-9)), 1)


def _grooves(specimen: Specimen, hf: Heightfield) -> _Grooves:
    per_specimen = _CACHE.setdefault(specimen, {})
    key = id(hf.crack)
    cached = per_specimen.get(key)
    if cached is not None and cached.crack_map is hf.crack:
        return cached
    rows, cols = hf.shape
    crack = hf.crack.ravel()
    flat = np.flatnonzero(crack >= 0)
    which = crack[flat].astype(np.int64)
    if len(flat) and which.max() >= specimen.n_cracks:
        raise CrackfillError(
            f"the heightfield has crack index {which.max()} but specimen {specimen.name!r} has "
            f"{specimen.n_cracks} crack(s): pass the heightfield built by that specimen")
    s = hf.s.ravel()[flat].astype(float)
    x = hf.x0 + (flat % cols) * hf.cell
    y = hf.y0 + (flat // cols) * hf.cell
    counts = [_n_bins(specimen, i) for i in range(specimen.n_cracks)]
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    bins = np.zeros(len(flat), dtype=np.int64)
    u = np.zeros(len(flat))
    g = np.zeros(len(flat))
    width = np.zeros(len(flat))
    for i in range(specimen.n_cracks):
        m = which == i
        if not m.any():
            continue
        si = np.clip(s[m], 0.0, specimen.length(i))
        P, T = specimen.point_at(i, si)
        ui = (x[m] - P[:, 0]) * -T[:, 1] + (y[m] - P[:, 1]) * T[:, 0]
        wi = specimen.width(i, si)
        u[m], width[m] = ui, wi
        g[m] = groove_height(ui, wi, specimen.depth(i, si), specimen.spec.cracks[i].shape)
        bins[m] = offsets[i] + np.minimum((si / _BIN).astype(np.int64), counts[i] - 1)
    bin_map = np.full(rows * cols, -1, dtype=np.int32)
    bin_map[flat] = bins
    capacity = np.bincount(bins, -g, minlength=int(offsets[-1])) * hf.cell ** 2
    out = _Grooves(hf.crack, flat, bins, u, g, width, bin_map.reshape(rows, cols), capacity,
                   offsets, {})
    per_specimen[key] = out
    return out


def groove_floor(specimen: Specimen, heightfield: Heightfield) -> np.ndarray:
    """The true groove floor (m, <= 0) on every cell of ``heightfield``'s grid, 0 off the
    grooves: exactly the cross-sections the deposition fills (no surface texture)."""
    gr = _grooves(specimen, heightfield)
    floor = np.zeros(heightfield.shape)
    floor.reshape(-1)[gr.flat] = gr.g
    return floor


def _bead_cells(specimen: Specimen, hf: Heightfield, gr: _Grooves, nozzle: float):
    """Cells a bead of width max(groove width, nozzle) covers: ``(flat, bin, weight)`` with the
    parabola's shape ``1 - (2u / W)^2`` as weight."""
    if nozzle in gr.beads:
        return gr.beads[nozzle]
    W = np.maximum(gr.width, nozzle)
    flats = [gr.flat]
    bins = [gr.bin]
    weights = [np.clip(1.0 - (2.0 * gr.u / W) ** 2, 0.0, None)]
    # beside narrow grooves the bead reaches past the groove's edges
    rows, cols = hf.shape
    reach = int(math.ceil(nozzle / 2 / hf.cell)) + 2
    offs = np.arange(-reach, reach + 1)
    candidates = []
    for i in range(specimen.n_cracks):
        s = np.arange(0.0, specimen.length(i) + _BIN / 2, _BIN / 2)
        s = s[specimen.width(i, s) < nozzle]
        if not len(s):
            continue
        P, _ = specimen.point_at(i, s)
        r = np.rint((P[:, 1] - hf.y0) / hf.cell).astype(np.int64)
        c = np.rint((P[:, 0] - hf.x0) / hf.cell).astype(np.int64)
        rr = (r[:, None, None] + offs[None, :, None]).repeat(len(offs), axis=2)
        cc = (c[:, None, None] + offs[None, None, :]).repeat(len(offs), axis=1)
        ok = (rr >= 0) & (rr < rows) & (cc >= 0) & (cc < cols)
        candidates.append(np.unique(rr[ok] * cols + cc[ok]))
    if candidates:
        cand = np.unique(np.concatenate(candidates))
        cand = cand[hf.crack.ravel()[cand] < 0]
        x = hf.x0 + (cand % cols) * hf.cell
        y = hf.y0 + (cand // cols) * hf.cell
        sx, sy = specimen.size[:2] / 2
        on_block = (np.abs(x) <= sx) & (np.abs(y) <= sy)
        cand, x, y = cand[on_block], x[on_block], y[on_block]
        crack, s, u, _ = specimen.nearest(np.column_stack([x, y]))
        for i in range(specimen.n_cracks):
            m = (crack == i) & (s >= 0.0) & (s <= specimen.length(i))
            if not m.any():
                continue
            Wi = np.maximum(specimen.width(i, s[m]), nozzle)
            wt = 1.0 - (2.0 * u[m] / Wi) ** 2
            keep = wt > 0
            flats.append(cand[m][keep])
            bins.append(gr.offsets[i] + np.minimum((s[m][keep] / _BIN).astype(np.int64),
                                                   _n_bins(specimen, i) - 1))
            weights.append(wt[keep])
    out = (np.concatenate(flats), np.concatenate(bins), np.concatenate(weights))
    gr.beads[nozzle] = out
    return out


def _groove_thickness(gr: _Grooves, volume: np.ndarray, cell: float) -> np.ndarray:
    """Fill thickness (G,) on the groove cells holding ``min(volume, capacity)`` per bin,
    levelled: each bin's material lies between the floor and a flat level L."""
    area = cell * cell
    held = np.minimum(volume, gr.capacity)
    thick = np.zeros(len(gr.flat))
    full = held[gr.bin] >= gr.capacity[gr.bin]
    thick[full] = -gr.g[full]
    partial_bins = (held > 0) & (held < gr.capacity)
    sel = partial_bins[gr.bin]
    if sel.any():
        g, b = gr.g[sel], gr.bin[sel]
        n = len(gr.capacity)
        lo = np.full(n, float(g.min()))
        hi = np.zeros(n)
        for _ in range(_BISECT):
            mid = 0.5 * (lo + hi)
            vol = np.bincount(b, np.maximum(mid[b] - g, 0.0), minlength=n) * area
            over = vol > held
            hi = np.where(over, mid, hi)
            lo = np.where(over, lo, mid)
        thick[sel] = np.maximum(0.5 * (lo + hi)[b] - g, 0.0)
    # exact in volume: scale each bin to what it holds
    got = np.bincount(gr.bin, thick, minlength=len(gr.capacity)) * area
    scale = np.divide(held, got, out=np.zeros_like(held), where=got > 0)
    return thick * scale[gr.bin]


def _is_real(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def deposit(specimen: Specimen, heightfield: Heightfield, trajectory: Trajectory, *,
            T_base_specimen, extruder, nozzle_diameter: float, rng: np.random.Generator,
            dt: float = 0.002, yield_length: float = YIELD_LENGTH,
            ripple: float = 0.0, ripple_time: float = 2.0,
            starve: tuple[int, float] | None = None) -> Deposit:
    """Run ``trajectory`` with the extruder over ``specimen`` and lay the material down.

    Parameters
    ----------
    specimen : Specimen
        The block and its grooves (exact truth).
    heightfield : Heightfield
        ``specimen.heightfield(...)``, possibly already filled by an earlier pass (added to).
    trajectory : Trajectory
        TCP positions (N, 3) in the robot base frame, m, and the extruder's commands.
    T_base_specimen : (4, 4) array
        Pose of the specimen frame in the robot base frame.
    extruder : crackfill.station.Extruder
        ``flow`` (m^3/s), ``flow_cv``, ``lag`` and ``dead_time`` (s).
    nozzle_diameter : float
        Diameter of the footprint, m (the station's ``tool.nozzle_diameter``).
    rng : numpy.random.Generator
        Draws this run's flow ``Q_run`` (one standard normal).
    dt : float
        Time step, s.
    yield_length : float
        ``tau_y / (rho g)`` of the paste, m (default :data:`YIELD_LENGTH`): how far paste
        beside the grooves slumps; ``math.inf`` keeps it where it lands.
    ripple, ripple_time : float
        Coefficient of variation (0: none) and correlation time (s) of the flow's slow
        wander within the run (pump pulsation, air in the paste): the flow is multiplied by
        ``max(0, 1 + ripple * x(t))`` with ``x`` a unit Ornstein-Uhlenbeck process drawn from
        ``rng`` after ``Q_run``.
    starve : (int, float), optional
        ``(k, f)``: during the ``k``-th stroke (its ``k``-th switch on, 0 the first, to the
        next switch off) the extruder drives only ``f`` of its flow: a partial clog.

    Returns
    -------
    Deposit
        The filled heightfield, the volume balance (m^3) and the flow history.

    Raises
    ------
    CrackfillError
        For a bad transform, a non-positive nozzle diameter, time step or yield length, or a
        heightfield that does not belong to the specimen.
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError("rng must be a numpy.random.Generator (numpy.random.default_rng(seed))")
    if not (_is_real(nozzle_diameter) and math.isfinite(nozzle_diameter)
            and nozzle_diameter > 0):
        raise CrackfillError(f"deposit: nozzle_diameter = {nozzle_diameter!r} m; give the "
                             "nozzle bore in m, > 0 (the station's tool.nozzle_diameter)")
    if not (_is_real(dt) and math.isfinite(dt) and dt > 0):
        raise CrackfillError(f"deposit: dt = {dt!r} s; give a time step > 0 (0.002 is the "
                             "UR's 500 Hz)")
    if not (_is_real(yield_length) and yield_length > 0 and not math.isnan(yield_length)):
        raise CrackfillError(f"deposit: yield_length = {yield_length!r} m; give tau_y / (rho g) "
                             "in m, > 0 (math.inf: no slumping)")
    try:
        T_base_specimen = check_transform(T_base_specimen, "T_base_specimen")
    except ValueError as exc:
        raise CrackfillError(f"deposit: {exc}") from None
    if heightfield.crack.shape != heightfield.z.shape:
        raise CrackfillError("deposit: the heightfield's crack map and height grid differ in "
                             "shape; pass a heightfield built by Specimen.heightfield")
    if len(trajectory.t) == 0:
        raise CrackfillError("deposit: the trajectory has no samples")

    nozzle_diameter, dt = float(nozzle_diameter), float(dt)
    flow = float(extruder.flow)
    q_run = max(flow * (1.0 + float(extruder.flow_cv) * float(rng.standard_normal())),
                _Q_FLOOR * flow)
    t, q, dV = _flow(trajectory, q_run, float(extruder.dead_time), float(extruder.lag), dt,
                     starve)
    if not (_is_real(ripple) and 0.0 <= ripple < 1.0 and _is_real(ripple_time)
            and ripple_time > 0):
        raise CrackfillError(f"deposit: ripple = {ripple!r}, ripple_time = {ripple_time!r}: give "
                             "a coefficient of variation in [0, 1) and a time > 0 s")
    if ripple > 0:
        factor = _wander(len(t), dt, float(ripple), float(ripple_time), rng)
        q = q * factor
        dV = dV * 0.5 * (factor[:-1] + factor[1:])
    deposited = float(dV.sum())

    # nozzle xy in the specimen frame at the middle of each step
    P = apply(invert(T_base_specimen), trajectory.P_base_tcp)
    mid = t[:-1] + 0.5 * dt
    x = np.interp(mid, trajectory.t, P[:, 0])
    y = np.interp(mid, trajectory.t, P[:, 1])

    hf = heightfield
    cell = hf.cell
    area = cell * cell
    gr = _grooves(specimen, hf)
    n_bins = len(gr.capacity)
    fill = (np.zeros(hf.shape) if hf.fill is None else hf.fill.astype(float))
    flat_fill = fill.reshape(-1)
    old_in_bins = np.bincount(gr.bin, flat_fill[gr.flat], minlength=n_bins) * area
    flat_fill[gr.flat] = 0.0             # the grooves' content is solved again below

    landed, off = _land(hf, x, y, dV, 0.5 * nozzle_diameter)
    new_in_bins = np.zeros(n_bins)
    on_surface = 0.0
    if landed is not None:
        r0, c0, window = landed
        r1, c1 = r0 + window.shape[0], c0 + window.shape[1]
        bin_w = gr.bin_map[r0:r1, c0:c1]
        groove = bin_w >= 0
        new_in_bins = np.bincount(bin_w[groove], window[groove], minlength=n_bins)
        xs, ys = hf.coords()
        sx, sy = specimen.size[:2] / 2
        on_block = (np.abs(ys[r0:r1])[:, None] <= sy) & (np.abs(xs[c0:c1])[None, :] <= sx)
        beside = np.where(groove, 0.0, window)
        table = np.where(on_block, 0.0, beside)
        off += float(table.sum())
        fill[r0:r1, c0:c1] += table / area
        surface = np.where(on_block, beside, 0.0)
        if math.isinf(yield_length) or not surface.any():
            on_surface = float(surface.sum())
            fill[r0:r1, c0:c1] += surface / area
        else:
            on_surface = 0.0
            for s0, t0, rest, fell, into_grooves, beyond in slump_surface(
                    specimen, hf, gr, surface / area, (r0, c0), float(yield_length)):
                s1, t1 = s0 + rest.shape[0], t0 + rest.shape[1]
                fill[s0:s1, t0:t1] += rest + fell
                on_surface += float(rest.sum()) * area
                off += float(fell.sum()) * area + beyond
                new_in_bins = new_in_bins + into_grooves

    total = old_in_bins + new_in_bins
    flat_fill[gr.flat] += _groove_thickness(gr, total, cell)
    held_before = float(np.minimum(old_in_bins, gr.capacity).sum())
    held_after = float(np.minimum(total, gr.capacity).sum())
    excess = total - np.minimum(total, gr.capacity)
    if np.any(excess > 0):
        b_flat, b_bin, b_weight = _bead_cells(specimen, hf, gr, nozzle_diameter)
        wsum = np.bincount(b_bin, b_weight, minlength=n_bins)
        ok = wsum > 0
        per_weight = np.divide(excess, wsum * area, out=np.zeros(n_bins), where=ok)
        np.add.at(flat_fill, b_flat, b_weight * per_weight[b_bin])
        stray = excess * ~ok                 # no bead cell: lay it evenly on the groove cells
        if np.any(stray > 0):
            count = np.bincount(gr.bin, minlength=n_bins)
            flat_fill[gr.flat] += (np.divide(stray, count * area, out=np.zeros(n_bins),
                                             where=count > 0))[gr.bin]
    in_grooves = held_after - held_before
    above = float(new_in_bins.sum()) - in_grooves
    return Deposit(
        heightfield=hf.with_fill(np.maximum(fill, 0.0)),
        deposited_volume=deposited,
        volume_in_grooves=in_grooves,
        volume_above_grooves=above,
        volume_on_surface=on_surface,
        volume_off_specimen=off,
        q_run=q_run,
        t=t,
        q=q,
    )
