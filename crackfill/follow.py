"""The laser follows the crack where the camera's route is not enough: to its tips, through
junctions and round sharp corners (called by :func:`crackfill.pipeline.scan_and_refine`
after each pass of :func:`crackfill.refine.refine`).

* :func:`straighten`: a point whose line crossed two grooves (a fork's merged groove, both
  legs of a sharp corner) follows its own crack;
* :func:`drop_reversals`: a stroke never turns back on itself;
* :func:`crackfill.walk.extend_to_tips`: the laser walks on past every stroke end that is
  not at a junction until the groove ends;
* :func:`follow_corners`: a stroke runs into each sharp corner of its crack, not across it;
* :func:`crackfill.walk.join_at_junctions`: a stroke that ends at a junction ends on the
  centreline of the stroke that passes through it;
* :func:`lay_sections_once`: each point keeps the share of its section that lies nearer its
  own stretch of path than any other (a junction, a crossing, a sharp corner's other leg).

The two walks past a stroke's ends are in :mod:`crackfill.walk`, the rest here. What each
measured against the simulator's truth is in docs/whole_crack.md.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from crackfill import geometry
from crackfill.refine import AGREE, JUNCTION_RADIUS, RefinedStroke, measure, scan_pose, tangents
from crackfill.sensors import LaserProfile
from crackfill.station import Station
from crackfill.walk import NODE_AGREE, _groove_under, _take

__all__ = ["straighten", "drop_reversals", "follow_corners", "lay_sections_once",
           "REVERSAL_TURN"]


#: A stroke turns back on itself where consecutive segments turn by more than this (deg):
#: sharper than any corner a crack has between two waypoints (a zig-zag's ~80 deg turns pass).
REVERSAL_TURN = 120.0


def drop_reversals(refined: list[RefinedStroke]) -> list[RefinedStroke]:
    """Strokes that never turn back on themselves: where the path turns by more than
    :data:`REVERSAL_TURN` at a point (a point aimed at the wrong groove near a junction or a
    corner, then back: the bead would be laid twice there), the one of that point and its two
    neighbours whose removal shortens the path most is dropped, until none is left."""
    limit = np.cos(np.radians(REVERSAL_TURN))
    out = []
    for r in refined:
        keep = list(range(len(r.points)))
        while len(keep) >= 3:
            P = r.points[keep]
            a, b = P[1:-1] - P[:-2], P[2:] - P[1:-1]
            cos = np.einsum("ij,ij->i", a, b) / np.maximum(
                np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-18)
            bad = np.flatnonzero(cos < limit)
            if not len(bad):
                break
            i = int(bad[0]) + 1                      # the point where the path turns back

            def saving(j):
                if j == 0 or j == len(P) - 1:        # an end: drop it, nothing to rejoin
                    return float(np.linalg.norm(P[j] - P[1 if j == 0 else j - 1]))
                return float(np.linalg.norm(P[j] - P[j - 1]) + np.linalg.norm(P[j + 1] - P[j])
                             - np.linalg.norm(P[j + 1] - P[j - 1]))

            drop = max((i - 1, i, i + 1), key=saving)
            del keep[drop]
        out.append(r if len(keep) == len(r.points) else _take(r, np.array(keep)))
    return out


#: Measured points on each side whose widths are a point's local reference in
#: :func:`straighten`.
STRAIGHTEN_WINDOW = 4


def straighten(refined: list[RefinedStroke], sensors, station: Station,
               junctions) -> list[RefinedStroke]:
    """Strokes whose points follow their own crack where the line crossed two grooves.

    At a fork the two grooves merge into one wider one, and at a sharp corner a line across
    the camera's tangent (the bisector there) runs along both legs: the profile shows one
    feature wider than the crack, whose centre lies between the arms or legs (a stroke that
    runs 5-10 mm up a branch and back, or cuts a corner and doubles back) and whose area
    holds both sections. A measured point wider than its reference by more than
    :data:`AGREE` (:data:`NODE_AGREE` near a junction) is such a point; its reference is its
    own arm's width near a junction
    (``junctions`` (J, 3), within :data:`JUNCTION_RADIUS`: the nearest measured point along
    the stroke outside that radius), elsewhere the median of the :data:`STRAIGHTEN_WINDOW`
    measured points on each side. Like a failed point it takes the RGB-D point moved by its
    neighbours' laser correction (the camera's error is nearly a rigid shift, and the
    skeleton follows a corner) and its neighbours' section (near a junction: its arm's).
    Near a junction, such a point and a failed one with measured points of its own arm on
    both sides (a stroke through a node) lie on the quadratic through
    :data:`BRIDGE_POINTS` of them on each side (:func:`_bridge`); any other is scanned again there (``sensors`` has
    ``profile(T_base_flange)``): where the line still crosses both arms, the edge of the
    merged feature on the side of the aim belongs to this arm alone, and the centre lies half
    the arm's width inside it.
    """
    junctions = np.asarray(junctions, dtype=float).reshape(-1, 3)
    out, q = [], np.asarray(station.robot.home, dtype=float)
    for r in refined:
        n = len(r.points)
        idx = np.arange(n)
        near = (np.min(np.linalg.norm(r.points[:, None] - junctions[None], axis=2), axis=1)
                <= JUNCTION_RADIUS) if len(junctions) else np.zeros(n, bool)
        has_origin = np.isfinite(r.rgbd_points).all(axis=1)
        w = np.where(r.measured & np.isfinite(r.width), r.width, np.nan)
        reference = np.full(n, np.nan)
        for i in idx:
            side = np.concatenate([w[max(0, i - STRAIGHTEN_WINDOW):i],
                                   w[i + 1:i + 1 + STRAIGHTEN_WINDOW]])
            if np.isfinite(side).any():
                reference[i] = np.nanmedian(side)
        # an arm's own width: a measured point outside the junction's radius that agrees
        # with its neighbours (not one whose line ran along the other crack)
        plain = ~(np.nan_to_num(w) > (1 + AGREE) * np.nan_to_num(reference, nan=np.inf))
        own = np.flatnonzero(np.isfinite(w) & ~near & plain)
        arm = own[np.argmin(np.abs(idx[:, None] - own[None]), axis=1)] if len(own) else None
        if arm is not None:
            reference[near] = w[arm[near]]
        agree = np.where(near, NODE_AGREE, AGREE)
        merged = (r.measured & has_origin & np.isfinite(reference)
                  & (np.nan_to_num(r.width) > (1 + agree) * reference))
        # near a junction a line that sees the other groove beside its own can also read
        # its own narrower (the surface line fitted across both): its arm's section
        narrow = (r.measured & near & np.isfinite(reference)
                  & (np.nan_to_num(r.width, nan=np.inf) < (1 - NODE_AGREE) * reference))
        # near a junction a point inside another stroke's band measured that crack, not
        # its own (a line aimed at the wrong groove): no anchor for the curve through it
        theirs = near & np.any([_in_band(r.points, o) for o in refined if o is not r]
                               or [np.zeros(n, bool)], axis=0)
        good = r.measured & has_origin & ~merged & ~theirs
        if not (merged | narrow | (near & ~good)).any() or not good.any():
            out.append(r)
            continue
        points, area, width = r.points.copy(), r.area.copy(), r.width.copy()
        correction = r.points[good] - r.rgbd_points[good]
        for axis in range(3):
            points[merged, axis] = r.rgbd_points[merged, axis] + np.interp(
                idx[merged], idx[good], correction[:, axis])
        area[merged] = np.interp(idx[merged], idx[good], r.area[good])
        width[merged] = reference[merged]
        if arm is not None:
            at_node = (merged & near) | narrow
            area[at_node] = r.area[arm[at_node]]
            width[narrow] = reference[narrow]
        # Through a node the crack runs on smoothly: a point there whose line crossed two
        # grooves, or failed, lies on the curve through its own arm's measured points on
        # both sides (the other groove's edge or the neighbours' correction can be mm off).
        bridged = _bridge(points, near & ~good, good)
        t = tangents(points)
        for i in np.flatnonzero(merged & near & ~bridged):
            T, q = scan_pose(points[i], r.normals[i], t[i], station, q,
                              f"junction scan of point {i}")
            m, centre, _ = measure(sensors.profile(T), station)
            if not m.ok:
                continue                  # keep the corrected RGB-D point
            if m.width <= (1 + AGREE) * width[i]:
                points[i] = centre
                continue
            # the merged feature's edge nearer the aim is this arm's own
            c = min((m.left_x + width[i] / 2, m.right_x - width[i] / 2), key=abs)
            z = m.centre_z + m.surface_slope * (c - m.centre_x)
            points[i] = geometry.apply(T @ station.tool.T_flange_laser, np.array([c, 0.0, z]))
        reasons = tuple(
            (f"the line crossed two grooves ({r.width[i] * 1e3:.1f} mm wide, "
             f"{reference[i] * 1e3:.1f} mm expected): "
             + ("on the curve through its arm's measured points, its arm's section"
                if bridged[i] else "aimed again and centred on its own arm's edge, its arm's "
                "section" if near[i] else "the RGB-D point moved by the neighbours' "
                "correction, their section")) if merged[i] else
            (f"{why} (through a junction: on the curve through its arm's measured points)"
             if bridged[i] else
             f"narrower than its arm near a junction ({r.width[i] * 1e3:.1f} mm, "
             f"{reference[i] * 1e3:.1f} mm expected): its arm's section" if narrow[i] else why)
            for i, why in enumerate(r.reasons))
        out.append(RefinedStroke(points, r.rgbd_points, r.normals, area, width, r.depth,
                                 r.measured & ~merged, reasons, r.component))
    return out


#: A stroke turns at a corner where consecutive segments turn by more than this (deg).
CORNER_TURN = 25.0
#: Measured points of each leg that :func:`follow_corners` fits the leg's line to.
CORNER_LEG = 3
#: A leg is straight when its points lie within this distance (m) of its fitted line.
CORNER_STRAIGHT = 0.4e-3
#: The legs' lines meet at most this far (m) from the last point of each leg.
CORNER_REACH = 0.012


def follow_corners(refined: list[RefinedStroke], sensors, station: Station) -> list[RefinedStroke]:
    """Strokes that run into each sharp corner of their crack and out of it along its legs.

    Waypoints 5 mm apart straddle a sharp corner (a zig-zag's ~100 deg turns): the segment
    between the last point of one leg and the first of the next cuts the apex by 3-4 mm,
    and a point whose line crossed both legs lies between them. Where the stroke turns by
    more than :data:`CORNER_TURN` at a run of points, the :data:`CORNER_LEG` measured
    points of its own (no reason noted) on each side are fitted with a line each; when both
    legs are straight (within :data:`CORNER_STRAIGHT`) and their lines meet within
    :data:`CORNER_REACH` of both, and the laser aimed there (its line across the first leg)
    still has the groove under its middle (a rounded corner whose lines meet off the
    crack keeps its points), the points between the legs that lie on neither leg's line are
    dropped and the meeting point is put in, with its neighbours' section interpolated.
    ``sensors`` has ``profile(T_base_flange)``.
    """
    out, q = [], None
    limit = np.radians(CORNER_TURN)
    for k, r in enumerate(refined):
        start = 0
        while True:
            P = r.points
            if len(P) < 2 * CORNER_LEG + 1:
                break
            a, b = P[1:-1] - P[:-2], P[2:] - P[1:-1]
            cos = np.einsum("ij,ij->i", a, b) / np.maximum(
                np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-18)
            turning = np.flatnonzero(np.arccos(np.clip(cos, -1, 1)) > limit) + 1
            turning = turning[turning >= start]
            if not len(turning):
                break
            lo = hi = int(turning[0])
            for i in turning[1:]:                    # a run, a point's gap allowed
                if i - hi > 2:
                    break
                hi = int(i)
            start = hi + 1
            q = np.asarray(station.robot.home if q is None else q, dtype=float)
            r, q = _corner(r, lo, hi, sensors, station, q, f"stroke {k} point {lo}")
        out.append(r)
    return out


def _corner(r: RefinedStroke, lo: int, hi: int, sensors, station: Station, q, label: str):
    """``r`` with the corner that turns at points ``lo..hi`` put in (see
    :func:`follow_corners`), or unchanged. The apex lies before or after the first turning
    point: its first leg ends there, or one point earlier."""
    for end, start in ((lo, hi), (lo - 1, max(lo, hi - 1))):
        if end < 1:
            continue
        done, q = _corner_split(r, end, start, sensors, station, q, label)
        if done is not None:
            return done, q
    return r, q


def _corner_split(r: RefinedStroke, lo: int, hi: int, sensors, station: Station, q,
                  label: str):
    """``r`` with the corner put in whose first leg ends at or before point ``lo`` and whose
    second starts at or after ``hi`` (see :func:`follow_corners`), or None."""
    own = r.measured & np.array([not why for why in r.reasons])
    before = np.flatnonzero(own[:lo + 1])[-CORNER_LEG:]
    after = lo + 1 + np.flatnonzero(own[lo + 1:])
    after = after[after >= hi][:CORNER_LEG]
    if len(before) < 2 or len(after) < 2 or before[-1] >= after[0]:
        return None, q
    n = r.normals[before[-1]]
    lines = []
    for leg in (before, after):
        L = r.points[leg]
        centre = L.mean(axis=0)
        axis = np.linalg.svd(L - centre)[2][0]
        off = L - centre - np.outer((L - centre) @ axis, axis)
        if np.max(np.linalg.norm(off, axis=1)) > CORNER_STRAIGHT:
            return None, q                         # a curve, not two straight legs
        lines.append((centre, axis))
    (c1, d1), (c2, d2) = lines
    d1 = d1 if np.dot(d1, r.points[before[-1]] - r.points[before[0]]) >= 0 else -d1
    d2 = d2 if np.dot(d2, r.points[after[-1]] - r.points[after[0]]) >= 0 else -d2
    # the lines' meeting point in the surface plane: c1 + s d1 = c2 + t d2
    e = np.cross(n, d1)
    denom = float(np.dot(d2, e))
    if abs(denom) < np.sin(np.radians(CORNER_TURN)):
        return None, q                             # too shallow a turn to place an apex
    t = float(np.dot(c1 - c2, e)) / denom
    apex = c2 + t * d2
    # the apex lies in the gap the legs leave: within CORNER_REACH of both their ends, or
    # within the gap's own length where a point between them was dropped (it crossed both)
    reach = max(CORNER_REACH, float(np.linalg.norm(r.points[after[0]] - r.points[before[-1]])))
    if (np.linalg.norm(apex - r.points[before[-1]]) > reach
            or np.linalg.norm(apex - r.points[after[0]]) > reach
            or np.dot(apex - r.points[before[-1]], d1) <= 0
            or np.dot(r.points[after[0]] - apex, d2) <= 0):
        return None, q
    widths = r.width[np.r_[before, after]]
    half = 0.5 * float(np.nanmedian(widths))
    depths = r.depth[np.r_[before, after]]
    depth = float(np.nanmedian(depths)) if np.isfinite(depths).any() else 1e-3
    T, q = scan_pose(apex, n, d1, station, q, f"corner check of {label}")
    if not _groove_under(sensors.profile(T), half, depth):
        return None, q
    # the points between the legs: kept where they lie on a leg's line, before the apex on
    # the first, after it on the second
    keep = []
    for i in range(before[-1] + 1, after[0]):
        p = r.points[i]
        on1 = (np.linalg.norm(np.cross(p - c1, d1)) <= CORNER_STRAIGHT
               and np.dot(apex - p, d1) > 0)
        on2 = (np.linalg.norm(np.cross(p - c2, d2)) <= CORNER_STRAIGHT
               and np.dot(p - apex, d2) > 0)
        if on1 or on2:
            keep.append((0 if on1 else 1, i))
    first = [i for side, i in keep if side == 0]
    second = [i for side, i in keep if side == 1]
    head, tail = _take(r, np.r_[np.arange(before[-1] + 1), first].astype(int)), \
        _take(r, np.r_[second, np.arange(after[0], len(r.points))].astype(int))
    j0, j1 = before[-1], after[0]
    w = 0.5
    section = [float((1 - w) * getattr(r, name)[j0] + w * getattr(r, name)[j1])
               for name in ("area", "width", "depth")]
    return RefinedStroke(
        np.vstack([head.points, apex, tail.points]),
        np.vstack([head.rgbd_points, np.full((1, 3), np.nan), tail.rgbd_points]),
        np.vstack([head.normals, n, tail.normals]),
        np.r_[head.area, section[0], tail.area], np.r_[head.width, section[1], tail.width],
        np.r_[head.depth, section[2], tail.depth], np.r_[head.measured, False, tail.measured],
        tuple(head.reasons) + ("a corner: where the lines of its two legs meet",)
        + tuple(tail.reasons), r.component), q


#: Measured points on each side of a gap that :func:`_bridge` fits its curve to.
BRIDGE_POINTS = 3


def _bridge(points: np.ndarray, todo: np.ndarray, good: np.ndarray) -> np.ndarray:
    """Move, in place, each point of ``todo`` (N,) bool that has ``good`` points on both
    sides along the stroke onto a quadratic in arc length fitted to the
    :data:`BRIDGE_POINTS` good points on each side of its gap (a straight crack stays
    straight, a curve keeps its curvature; a stroke through a node is smooth there by the
    route's rule). Returns which points were moved."""
    moved = np.zeros(len(points), bool)
    good_idx = np.flatnonzero(good)
    if len(good_idx) < 2:
        return moved
    # arc length along the good points; a point between two of them by its index
    s_good = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(points[good_idx], axis=0), axis=1))]
    for i in np.flatnonzero(todo):
        before, after = good_idx[good_idx < i], good_idx[good_idx > i]
        if not len(before) or not len(after):
            continue
        use = np.r_[before[-BRIDGE_POINTS:], after[:BRIDGE_POINTS]]
        where = np.searchsorted(good_idx, use)
        s_use = s_good[where]
        s_i = float(np.interp(i, good_idx, s_good))
        degree = 2 if len(use) >= 4 else 1
        for axis in range(3):
            c = np.polyfit(s_use - s_i, points[use, axis], degree)
            points[i, axis] = c[-1]
        moved[i] = True
    return moved


def lay_sections_once(refined: list[RefinedStroke], sensors,
                      station: Station) -> list[RefinedStroke]:
    """Strokes whose areas count every part of the groove once: at a junction, a crossing
    and a sharp corner.

    A point's laser line reaches across its own crack; near a fork it also crosses the other
    groove, near a sharp corner the other leg of the same crack, and the bead laid there
    would fill that part twice (the fork got two to five times its volume, each zig-zag
    apex +0.2 of its section). Here each part of the groove belongs to the nearest path:
    of a point's section only what lies nearer to its own two segments than to any other
    segment of its crack's strokes (its own stroke's other legs included) stays to fill.
    Points whose line (half the stroke's median measured width either side) reaches nearer
    to another segment are scanned again and keep that share of their measured section
    (the open area below their own surface point that lies nearest their own segments,
    over the section). Every stretch of groove is then laid by the stroke that runs along
    it; a straight or gently curved stretch (curvature radius above its half width) keeps
    its whole section. ``sensors`` has ``profile(T_base_flange)``.
    """
    out = []
    q = None
    for k, stroke in enumerate(refined):
        mates = [j for j, r in enumerate(refined) if r.component == stroke.component]
        segments = _segments([refined[j].points for j in mates])
        mine_k = mates.index(k)
        widths = stroke.width[np.isfinite(stroke.width)]
        half = 0.5 * float(np.median(widths)) if len(widths) else 0.0
        t = tangents(stroke.points)
        across = np.cross(stroke.normals, t)
        across /= np.maximum(np.linalg.norm(across, axis=1, keepdims=True), 1e-12)
        u = np.linspace(-half, half, 2 * _LINE_SAMPLES + 1)
        todo = [i for i in range(len(stroke.points))
                if not _own(stroke.points[i] + u[:, None] * across[i], segments, mine_k,
                            i).all()]
        if not todo:
            out.append(stroke)
            continue
        share = np.ones(len(stroke.points)) if stroke.share is None else stroke.share.copy()
        reasons = list(stroke.reasons)
        q = np.asarray(station.robot.home if q is None else q, dtype=float)
        for i in todo:
            T, q = scan_pose(stroke.points[i], stroke.normals[i], t[i], station, q,
                              f"section scan of stroke {k} point {i}")
            profile = sensors.profile(T)
            T_base_laser = T @ station.tool.T_flange_laser
            P = geometry.apply(T_base_laser, np.column_stack([profile.x, np.zeros_like(profile.x),
                                                               profile.z]))
            # the open area below this point's own surface (the refined point lies on it;
            # the line is square to its normal), across its stroke's width, that lies
            # nearest its own two segments, over the section it was to lay (the measured
            # one, or its neighbours' where its line saw two grooves merged): a line that
            # runs inside the other groove (a T's stem just off the node) has no surface of
            # its own to measure from
            surface = float(geometry.apply(geometry.invert(T_base_laser),
                                           stroke.points[i][None])[0, 2])
            within = np.abs(np.nan_to_num(profile.x, nan=np.inf)) <= half
            own = _owned_area(profile, surface, within & _own(P, segments, mine_k, i))
            share[i] *= min(own / stroke.area[i], 1.0) if stroke.area[i] > 0 else 1.0
            reasons[i] = (reasons[i] + " " if reasons[i] else "") + (
                f"({share[i]:.0%} of the section is this point's: the rest lies nearer "
                "another stretch of the crack)")
        out.append(dataclasses.replace(stroke, reasons=tuple(reasons), share=share))
    return out


#: Samples either side of a point's line in the geometric test of :func:`lay_sections_once`.
_LINE_SAMPLES = 10


def _segments(paths: list[np.ndarray]):
    """The segments of a crack's strokes: starts (M, 3), ends (M, 3), the path (M,) and the
    index (M,) of each; a one-point path is one segment of no length."""
    A, B, path, index = [], [], [], []
    for j, P in enumerate(paths):
        P = np.asarray(P, dtype=float).reshape(-1, 3)
        a, b = (P[:-1], P[1:]) if len(P) > 1 else (P, P)
        A.append(a)
        B.append(b)
        path.append(np.full(len(a), j))
        index.append(np.arange(len(a)))
    return np.concatenate(A), np.concatenate(B), np.concatenate(path), np.concatenate(index)


def _own(X: np.ndarray, segments, path: int, i: int) -> np.ndarray:
    """Which points (N, 3) lie at least as near point ``i``'s own two segments of path
    ``path`` as to any other segment (nearest over all of them, feet clamped to the
    segments)."""
    A, B, which, index = segments
    X = np.asarray(X, dtype=float).reshape(-1, 3)
    AB = B - A
    length2 = np.maximum(np.einsum("ij,ij->i", AB, AB), 1e-18)
    w = np.clip(np.einsum("nij,ij->ni", X[:, None] - A[None], AB) / length2, 0.0, 1.0)
    d = np.linalg.norm(X[:, None] - (A[None] + w[..., None] * AB[None]), axis=2)
    own = (which == path) & ((index == i - 1) | (index == i))
    best_own = np.where(own[None, :], d, np.inf).min(axis=1)
    return best_own <= d.min(axis=1) + 1e-9


def _in_band(P: np.ndarray, stroke: RefinedStroke) -> np.ndarray:
    """Which points (N, 3) lie within half the stroke's measured width of its polyline, with
    the foot on a segment (not past the polyline's ends)."""
    P = np.asarray(P, dtype=float).reshape(-1, 3)
    A, B = stroke.points[:-1], stroke.points[1:]
    if not len(A):
        return np.zeros(len(P), bool)
    AB = B - A
    length2 = np.maximum(np.einsum("ij,ij->i", AB, AB), 1e-18)
    u = np.einsum("nij,ij->ni", P[:, None] - A[None], AB) / length2
    foot = A[None] + np.clip(u, 0, 1)[..., None] * AB[None]
    d = np.linalg.norm(P[:, None] - foot, axis=2)
    # off the ends: the first segment before its start, the last one after its end
    d[:, 0] = np.where(u[:, 0] < 0, np.inf, d[:, 0])
    d[:, -1] = np.where(u[:, -1] > 1, np.inf, d[:, -1])
    widths = stroke.width[np.isfinite(stroke.width)]
    half = 0.5 * float(np.median(widths)) if len(widths) else 0.0
    return d.min(axis=1) <= half


def _owned_area(profile: LaserProfile, surface: float, mine: np.ndarray) -> float:
    """The open area (m^2) of a profile below the line ``z = surface`` (laser frame) where
    ``mine`` is True (its samples times their spacing)."""
    x, z = profile.x, profile.z
    valid = np.isfinite(x) & np.isfinite(z) & mine
    if valid.sum() < 2:
        return 0.0
    step = float(np.median(np.abs(np.diff(x[np.isfinite(x)]))))
    return float(np.clip(z[valid] - surface, 0.0, None).sum()) * step
