"""The time law of UR moves: where the TCP is, every 2 ms, when a list of moves runs.

:func:`run_motion` turns the motion items of a program (:class:`Move`, :class:`Wait`,
:class:`Event`) into a sampled TCP path with its event times. The planner times its plans
with it (``FillPlan.cycle_time``); the URScript interpreter times compiled programs with it;
the deposition simulator lays material along what it returns. It is a model of a UR
controller, not a copy of one; what it assumes is stated here once.

The model
---------
Samples
    Every ``dt`` (0.002 s, the controller's 500 Hz), from 0. Every item starts on a tick:
    a move that ends between two ticks rests at its target until the next one, so each stop
    point is sampled exactly (as the controller, which plans on its own clock). Speeds are
    never scaled to fit the grid. ``sampling="moves"`` keeps every tick while a move runs
    but only the first and last tick of a rest (a ``Wait``, or waits that follow each other
    with no event between them): the TCP holds still in between, so interpolating the
    samples gives every tick's position, and memory follows the moving time, not the
    waiting time. ``sampling="timing"`` (for times and spans only) also keeps only
    the first and last tick of each chain of linear moves and at most
    :data:`TIMING_MOVEJ_SAMPLES` ticks of a ``movej``: memory follows the number of items.
Linear moves (``movel``, ``movep``)
    A run of consecutive linear moves joined by blends (``r > 0``) is one path, travelled
    without stopping; it ends at rest at the first target with ``r = 0``, or whose next item
    is not a linear move (a ``Wait``, a ``movej``, the end: their blend is not executed).
    The path is straight from target to target; around a blended corner it follows the
    circular arc tangent to both segments at distance ``r`` from the corner (so it stays
    inside the blend radius; ``r`` is first reduced to half the shorter adjacent segment,
    so blends never overlap). Along the path the speed is the largest profile that

    * moves at the move's speed ``v`` on its straight part (cruise),
    * changes from ``v_i`` to ``v_{i+1}`` inside the blend between moves ``i`` and ``i+1``
      at up to ``0.6 a`` along the path, keeping the centripetal acceleration ``v^2 / R``
      of the arc below ``0.8 a`` (so the whole acceleration stays below ``a``: 0.6^2 +
      0.8^2 = 1), and otherwise keeps the speed through the blend,
    * accelerates and decelerates with ``a`` (trapezoids) elsewhere, from rest at the start
      and to rest at the end, spilling out of a blend into the straight parts when the blend
      is too short for the change,

    computed by a forward and a backward pass over the pieces (straight parts and arcs).
    ``movel`` and ``movep`` follow the same law here (``movep`` is the process move that
    keeps its speed through blends; a real ``movel`` may slow more in a blend). A corner
    turning by more than 179.9 deg, or a segment of zero length, cannot be blended: the path
    stops there. A linear move that does not change the position takes no time.
    Orientation (``orientation=True``) is interpolated by slerp along each move by the
    fraction of its length travelled, and through a blend linearly in arc length.
``movej``
    All joints move together on one trapezoid in time, that of the joint that moves farthest
    (the leading axis) at ``v`` (rad/s) and ``a`` (rad/s^2); the TCP path is the forward
    kinematics of the interpolated joints. A ``movej`` always ends at rest (its blend is not
    modelled). A pose target is solved by inverse kinematics nearest the current joints.
``Wait``
    Holds the position for ``seconds``.
``Event``
    Takes no time. After a blended linear move it fires when the TCP enters that move's blend
    (as UR controllers run the statements after a blended move early); after a move that
    ends at rest, when the move ends; otherwise when the previous item ends.

The joint configuration after linear moves is the inverse kinematics of the last target
nearest the joints before them (computed only where a ``movej`` or the end needs it).

Layout: the items and :class:`Motion` are defined in :mod:`crackfill.motion_items` (and
exported here), the trapezoids and the blended paths in :mod:`crackfill.motion_paths`;
this module runs them.
"""

from __future__ import annotations

import math

import numpy as np

from crackfill import kinematics
from crackfill.errors import CrackfillError
from crackfill.geometry import check_transform, invert
from crackfill.kinematics import forward_many
from crackfill.motion_items import (_KINDS, LINEAR_KINDS, Event, Motion, MotionTooLong, Move,
                                    Wait, _where)
from crackfill.motion_paths import (_MAX_TURN, _TINY, _build_pieces, _Chain, _chain_positions,
                                    _chain_times, _ramp_s, _trapezoids)

__all__ = ["Move", "Wait", "Event", "Motion", "MotionTooLong", "run_motion", "LINEAR_KINDS",
           "SAMPLING", "TIMING_MOVEJ_SAMPLES"]

#: run_motion's ``sampling`` choices (module doc, *Samples*).
SAMPLING = ("ticks", "moves", "timing")

#: Most samples of one ``movej`` with ``sampling="timing"`` (evenly spread over its ticks).
TIMING_MOVEJ_SAMPLES = 1000

# The last tick whose time k * dt a float64 holds exactly (2**52 ticks of 2 ms: 285,000 years).
_MAX_TICK = 2 ** 52


# --------------------------------------------------------------------------------------------
# The runner


def _ticks(t0: float, t1: float, dt: float) -> tuple[int, int]:
    """First and one-past-last tick of an item from ``t0`` (a tick) to ``t1`` (exact)."""
    k0 = int(round(t0 / dt))
    k1 = max(int(math.ceil(t1 / dt - 1e-9)), k0)
    return k0, k1


def _check_move(m: Move, index: int) -> None:
    where = _where(m, index)
    if m.kind not in _KINDS:
        raise CrackfillError(f"{where}: unknown move {m.kind!r}; expected one of "
                             f"{', '.join(_KINDS)}")
    for name, value in (("v", m.v), ("a", m.a)):
        if not (isinstance(value, (int, float, np.floating)) and math.isfinite(value)
                and value > 0):
            raise CrackfillError(f"{where}: {m.kind} {name} = {value!r}: must be a number "
                                 "above 0")
    if not (isinstance(m.r, (int, float, np.floating)) and math.isfinite(m.r) and m.r >= 0):
        raise CrackfillError(f"{where}: {m.kind} blend radius r = {m.r!r}: must be 0 or more")


def _tcp_targets(items: list, indices: list[int], dh, T_flange_tcp) -> np.ndarray:
    """``T_base_tcp`` (n, 4, 4) of linear moves' targets: poses, or joints moved by FK."""
    out = np.empty((len(indices), 4, 4))
    joint_rows, joint_q = [], []
    for row, j in enumerate(indices):
        target = np.asarray(items[j].target, dtype=float)
        if target.shape == (6,):
            joint_rows.append(row)
            joint_q.append(target)
        elif target.shape == (4, 4):
            out[row] = target
        else:
            raise CrackfillError(f"{_where(items[j], j)}: {items[j].kind} target must be a 4x4 "
                                 f"pose or 6 joint angles, got shape {target.shape}")
    if joint_rows:
        out[joint_rows] = forward_many(np.array(joint_q), dh=dh) @ T_flange_tcp
    R = out[:, :3, :3]
    bad = ~np.all(np.isfinite(out), axis=(1, 2))
    bad |= np.any(np.abs(out[:, 3] - [0.0, 0.0, 0.0, 1.0]) > 1e-6, axis=1)
    ortho = np.abs(R @ np.transpose(R, (0, 2, 1)) - np.eye(3)).max(axis=(1, 2))
    bad |= ~(ortho <= 1e-6) | ~(np.linalg.det(np.where(np.isfinite(R), R, 0.0)) > 0)
    if bad.any():
        j = indices[int(np.flatnonzero(bad)[0])]
        raise CrackfillError(f"{_where(items[j], j)}: {items[j].kind} target is not a rigid "
                             "transform (a 4x4 with a proper rotation and last row 0 0 0 1)")
    return out


class _Recorder:
    """Collects the samples (on increasing ticks), events, arrivals and spans of a run."""

    def __init__(self, n_items: int, orientation: bool, sampling: str, max_samples, dt):
        self.orientation = orientation
        self.sampling = sampling
        self.max_samples = max_samples
        self.dt = dt
        self.count = 0
        self.rest = None  # pending: [first tick, last tick, pose, events so far, item, index]
        self.ticks, self.P, self.v, self.R = [], [], [], []
        self.events: list[tuple[float, Event]] = []
        self.arrive: list[float] = []
        self.spans = np.zeros((n_items, 2))

    def ticks_of(self, k0: int, k1: int, kind: str, item, index: int) -> np.ndarray:
        """The ticks ``k0 .. k1 - 1`` of a move (``kind``: "linear" or "movej") or a rest
        (``"rest"``, sampling "ticks") that are sampled, after checking the run's limits."""
        self.clock(k1, item, index)
        n = k1 - k0
        if n > 2 and kind == "linear" and self.sampling == "timing":
            n = 2
        elif n > TIMING_MOVEJ_SAMPLES and kind == "movej" and self.sampling == "timing":
            n = TIMING_MOVEJ_SAMPLES
        self.add(n, item, index)  # before anything is allocated
        if n < k1 - k0:
            return np.unique(np.round(np.linspace(k0, k1 - 1, n)).astype(np.int64))
        return np.arange(k0, k1, dtype=np.int64)

    def clock(self, k1: int, item, index: int) -> None:
        if k1 > _MAX_TICK:
            raise MotionTooLong(item, index, f"the program's clock passes "
                                f"{_MAX_TICK * self.dt:.3g} s here: too long to time")

    def add(self, n: int, item, index: int) -> None:
        self.count += n
        if self.max_samples is not None and self.count > self.max_samples:
            raise MotionTooLong(item, index, f"the motion up to here needs more than "
                                f"{self.max_samples:,} samples ({self.max_samples * self.dt:,.0f}"
                                f" s of moving at one every {self.dt * 1e3:g} ms): too long "
                                "to time")

    def emit(self, ticks: np.ndarray, P, v, R=None) -> None:
        if len(ticks):
            self.flush()
            self.ticks.append(ticks)
            self.P.append(P)
            self.v.append(v)
            if self.orientation:
                self.R.append(R)

    def hold(self, k0: int, k1: int, T: np.ndarray, item=None, index: int = -1) -> None:
        """Rest at ``T`` over ticks ``k0 .. k1 - 1``."""
        if k1 <= k0:
            return
        if self.sampling == "ticks":
            ticks = self.ticks_of(k0, k1, "rest", item, index)
            n = len(ticks)
            self.emit(ticks, np.tile(T[:3, 3], (n, 1)), np.zeros(n),
                      np.tile(T[:3, :3], (n, 1, 1)) if self.orientation else None)
            return
        # Sparse: one rest from the first to the last tick. Waits that follow each other with
        # no event between them make one rest (a loop of sleeps costs two samples).
        self.clock(k1, item, index)
        rest = self.rest
        if (rest is not None and rest[1] == k0 - 1 and rest[2] is T
                and rest[3] == len(self.events)):
            rest[1] = k1 - 1
            return
        self.flush()
        self.rest = [k0, k1 - 1, T, len(self.events), item, index]

    def flush(self) -> None:
        """Write the pending rest: its first and last tick."""
        if self.rest is None:
            return
        k0, k_last, T, _, item, index = self.rest
        self.rest = None
        ticks = np.array([k0, k_last] if k_last > k0 else [k0], dtype=np.int64)
        n = len(ticks)
        self.add(n, item, index)
        self.ticks.append(ticks)
        self.P.append(np.tile(T[:3, 3], (n, 1)))
        self.v.append(np.zeros(n))
        if self.orientation:
            self.R.append(np.tile(T[:3, :3], (n, 1, 1)))


def _linear_run(items: list, i: int, T_cur: np.ndarray, dh, T_flange_tcp, cache: dict):
    """The chain of linear moves starting at ``items[i]``: the moves' indices, their targets
    (n, 4, 4) and, per move, the indices of the events that follow it.

    ``cache`` keeps targets already converted (a chain broken at a corner that cannot be
    blended leaves the rest for the next call)."""
    move_idx, after = [], []
    j = i
    while True:                        # the moves joined by r > 0, events between them
        m = items[j]
        _check_move(m, j)
        move_idx.append(j)
        k = j + 1
        evs = []
        while k < len(items) and isinstance(items[k], Event):
            evs.append(k)
            k += 1
        after.append(evs)
        nxt = items[k] if k < len(items) else None
        if not (m.r > 0 and isinstance(nxt, Move) and nxt.kind in LINEAR_KINDS):
            break
        j = k
    todo = [j for j in move_idx if j not in cache]
    if todo:
        for j, T in zip(todo, _tcp_targets(items, todo, dh, T_flange_tcp)):
            cache[j] = T
    targets = np.array([cache.pop(j) for j in move_idx])
    # the path stops at a corner that cannot be blended (reversal, zero-length segment)
    P = np.vstack([T_cur[:3, 3], targets[:, :3, 3]])
    d = np.diff(P, axis=0)
    L = np.linalg.norm(d, axis=1)
    u = d / np.maximum(L, _TINY)[:, None]
    cos = np.clip(np.sum(u[:-1] * u[1:], axis=1), -1.0, 1.0)
    ok = (L[:-1] >= _TINY) & (L[1:] >= _TINY) & (np.arccos(cos) < _MAX_TURN)
    if not ok.all():
        c = int(np.flatnonzero(~ok)[0]) + 1
        for j, T in zip(move_idx[c:], targets[c:]):
            cache[j] = T
        move_idx, targets, after = move_idx[:c], targets[:c], after[:c]
    return move_idx, targets, after


def _run_chain(items, move_idx, targets, after, T_cur, t0, dt, rec: _Recorder) -> float:
    """Sample a chain of linear moves starting at tick time ``t0``; returns its end time."""
    moves = [items[j] for j in move_idx]
    n = len(moves)
    ch = _Chain(P=np.vstack([T_cur[:3, 3]] + [T[:3, 3] for T in targets]),
                R=np.stack([T_cur[:3, :3]] + [T[:3, :3] for T in targets]),
                v=np.array([m.v for m in moves], dtype=float),
                a=np.array([m.a for m in moves], dtype=float),
                r=np.array([m.r for m in moves], dtype=float))
    _build_pieces(ch)
    total = float(ch.pieces["t_start"][-1])
    k0, k1 = _ticks(t0, t0 + total, dt)
    ticks = rec.ticks_of(k0, k1, "linear", moves[0], move_idx[0])
    P, v, R = _chain_positions(ch, ticks * dt - t0, rec.orientation)
    rec.emit(ticks, P, v, R)
    t_arrive, t_entry = _chain_times(ch)
    blended = ch.pieces["r"] > 0
    issued = t0
    for idx in range(n):
        # a blended move returns (and its events fire) as the TCP enters its blend
        returns = t0 + float(t_entry[idx] if blended[idx] else t_arrive[idx])
        if idx == n - 1:
            returns = t0 + total
        rec.arrive.append(t0 + float(t_arrive[idx]))
        rec.spans[move_idx[idx]] = (issued, returns)
        for e in after[idx]:
            rec.events.append((returns, items[e]))
            rec.spans[e] = returns
        issued = returns
    return t0 + total


def _run_movej(m: Move, index: int, q0: np.ndarray, t0: float, dt: float, dh, limits,
               T_flange_tcp, rec: _Recorder) -> tuple[float, np.ndarray]:
    """Sample one movej from joints ``q0`` at tick time ``t0``; returns (end time, joints)."""
    target = np.asarray(m.target, dtype=float)
    if target.shape == (4, 4):
        try:
            T = check_transform(target, "target")
        except ValueError as exc:
            raise CrackfillError(f"{_where(m, index)}: movej target: {exc}") from None
        q1 = kinematics.solve(T @ invert(T_flange_tcp), seed=q0, dh=dh, limits=limits,
                              label=f"the movej target of {_where(m, index)}")
    elif target.shape == (6,) and np.all(np.isfinite(target)):
        q1 = target.copy()
    else:
        raise CrackfillError(f"{_where(m, index)}: movej target must be 6 joint angles (rad) "
                             f"or a 4x4 pose, got shape {target.shape}")
    delta = q1 - q0
    D = float(np.max(np.abs(delta)))
    total = 0.0
    if D >= _TINY:
        vp, t1, t2, t3, d1, d2 = (float(x) for x in _trapezoids(
            np.array(D), np.array(0.0), np.array(0.0), np.array(float(m.v)),
            np.array(float(m.a))))
        total = t1 + t2 + t3
        k0, k1 = _ticks(t0, t0 + total, dt)
        ticks = rec.ticks_of(k0, k1, "movej", m, index)
        if len(ticks):
            tau = ticks * dt - t0
            s, _ = _ramp_s(tau, 0.0, vp, float(m.a), t1, t2, d1, d2, D)
            T = forward_many(q0 + np.outer(s / D, delta), dh=dh) @ T_flange_tcp
            P = T[:, :3, 3]
            P_end = (kinematics.forward(q1, dh=dh) @ T_flange_tcp)[:3, 3]
            t_ext = np.append(tau, max(total, tau[-1] + 1e-9))
            v = np.linalg.norm(np.gradient(np.vstack([P, P_end]), t_ext, axis=0), axis=1)[:-1]
            v[0] = 0.0
            rec.emit(ticks, P, v, T[:, :3, :3] if rec.orientation else None)
    rec.arrive.append(t0 + total)
    rec.spans[index] = (t0, t0 + total)
    return t0 + total, q1


def run_motion(items, *, q_start, dh: kinematics.DH = kinematics.UR10E_DH, T_flange_tcp,
               dt: float = 0.002, limits: kinematics.JointLimits | None = None,
               orientation: bool = False, sampling: str = "ticks",
               max_samples: int | None = None) -> Motion:
    """Time a list of motion items (see the module doc for the model).

    Parameters
    ----------
    items : sequence of Move, Wait, Event
    q_start : (6,) float
        Joint angles at the start, rad.
    dh : DH
        Kinematics of the arm.
    T_flange_tcp : (4, 4) float
        The TCP the linear targets refer to.
    dt : float
        Sample period, s.
    limits : JointLimits, optional
        For the inverse kinematics of pose targets of movej and of the joints after linear
        moves (default +-360 deg).
    orientation : bool
        Also return the TCP orientation of every sample (``Motion.R_base_tcp``).
    sampling : {"ticks", "moves", "timing"}
        Which ticks are sampled (module doc, *Samples*): every one; every one while a move
        runs and the first and last of each rest; or, for timing only, the first and
        last tick of each rest and each chain of linear moves and at most
        :data:`TIMING_MOVEJ_SAMPLES` ticks of each ``movej``. Times, spans, events and
        arrivals are the same for all three.
    max_samples : int, optional
        Raise :class:`MotionTooLong` rather than keep more samples than this.

    Returns
    -------
    Motion

    Raises
    ------
    CrackfillError
        For a bad item (naming its line, or its index when it has none), or a target the
        arm cannot reach where its joints are needed.
    MotionTooLong
        (a CrackfillError) For more than ``max_samples`` samples, or a clock past
        :data:`_MAX_TICK` ticks, naming the item where the limit was passed.

    Examples
    --------
    >>> import numpy as np
    >>> from crackfill import kinematics
    >>> q = np.array([0.0, -1.6, 1.6, -1.57, -1.57, 0.0])
    >>> T = kinematics.forward(q)
    >>> T2 = T.copy(); T2[0, 3] += 0.1
    >>> m = run_motion([Move("movel", T2, v=0.1, a=1.0)], q_start=q, T_flange_tcp=np.eye(4))
    >>> round(m.duration, 3), bool(np.allclose(m.P_base_tcp[-1], T2[:3, 3], atol=1e-12))
    (1.1, True)
    """
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise CrackfillError(f"run_motion: dt = {dt!r} s must be a number above 0")
    limits = limits or kinematics.DEFAULT_LIMITS
    T_flange_tcp = check_transform(T_flange_tcp, "T_flange_tcp")
    T_tcp_flange = invert(T_flange_tcp)
    items = list(items)
    q = np.asarray(q_start, dtype=float).reshape(6)
    T_cur = kinematics.forward(q, dh=dh) @ T_flange_tcp
    q_valid = True                     # False after linear moves, until IK is needed
    t_now = 0.0                        # exact end of the last item
    if sampling not in SAMPLING:
        raise CrackfillError(f"run_motion: sampling = {sampling!r}: choose one of "
                             f"{', '.join(SAMPLING)}")
    rec = _Recorder(len(items), orientation, sampling, max_samples, dt)
    cache: dict[int, np.ndarray] = {}

    def joints(label: str) -> np.ndarray:
        nonlocal q, q_valid
        if not q_valid:
            q = kinematics.solve(T_cur @ T_tcp_flange, seed=q, dh=dh, limits=limits, label=label)
            q_valid = True
        return q

    i = 0
    while i < len(items):
        item = items[i]
        if isinstance(item, Event):
            rec.events.append((t_now, item))
            rec.spans[i] = t_now
            i += 1
            continue
        t0 = math.ceil(t_now / dt - 1e-9) * dt          # every item starts on a tick
        if isinstance(item, Wait):
            if not (isinstance(item.seconds, (int, float, np.floating))
                    and math.isfinite(item.seconds) and item.seconds >= 0):
                raise CrackfillError(f"{_where(item, i)}: wait of {item.seconds!r} s: must be "
                                     "0 or more")
            rec.hold(*_ticks(t0, t0 + item.seconds, dt), T_cur, item, i)
            rec.spans[i] = (t0, t0 + item.seconds)
            t_now = t0 + item.seconds
            i += 1
        elif isinstance(item, Move) and item.kind == "movej":
            _check_move(item, i)
            q0 = joints(f"the joints before {_where(item, i)}")
            t_now, q = _run_movej(item, i, q0, t0, dt, dh, limits, T_flange_tcp, rec)
            T_cur = kinematics.forward(q, dh=dh) @ T_flange_tcp
            i += 1
        elif isinstance(item, Move):
            move_idx, targets, after = _linear_run(items, i, T_cur, dh, T_flange_tcp, cache)
            t_now = _run_chain(items, move_idx, targets, after, T_cur, t0, dt, rec)
            T_cur = targets[-1]
            q_valid = False
            i = (after[-1][-1] if after[-1] else move_idx[-1]) + 1
        else:
            raise CrackfillError(f"item {i}: {type(item).__name__} is not a Move, Wait or Event")
    k_end = int(math.ceil(t_now / dt - 1e-9))
    rec.hold(k_end, k_end + 1, T_cur)                  # the final sample, at rest
    rec.flush()
    q_end = joints("the last target")
    ticks = np.concatenate(rec.ticks)
    steps = np.diff(ticks)
    if (ticks[0] != 0 or np.any(steps < 1)
            or sampling == "ticks" and np.any(steps != 1)):  # a bug
        raise AssertionError("run_motion: samples are not on increasing (or, sampling "
                             "'ticks', contiguous) ticks")
    return Motion(t=ticks * dt, P_base_tcp=np.concatenate(rec.P), speed=np.concatenate(rec.v),
                  events=rec.events, arrive=np.array(rec.arrive, dtype=float),
                  duration=float(ticks[-1] * dt), q_end=np.array(q_end, dtype=float),
                  spans=rec.spans,
                  R_base_tcp=np.concatenate(rec.R) if orientation else None)
