"""The maths of :mod:`crackfill.motion`'s time law: trapezoid speed profiles and the blended
path of a chain of linear moves.

``_trapezoids`` gives each piece's peak speed, ramp and cruise times and distances, and
``_ramp_s`` / ``_ramp_t`` the distance and speed at a time and the time at a distance along
one. A :class:`_Chain` holds the targets of linear moves travelled without a stop:
``_build_pieces`` cuts it into straight parts and blend arcs and finds the junction speeds
(a forward and a backward pass), ``_chain_positions`` samples it (with
``_chain_orientation``), and ``_chain_times`` gives when each move reaches its target and
enters its blend. :data:`BLEND_TANGENTIAL` and :data:`BLEND_CENTRIPETAL` are the blend's
shares of a move's acceleration. The model is stated in :mod:`crackfill.motion`'s doc.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = ["BLEND_TANGENTIAL", "BLEND_CENTRIPETAL", "time_to"]

#: Share of a move's acceleration used along the path in a blend, and the centripetal
#: acceleration allowed on the blend's arc (their squares add to 1).
BLEND_TANGENTIAL = 0.6
BLEND_CENTRIPETAL = 0.8

_MAX_TURN = math.radians(179.9)   # sharper corners cannot be blended
_COLLINEAR = 1e-7                 # rad: a blend this straight is a straight piece
_TINY = 1e-12                     # m: shorter is no length at all


# --------------------------------------------------------------------------------------------
# Trapezoids


def _trapezoids(length, v0, v1, vc, a):
    """Per piece: peak speed, accel/cruise/decel times and distances (arrays in, arrays out)."""
    length = np.maximum(length, 0.0)
    peak = np.sqrt(np.maximum(a * length + 0.5 * (v0 ** 2 + v1 ** 2), 0.0))
    vp = np.maximum(np.minimum(vc, peak), np.maximum(v0, v1))
    d1 = (vp ** 2 - v0 ** 2) / (2 * a)
    d3 = (vp ** 2 - v1 ** 2) / (2 * a)
    over = d1 + d3 - length
    # rounding: the ramps may overrun the piece by ~1e-16 m
    fix = over > 0
    d1 = np.where(fix, np.maximum(d1 - over / 2, 0.0), d1)
    d3 = np.where(fix, np.maximum(length - d1, 0.0), d3)
    d2 = np.maximum(length - d1 - d3, 0.0)
    t1 = (vp - v0) / a
    t3 = (vp - v1) / a
    t2 = np.divide(d2, vp, out=np.zeros_like(d2), where=vp > 0)
    return vp, t1, t2, t3, d1, d2


def _ramp_s(tau, v0, vp, a, t1, t2, d1, d2, length):
    """Distance and speed ``tau`` s into a trapezoid piece."""
    tau = np.maximum(tau, 0.0)
    s_acc = v0 * tau + 0.5 * a * tau ** 2
    s_cru = d1 + vp * (tau - t1)
    t3 = tau - t1 - t2
    s_dec = d1 + d2 + vp * t3 - 0.5 * a * t3 ** 2
    s = np.where(tau < t1, s_acc, np.where(tau < t1 + t2, s_cru, s_dec))
    v = np.where(tau < t1, v0 + a * tau, np.where(tau < t1 + t2, vp, vp - a * t3))
    return np.clip(s, 0.0, length), np.maximum(v, 0.0)


def _ramp_t(s, v0, vp, a, t1, t2, d1, d2):
    """Time at which a trapezoid piece has covered ``s``."""
    t_acc = (np.sqrt(np.maximum(v0 ** 2 + 2 * a * s, 0.0)) - v0) / a
    t_cru = t1 + np.divide(s - d1, vp, out=np.zeros_like(s), where=vp > 0)
    s3 = s - d1 - d2
    t_dec = t1 + t2 + (vp - np.sqrt(np.maximum(vp ** 2 - 2 * a * s3, 0.0))) / a
    return np.where(s <= d1, t_acc, np.where(s <= d1 + d2, t_cru, t_dec))


def time_to(distance: float, length: float, v: float, a: float) -> float:
    """Seconds a straight move of ``length`` from rest to rest, at ``v`` and ``a``, takes
    to cover its first ``distance`` (the law :func:`crackfill.motion.run_motion` times a
    ``movel`` by)."""
    vp, t1, t2, _, d1, d2 = _trapezoids(np.float64(length), 0.0, 0.0, v, a)
    return float(_ramp_t(np.float64(distance), 0.0, vp, a, t1, t2, d1, d2))


# --------------------------------------------------------------------------------------------
# Linear paths


def _slerp(R_a: np.ndarray, rotvec: np.ndarray, f: np.ndarray) -> np.ndarray:
    """``R_a[j] @ exp(f * rotvec[j])`` for per-sample rows."""
    return R_a @ Rotation.from_rotvec(rotvec * f[:, None]).as_matrix()


@dataclass
class _Chain:
    """A path through linear targets, travelled without a stop (see crackfill.motion)."""

    P: np.ndarray            # (n + 1, 3) start and targets
    R: np.ndarray            # (n + 1, 3, 3)
    v: np.ndarray            # (n,)
    a: np.ndarray            # (n,)
    r: np.ndarray            # (n,) blend at each target (last 0)
    pieces: dict = field(default_factory=dict)


def _build_pieces(ch: _Chain) -> None:
    """Geometry, speed limits and the trapezoid of every piece (straight parts and arcs)."""
    n = len(ch.v)
    d = np.diff(ch.P, axis=0)
    L = np.linalg.norm(d, axis=1)
    u = np.divide(d, L[:, None], out=np.zeros_like(d), where=L[:, None] > _TINY)
    r = ch.r.copy()
    r[-1] = 0.0
    if n > 1:
        r[:-1] = np.minimum(r[:-1], 0.5 * np.minimum(L[:-1], L[1:]))
    r_before = np.concatenate([[0.0], r[:-1]])
    m = 2 * n - 1                                   # piece 2j: straight of move j; 2j+1: blend
    kind = np.zeros(m, dtype=int)                   # 0 straight, 1 arc
    start = np.zeros((m, 3))
    direc = np.zeros((m, 3))
    centre = np.zeros((m, 3))
    e1 = np.zeros((m, 3))
    radius = np.zeros(m)
    length = np.zeros(m)
    cruise = np.zeros(m)
    acc = np.zeros(m)
    s_idx = np.arange(0, m, 2)
    start[s_idx] = ch.P[:-1] + r_before[:, None] * u
    direc[s_idx] = u
    length[s_idx] = np.maximum(L - r_before - r, 0.0)
    cruise[s_idx] = ch.v
    acc[s_idx] = ch.a
    if n > 1:
        b_idx = np.arange(1, m, 2)
        u_in, u_out = u[:-1], u[1:]
        rb = r[:-1]
        cos = np.clip(np.sum(u_in * u_out, axis=1), -1.0, 1.0)
        phi = np.arccos(cos)
        arc = phi > _COLLINEAR
        ab = BLEND_TANGENTIAL * np.minimum(ch.a[:-1], ch.a[1:])
        entry = ch.P[1:-1] - rb[:, None] * u_in
        rad = np.where(arc, rb / np.tan(np.where(arc, phi, 1.0) / 2), 0.0)
        normal = u_out - cos[:, None] * u_in
        nn = np.linalg.norm(normal, axis=1, keepdims=True)
        normal = np.divide(normal, nn, out=np.zeros_like(normal), where=nn > 0)
        kind[b_idx] = arc.astype(int)
        start[b_idx] = entry
        direc[b_idx] = u_in
        centre[b_idx] = entry + rad[:, None] * normal
        e1[b_idx] = -normal
        radius[b_idx] = rad
        length[b_idx] = np.where(arc, rad * phi, 2 * rb)
        v_turn = np.where(arc, np.sqrt(BLEND_CENTRIPETAL * np.minimum(ch.a[:-1], ch.a[1:])
                                       * rad), np.inf)
        cruise[b_idx] = np.minimum(np.maximum(ch.v[:-1], ch.v[1:]), v_turn)
        acc[b_idx] = ab
    # junction speeds: forward and backward passes, v^2 = C + cummin(J^2 - C)
    J = np.concatenate([[0.0], np.minimum(cruise[:-1], cruise[1:]), [0.0]]) ** 2
    work = 2 * acc * length
    C = np.concatenate([[0.0], np.cumsum(work)])
    w2 = C + np.minimum.accumulate(J - C)
    D = C[-1] - C
    w2 = np.minimum(w2, D + np.minimum.accumulate((w2 - D)[::-1])[::-1])
    w = np.sqrt(np.maximum(w2, 0.0))
    w[0] = w[-1] = 0.0
    v0, v1 = w[:-1], w[1:]
    vp, t1, t2, t3, d1, d2 = _trapezoids(length, v0, v1, cruise, acc)
    dur = t1 + t2 + t3
    t_start = np.concatenate([[0.0], np.cumsum(dur)])
    ch.pieces = dict(kind=kind, start=start, direc=direc, centre=centre, e1=e1, radius=radius,
                     length=length, acc=acc, v0=v0, vp=vp, t1=t1, t2=t2, d1=d1, d2=d2,
                     t_start=t_start, L=L, u=u, r=r, r_before=r_before)


def _chain_positions(ch: _Chain, tau: np.ndarray, orientation: bool):
    """Positions, speeds (and orientations) ``tau`` s after the chain starts."""
    p = ch.pieces
    total = p["t_start"][-1]
    tau = np.clip(tau, 0.0, total)
    k = np.clip(np.searchsorted(p["t_start"], tau, side="right") - 1, 0, len(p["length"]) - 1)
    s, v = _ramp_s(tau - p["t_start"][k], p["v0"][k], p["vp"][k], p["acc"][k], p["t1"][k],
                   p["t2"][k], p["d1"][k], p["d2"][k], p["length"][k])
    P = p["start"][k] + s[:, None] * p["direc"][k]
    arc = p["kind"][k] == 1
    if arc.any():
        ka, sa = k[arc], s[arc]
        R = p["radius"][ka]
        psi = sa / R
        P[arc] = (p["centre"][ka] + R[:, None] * (np.cos(psi)[:, None] * p["e1"][ka]
                                                  + np.sin(psi)[:, None] * p["direc"][ka]))
    end = tau >= total
    P[end] = ch.P[-1]
    v[end] = 0.0
    Rm = None
    if orientation:
        Rm = _chain_orientation(ch, k, s)
    return P, v, Rm


def _chain_orientation(ch: _Chain, k: np.ndarray, s: np.ndarray) -> np.ndarray:
    p = ch.pieces
    L, r, rb = p["L"], p["r"], p["r_before"]
    j = k // 2
    safe_L = np.where(L > _TINY, L, 1.0)
    straight = k % 2 == 0
    frac = np.where(straight, (rb[j] + s) / safe_L[j], 0.0)
    move = j.copy()
    if (~straight).any():
        b = ~straight
        jb = j[b]
        blen = np.where(p["length"][k[b]] > 0, p["length"][k[b]], 1.0)
        lam = s[b] / blen                              # 0..1 through the blend
        before = r[jb] / safe_L[jb]
        after = r[jb] / safe_L[np.minimum(jb + 1, len(L) - 1)]
        x = -before + lam * (before + after)           # < 0: still move jb, >= 0: move jb + 1
        move[b] = np.where(x < 0, jb, jb + 1)
        frac[b] = np.where(x < 0, 1.0 + x, x)
    frac = np.clip(frac, 0.0, 1.0)
    R_a = ch.R[:-1]
    rel = Rotation.from_matrix(np.transpose(R_a, (0, 2, 1)) @ ch.R[1:]).as_rotvec()
    return _slerp(R_a[move], rel[move], frac)


def _chain_times(ch: _Chain) -> tuple[np.ndarray, np.ndarray]:
    """Per move: the time it reaches its target (blend middle) and its blend-entry time."""
    p = ch.pieces
    n = len(ch.v)
    arrive = np.empty(n)
    entry = np.empty(n)
    s_end = p["t_start"][2 * np.arange(n) + 1]          # end of each straight piece
    entry[:] = s_end
    arrive[:] = s_end
    b = np.arange(1, 2 * n - 1, 2)
    if len(b):
        half = 0.5 * p["length"][b]
        mid = p["t_start"][b] + _ramp_t(half, p["v0"][b], p["vp"][b], p["acc"][b], p["t1"][b],
                                        p["t2"][b], p["d1"][b], p["d2"][b])
        blended = p["r"][:-1] > 0
        arrive[:-1] = np.where(blended, mid, arrive[:-1])
    return arrive, entry
