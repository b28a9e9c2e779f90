"""The laser walks on past a stroke's ends, where the camera's centreline stops short of a
tip or of a junction (called by :func:`crackfill.pipeline.scan_and_refine` beside
:mod:`crackfill.follow`'s follow-ups):

* :func:`extend_to_tips`: the laser walks on past every stroke end that is not at a
  junction until the groove ends;
* :func:`join_at_junctions`: a stroke that ends at a junction ends on the centreline of the
  stroke that passes through it.

``_groove_under`` (is the groove still under the line's middle?) also checks
:func:`crackfill.follow.follow_corners`' apexes; ``_take``, ``_head`` and ``_reversed`` cut
and turn a refined stroke. What each measured against the simulator's truth is in
docs/whole_crack.md.
"""

from __future__ import annotations

import warnings

import numpy as np

from crackfill.refine import JUNCTION_RADIUS, RefinedStroke, RefineWarning, measure, scan_pose
from crackfill.sensors import LaserProfile
from crackfill.station import Station

__all__ = ["extend_to_tips", "join_at_junctions", "JOIN_REACH", "TIP_STEP", "TIP_REACH",
           "TIP_INSET"]


#: Step (m) of the laser's walk along the crack past a stroke's end, looking for its tip.
TIP_STEP = 2.5e-3
#: How far (m) past a stroke's end the walk looks at most: the RGB-D skeleton stops about half
#: the crack's width short of a tip and the hand-eye error shifts it by 5-15 mm more, but the
#: camera can also miss a faint stretch of a crack that the laser still follows.
TIP_REACH = 0.15
#: A profile on the walk still sees the crack when its open area is at least this fraction
#: of the stroke end's (less is the texture, or another crack's edge).
TIP_MIN_AREA = 0.25
#: Halvings of the last step of the walk that place the tip (2.5 mm / 2**3 = 0.3 mm).
TIP_BISECT = 3
#: Points at a stroke's end that the walk measures again (see :func:`_walk_to_tip`).
TIP_BACK = 2
#: A stroke stops this many nozzle diameters short of the crack's measured end: the bead's
#: round footprint then covers the end wall's corners too (a stop one radius short leaves
#: the last 1-2 mm of a 9-12 mm wide groove partly open), and what lands past the end
#: slumps back into the groove.
TIP_INSET = 0.25


def extend_to_tips(refined: list[RefinedStroke], sensors, station: Station, *,
                   junctions=()) -> list[RefinedStroke]:
    """Strokes that reach the crack's own tips, measured with the laser.

    The camera's centreline stops short of a tip (a skeleton ends about half the crack's width
    inside it) and the hand-eye error shifts it along the crack, so a stroke that ends where
    the RGB-D waypoints end leaves the tip open. At each stroke end that is not at a
    junction (``junctions`` (J, 3): within :data:`JUNCTION_RADIUS` of one the other branch
    goes on), the laser walks on along the crack in steps of :data:`TIP_STEP`, its line across
    the crack's direction (which follows the crack as it curves), while the profile still
    finds the crack; the last step is halved :data:`TIP_BISECT` times to place the end of the
    groove. The stroke then ends the nozzle's radius short of that end (the bead's footprint
    reaches the end wall), extended by the measured points of the walk (kept
    ``path.waypoint_spacing`` apart) or shortened where its last points lay beyond.
    ``sensors`` has ``profile(T_base_flange)``. Points found on the walk have no RGB-D origin
    (``rgbd_points`` NaN).
    """
    junctions = np.asarray(junctions, dtype=float).reshape(-1, 3)
    out, q = [], None
    for k, stroke in enumerate(refined):
        for end in ("end", "start"):
            if len(stroke.points) < 2:
                break
            tip = stroke.points[-1] if end == "end" else stroke.points[0]
            if len(junctions) and np.min(np.linalg.norm(junctions - tip, axis=1)) <= JUNCTION_RADIUS:
                continue
            forward = stroke if end == "end" else _reversed(stroke)
            forward, q = _walk_to_tip(forward, sensors, station, q, f"stroke {k} {end}")
            stroke = forward if end == "end" else _reversed(forward)
        out.append(stroke)
    return out


#: Longest walk (m) from a stroke's last point of its own toward the stroke it joins at a
#: junction: the camera's node lands up to ~15 mm from the true one, the merged groove
#: around it is a crack width more.
JOIN_REACH = 0.04
#: Near a junction a line that grazes the other groove measures its own crack 1-2 mm off
#: and 10-20 % wider: there a point wider than its arm by this fraction crossed two grooves.
NODE_AGREE = 0.1


def join_at_junctions(refined: list[RefinedStroke], sensors, station: Station, *,
                      junctions=()) -> list[RefinedStroke]:
    """Strokes that end at a junction end on the centreline of the stroke they meet there.

    The route runs one stroke straight through a node of odd degree and ends another there
    (the stem of a T, the branch of a Y), at the point where the camera's node landed: up
    to ~15 mm from the true node, and its last points, whose lines crossed both grooves,
    are unsure. At each stroke end within :data:`JUNCTION_RADIUS` of a junction
    (``junctions`` (J, 3)) that another stroke of the same crack (the host) passes, the
    stroke is cut back to its last measured point of its own (measured, not crossing two
    grooves, its line clear of the host's groove), then the laser walks on from there along
    the crack (:data:`TIP_STEP`, at most :data:`JOIN_REACH`, following the measured centres)
    while it measures this crack alone; where the groove merges with the host's, the stroke
    goes straight on to where that line meets the host's centreline and ends there, the
    points between a waypoint spacing apart with the stroke's own section (the node is laid
    once: :func:`crackfill.follow.lay_sections_once` leaves each point only the share of its
    section nearer its own stretch of path, and the plan gives an end on another stroke no
    end blob).
    ``sensors`` has ``profile(T_base_flange)``. A stroke without such an end is unchanged.
    """
    junctions = np.asarray(junctions, dtype=float).reshape(-1, 3)
    out, q = list(refined), None
    for k in range(len(out)):
        for end in ("end", "start"):
            stroke = out[k]
            if len(stroke.points) < 2 or not len(junctions):
                break
            tip = stroke.points[-1] if end == "end" else stroke.points[0]
            if np.min(np.linalg.norm(junctions - tip, axis=1)) > JUNCTION_RADIUS:
                continue
            hosts = [j for j, r in enumerate(out) if j != k and r.component == stroke.component
                     and len(r.points) >= 2 and _distance_to(tip, r.points) <= JUNCTION_RADIUS]
            if not hosts:
                continue
            host = out[min(hosts, key=lambda j: _distance_to(tip, out[j].points))]
            forward = stroke if end == "end" else _reversed(stroke)
            q = np.asarray(station.robot.home if q is None else q, dtype=float)
            joined, q = _join(forward, host, sensors, station, q, f"stroke {k} {end}")
            out[k] = joined if end == "end" else _reversed(joined)
    return out


def _distance_to(P: np.ndarray, polyline: np.ndarray) -> float:
    """Distance (m) from a point to a polyline (M >= 2, 3)."""
    a, ab = polyline[:-1], np.diff(polyline, axis=0)
    u = np.clip(np.einsum("ij,ij->i", P - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab),
                                                              1e-18), 0.0, 1.0)
    return float(np.min(np.linalg.norm(a + u[:, None] * ab - P, axis=1)))


def _ray_hit(P0: np.ndarray, d: np.ndarray, n: np.ndarray, polyline: np.ndarray):
    """Where the ray ``P0 + t d`` (t >= 0, in the surface plane of normal ``n``) first
    crosses a polyline, or None."""
    e2 = np.cross(n, d)
    rel = polyline - P0
    x, y = rel @ d, rel @ e2
    best = None
    for i in range(len(polyline) - 1):
        if (y[i] > 0) == (y[i + 1] > 0) and y[i] != 0:
            continue
        u = y[i] / (y[i] - y[i + 1]) if y[i] != y[i + 1] else 0.0
        t = x[i] + u * (x[i + 1] - x[i])
        if t >= 0 and (best is None or t < best[0]):
            best = (t, polyline[i] + u * (polyline[i + 1] - polyline[i]))
    return None if best is None else best[1]


def _join(r: RefinedStroke, host: RefinedStroke, sensors, station: Station, q, label: str):
    """``r`` ending on ``host``'s centreline past its last point (see
    :func:`join_at_junctions`)."""
    widths = host.width[np.isfinite(host.width)]
    host_half = 0.5 * float(np.median(widths)) if len(widths) else 0.0
    own_w = r.width[r.measured & np.isfinite(r.width)]
    own_half = 0.5 * float(np.median(own_w)) if len(own_w) else host_half
    clear = np.array([_distance_to(p, host.points) > host_half + own_half for p in r.points])
    own = r.measured & clear & np.array([not why for why in r.reasons])
    if own.sum() < 2:
        return r, q
    last = int(np.flatnonzero(own)[-1])
    r = _head(r, last + 1)
    n = r.normals[-1]
    keep = np.flatnonzero(own[:last + 1])[-4:]
    reference = float(np.median(r.area[keep]))
    d = _heading(r.points[keep], n)
    found, here = [], r.points[-1]
    for step in range(1, int(round(JOIN_REACH / TIP_STEP)) + 1):
        P = here + TIP_STEP * d
        if _distance_to(P, host.points) <= host_half:
            break                                   # in the host's groove
        T, q = scan_pose(P, n, d, station, q, f"junction walk of {label} (step {step})")
        m, centre, _ = measure(sensors.profile(T), station)
        if not (m.ok and m.width <= (1 + NODE_AGREE) * 2 * own_half
                and abs(m.centre_x) <= own_half):
            break                                   # merged with the host's groove
        previous = here
        found.append((centre, m))
        here = centre
        v = centre - previous
        v = v - np.dot(v, n) * n
        if np.linalg.norm(v) > 0.5 * TIP_STEP:
            d = v / float(np.linalg.norm(v))
    stop = _ray_hit(here, d, n, host.points)
    if stop is None or np.linalg.norm(stop - here) > JOIN_REACH + host_half:
        stop = here
    spacing = station.path.waypoint_spacing
    new_points, new_area, new_width, new_depth = [], [], [], []
    previous = r.points[-1]
    for centre, m in found:
        if np.linalg.norm(centre - previous) >= spacing:
            new_points.append(centre)
            new_area.append(m.area_below)
            new_width.append(m.width)
            new_depth.append(m.depth)
            previous = centre
    gap = float(np.linalg.norm(stop - previous))
    n_fill = int(np.ceil(gap / spacing - 1e-9))
    depth = float(np.median(r.depth[keep]))
    for t in np.linspace(0.0, 1.0, n_fill + 1)[1:]:
        new_points.append(previous + t * (stop - previous))
        new_area.append(reference)
        new_width.append(2 * own_half)
        new_depth.append(depth)
    m_new = len(new_points)
    if not m_new:
        return r, q
    n_found = len(new_points) - n_fill
    return RefinedStroke(
        np.vstack([r.points, new_points]),
        np.vstack([r.rgbd_points, np.full((m_new, 3), np.nan)]),
        np.vstack([r.normals, np.tile(n, (m_new, 1))]),
        np.concatenate([r.area, new_area]), np.concatenate([r.width, new_width]),
        np.concatenate([r.depth, new_depth]),
        np.concatenate([r.measured, np.ones(n_found, bool), np.zeros(n_fill, bool)]),
        tuple(r.reasons) + ("",) * n_found
        + ("at a junction: straight on to the centreline of the stroke it joins, its own "
           "section",) * n_fill, r.component), q


def _heading(window: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Unit direction of points (K >= 2, 3) along their principal axis, from the first to
    the last, in the surface plane of normal ``n``."""
    axis = np.linalg.svd(window - window.mean(axis=0))[2][0]
    d = axis if np.dot(axis, window[-1] - window[0]) >= 0 else -axis
    d = d - np.dot(d, n) * n
    return d / max(float(np.linalg.norm(d)), 1e-12)


def _take(r: RefinedStroke, keep) -> RefinedStroke:
    """The points ``keep`` (a slice or indices) of a refined stroke."""
    reasons = np.array(r.reasons, dtype=object)[keep]
    return RefinedStroke(r.points[keep], r.rgbd_points[keep], r.normals[keep], r.area[keep],
                         r.width[keep], r.depth[keep], r.measured[keep], tuple(reasons),
                         r.component)


def _head(r: RefinedStroke, n: int) -> RefinedStroke:
    """The first ``n`` points of a refined stroke."""
    return _take(r, slice(0, n))


def _reversed(r: RefinedStroke) -> RefinedStroke:
    return RefinedStroke(r.points[::-1], r.rgbd_points[::-1], r.normals[::-1], r.area[::-1],
                         r.width[::-1], r.depth[::-1], r.measured[::-1], r.reasons[::-1],
                         r.component)


def _walk_to_tip(r: RefinedStroke, sensors, station: Station, q, label: str):
    """``r`` walked on past its last point to the crack's tip (see :func:`extend_to_tips`)."""
    n = r.normals[-1]

    def along(a, b):
        """Unit direction from a to b in the surface plane."""
        v = b - a
        v = v - np.dot(v, n) * n
        return v / max(float(np.linalg.norm(v)), 1e-12)

    def probe(P, t, q_seed, what):
        """Whether the groove is still under the middle of the line, and whether it was
        measured there (near the end wall the scanner's view of the floor is shadowed, so a
        profile over the groove may not be measurable)."""
        T, q_new = scan_pose(P, n, t, station, q_seed, f"tip search of {label} ({what})")
        profile = sensors.profile(T)
        m, centre, _ = measure(profile, station)
        measured = (m.ok and m.area_below >= TIP_MIN_AREA * reference
                    and abs(m.centre_x) <= half_width)
        return (measured or _groove_under(profile, half_width, depth), measured, m, centre,
                q_new)

    # The walk starts TIP_BACK points back and measures them again: the stroke's last points
    # were aimed with the camera's tangent, which curls at a skeleton's end, so their lines
    # can cross the crack obliquely or partly past its end wall (points mm off the
    # centreline, areas half the section).
    back = min(TIP_BACK, len(r.points) - 2)
    r = _head(r, len(r.points) - back)
    points = list(r.points)
    reference = float(np.median(r.area[-3:]))
    widths = r.width[-3:][np.isfinite(r.width[-3:])]
    half_width = (0.5 * float(np.median(widths)) if len(widths)
                  else 0.5 * station.tool.nozzle_diameter)
    depths = r.depth[-3:][np.isfinite(r.depth[-3:])]
    depth = float(np.median(depths)) if len(depths) else 1e-3
    # the direction of the stroke's last few points (their principal axis), pointing on
    d = _heading(np.asarray(points[-min(4, len(points)):]), n)
    q = np.asarray(station.robot.home if q is None else q, dtype=float)
    found, last = [], points[-1]
    for step in range(1, int(round(TIP_REACH / TIP_STEP)) + 1):
        P = last + TIP_STEP * d
        present, measured, m, centre, q = probe(P, d, q, f"step {step}")
        if not present:
            break
        if measured:   # follow the crack's centre as it curves
            found.append((centre, m))
            d = along(points[-1] if len(found) < 2 else found[-2][0], centre)
            last = centre
        else:          # the groove is there but not measurable: go on straight
            last = P
    else:
        warnings.warn(f"{label}: the laser still sees the crack {TIP_REACH * 1e3:.0f} mm past "
                      "the stroke's end; the stroke ends there", RefineWarning, stacklevel=3)
        step = None
    lo, hi = 0.0, TIP_STEP       # along d from the last point on the crack
    for half in range(TIP_BISECT if step is not None else 0):
        mid = 0.5 * (lo + hi)
        present, _, _, _, q = probe(last + mid * d, d, q, f"halving {half + 1}")
        lo, hi = (mid, hi) if present else (lo, mid)
    end = last + 0.5 * (lo + hi) * d if step is not None else last
    stop = end - TIP_INSET * station.tool.nozzle_diameter * d
    # the stroke's own points up to the stop (only its last ones can lie beyond), then the
    # walk's, kept a waypoint spacing apart, then the stop
    spacing = station.path.waypoint_spacing
    n_keep = len(r.points)
    while n_keep > 1 and np.dot(r.points[n_keep - 1] - stop, d) >= 0:
        n_keep -= 1
    walked, previous = [], r.points[n_keep - 1]
    for centre, m in found:
        if (np.dot(centre - stop, d) < 0 and np.linalg.norm(centre - previous) >= spacing
                and np.linalg.norm(stop - centre) >= 0.5 * spacing):
            walked.append((centre, m))
            previous = centre
    if n_keep > 1 and not walked and np.linalg.norm(stop - r.points[n_keep - 1]) < 0.2 * spacing:
        n_keep -= 1              # the stop replaces a point that lies almost on it
    k = np.arange(n_keep)
    # the stop's section: the walk's last measurements (the groove's end is square), else
    # the stroke's last kept point's
    if found:
        near_end = [m for _, m in found[-3:]]
        at_stop = [float(np.median([getattr(m, name) for m in near_end]))
                   for name in ("area_below", "width", "depth")]
    else:
        at_stop = [float(a[n_keep - 1]) for a in (r.area, r.width, r.depth)]
    new_points = [c for c, _ in walked] + [stop]
    new_area = [m.area_below for _, m in walked] + [at_stop[0]]
    new_width = [m.width for _, m in walked] + [at_stop[1]]
    new_depth = [m.depth for _, m in walked] + [at_stop[2]]
    m_new = len(new_points)
    return RefinedStroke(
        np.vstack([r.points[k], new_points]),
        np.vstack([r.rgbd_points[k], np.full((m_new, 3), np.nan)]),
        np.vstack([r.normals[k], np.tile(n, (m_new, 1))]),
        np.concatenate([r.area[k], new_area]), np.concatenate([r.width[k], new_width]),
        np.concatenate([r.depth[k], new_depth]), np.concatenate([r.measured[k],
                                                                 np.ones(m_new, bool)]),
        tuple(r.reasons[:n_keep]) + ("",) * m_new, r.component), q


#: Surface (m) beside the crack's edges that a tip search compares the middle of the line
#: with: enough for its level, too little to reach another arm of the crack.
TIP_MARGIN = 0.005
#: The groove is still under the line when the middle of the line lies deeper than the
#: surface beside it by this fraction of the stroke end's depth (or 0.3 mm, if more).
TIP_DEPTH = 0.25


def _groove_under(profile: LaserProfile, half_width: float, depth: float) -> bool:
    """Whether a profile aimed at the crack still has the groove under its middle
    (``|x| <= half_width / 2``), measurable or not: deeper than the surface beside it
    (the nearer side where one side drops away, at the block's edge), or without returns
    there while the sides have them (the floor in the end wall's shadow)."""
    x, z = profile.x, profile.z
    valid = np.isfinite(x) & np.isfinite(z)
    beside = [valid & (sign * x > half_width + 1e-3) & (sign * x <= half_width + TIP_MARGIN)
              for sign in (1, -1)]
    levels = [float(np.median(z[b])) for b in beside if b.sum() >= 5]
    if not levels:
        return False                  # no surface beside the line's middle: off the block
    surface = (float(np.mean(levels)) if len(levels) == 2 and abs(levels[0] - levels[1]) < 1e-3
               else min(levels))
    middle = np.abs(np.where(np.isfinite(x), x, np.inf)) <= 0.5 * half_width
    seen = valid & middle
    if seen.sum() < 0.3 * max(int(middle.sum()), 1):
        return True
    return float(np.median(z[seen])) - surface > max(TIP_DEPTH * depth, 3e-4)
