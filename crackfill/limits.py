"""The robot's limits along a process path: TCP and joint speeds, acceleration, blend
radii and their curvature, the movej peak speed. The lowest limit wins; the planner
(:mod:`crackfill.plan`) and the flow matching (:mod:`crackfill.flowmatch`) use these."""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from crackfill.kinematics import jacobian_many
from crackfill.motion_items import Move
from crackfill.motion_paths import BLEND_CENTRIPETAL

__all__ = ["MIN_SPACING", "BLEND_FRACTION", "BLEND_TURN_MAX", "BLEND_SPEED_MIN",
           "BLEND_DEVIATION_MAX", "JOINT_SPEED_MARGIN", "MOVEJ_TCP_MARGIN",
           "joint_speed_limit", "turn_angles", "limited_speeds", "min_blend", "movej_peak_speed"]


#: Consecutive waypoints closer than this (m) are one point.
MIN_SPACING = 1e-5


#: A blend radius is at most this fraction of the shorter segment beside its point (UR
#: refuses overlapping blends; FACTS.md advises 40-50 %).
BLEND_FRACTION = 0.4


#: Corners turning more than this are not blended: the robot stops there (a wide blend
#: would cut the corner of the crack, a narrow one would slow the robot to a crawl). 100 deg:
#: a zig-zag's 80-90 deg corners pass blended within BLEND_DEVIATION_MAX at ~28 mm/s, where
#: a stop heaped paste on each apex (hard zigzag seeds 0-2: eps 0.105 -> 0.10 with
#: plan._clear_corners; fork_off_curve 0.103 -> 0.088 from its 30-60 deg bends).
BLEND_TURN_MAX = math.radians(100.0)


#: No blend where either adjacent move is slower than this (blends at 1-5 mm/s have been
#: reported to spike the TCP speed, FACTS.md).
BLEND_SPEED_MIN = 0.005


#: The arc of a blend passes at most this far from its corner point, m (the crack's own
#: corner is followed within 1 mm: the laser's points are ~0.1 mm off its centreline).
BLEND_DEVIATION_MAX = 0.8e-3


#: Joint speeds are checked at the waypoints; between them they may be a little higher, so
#: the planner keeps them below this fraction of each limit.
JOINT_SPEED_MARGIN = 0.9


def joint_speed_limit(Q, poses, T_flange_tcp, dh, joint_max) -> np.ndarray:
    """Highest TCP speed (n-1,) on each segment that keeps every joint below its limit
    (times JOINT_SPEED_MARGIN), from the Jacobian at both ends of the segment."""
    J, T_flange = jacobian_many(Q, dh=dh)
    P = poses[:, :3, 3]
    d = np.diff(P, axis=0)
    ds = np.linalg.norm(d, axis=1)
    u = d / ds[:, None]
    R = poses[:, :3, :3]
    w = Rotation.from_matrix(R[1:] @ np.transpose(R[:-1], (0, 2, 1))).as_rotvec() / ds[:, None]
    limit = np.full(len(ds), np.inf)
    jmax = np.asarray(joint_max) * JOINT_SPEED_MARGIN
    for end in (slice(None, -1), slice(1, None)):
        r = P[end] - T_flange[end][:, :3, 3]          # flange origin -> TCP, base frame
        twist = np.concatenate([u - np.cross(w, r), w], axis=1)
        Je = J[end]
        well = np.abs(np.linalg.det(Je)) > 1e-12
        rate = np.full((len(ds), 6), np.inf)
        if well.any():
            rate[well] = np.abs(np.linalg.solve(Je[well], twist[well][:, :, None])[:, :, 0])
        with np.errstate(divide="ignore"):
            limit = np.minimum(limit, np.min(jmax / rate, axis=1))
    return limit


def _accel_limit(v: np.ndarray, ds: np.ndarray, a: float, stop: np.ndarray) -> np.ndarray:
    """Segment speeds (n-1,) the acceleration ``a`` can follow.

    Segment speeds are reached at the segments' middles: between neighbouring segments v^2
    changes by at most ``2 a`` times the distance between their middles, and next to a point
    where the robot stops (``stop``, (n,)) a segment's v^2 is at most ``2 a`` half its length.
    Forward and backward passes.
    """
    v2 = v ** 2
    near_stop = stop[:-1] | stop[1:]
    v2 = np.where(near_stop, np.minimum(v2, a * ds), v2)
    budget = a * (ds[:-1] + ds[1:])                  # 2 a (ds_i + ds_{i+1}) / 2
    free = ~stop[1:-1]
    for i in range(1, len(v2)):
        if free[i - 1]:
            v2[i] = min(v2[i], v2[i - 1] + budget[i - 1])
    for i in range(len(v2) - 2, -1, -1):
        if free[i]:
            v2[i] = min(v2[i], v2[i + 1] + budget[i])
    return np.sqrt(v2)


def turn_angles(P: np.ndarray) -> np.ndarray:
    """Turning angle (n,) of the path at each point (0 at the ends)."""
    d = np.diff(P, axis=0)
    u = d / np.linalg.norm(d, axis=1, keepdims=True)
    phi = np.zeros(len(P))
    phi[1:-1] = np.arccos(np.clip(np.sum(u[:-1] * u[1:], axis=1), -1.0, 1.0))
    return phi


def _blends(phi: np.ndarray, ds: np.ndarray, v: np.ndarray,
            r_cap: np.ndarray | None = None) -> np.ndarray:
    """Blend radius (n,) at each point (module constants BLEND_*), at most ``r_cap``."""
    r = np.zeros(len(phi))
    if len(phi) < 3:
        return r
    inner = slice(1, -1)
    shorter = np.minimum(ds[:-1], ds[1:])
    with np.errstate(divide="ignore"):
        deviation = np.where(phi[inner] > 1e-9, BLEND_DEVIATION_MAX / np.tan(phi[inner] / 4),
                             np.inf)
    r[inner] = np.minimum(BLEND_FRACTION * shorter, deviation)
    if r_cap is not None:
        r[inner] = np.minimum(r[inner], r_cap[inner])
    slow = np.minimum(v[:-1], v[1:]) < BLEND_SPEED_MIN
    r[inner] = np.where((phi[inner] > BLEND_TURN_MAX) | slow, 0.0, r[inner])
    return r


def _turn_caps(phi: np.ndarray, r: np.ndarray, a: float) -> np.ndarray:
    """Highest segment speeds (n-1,) that keep each blend's centripetal acceleration within
    what :mod:`crackfill.motion` allows (BLEND_CENTRIPETAL * a)."""
    cap_point = np.full(len(phi), np.inf)
    arc = (r > 0) & (phi > 1e-7)
    radius = r[arc] / np.tan(phi[arc] / 2)
    cap_point[arc] = np.sqrt(BLEND_CENTRIPETAL * a * radius)
    return np.minimum(cap_point[:-1], cap_point[1:])


def limited_speeds(v_want: np.ndarray, P: np.ndarray, ds: np.ndarray, a: float,
                   r_cap: np.ndarray | None = None):
    """Segment speeds, blend radii (each at most ``r_cap``) and stop points, consistent with
    each other."""
    phi = turn_angles(P)
    n = len(P)
    stop = np.zeros(n, dtype=bool)
    stop[[0, -1]] = True
    caps = np.full(n - 1, np.inf)
    for _ in range(n + 2):             # stops only grow and caps only fall: it settles
        v = _accel_limit(np.minimum(v_want, caps), ds, a, stop)
        r = _blends(phi, ds, v, r_cap)
        new_stop = stop | (r == 0)
        new_stop[[0, -1]] = True
        new_caps = np.minimum(caps, _turn_caps(phi, np.where(new_stop, 0.0, r), a))
        if np.array_equal(new_stop, stop) and np.array_equal(new_caps, caps):
            break
        stop, caps = new_stop, new_caps
    r = np.where(stop, 0.0, r)
    return v, r, stop


def min_blend(phi: float, v: float, a: float) -> float:
    """Smallest blend radius (m) at a corner turning ``phi`` that speed ``v`` passes within
    the centripetal limit of :mod:`crackfill.motion` (20 % to spare; MIN_SPACING if
    straight)."""
    return max(MIN_SPACING, 1.2 * v * v * math.tan(phi / 2) / (BLEND_CENTRIPETAL * a))


#: movej moves are slowed until their peak TCP speed is below this fraction of the limit.
MOVEJ_TCP_MARGIN = 0.9


def movej_peak_speed(items, motion) -> float:
    """Highest TCP speed (m/s) during the movej items of a timed program."""
    peak = 0.0
    for item, (t0, t1) in zip(items, motion.spans):
        if isinstance(item, Move) and item.kind == "movej" and t1 > t0:
            inside = (motion.t >= t0) & (motion.t <= t1)
            if inside.any():
                peak = max(peak, float(motion.speed[inside].max()))
    return peak
