"""Planning: refined waypoints, an extrusion model and a station make a
:class:`~crackfill.fillplan.FillPlan` (its contract and semantics are in
:mod:`crackfill.fillplan`).

The robot's limits are applied by :mod:`crackfill.limits`, the speeds that follow the
extruder's predicted flow come from :mod:`crackfill.flowmatch`, the joints along each stroke
from :func:`crackfill.kinematics.track_path`.

How :func:`plan` decides
------------------------
* Material: target area = measured open area x its share (``RefinedStroke.share``: less at
  junctions and sharp corners) x overfill; each segment between two points
  is laid at the speed that lays the area at its middle (the mean of its two points'), so
  a linearly varying area is laid exactly at every inner point.
* Range: never outside the calibrated speeds by choice. More than one pass at ``v_min``
  can lay: extra passes (the area split evenly); less than ``v_max`` lays: ``v_max`` and a
  :class:`PlanWarning` (overfill). A fixed speed outside the range is warned about.
* Width (adaptive): a crack wider than the bead the calibration measured at the speed that
  lays it gets passes side by side, each laying its share of the section, as many as their
  beads need to cover the width (``_side_by_side``; at most ``[plan] max_passes``).
  A pass after a crack's first (side by side or extra) starts at whichever of its ends is
  nearer where the pass before ended.
* Limits, the lowest wins: TCP speed, joint speeds (Jacobian, JOINT_SPEED_MARGIN), blend
  curvature (:data:`crackfill.motion_paths.BLEND_CENTRIPETAL`), acceleration (speeds reached at
  segment middles: v^2 changes by at most ``2 a`` times the distance between middles, from
  rest in half a segment next to a stop; forward and backward passes).
* Blends: BLEND_FRACTION of the shorter neighbouring segment, within BLEND_DEVIATION_MAX of
  the corner; none at the ends, at turns over BLEND_TURN_MAX, or below BLEND_SPEED_MIN.
* Flow (adaptive plans): the extruder's flow is predicted as a fraction ``r`` of the
  model's, with its dead time ``d`` and lag ``tau``: ``r = 1 - exp(-(t - t_on - d) / tau)``
  after the on command, ``r = r_off exp(-(t - t_off - d) / tau)`` once the off command
  has passed the dead time (``r_off``: the fraction reached then). Each segment's speed
  lays its target with the flow predicted over its passage (from its first point's blend
  middle to its last's, timed as :mod:`crackfill.motion` does: straight parts at the
  move's speed, a blend at the faster of its two moves, then corrected by
  :func:`crackfill.motion.run_motion`): ``v = model.speed(A / rbar)``, ``rbar`` the mean
  of ``r`` over the passage, a fixed point found forward along the stroke. Never below
  ``v_min`` (where even ``v_min`` is too fast for the flow the segment gets less: clipped)
  nor above the limits. A segment over which ``r`` changes by more than SPLIT_CHANGE of its
  mean is cut into pieces (at least MIN_PIECE long; points with ``source`` -1): one move
  has one speed. Away from the ends ``r`` is 1 and this is the material rule above.
* Ends (adaptive): a moving bead gives an end point half the area it gives the points it
  passes (half the nozzle's disc lies beyond); the nozzle resting there gives the rest,
  ``V = pi D A / 8`` (``D``: the nozzle diameter). Dwell: the flow reaches
  ``r0 = A_0 / A(v_min)`` at ``t_r = d - tau ln(1 - r0)``, from when on the rising flow
  lays ``A_0`` at ``v_min`` or faster; the dwell is the time at which the material laid at
  point 0, ``q R(t)`` (``R``: the integral of ``r``), is ``V``, if that is after ``t_r``,
  else ``t_r - (R(t_r) - V / q) / r0`` (what is laid at point 0 plus what the start at
  ``v_min`` then lacks is ``V``). Off: where the material predicted to ooze onto the last
  point during the hold there and the retract is ``V`` of its area plus what the segments
  after the event lack at ``v_min``. The event fires at the blend entry of point
  ``flow_off``, whose blend is cut to put it there, or at a point inserted for it
  (``source`` -1). An end that lies on another stroke (within the nozzle's diameter of its
  path: a junction) gets no ``V``: the half disc beyond it lands on that stroke's bead,
  which lays the node. Hold: the plan's last stroke waits at its last point until the
  after-run still to come after the retract is at most ``[plan] air_ooze`` of the plan's
  volume (what comes later falls along the move home, beside the crack):
  ``T = t_off + d + tau ln(q r_off tau / most)``.
* Fixed-speed plans keep their speed: dwell = dead time + lag (the volume laid at the first
  point while waiting, ``Q lag / e``, equals what the rising flow then lacks); off at the
  point whose event (its blend entry) leaves ahead the path that the after-run
  ``Q (dead time + lag)`` fills; no hold (the paper's runs).
* Either: ``[plan] dwell_s`` replaces the dwell's formula; the first stroke adds
  ``first_dwell_extra_s`` (an adaptive stroke's speeds follow the flow it then starts with).
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from dataclasses import dataclass, field

import numpy as np

from crackfill import kinematics
from crackfill.errors import CrackfillError, CrackfillWarning, NothingToFill
from crackfill.fillplan import (EXTRUDER_EVENT, OVERFILL_TOL, FillPlan, PlanStroke,
                                descent_lead_max, plan_items)
from crackfill.flowmatch import PlanSettings, flow_matched, stroke_path
from crackfill.geometry import tool_orientations
from crackfill.kinematics.track import track_path
from crackfill.limits import (BLEND_DEVIATION_MAX, BLEND_FRACTION, MIN_SPACING, MOVEJ_TCP_MARGIN,
                              joint_speed_limit, limited_speeds, movej_peak_speed, turn_angles)
from crackfill.motion import run_motion

__all__ = ["plan", "PlanWarning", "FLOW_MISMATCH", "HAIRLINE_FRACTION", "true_runs",
           "section_volume"]


#: Corners turning more than this (rad) keep their neighbours at least the room their blend
#: needs (:func:`_clear_corners`), up to CORNER_CLEARANCE_MAX (m).
CORNER_TURN = math.radians(45.0)
CORNER_CLEARANCE_MAX = 5e-3

#: A model whose flow is more than this factor off the station's nominal flow is refused.
FLOW_MISMATCH = 3.0


class PlanWarning(CrackfillWarning):
    """Something the planner did that the user should know (overfill, extrapolation, ...)."""


def _speed_mode(speed) -> tuple[str, float | None]:
    if isinstance(speed, str):
        if speed == "adaptive":
            return "adaptive", None
        raise CrackfillError(f"speed {speed!r}: give 'adaptive' or a speed in m/s")
    try:
        value = float(speed)
    except (TypeError, ValueError):
        raise CrackfillError(f"speed {speed!r}: give 'adaptive' or a speed in m/s") from None
    if not (math.isfinite(value) and value > 0):
        raise CrackfillError(f"fixed speed {value!r} m/s: must be a number above 0")
    return "fixed", value


def _check_model(model, station) -> None:
    """Refuse a model that cannot belong to this station (another extruder, other units)."""
    where = model.source or "the extrusion model"
    v_mid = math.sqrt(model.v_min * model.v_max)
    q_model = float(model.flow(v_mid))
    q_station = station.extruder.flow
    if not (q_station / FLOW_MISMATCH <= q_model <= q_station * FLOW_MISMATCH):
        raise CrackfillError(
            f"{where}: it lays {q_model * 1e9:.4g} mm^3/s at {v_mid * 1e3:.3g} mm/s, but station "
            f"{station.name!r} extrudes about {q_station * 1e9:.4g} mm^3/s ([extruder] "
            "flow_mm3_s): the model belongs to another extruder or is in other units; "
            "calibrate on this station ('crackfill calibrate') or correct flow_mm3_s")
    if model.v_min >= station.tcp_speed_max:
        raise CrackfillError(
            f"{where}: calibrated from {model.v_min * 1e3:g} mm/s, at or above the station's TCP "
            f"speed limit {station.tcp_speed_max * 1e3:g} mm/s: the model is in other units or "
            "for another station; calibrate at speeds the robot may move")
    if station.extruder.output != "standard":
        raise CrackfillError(
            f"station {station.name!r}: extruder.output = {station.extruder.output!r}; a fill "
            "plan switches a standard digital output only: wire the extruder to one")


def _select(strokes, cracks) -> list[tuple[int, object]]:
    """``(index in the input, stroke)`` for the strokes of the chosen components."""
    if not strokes:
        raise CrackfillError("no strokes to plan: the waypoints hold no crack")
    chosen = list(enumerate(strokes))
    if cracks is None:
        return chosen
    available = sorted({int(s.component) for s in strokes})
    wanted = [int(c) for c in cracks]
    missing = [c for c in wanted if c not in available]
    if missing:
        raise CrackfillError(
            f"crack id{'s' if len(missing) > 1 else ''} {', '.join(map(str, missing))} not in "
            f"the waypoints; available: {', '.join(map(str, available))}")
    return [(k, s) for k, s in chosen if int(s.component) in wanted]


def _clean(stroke, k: int):
    """Checked points, unit normals, areas and source indices; near-duplicates dropped."""
    name = f"stroke {k} (crack {stroke.component})"
    P = np.asarray(stroke.points, dtype=float)
    N = np.asarray(stroke.normals, dtype=float)
    A = np.asarray(stroke.own_area, dtype=float)
    n = len(P)
    if P.shape != (n, 3) or N.shape != (n, 3) or A.shape != (n,):
        raise CrackfillError(f"{name}: points {P.shape}, normals {N.shape} and areas {A.shape} "
                             "do not match: expected (N, 3), (N, 3), (N,)")
    for what, values in (("position", P), ("normal", N), ("area", A)):
        bad = ~np.all(np.isfinite(values.reshape(n, -1)), axis=1)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise CrackfillError(f"{name} point {i}: the {what} is not a finite number: "
                                 "refine the crack again")
    bad = np.flatnonzero(A < 0)
    if bad.size:
        i = int(bad[0])
        raise CrackfillError(f"{name} point {i}: area {A[i] * 1e6:.3g} mm^2 is negative")
    norm = np.linalg.norm(N, axis=1)
    bad = np.flatnonzero(norm < 1e-9)
    if bad.size:
        raise CrackfillError(f"{name} point {int(bad[0])}: the surface normal is zero")
    N = N / norm[:, None]
    keep = [0]
    for i in range(1, n):
        if np.linalg.norm(P[i] - P[keep[-1]]) >= MIN_SPACING:
            keep.append(i)
    keep = np.array(keep)
    return P[keep], N[keep], A[keep], keep


def _clear_corners(P, N, A, source):
    """The points with those dropped that crowd a sharp corner.

    A corner turning more than CORNER_TURN is blended only as far as the shorter segment
    beside it allows (BLEND_FRACTION of it); a waypoint a millimetre or two before a zig-zag's
    apex (where the laser walked into the corner) cuts the blend to nothing, the robot nearly
    stops and the constant flow heaps paste on the apex. A neighbour nearer to such a corner
    than the segment its full blend needs (``BLEND_DEVIATION_MAX / tan(phi / 4)`` over
    BLEND_FRACTION, at most CORNER_CLEARANCE_MAX) is dropped, never a stroke's end nor a
    sharper corner; the corner's area is then what keeps the volume of the segments around
    the two (the trapezoid the plan lays).
    """
    keep, A = np.arange(len(P)), np.array(A, dtype=float)
    while len(keep) >= 3:
        phi = turn_angles(P[keep])
        drop = None
        for j in np.argsort(-phi):
            if phi[j] <= CORNER_TURN:
                break
            room = min(BLEND_DEVIATION_MAX / math.tan(phi[j] / 4) / BLEND_FRACTION,
                       CORNER_CLEARANCE_MAX)
            near = [i for i in (j - 1, j + 1) if 0 < i < len(keep) - 1 and phi[i] < phi[j]
                    and np.linalg.norm(P[keep[i]] - P[keep[j]]) < room]
            if near:
                drop = near[0]
                break
        if drop is None:
            break
        # the corner's area keeps the volume of the three segments around the two points
        i, c = keep[drop], keep[j]
        h, k = (keep[drop - 1], keep[j + 1]) if drop < j else (keep[drop + 1], keep[j - 1])

        def length(a, b):
            return float(np.linalg.norm(P[b] - P[a]))

        volume = (0.5 * (A[h] + A[i]) * length(h, i) + 0.5 * (A[i] + A[c]) * length(i, c)
                  + 0.5 * (A[c] + A[k]) * length(c, k))
        A[c] = max((2 * volume - A[h] * length(h, c) - A[k] * length(c, k))
                   / (length(h, c) + length(c, k)), 0.0)
        keep = np.delete(keep, drop)
    return P[keep], N[keep], A[keep], source[keep]


def _split_passes(target: np.ndarray, capacity: float, cfg, name: str, source: np.ndarray):
    """Passes per point (n,): one unless the point needs more than one pass can lay.

    Each point's area is split evenly over its passes. Pass ``p`` runs over the stretches of
    points that need more than ``p`` passes; a stretch of a single point takes one neighbour
    along (that neighbour's area is then split over one pass more), since a stroke needs
    two points.
    """
    need = np.maximum(np.ceil(target / capacity - 1e-9), 1).astype(int)
    if need.max() == 1:
        return need
    i = int(np.argmax(need))
    where = f"{name} point {int(source[i])}"
    what = (f"needs {target[i] * 1e6:.1f} mm^2, more than one pass at the slowest calibrated "
            f"speed lays ({capacity * 1e6:.1f} mm^2)")
    if not cfg.allow_extra_passes:
        raise CrackfillError(
            f"{where}: {what}, and the station forbids extra passes ([plan] allow_extra_passes "
            "= false): allow them, calibrate a slower speed, or plan with a lower overfill")
    if need[i] > cfg.max_passes:
        raise CrackfillError(
            f"{where}: {what}: it needs {need[i]} passes, more than [plan] max_passes = "
            f"{cfg.max_passes}: raise max_passes, calibrate a slower speed, or lower the overfill")
    changed = True
    while changed:
        changed = False
        for p in range(1, int(need.max())):
            for lo, hi in true_runs(need > p):
                if hi - lo == 1:
                    j = lo - 1 if lo == len(need) - 1 or (lo > 0 and target[lo - 1]
                                                          >= target[lo + 1]) else lo + 1
                    need[j] = p + 1
                    changed = True
    return need


def _side_by_side(stroke, source, target, model, cfg, name: str):
    """Passes side by side across a crack wider than one bead, and their offsets.

    A bead is as wide as the calibration measured it at its speed
    (:meth:`~crackfill.extrusion.ExtrusionModel.bead_width`); ``n`` passes, each laying
    ``1/n`` of the section (in layers where that is more than one pass at ``v_min`` lays),
    cover a crack ``W`` wide where ``n`` beads are at least ``W`` wide together; but never
    so many that a pass lays less than one at ``v_max`` (it would overfill: a
    :class:`PlanWarning` says so). Pass ``j`` runs ``(j - (n - 1) / 2) W / n`` to the side
    of the centreline (``W`` each point's measured width; at a point whose line also crossed
    another stretch of groove, ``share < 1``, the median of the others'). Returns the
    offsets, (n, points) m: one row of zeros for one pass, and for a model or stroke without
    widths.

    Raises
    ------
    CrackfillError
        When ``[plan] max_passes`` beads side by side do not cover the crack (naming it,
        its width and what to do); the planner then leaves the stroke out and plans the
        others.
    """
    width = np.asarray(stroke.width, dtype=float)[source]
    # a line that also crossed groove nearer another stretch of the path (a node, a
    # crossing, a corner: share < 1) measured both grooves' width, not this crack's
    share = np.ones(len(source)) if stroke.share is None else np.asarray(stroke.share)[source]
    known = np.isfinite(width) & (share >= 1.0)
    one = np.zeros((1, len(source)))
    if not known.any() or not np.isfinite(model.bead_width(model.v_min)):
        return one
    width = np.where(known, width, np.median(width[known]))
    capacity = float(model.area(model.v_min))
    for n in range(1, cfg.max_passes + 1):
        area = target / n
        layer = area / np.maximum(np.ceil(area / capacity - 1e-9), 1.0)
        v = np.clip(model.speed(layer), model.v_min, model.v_max)
        bead = model.bead_width(v)
        if np.all(n * bead >= width):
            break
    else:
        i = int(np.argmax(width / (n * bead)))
        raise CrackfillError(
            f"{name} point {int(source[i])}: the crack is {width[i] * 1e3:.1f} mm wide; "
            f"{n} beads of this paste side by side ({bead[i] * 1e3:.1f} mm each at "
            f"{v[i] * 1e3:.3g} mm/s) do not cover it: raise [plan] max_passes or fill it by "
            "another means")
    # passes that would each lay less than the fastest calibrated speed lays would overfill:
    # as many as the section allows, and the user is told
    most = max(int(np.floor(float(np.median(target)) / float(model.area(model.v_max))
                            + 1e-9)), 1)
    if n > most:
        i = int(np.argmax(width))
        warnings.warn(
            f"{name}: the crack is {width[i] * 1e3:.1f} mm wide and {n} beads side by side would "
            f"cover it, but each would lay less than the fastest calibrated speed "
            f"({model.v_max * 1e3:g} mm/s) lays: {most} pass{'es' if most > 1 else ''} across "
            "it; calibrate faster speeds for narrower beads", PlanWarning, stacklevel=3)
        n = most
    if n == 1:
        return one
    return (np.arange(n)[:, None] - 0.5 * (n - 1)) * (width / n)[None, :]


def _sideways(P: np.ndarray, N: np.ndarray) -> np.ndarray:
    """Unit vectors in the surface, across the path at each point (normal x tangent)."""
    tangent = np.gradient(P, axis=0)
    across = np.cross(N, tangent)
    return across / np.linalg.norm(across, axis=1, keepdims=True)


def true_runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``[lo, hi)`` of each run of True."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]]).astype(int)
    d = np.diff(m)
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def _flow_off(ds: np.ndarray, r: np.ndarray, seg_area: np.ndarray, volume_after: float) -> int:
    """Fixed-speed plans: the point whose move switches the extruder off, so that the path
    still ahead when the event fires (the point's blend entry, or the point itself when
    unblended) needs the volume the extruder delivers after the off command."""
    seg_volume = seg_area * ds                        # segment i ends at point i + 1
    after = np.concatenate([np.cumsum(seg_volume[::-1])[::-1][1:], [0.0]])  # past point i+1
    remaining = after + r[1:] * seg_area              # from the blend entry of point i+1
    k = int(np.argmin(np.abs(remaining - volume_after)[::-1]))
    return len(ds) - k


def _point_bead(seg_bead: np.ndarray, ds: np.ndarray) -> np.ndarray:
    """Bead area at each point: its two half segments, weighted by length."""
    inner = (seg_bead[:-1] * ds[:-1] + seg_bead[1:] * ds[1:]) / (ds[:-1] + ds[1:])
    return np.concatenate([[seg_bead[0]], inner, [seg_bead[-1]]])


@dataclass
class _Notes:
    """What the planner tells the user, collected over the strokes."""

    overfilled_fast: int = 0        # points laid at v_max with less target than one pass
    overfilled_limit: int = 0       # points slowed by a robot limit
    extrapolated: int = 0           # segments slowed below the calibrated range
    excess_max: float = 0.0         # m^2
    excess_rel: float = 0.0
    skipped: list = field(default_factory=list)
    worst: str = ""


def _plan_stroke(k: int, stroke, P, N, target, source, pass_index: int, s: PlanSettings,
                 q_seed, first: bool, notes: _Notes,
                 joined: tuple[bool, bool] = (False, False), air: float | None = None):
    """One PlanStroke (and the joints of its retract, the travel speed limit, the model's
    flow) over points ``P`` laying ``target``;
    ``first``: the plan's first stroke; ``joined``: whether its start and end lie on another
    stroke; ``air``: hold at the last point until at most this (m^3) is predicted to come
    after the retract (adaptive plans)."""
    st, model, robot = s.station, s.model, s.station.robot
    cfg = st.plan
    name = f"stroke {k} (crack {stroke.component})"
    pas = f", pass {pass_index + 1}" if pass_index else ""

    def label(i, src=source):
        if src[i] < 0:                 # a point the planner inserted
            j = max(j for j in range(i + 1) if src[j] >= 0)
            return f"{name}{pas} the point inserted after point {int(src[j])}"
        return f"{name}{pas} point {int(src[i])}"

    R = tool_orientations(N, s.x_ref)
    poses = np.tile(np.eye(4), (len(P), 1, 1))
    poses[:, :3, :3] = R
    poses[:, :3, 3] = P
    approach = poses[0].copy()
    approach[:3, 3] = P[0] + cfg.approach_height * N[0]
    retract = poses[-1].copy()
    retract[:3, 3] = P[-1] + cfg.retract_height * N[-1]
    checks = (("the approach pose above ", approach[None, :3, 3], [0]),
              ("", P, range(len(P))),
              ("the retract pose above ", retract[None, :3, 3], [len(P) - 1]))
    for prefix, Ps, index in checks:
        inside = st.safety.contains(Ps)
        if not inside.all():
            j = int(np.argmin(inside))
            x = Ps[j] * 1e3
            lo = np.array(st.safety.workspace_min) * 1e3
            hi = np.array(st.safety.workspace_max) * 1e3
            raise CrackfillError(
                f"{prefix}{label(index[j])} at [{x[0]:.1f}, {x[1]:.1f}, {x[2]:.1f}] mm is "
                f"outside the safety workspace [{lo[0]:g}, {lo[1]:g}, {lo[2]:g}]-[{hi[0]:g}, "
                f"{hi[1]:g}, {hi[2]:g}] mm: move the specimen or widen [safety] "
                "workspace_min_mm / workspace_max_mm")
    T_tcp_flange = np.linalg.inv(st.tool.T_flange_tcp)
    q_app = kinematics.solve(approach @ T_tcp_flange, seed=q_seed, dh=robot.dh,
                             limits=robot.limits, label=f"the approach pose above {label(0)}")
    Q = track_path(poses @ T_tcp_flange, q_app, robot, label)
    q_ret = track_path((retract @ T_tcp_flange)[None], Q[-1], robot,
                       lambda i: f"the retract pose above {label(len(P) - 1)}")[0]

    path = stroke_path(poses, Q, target, source, s)
    if s.mode == "adaptive":
        fm = flow_matched(path, s, first, label, joined, air)
        path, v, r, off, dwell, hold, seg_bead = (fm.path, fm.v, fm.blend, fm.flow_off,
                                                  fm.dwell, fm.hold, fm.seg_bead)
        limited = (fm.v_cap < path.v_want * (1 - 1e-9)) | (v < fm.v_match * (1 - 1e-9))
    else:
        v, r, _ = limited_speeds(np.minimum(path.v_want, path.v_robot), P, path.ds, s.accel)
        seg_bead = model.area(v)
        dwell, hold = _dwell(st, first), 0.0
        limited = v < path.v_want * (1 - 1e-9)
    poses, Q, target, source, ds = path.poses, path.Q, path.target, path.source, path.ds
    bead = _point_bead(seg_bead, ds)
    # what to tell the user
    if s.mode == "adaptive":
        def at_points(seg):            # a point is flagged when a segment beside it is
            return np.concatenate([[False], seg]) | np.concatenate([seg, [False]])

        excess = bead - target
        over = (excess > OVERFILL_TOL * np.maximum(target, 1e-300)) & (source >= 0)
        fast = over & at_points(path.v_fill > model.v_max * (1 + 1e-9))
        slowed = over & ~fast & at_points(limited)
        notes.overfilled_fast += int(fast.sum())
        notes.overfilled_limit += int(slowed.sum())
        notes.extrapolated += int((v < model.v_min * (1 - 1e-9)).sum())
        told = fast | slowed
        if told.any():
            i = int(np.argmax(np.where(told, excess, -np.inf)))
            if excess[i] > notes.excess_max:
                notes.excess_max = float(excess[i])
                notes.excess_rel = float(excess[i] / target[i]) if target[i] > 0 else math.inf
                notes.worst = label(i, source)
    steady = model.area(v)
    q_eff = float(np.sum(steady * ds) / np.sum(ds / v))         # the model's flow here
    if s.mode != "adaptive":
        volume_after = q_eff * (st.extruder.dead_time + st.extruder.lag)
        off = _flow_off(ds, r, seg_bead, volume_after)
    ps = PlanStroke(poses=poses, speed=np.concatenate([[0.0], v]), blend=r,
                    target_area=target, bead_area=bead, flow_off=off, dwell=dwell, hold=hold,
                    approach=approach, retract=retract, q_approach=q_app,
                    component=stroke.component, pass_index=pass_index, source=source)
    travel = min(float(joint_speed_limit(np.stack(q), np.stack(T), st.tool.T_flange_tcp,
                                         robot.dh, st.joint_speed_max)[0])
                 for q, T in (((q_app, Q[0]), (approach, poses[0])),
                              ((Q[-1], q_ret), (poses[-1], retract))))
    return ps, q_ret, travel, q_eff


def _joined_ends(paths: dict, components: dict, reach: float) -> dict:
    """``{k: (start joined, end joined)}``: whether each end of path ``k`` (N, 3) lies within
    ``reach`` of another path of the same crack component (a junction: the other stroke
    passes through or ends there)."""
    def near(point, other) -> bool:
        if len(other) == 1:
            return bool(np.linalg.norm(other[0] - point) <= reach)
        a, ab = other[:-1], np.diff(other, axis=0)
        u = np.clip(np.einsum("ij,ij->i", point - a, ab)
                    / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18), 0.0, 1.0)
        return bool(np.min(np.linalg.norm(a + u[:, None] * ab - point, axis=1)) <= reach)

    return {k: tuple(any(near(P[i], Q) for j, Q in paths.items()
                         if j != k and len(Q) and components[j] == components[k])
                     for i in (0, -1)) for k, P in paths.items()}


#: A stroke whose median measured width is under this fraction of the nozzle's bore is a
#: hairline: the narrowest bead (at least the bore wide) is more than twice the crack.
HAIRLINE_FRACTION = 0.5


def _without_hairlines(chosen, model, station) -> list:
    """``chosen`` ((k, stroke) pairs) without its hairlines when ``[plan] hairline`` is
    "skip"; each hairline is reported with its length, width and section either way."""
    cfg, bore = station.plan, station.tool.nozzle_diameter
    smallest = float(model.area(model.v_max))

    def width(stroke):
        widths = stroke.width[np.isfinite(stroke.width)]
        return float(np.median(widths)) if len(widths) else math.inf

    thin = [(k, stroke) for k, stroke in chosen if width(stroke) < HAIRLINE_FRACTION * bore]
    keep = [(k, stroke) for k, stroke in chosen if width(stroke) >= HAIRLINE_FRACTION * bore]
    for k, stroke in thin:
        area = float(np.median(stroke.area))
        length = float(np.linalg.norm(np.diff(stroke.points, axis=0), axis=1).sum())
        what = ("left out ([plan] hairline = \"fill\" lays it anyway)" if cfg.hairline == "skip"
                else "laid anyway, overfilled ([plan] hairline = \"fill\")")
        warnings.warn(f"stroke {k} (crack {stroke.component}) is a hairline: "
                      f"{length * 1e3:.0f} mm long, {width(stroke) * 1e3:.1f} mm wide, "
                      f"{area * 1e6:.2f} mm^2 open, narrower than half the {bore * 1e3:g} mm "
                      f"nozzle (the smallest bead it lays is {smallest * 1e6:.1f} mm^2 at "
                      f"{model.v_max * 1e3:g} mm/s): {what}; seal it with a thinner material "
                      "or a finer nozzle", PlanWarning, stacklevel=3)
    if cfg.hairline == "fill":
        return list(chosen)
    if not keep:
        raise NothingToFill("every chosen crack is a hairline (see the warnings): nothing "
                             "this nozzle and paste can fill; set [plan] hairline = \"fill\" "
                             "to lay them anyway")
    return keep


def _dwell(station, first: bool) -> float:
    """Priming dwell of a fixed-speed stroke, s, rounded to 1 ms (the program writes it so).

    With the extruder's dead time ``d`` and lag ``tau``, waiting ``d + tau`` before moving
    puts ``Q tau / e`` at the first point during the wait, as much as the still-rising flow
    then lacks over the first part of the stroke (``Q tau e^-1`` too): the start gets, in
    total, what it should. ``[plan] dwell_s`` replaces the formula; the first stroke adds
    ``first_dwell_extra_s``.
    """
    cfg, ex = station.plan, station.extruder
    base = cfg.dwell if cfg.dwell is not None else ex.dead_time + ex.lag
    return round(base + (cfg.first_dwell_extra if first else 0.0), 3)


def plan(strokes, model, station, *, speed="adaptive", cracks=None,
         overfill: float | None = None, side_by_side: bool = True,
         ooze_of: float | None = None) -> FillPlan:
    """Plan the fill of refined strokes: speeds, blends, flow events, approach and retract.

    For each point the target bead area is the measured open area times the overfill factor.
    ``speed="adaptive"`` takes the speed that lays it from the model's inverse, between
    neighbouring points (the area at each segment's middle); a point that needs more than
    one pass at the slowest calibrated speed can lay gets extra passes (its area split
    evenly; ``[plan] allow_extra_passes``, ``max_passes``), one that needs less than the
    fastest calibrated speed lays is laid at that speed and reported as overfilled (a
    :class:`PlanWarning`): the model is never used outside its calibrated range by choice.
    A fixed speed (m/s) lays every point at that speed (the paper's Table 2), with a warning
    when it lies outside the calibrated range. Either way the speed is then the minimum of
    the station's TCP speed limit, the joint speed limits (Jacobian at both ends of every
    segment, JOINT_SPEED_MARGIN), the blends' centripetal limit, and what the process
    acceleration can follow (forward/backward passes, see ``_accel_limit``). Adaptive speeds
    also follow the extruder's predicted flow after the flow-on and the flow-off
    (``flow_matched``, the module doc), never below ``v_min``.

    Poses: the tool z axis into the surface (-normal), its x axis as near the home pose's as
    the surface allows; every pose, approach and retract is checked against the safety
    workspace and solved by inverse kinematics continuing from the previous one (an error
    names the stroke and point). Blends: BLEND_FRACTION of the shorter adjacent segment, at
    most BLEND_DEVIATION_MAX from the corner, none at the stroke ends, at corners sharper
    than BLEND_TURN_MAX or next to moves slower than BLEND_SPEED_MIN. Extruder: on at the
    first point, then a dwell; off early, the event firing at the blend entry of point
    ``flow_off``. Adaptive plans: the dwell and the off event give each end point the
    material the nozzle resting there owes it (``_flow_dwell``, ``flow_matched``);
    fixed-speed plans: dead time + lag, and off where the after-run (flow x (dead time +
    lag)) fills the path ahead (``_dwell``, ``_flow_off``).

    Parameters
    ----------
    strokes : list of RefinedStroke
    model : ExtrusionModel
    station : Station
    speed : "adaptive" or float
        Fixed speeds are in m/s.
    cracks : sequence of int, optional
        Plan only the strokes of these crack components.
    overfill : float, optional
        Replaces the station's ``[plan] overfill``.
    side_by_side : bool
        False: one pass along the path however wide the crack (a touch-up lays a thin layer
        on paste that already spans the crack, :mod:`crackfill.touchup`).
    ooze_of : float, optional
        The volume (m^3) ``[plan] air_ooze`` is a fraction of (default: this plan's own); a
        touch-up gives the fill's, whose spill the after-run adds to.

    Returns
    -------
    FillPlan
        With ``cycle_time`` from :func:`crackfill.motion.run_motion` on :func:`plan_items`
        and ``volume`` the material the extruder delivers while on.

    Raises
    ------
    CrackfillError
        For an empty selection, an unknown crack id (listing the ids), a model that cannot be
        this station's, a point out of reach or of the workspace (naming stroke and point),
        or a point needing more passes than the station allows.
    """
    mode, fixed = _speed_mode(speed)
    cfg = station.plan
    overfill = cfg.overfill if overfill is None else overfill
    if not (isinstance(overfill, (int, float)) and math.isfinite(overfill) and overfill > 0):
        raise CrackfillError(f"overfill {overfill!r}: must be a number above 0 (1 = flush)")
    _check_model(model, station)
    chosen = _select(strokes, cracks)
    if mode == "adaptive":
        chosen = _without_hairlines(chosen, model, station)
    robot = station.robot
    T_home = kinematics.forward(np.array(robot.home), dh=robot.dh) @ station.tool.T_flange_tcp
    s = PlanSettings(station=station, model=model, mode=mode, fixed=fixed,
                     x_ref=T_home[:3, 0].copy(),
                     accel=min(cfg.process_accel, robot.tcp_accel_max))
    if mode == "fixed" and not model.in_range(fixed):
        warnings.warn(f"fixed speed {fixed * 1e3:g} mm/s is outside the calibrated range "
                      f"{model.v_min * 1e3:g}-{model.v_max * 1e3:g} mm/s: the bead areas are "
                      "extrapolated from the model", PlanWarning, stacklevel=2)
    capacity = float(model.area(model.v_min))
    notes = _Notes()
    out, q_seed, travel_limit, flows = [], np.array(robot.home, dtype=float), math.inf, []
    cleaned = {k: _clean(stroke, k) for k, stroke in chosen}
    # the last stroke holds until at most air_ooze of the plan's volume is still to come
    own = sum(section_volume(c[0], c[2] * overfill) for c in cleaned.values())
    air = (cfg.air_ooze * (own if ooze_of is None else ooze_of) if mode == "adaptive"
           else None)
    last = None          # the _Call that planned out[-1]
    failed = []
    joined = _joined_ends({k: c[0] for k, c in cleaned.items()},
                          {k: stroke.component for k, stroke in chosen},
                          station.tool.nozzle_diameter)
    for k, stroke in chosen:
        P, N, A, source = cleaned[k]
        P, N, A, source = _clear_corners(P, N, A, source)
        if len(P) < 2:
            notes.skipped.append(k)
            continue
        target = A * overfill
        name = f"stroke {k} (crack {stroke.component})"
        # a stroke the robot cannot run (out of reach, a wrist flip) or a crack no number of
        # passes covers is left out, named, and the others are planned; a plan of none is
        # the first stroke's error
        mine, q_stroke = [], q_seed
        try:
            offsets = (np.zeros((1, len(P))) if mode == "fixed" or not side_by_side
                       else _side_by_side(stroke, source, target, model, cfg, name))
            side = _sideways(P, N) if len(offsets) > 1 else None
            target = target / len(offsets)
            need = (np.ones(len(P), dtype=int) if mode == "fixed"
                    else _split_passes(target, capacity, cfg, name, source))
            layers = int(need.max())
            runs = [(j, p, lo, hi) for j in range(len(offsets)) for p in range(layers)
                    for lo, hi in true_runs(need > p)]
            for c, (j, p, lo, hi) in enumerate(runs):
                Pj = P if side is None else P + offsets[j][:, None] * side
                # a pass after the first starts at whichever of its ends is nearer the end of
                # the one before (no travel back along the crack between passes)
                way = slice(lo, hi)
                ends = (joined[k][0] and lo == 0, joined[k][1] and hi == len(P))
                if mine and (np.linalg.norm(Pj[hi - 1] - mine[-1][0].poses[-1, :3, 3])
                             < np.linalg.norm(Pj[lo] - mine[-1][0].poses[-1, :3, 3])):
                    way, ends = slice(hi - 1, lo - 1 if lo else None, -1), ends[::-1]
                call = _Call(
                    held=k == chosen[-1][0] and c == len(runs) - 1,
                    args=(k, stroke, Pj[way], N[way], (target / need)[way], source[way],
                          j * layers + p, s, q_stroke, not out and not mine),
                    joined=ends, notes=dataclasses.replace(notes, skipped=list(notes.skipped)))
                ps, q_stroke, travel, q_eff = _plan_stroke(
                    *call.args, notes=notes, joined=ends, air=air if call.held else None)
                mine.append((ps, q_eff, travel, call))
        except CrackfillError as exc:
            failed.append((k, stroke, exc))
            if last is not None:       # calls came after it: their notes stay
                last = dataclasses.replace(last, notes=None)
            continue
        q_seed = q_stroke
        for ps, q_eff, travel, call in mine:
            out.append(ps)
            flows.append(q_eff)
            travel_limit = min(travel_limit, travel)
            last = call
    if failed and not out:
        raise failed[0][2]
    for k, stroke, exc in failed:
        warnings.warn(f"{exc}; stroke {k} (crack {stroke.component}) is left out and the "
                      "others are planned", PlanWarning, stacklevel=2)
    if notes.skipped:
        warnings.warn(f"stroke{'s' if len(notes.skipped) > 1 else ''} "
                      f"{', '.join(map(str, notes.skipped))} left out: a stroke needs two "
                      "points 0.01 mm apart at least", PlanWarning, stacklevel=2)
    if not out:
        raise CrackfillError("nothing to plan: every chosen stroke has a single point")
    if air is not None and not last.held:
        out[-1], notes = _hold_last(last, air, notes)
    _tell(notes, model, out)
    fill_plan = FillPlan(
        station=station.name, strokes=tuple(out), mode=mode, fixed_speed=fixed,
        T_flange_tcp=station.tool.T_flange_tcp, payload_mass=station.tool.payload_mass,
        payload_cog=np.array(station.tool.payload_cog), digital_out=station.extruder.digital_out,
        analog_out=station.extruder.analog_out,
        travel_speed=float(min(cfg.travel_speed, station.tcp_speed_max, travel_limit)),
        travel_accel=float(min(cfg.travel_accel, robot.tcp_accel_max)),
        joint_speed=float(min(cfg.joint_speed, min(station.joint_speed_max))),
        joint_accel=float(cfg.joint_accel), process_accel=float(s.accel),
        q_home=np.array(robot.home, dtype=float), model=model.to_dict())
    if mode == "adaptive":
        fill_plan = _with_leads(fill_plan, station.extruder.dead_time)
    items = plan_items(fill_plan)
    motion = run_motion(items, q_start=fill_plan.q_home, dh=robot.dh,
                        T_flange_tcp=fill_plan.T_flange_tcp, limits=robot.limits)
    # A movej is planned in joint space: its TCP speed follows from the arm's lever. Slow
    # the joints down until every movej stays under the station's TCP speed limit.
    for _ in range(3):
        peak = movej_peak_speed(items, motion)
        if peak <= MOVEJ_TCP_MARGIN * station.tcp_speed_max:
            break
        fill_plan = dataclasses.replace(
            fill_plan, joint_speed=fill_plan.joint_speed * MOVEJ_TCP_MARGIN
            * station.tcp_speed_max / peak)
        items = plan_items(fill_plan)
        motion = run_motion(items, q_start=fill_plan.q_home, dh=robot.dh,
                            T_flange_tcp=fill_plan.T_flange_tcp, limits=robot.limits)
    switches = [(t, e.value[1]) for t, e in motion.events if e.name == EXTRUDER_EVENT]
    on = [t for t, value in switches if value]
    off = [t for t, value in switches if not value][1:]          # the first is the setup
    volume = float(sum(q * (t1 - t0) for q, t0, t1 in zip(flows, on, off)))
    return dataclasses.replace(fill_plan, cycle_time=motion.duration, volume=volume)


def _with_leads(fill_plan: FillPlan, dead_time: float) -> FillPlan:
    """Each stroke's extruder switched on during its descent, ``lead`` s before it reaches
    its first point (rounded down to 1 ms): as long as the extruder's dead time, so that the
    paste reaches the nozzle as it arrives, but no longer than the dwell or the descent's
    last three quarters. The material's timeline from the on command is unchanged (the
    dwell counts from it); the robot waits at the first point that much less."""
    strokes = tuple(
        dataclasses.replace(s, lead=math.floor(min(dead_time, s.dwell,
                                                   descent_lead_max(fill_plan, s)) * 1e3
                                               + 1e-9) / 1e3)
        for s in fill_plan.strokes)
    return dataclasses.replace(fill_plan, strokes=strokes)


def section_volume(P: np.ndarray, area: np.ndarray) -> float:
    """Volume (m^3) of a section ``area`` (m^2) along the points ``P``."""
    return float(np.sum((area[1:] + area[:-1]) / 2 * np.linalg.norm(np.diff(P, axis=0), axis=1)))


@dataclass
class _Call:
    """How plan() called :func:`_plan_stroke` for one stroke, to plan it again."""

    held: bool               # planned with the hold (the stroke chosen last, its last run)
    args: tuple              # the positional arguments up to ``first``
    joined: tuple[bool, bool]
    notes: _Notes | None     # the notes before the call; None once later calls added to them


def _hold_last(last: _Call, air: float, notes: _Notes):
    """The plan's last stroke planned again to hold at its end (``air``: see plan()), when
    the stroke chosen last was left out, so the one before it is last; and the notes with
    its points counted once.

    Only the last stroke holds: what still comes after its retract falls along the move
    home, beside the crack, while between strokes the arm reaches the next stroke's start
    in about a second and what oozes meanwhile lands mostly there, in the crack.
    """
    kept = _Notes() if last.notes is None else last.notes
    ps = _plan_stroke(*last.args, notes=kept, joined=last.joined, air=air)[0]
    return ps, (notes if last.notes is None else kept)


def _tell(notes: _Notes, model, strokes) -> None:
    if notes.overfilled_fast or notes.overfilled_limit:
        parts = []
        if notes.overfilled_fast:
            parts.append(f"{notes.overfilled_fast} need less material than one pass at the "
                         f"fastest calibrated speed ({model.v_max * 1e3:g} mm/s) lays and are "
                         "laid at that speed")
        if notes.overfilled_limit:
            parts.append(f"{notes.overfilled_limit} are slowed by a robot limit (TCP or joint "
                         "speed, acceleration, blend curvature)")
        rel = ("" if not math.isfinite(notes.excess_rel)
               else f", {notes.excess_rel * 100:.0f} %")
        warnings.warn(f"overfill: {' and '.join(parts)}; the most, at {notes.worst}, by "
                      f"{notes.excess_max * 1e6:.1f} mm^2{rel}", PlanWarning, stacklevel=3)
    if notes.extrapolated:
        warnings.warn(f"{notes.extrapolated} segments must be slower than the calibrated range "
                      f"({model.v_min * 1e3:g} mm/s) because of robot limits: their bead areas "
                      "are extrapolated from the model", PlanWarning, stacklevel=3)
