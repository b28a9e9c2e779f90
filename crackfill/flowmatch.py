"""Flow matching: the speeds of a stroke that lay its target area with the flow the
extruder is predicted to give (:mod:`crackfill.extrusion`), the priming dwell and the
flow-off event. The rules are in :mod:`crackfill.plan`'s module doc ("Flow", "Ends")."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import partial

import numpy as np

from crackfill.extrusion import (R0_MAX, after_run_hold, delivered, delivered_until, end_blob,
                                 end_ooze, flow_fraction)
from crackfill.fillplan import EXTRUDER_EVENT
from crackfill.geometry import tool_orientations
from crackfill.kinematics.track import track_path
from crackfill.limits import (BLEND_FRACTION, MIN_SPACING, joint_speed_limit, limited_speeds,
                              min_blend, turn_angles)
from crackfill.motion import run_motion
from crackfill.motion_items import Event, Move

__all__ = ["PlanSettings", "stroke_path", "flow_matched",
           "SPLIT_CHANGE", "MIN_PIECE", "EVENT_TOL"]


#: Adaptive plans cut a segment into pieces where the predicted flow changes by more than
#: this fraction of its mean over it (a move has one speed, the flow does not wait).
SPLIT_CHANGE = 0.15


#: ... into pieces no shorter than this, m.
MIN_PIECE = 1e-3


#: An off event this close (m) to where it should fire needs no point of its own.
EVENT_TOL = 1e-4


@dataclass(frozen=True)
class PlanSettings:
    """What every stroke of one plan shares."""

    station: object
    model: object
    mode: str
    fixed: float | None
    x_ref: np.ndarray        # tool x axis wanted (projected on each point's tangent plane)
    accel: float             # process acceleration, m/s^2


@dataclass
class _Path:
    """The points of one stroke and what their speeds depend on; flow matching inserts
    points (``source`` -1) where the flow changes fast and for the flow-off event."""

    poses: np.ndarray        # (n, 4, 4) T_base_tcp
    Q: np.ndarray            # (n, 6) joints
    target: np.ndarray       # (n,) m^2
    source: np.ndarray       # (n,)
    v_want: np.ndarray       # (n-1,) steady speed laying the target, in the calibrated range
    v_fill: np.ndarray       # (n-1,) steady speed laying the target (inf for no material)
    v_robot: np.ndarray      # (n-1,) TCP and joint speed limit

    @property
    def P(self) -> np.ndarray:
        return self.poses[:, :3, 3]

    @property
    def ds(self) -> np.ndarray:
        return np.linalg.norm(np.diff(self.P, axis=0), axis=1)

    @property
    def seg_target(self) -> np.ndarray:
        return 0.5 * (self.target[:-1] + self.target[1:])


def stroke_path(poses, Q, target, source, s: PlanSettings) -> _Path:
    st, model = s.station, s.model
    ds = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    seg_target = 0.5 * (target[:-1] + target[1:])
    if s.mode == "adaptive":
        with np.errstate(divide="ignore"):
            v_fill = np.where(seg_target > 0, model.speed(np.maximum(seg_target, 1e-300)), np.inf)
        v_want = np.clip(v_fill, model.v_min, model.v_max)
    else:
        v_fill = v_want = np.full(len(ds), s.fixed)
    v_robot = np.minimum(st.tcp_speed_max,
                         joint_speed_limit(Q, poses, st.tool.T_flange_tcp, st.robot.dh,
                                           st.joint_speed_max))
    return _Path(poses, Q, target, source, v_want, v_fill, v_robot)


def _insert(path: _Path, k: int, x: float, s: PlanSettings, label) -> _Path:
    """``path`` with a point ``x`` m along segment ``k``, on the straight line between its
    ends (normal, orientation and target interpolated; joints continued from point ``k``)."""
    P, R = path.P, path.poses[:, :3, :3]
    f = x / float(np.linalg.norm(P[k + 1] - P[k]))
    normal = -((1 - f) * R[k][:, 2] + f * R[k + 1][:, 2])
    pose = np.eye(4)
    pose[:3, :3] = tool_orientations((normal / np.linalg.norm(normal))[None], s.x_ref)[0]
    pose[:3, 3] = (1 - f) * P[k] + f * P[k + 1]
    T_tcp_flange = np.linalg.inv(s.station.tool.T_flange_tcp)
    q = track_path((pose @ T_tcp_flange)[None], path.Q[k], s.station.robot,
                   lambda i: f"the point inserted after {label(k, path.source)}")[0]
    target = (1 - f) * path.target[k] + f * path.target[k + 1]
    return stroke_path(np.insert(path.poses, k + 1, pose, axis=0),
                       np.insert(path.Q, k + 1, q, axis=0), np.insert(path.target, k + 1, target),
                       np.insert(path.source, k + 1, -1), s)


def _pieces(ds, seg_target, t, t_off: float, ex) -> np.ndarray:
    """Pieces (n-1,) to cut each segment into so that over each the predicted flow changes by
    at most SPLIT_CHANGE of its mean there (pieces at least MIN_PIECE long; segments without
    material stay whole); ``t`` (n,): when the TCP reaches each point, s after the on
    command."""
    d, lag = ex.dead_time, ex.lag
    out = np.ones(len(ds), dtype=int)
    for j in range(len(ds)):
        change = abs(flow_fraction(t[j + 1], t_off, d, lag) - flow_fraction(t[j], t_off, d, lag))
        mean = (delivered(t[j + 1], t_off, d, lag) - delivered(t[j], t_off, d, lag)) / max(
            t[j + 1] - t[j], 1e-12)
        if mean > 1e-9 and seg_target[j] > 0.0:
            out[j] = max(1, min(math.ceil(change / (SPLIT_CHANGE * mean) - 1e-9),
                                int(ds[j] / MIN_PIECE)))
    return out


def _subdivide(path: _Path, pieces: np.ndarray, s: PlanSettings, label) -> _Path:
    """``path`` with segment ``j`` cut into ``pieces[j]`` equal pieces."""
    ds = path.ds
    for j in range(len(ds) - 1, -1, -1):
        for i in range(int(pieces[j]) - 1, 0, -1):
            path = _insert(path, j, ds[j] * i / pieces[j], s, label)
    return path


@dataclass
class _Timing:
    """How long the TCP takes over each segment, as :func:`_sweep` predicts it.

    A segment's passage runs from the middle of its first point's blend to the middle of
    the next one's. On the straight part between the blends the TCP moves at the
    segment's speed, through a blend at the higher of its two moves' speeds
    (:mod:`crackfill.motion`), so the passage lasts about ``r_j / max(v_j-1, v_j) +
    (ds_j - r_j - r_j+1) / v_j + r_j+1 / max(v_j, v_j+1)``; ``seg`` adds what the timed
    motion took beyond that (speed changes), ``event`` the same for the off event. ``blend``
    (n,) and ``v`` (n-1,) are the previous pass's blends and speeds (the speed after a
    segment is not known yet when the sweep reaches it).
    """

    blend: np.ndarray
    v: np.ndarray
    seg: np.ndarray
    event: float = 0.0

    def passage(self, j: int, v: float, v_before: float, ds: float) -> float:
        r = self.blend
        head = r[j] / max(v_before, v) if r[j] > 0 else 0.0
        tail = r[j + 1] / max(v, self.v[j + 1]) if j + 2 < len(r) and r[j + 1] > 0 else 0.0
        return head + max(ds - r[j] - r[j + 1], 0.0) / v + tail + self.seg[j]

    def into(self, j: int, distance: float, v: float, v_before: float, ds: float) -> float:
        """Time from point ``j`` to ``distance`` along its segment, plus ``event``."""
        r = self.blend
        entry = ds - r[j + 1]                          # the next blend's entry
        head = min(distance, r[j]) / max(v_before, v)
        straight = max(min(distance, entry) - r[j], 0.0) / v
        after = self.v[j + 1] if j + 2 < len(r) else v
        tail = max(distance - entry, 0.0) / max(v, after)
        return head + straight + tail + self.event


def _timing_from(ds, blend, v, arrive, t_event: float, flow_off: int) -> _Timing:
    """The timing model of :class:`_Timing` fitted to a timed motion: ``arrive`` (n,) when
    the TCP reaches each point, ``t_event`` when the off event fires at point
    ``flow_off``'s blend entry."""
    model = _Timing(blend, v, np.zeros(len(ds)))
    before = np.concatenate([[v[0]], v[:-1]])
    seg = np.diff(arrive) - np.array([model.passage(j, v[j], before[j], ds[j])
                                      for j in range(len(ds))])
    k = flow_off - 1
    d_in = ds[k] - blend[flow_off] if blend[flow_off] > 0 else ds[k]
    event = t_event - arrive[k] - model.into(k, d_in, v[k], before[k], ds[k])
    return _Timing(blend, v, seg, event)


def _sweep(ds, seg_target, v_lo, v_hi, model, ex, t_start: float, event, timing: _Timing,
           start_at: int = 0, t_start_at: float | None = None,
           v_before_start: float | None = None):
    """Flow-matched segment speeds, forward in time along the stroke.

    Segment ``j``'s passage runs from ``t[j]`` to ``t[j+1] = t[j] + T_j(v_j)`` (s after the
    on command; the moves start at ``t_start``; ``T``: :class:`_Timing`), and the model lays
    ``model.flow(v) (R(t[j+1]) - R(t[j])) / ds_j`` on it (``R``: :func:`delivered`). The
    speed that lays ``seg_target_j`` is the fixed point of
    ``v <- model.speed(seg_target_j / rbar(v))``, ``rbar = v (R(t[j+1]) - R(t[j])) / ds_j``
    (the mean flow fraction over the passage), clipped to ``[v_lo_j, v_hi_j]``.
    ``event = (segment, distance into it)`` places the flow-off event (None: no event); its
    time ``t_off`` follows from that segment's speed. ``start_at``, ``t_start_at`` and
    ``v_before_start`` (the speed before it) resume a sweep at a segment (what comes before
    the event does not depend on it).

    Returns
    -------
    v : (n-1,) m/s (nan before ``start_at``)
    t : (n,) time the TCP reaches each point, s after the on command
    t_off : float
        Time of the flow-off event (inf without one).
    """
    n = len(ds)
    v = [math.nan] * n
    t = [math.nan] * (n + 1)
    t[start_at] = float(t_start if t_start_at is None else t_start_at)
    t_off = math.inf
    k_e, d_e = event if event is not None else (-1, 0.0)
    d, lag = ex.dead_time, ex.lag
    speed = model.speed
    # plain floats: this loop runs for every segment of every trial (numpy scalars are slow)
    ds_, target_, lo_, hi_ = (np.asarray(x, dtype=float).tolist()
                              for x in (ds, seg_target, v_lo, v_hi))
    r_, after_, shift_ = (np.asarray(x, dtype=float).tolist()
                          for x in (timing.blend, timing.v, timing.seg))
    j = start_at
    while j < n:
        if (j != k_e and t_off == math.inf and j > start_at
                and flow_fraction(t[j], t_off, d, lag) >= _STEADY):
            # the flow is steady up to the event: speeds no longer depend on time
            end = k_e if k_e > j else n
            vv, tt = _steady_speeds(j, end, v[j - 1], ds, seg_target, v_lo, v_hi, model,
                                    timing)
            v[j:end] = vv.tolist()
            t[j + 1:end + 1] = (t[j] + np.cumsum(tt)).tolist()
            j = end
            continue
        lo, hi, L = lo_[j], hi_[j], ds_[j]
        need = target_[j] * L                                            # m^3
        ra, rb = r_[j], r_[j + 1]
        v_before = (v[j - 1] if j > start_at else after_[max(j - 1, 0)]
                    if v_before_start is None else v_before_start)
        v_after = after_[j + 1] if j + 1 < n else 0.0
        straight = max(L - ra - rb, 0.0)
        t0 = t[j]
        before = delivered(t0, t_off, d, lag)      # (an event in this segment is later)

        def passage(x):
            return ((ra / max(v_before, x) if ra > 0 else 0.0) + straight / x
                    + (rb / max(x, v_after) if rb > 0 else 0.0) + shift_[j])

        vj = hi
        for _ in range(_SWEEP_ITERATIONS):
            T = passage(vj)
            if j == k_e:
                t_off = t0 + timing.into(j, d_e, vj, v_before, L)
            got = delivered(t0 + T, t_off, d, lag) - before
            if need <= 0.0:
                new = hi
            elif got <= 0.0:
                new = lo
            else:
                new = min(max(float(speed(need / (vj * got))), lo), hi)
            done = abs(new - vj) <= 1e-9 * vj
            vj = new
            if done:
                break
        if j == k_e:
            t_off = t0 + timing.into(j, d_e, vj, v_before, L)
        v[j] = vj
        t[j + 1] = t0 + passage(vj)
        j += 1
    return np.array(v), np.array(t), t_off


def _steady_speeds(j0: int, j1: int, v_before: float, ds, seg_target, v_lo, v_hi, model,
                   timing: _Timing):
    """:func:`_sweep` for segments ``j0 .. j1-1`` under steady flow (``r = 1``): each
    segment's fixed point depends on its neighbours' speeds only (their blends), not on
    time, so all are iterated at once (``v_before``: the speed before them). Returns their
    speeds and passage times."""
    sl = slice(j0, j1)
    L, need = ds[sl], seg_target[sl] * ds[sl]
    lo, hi = v_lo[sl], v_hi[sl]
    ra, rb = timing.blend[j0:j1], timing.blend[j0 + 1:j1 + 1]
    after = np.append(timing.v[j0 + 1:j1 + 1], 0.0)[:j1 - j0]
    straight = np.maximum(L - ra - rb, 0.0)
    shift = timing.seg[sl]
    v = hi.astype(float).copy()

    def passage(v):
        before = np.concatenate([[v_before], v[:-1]])
        with np.errstate(divide="ignore", invalid="ignore"):
            return (np.where(ra > 0, ra / np.maximum(before, v), 0.0) + straight / v
                    + np.where(rb > 0, rb / np.maximum(v, after), 0.0) + shift)

    for _ in range(_SWEEP_ITERATIONS):
        T = passage(v)
        with np.errstate(divide="ignore", invalid="ignore"):
            new = np.where(need > 0, np.clip(model.speed(need / np.maximum(v * T, 1e-300)),
                                             lo, hi), hi)
        done = np.all(np.abs(new - v) <= 1e-9 * v)
        v = new
        if done:
            break
    return v, passage(v)


#: Fixed-point iterations per segment in :func:`_sweep` (each gains a factor of 5 or more).
_SWEEP_ITERATIONS = 40


#: The flow counts as steady once its predicted fraction is this close to 1.
_STEADY = 1.0 - 1e-6


#: Passes of flow matching, each timed by run_motion to correct the next.
_TIMING_PASSES = 2


#: Sweeps per pass that update the speed after each segment (for the blend at its end).
_BLEND_PASSES = 2


def _retract_time(station) -> float:
    """Duration (s) of the retract move, from rest to rest (a trapezoid)."""
    cfg = station.plan
    L = cfg.retract_height
    v = min(cfg.travel_speed, station.tcp_speed_max)
    a = min(cfg.travel_accel, station.robot.tcp_accel_max)
    return L / v + v / a if L >= v * v / a else 2.0 * math.sqrt(L / a)


def _flow_dwell(seg_target0: float, v_lo0: float, model, station, first: bool,
                end_share: bool = True) -> float:
    """Priming dwell of an adaptive stroke, s, rounded to 1 ms (the program writes it so).

    With dead time ``d``, lag ``tau`` and the model's flow ``q`` at ``v_lo`` (the slowest
    speed the first segment may take, ``v_min`` unless a robot limit is lower): the flow
    reaches ``r0 = A_0 / A(v_lo)`` (``A_0``: the first segment's target, ``A(v_lo)`` the most
    the model lays in range; at most R0_MAX) at ``t_r = d - tau ln(1 - r0)``; from then on
    the rising flow lays ``A_0`` at ``v_lo`` or faster. Waiting puts ``q R(t)`` at point 0
    (``R``: :func:`delivered`), which should be the end's share ``V = pi D A_0 / 8``
    (:func:`end_blob`). If waiting until ``t_r`` puts less, the dwell waits until
    ``q R(t) = V``; if more, the dwell is shorter, ``t_r - (R(t_r) - V / q) / r0``: the
    robot then starts at ``v_lo`` while the flow still lacks, and the material waited less
    at point 0 is what that start lacks (``q int (r0 - r) dt`` up to ``t_r``), so both add
    up to ``V``. ``end_share`` False (a start at a junction): ``V = 0``. ``[plan] dwell_s``
    replaces the formula; the first stroke adds ``first_dwell_extra_s``.
    """
    cfg, ex = station.plan, station.extruder
    if cfg.dwell is not None:
        base = cfg.dwell
    else:
        d, lag = ex.dead_time, ex.lag
        r0 = min(max(seg_target0, 0.0) / float(model.area(v_lo0)), R0_MAX)
        t_r = d - lag * math.log1p(-r0)
        blob = (end_blob(seg_target0, station.tool.nozzle_diameter) / float(model.flow(v_lo0))
                if end_share else 0.0)
        at_r0 = delivered(t_r, math.inf, d, lag)
        if at_r0 <= blob:
            base = delivered_until(blob, d, lag)
        else:
            base = max(t_r - (at_r0 - blob) / r0, 0.0)
    return round(base + (cfg.first_dwell_extra if first else 0.0), 3)


def _event_options(s_pt, r, phi, v, a) -> list[tuple[int, float, float]]:
    """Where the off event can fire, per point ``f`` (1 .. n-1): ``(f, lo, hi)`` along the
    path, from the planned blend down to the least the corner allows (the event fires at
    the blend entry); an unblended point fires where it stands."""
    n = len(s_pt)
    out = []
    for f in range(1, n):
        if f == n - 1 or r[f] <= 0.0:
            out.append((f, s_pt[f], s_pt[f]))
        else:
            least = min(min_blend(phi[f], max(v[f - 1], v[f]), a), r[f])
            out.append((f, s_pt[f] - r[f], s_pt[f] - least))
    return out


def _root(fn, lo: float, hi: float, f_lo: float, f_hi: float, tol: float,
          f_tol: float) -> float:
    """The root of ``fn`` between ``lo`` (``fn <= 0``) and ``hi`` (``fn > 0``) by the
    Illinois method (regula falsi, the stale end's value halved): ``hi - lo <= tol`` or
    ``|fn| <= f_tol``."""
    side = 0
    for _ in range(60):
        if hi - lo <= tol:
            break
        x = min(max(hi - f_hi * (hi - lo) / (f_hi - f_lo), lo), hi)
        fx = fn(x)
        if abs(fx) <= f_tol:
            return x
        if fx <= 0.0:
            lo, f_lo = x, fx
            if side == -1:
                f_hi *= 0.5
            side = -1
        else:
            hi, f_hi = x, fx
            if side == 1:
                f_lo *= 0.5
            side = 1
    return 0.5 * (lo + hi)


def _timed(path: _Path, v, r, flow_off: int, s: PlanSettings):
    """When the TCP reaches every point (n,) and when the flow-off event fires, s from the
    start of the process moves (:func:`crackfill.motion.run_motion` on them)."""
    st = s.station
    items = []
    for i in range(1, len(path.poses)):
        items.append(Move("movep", path.poses[i], v=float(v[i - 1]), a=s.accel, r=float(r[i])))
        if i == flow_off:
            items.append(Event(EXTRUDER_EVENT, (st.extruder.digital_out, False)))
    motion = run_motion(items, q_start=path.Q[0], dh=st.robot.dh,
                        T_flange_tcp=st.tool.T_flange_tcp, limits=st.robot.limits)
    return np.concatenate([[0.0], motion.arrive]), float(motion.events[0][0])


def _shortfall(v, t, t_off: float, ds, seg_target, model, ex, start: int) -> float:
    """Material (m^3) the segments from ``start`` on lack of their targets (where the flow
    is too low even at the slowest speed)."""
    d, lag = ex.dead_time, ex.lag
    lack = 0.0
    for j in range(start, len(ds)):
        laid = float(model.flow(v[j])) * (delivered(t[j + 1], t_off, d, lag)
                                          - delivered(t[j], t_off, d, lag))
        lack += max(float(seg_target[j]) * ds[j] - laid, 0.0)
    return lack


@dataclass
class _Flowed:
    """An adaptive stroke after flow matching (see :func:`flow_matched`)."""

    path: _Path              # with the points flow matching inserted
    v: np.ndarray            # (n-1,) planned speeds
    blend: np.ndarray        # (n,)
    flow_off: int
    dwell: float
    hold: float              # s at the last point before the retract (after_run_hold)
    seg_bead: np.ndarray     # (n-1,) predicted bead area of each segment, m^2
    v_match: np.ndarray      # (n-1,) flow-matched speeds before the acceleration limits
    v_cap: np.ndarray        # (n-1,) steady speeds after every robot limit


def flow_matched(path: _Path, s: PlanSettings, first: bool, label,
                 joined: tuple[bool, bool] = (False, False),
                 air: float | None = None) -> _Flowed:
    """Speeds, blends, priming dwell and flow-off event of an adaptive stroke whose speeds
    follow the predicted flow (module doc, "How plan() decides").

    The dwell is :func:`_flow_dwell`'s. Then, _TIMING_PASSES times:

    1. :func:`_sweep` from the first point with the off event at arc length ``s_e``, found
       by a root search so that the material the model predicts onto the last point during
       the hold there and the retract is :func:`end_blob` of its target plus what the
       segments after the event lack (:func:`_shortfall`); with ``air`` (m^3) the nozzle
       holds there (:func:`after_run_hold`) until at most ``air`` is predicted to come
       after the retract; swept _BLEND_PASSES more times in the first pass to
       learn the speed after each segment (the blend at its end runs at the higher of the
       two).
    2. Only in the first pass: segments over which the predicted flow changes by more than
       SPLIT_CHANGE are cut into pieces (:func:`_pieces`), and the passes start again.
    3. The event goes to the blend entry of the point whose blend range
       (:func:`_event_options`) holds ``s_e`` within EVENT_TOL, its blend set to put it
       there; if none does, a point is inserted where one will (once: the passes start
       again), or the nearest is taken (also when even the earliest event leaves too much:
       a stroke too short for the after-run).
    4. The sweep's speeds pass the robot limits (:func:`limited_speeds`) and are timed by
       :func:`_timed`, whose passage times correct the next pass (:func:`_timing_from`).

    The predicted beads are those of the last timed motion. ``joined``: whether the start
    and the end lie on another stroke (no end share there, see the module docstring).
    """
    st, model = s.station, s.model
    ex, a = st.extruder, s.accel
    d, lag = ex.dead_time, ex.lag
    t_retract = _retract_time(st)
    subdivided = inserted = False
    restart = True
    while restart:
        restart = False
        P, ds, A = path.P, path.ds, path.seg_target
        n = len(P)
        s_pt = np.concatenate([[0.0], np.cumsum(ds)])
        phi = turn_angles(P)
        v_cap = limited_speeds(np.minimum(path.v_want, path.v_robot), P, ds, a)[0]
        v_lo = np.minimum(model.v_min, v_cap)
        dwell = _flow_dwell(float(A[0]), float(v_lo[0]), model, st, first,
                            end_share=not joined[0])
        blob = 0.0 if joined[1] else end_blob(float(path.target[-1]), st.tool.nozzle_diameter)
        prefix = {}

        def run(event, timing):
            """Speeds and times with the event at ``(segment, distance into it)``."""
            if prefix.get("timing") is not timing:      # what comes before the event
                old = prefix.get("timing")
                j = 0                                   # the first segment the change reaches
                if old is not None:
                    changed = ((old.seg != timing.seg) | (old.v != timing.v)
                               | (old.blend[:-1] != timing.blend[:-1])
                               | (old.blend[1:] != timing.blend[1:]))
                    j = max(int(np.argmax(changed)) - 1, 0) if changed.any() else n - 1
                v0, t0, _ = prefix.get("sweep", (None, None, None))
                v1, t1, _ = _sweep(ds, A, v_lo, v_cap, model, ex, dwell, None, timing,
                                   start_at=j, t_start_at=t0[j] if j else None,
                                   v_before_start=v0[j - 1] if j else None)
                if j:
                    v1[:j], t1[:j] = v0[:j], t0[:j]
                prefix.update(timing=timing, sweep=(v1, t1, math.inf))
            v0, t0, _ = prefix["sweep"]
            k = event[0]
            v, t, t_off = _sweep(ds, A, v_lo, v_cap, model, ex, dwell, event, timing,
                                 start_at=k, t_start_at=t0[k],
                                 v_before_start=v0[k - 1] if k else None)
            v[:k], t[:k] = v0[:k], t0[:k]
            return v, t, t_off

        def at(s_e):
            k = int(np.clip(np.searchsorted(s_pt, s_e) - 1, 0, n - 2))
            return k, s_e - s_pt[k]

        def excess(s_e, timing):
            """How much more the last point gets than its rule asks, m^3."""
            event = at(s_e)
            v, t, t_off = run(event, timing)
            hold = (0.0 if air is None
                    else after_run_hold(model, ex, v[-1], t[-1], t_off, t_retract, air))
            return (end_ooze(model, ex, v[-1], t[-1], t_off, t_retract + hold) - blob
                    - _shortfall(v, t, t_off, ds, A, model, ex, event[0]))

        def solve(timing):
            """The event position: where the excess, which rises with it, changes sign
            (bracketed by points, searched from the end in growing steps)."""
            fn = partial(excess, timing=timing)
            hi, f_hi = n - 1, fn(s_pt[-1])
            if f_hi <= 0.0:
                return s_pt[-1]
            step = 1
            while True:
                lo = max(hi - step, 0)
                f_lo = fn(s_pt[lo])
                if f_lo <= 0.0 or lo == 0:
                    break
                hi, f_hi, step = lo, f_lo, 2 * step
            if f_lo > 0.0:
                return 0.0
            while hi - lo > 1:
                mid = (lo + hi) // 2
                f_mid = fn(s_pt[mid])
                lo, f_lo, hi, f_hi = ((mid, f_mid, hi, f_hi) if f_mid <= 0.0
                                      else (lo, f_lo, mid, f_mid))
            return _root(fn, s_pt[lo], s_pt[hi], f_lo, f_hi, 1e-7, 1e-3 * max(blob, 1e-15))

        timing = _Timing(limited_speeds(v_cap, P, ds, a)[1], v_cap, np.zeros(n - 1))
        for p in range(_TIMING_PASSES):
            for _ in range(1 if not subdivided else _BLEND_PASSES + 1 if p == 0 else 1):
                s_e = solve(timing)
                v_flow, t_flow, t_off = run(at(s_e), timing)
                timing = dataclasses.replace(timing, v=v_flow,
                                             blend=limited_speeds(v_flow, P, ds, a)[1])
            if not subdivided:
                subdivided = True
                pieces = _pieces(ds, A, t_flow, t_off, ex)
                if (pieces > 1).any():
                    path, restart = _subdivide(path, pieces, s, label), True
                    break
            options = _event_options(s_pt, timing.blend, phi, v_flow, a)
            gap = [max(lo - s_e, s_e - hi, 0.0) for _, lo, hi in options]
            f, ev_lo, ev_hi = options[int(np.argmin(gap))]
            if min(gap) > EVENT_TOL and not inserted and s_e > 0.0:
                inserted = True                  # a point whose blend entry can be at s_e
                k, delta = at(s_e)
                D, half = float(ds[k]), BLEND_FRACTION / 2
                x = (delta / (1 - half) if delta / (1 - half) <= D / 2
                     else (delta + half * D) / (1 + half))
                path = _insert(path, k, min(max(x, 10 * MIN_SPACING), D - 10 * MIN_SPACING),
                               s, label)
                restart = True
                break
            r_cap = np.full(n, np.inf)
            if ev_hi > ev_lo:                    # the event at this point's blend entry
                r_cap[f] = s_pt[f] - min(max(s_e, ev_lo), ev_hi)
                event = (f - 1, ds[f - 1] - r_cap[f])
            else:
                event = (f - 1, ds[f - 1])
            v_match = run(event, timing)[0]
            v, r, _ = limited_speeds(v_match, P, ds, a, r_cap)
            arrive, t_event = _timed(path, v, r, f, s)
            timing = _timing_from(ds, r, v, arrive, t_event, f)
    t, t_off = dwell + arrive, dwell + t_event
    got = np.array([delivered(t[j + 1], t_off, d, lag) - delivered(t[j], t_off, d, lag)
                    for j in range(n - 1)])
    hold = 0.0 if air is None else after_run_hold(model, ex, v[-1], t[-1], t_off, t_retract, air)
    return _Flowed(path, v, r, f, dwell, hold, model.flow(v) * got / ds, v_match, v_cap)
