"""The fill plan: what the robot does, point by point, to fill the refined cracks.

A :class:`FillPlan` is the program before it is written in URScript: for every stroke the
approach, the flow-on event and priming dwell, the process waypoints with the TCP speed and
blend radius of the move that reaches each one, the flow-off event (early, by the extruder's
lag), and the retract. ``crackfill compile`` turns it into URScript without making any
decision of its own; ``crackfill plan`` makes it from refined waypoints and an extrusion model.

Semantics (shared by the planner, the compiler and the interpreter)
-------------------------------------------------------------------
For each :class:`PlanStroke`, in order:

1. ``movej`` to ``q_approach`` (the joint configuration of ``approach``, a pose above the
   first point along its surface normal), at the plan's joint speed and acceleration.
2. ``movel`` down to ``poses[0]`` at ``travel_speed``, stopping there (no blend).
3. Switch the extruder on, then wait ``dwell`` s (priming: the paste takes the extruder's dead
   time and part of its lag to reach the nozzle). With ``lead`` > 0 the extruder is switched
   on ``lead`` s before the TCP reaches ``poses[0]`` instead, and the wait there is
   ``dwell - lead``: the descent of step 2 runs through the point of :func:`lead_pose`,
   blended, and the on event, issued right after that move, fires as the TCP enters its
   blend (the flow-on command is ``dwell`` s before the first process move either way).
4. For ``i = 1 .. N-1``: a process move to ``poses[i]`` at TCP speed ``speed[i]`` with blend
   radius ``blend[i]`` and acceleration ``process_accel`` (``speed[0]`` and ``blend[0]`` are
   0: point 0 is reached by the approach). ``blend[-1]`` is 0: the stroke ends at rest.
5. The extruder is switched off right after the move to ``poses[flow_off]`` is issued; as on a
   UR controller, that fires when the TCP enters point ``flow_off``'s blend (or reaches the
   point when its blend is 0). The planner chooses ``flow_off`` knowing this.
6. Wait ``hold`` s at ``poses[-1]`` when it is above 0 (the after-run lands in the crack,
   not along the air moves).
7. ``movel`` up to ``retract`` at ``travel_speed``.

The extruder is off before the first stroke and after the last. All values are SI and in the
robot base frame; poses are ``T_base_tcp`` with the tool z axis pointing into the surface.
The program starts with ``movej`` to ``q_home`` and ends with ``movej`` back to it
(:func:`plan_items` lists the whole program as :mod:`crackfill.motion` items).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from crackfill.errors import CrackfillError
from crackfill.fileio import write_atomic
from crackfill.motion_items import Event, Move, Wait
from crackfill.motion_paths import time_to

__all__ = ["PLAN_FORMAT", "PlanStroke", "FillPlan", "EXTRUDER_EVENT", "OVERFILL_TOL",
           "plan_items", "describe", "parse_speed", "lead_pose", "descent_lead_max"]


#: Version of the plan file format; bumped when a field changes meaning.
PLAN_FORMAT = 1


@dataclass(frozen=True, eq=False)
class PlanStroke:
    """One continuous extrusion along part of a crack.

    Attributes
    ----------
    poses : (N, 4, 4) float
        Process waypoints ``T_base_tcp``, N >= 2.
    speed : (N,) float
        TCP speed (m/s) of the move that ends at each point; ``speed[0] = 0``.
    blend : (N,) float
        Blend radius (m) at each point; ``blend[0] = blend[-1] = 0``.
    target_area : (N,) float
        Cross-section area (m^2) this stroke should lay at each point (the crack's measured
        open area times the station's overfill factor, or this pass's share of it).
    bead_area : (N,) float
        Area (m^2) the extrusion model predicts at each point (its two half segments): for
        an adaptive plan the model's area for the planned speed times the predicted flow
        fraction over the segment's timed passage (the module doc), for a fixed-speed plan
        the model's area for the speed.
    flow_off : int
        Index of the point whose move triggers the flow-off event (see the module doc).
    dwell : float
        Seconds from the extruder-on command to the first process move (waited at
        ``poses[0]``, less ``lead``).
    hold : float
        Seconds waited at ``poses[-1]`` before the retract (0: none; older plan files have
        none).
    lead : float
        Seconds before the TCP reaches ``poses[0]`` that the extruder is switched on, on the
        way down (0: at ``poses[0]``; at most ``dwell``). The planner keeps it within the
        extruder's dead time, so that nothing leaves the nozzle before it is there.
    approach, retract : (4, 4) float
        ``T_base_tcp`` above the first and the last point.
    q_approach : (6,) float
        Joint angles (rad) of ``approach``: the ``movej`` target that fixes the arm's
        configuration for the whole stroke.
    component : int
        Crack component the stroke fills.
    pass_index : int
        0 for the first pass over these points, 1, 2, ... for extra passes.
    source : (N,) int
        Index of the refined waypoint (in the stroke's refined input) each point comes from,
        -1 for points the planner inserted (adaptive plans: where the flow changes fast, and
        for the flow-off event).
    """

    poses: np.ndarray
    speed: np.ndarray
    blend: np.ndarray
    target_area: np.ndarray
    bead_area: np.ndarray
    flow_off: int
    dwell: float
    approach: np.ndarray
    retract: np.ndarray
    q_approach: np.ndarray
    component: int = 0
    pass_index: int = 0
    source: np.ndarray | None = None
    hold: float = 0.0
    lead: float = 0.0

    def __post_init__(self):
        poses = np.asarray(self.poses, dtype=float)
        n = len(poses)
        if poses.ndim != 3 or poses.shape[1:] != (4, 4) or n < 2:
            raise ValueError(f"PlanStroke.poses must be (N >= 2, 4, 4), got {poses.shape}")
        object.__setattr__(self, "poses", poses)
        for name in ("speed", "blend", "target_area", "bead_area"):
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != (n,):
                raise ValueError(f"PlanStroke.{name} must be ({n},), got {value.shape}")
            object.__setattr__(self, name, value)
        source = np.full(n, -1) if self.source is None else np.asarray(self.source, dtype=int)
        if source.shape != (n,):
            raise ValueError(f"PlanStroke.source must be ({n},), got {source.shape}")
        object.__setattr__(self, "source", source)
        if not 1 <= int(self.flow_off) <= n - 1:
            raise ValueError(f"PlanStroke.flow_off = {self.flow_off} must be in 1..{n - 1}")
        object.__setattr__(self, "flow_off", int(self.flow_off))
        object.__setattr__(self, "dwell", float(self.dwell))
        object.__setattr__(self, "hold", float(self.hold))
        object.__setattr__(self, "lead", float(self.lead))
        if not 0.0 <= self.lead <= self.dwell:
            raise ValueError(f"PlanStroke.lead = {self.lead} must be in 0..dwell ({self.dwell})")
        for name in ("approach", "retract"):
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != (4, 4):
                raise ValueError(f"PlanStroke.{name} must be (4, 4), got {value.shape}")
            object.__setattr__(self, name, value)
        q = np.asarray(self.q_approach, dtype=float)
        if q.shape != (6,):
            raise ValueError(f"PlanStroke.q_approach must be (6,), got {q.shape}")
        object.__setattr__(self, "q_approach", q)
        object.__setattr__(self, "component", int(self.component))
        object.__setattr__(self, "pass_index", int(self.pass_index))

    @property
    def points(self) -> np.ndarray:
        """Waypoint positions (N, 3), m."""
        return self.poses[:, :3, 3]

    @property
    def length(self) -> float:
        """Path length of the process moves, m."""
        return float(np.linalg.norm(np.diff(self.points, axis=0), axis=1).sum())

    def to_dict(self) -> dict:
        """The stroke's plan.json entry; ``hold_s`` and ``lead_s`` only when above 0 (a plan
        without them keeps the file, and so the digest, it had before they existed)."""
        optional = {"hold_s": self.hold} if self.hold > 0 else {}
        optional |= {"lead_s": self.lead} if self.lead > 0 else {}
        return {
            "component": self.component, "pass_index": self.pass_index,
            "poses": self.poses.tolist(), "speed_m_s": self.speed.tolist(),
            "blend_m": self.blend.tolist(), "target_area_m2": self.target_area.tolist(),
            "bead_area_m2": self.bead_area.tolist(), "flow_off": self.flow_off,
            "dwell_s": self.dwell, **optional, "approach": self.approach.tolist(),
            "retract": self.retract.tolist(), "q_approach_rad": self.q_approach.tolist(),
            "source": self.source.tolist(),
        }

    @classmethod
    def from_dict(cls, data: dict) -> "PlanStroke":
        return cls(poses=data["poses"], speed=data["speed_m_s"], blend=data["blend_m"],
                   target_area=data["target_area_m2"], bead_area=data["bead_area_m2"],
                   flow_off=data["flow_off"], dwell=data["dwell_s"], approach=data["approach"],
                   retract=data["retract"], q_approach=data["q_approach_rad"],
                   component=data["component"], pass_index=data["pass_index"],
                   source=data["source"], hold=data.get("hold_s", 0.0),
                   lead=data.get("lead_s", 0.0))


@dataclass(frozen=True, eq=False)
class FillPlan:
    """Everything the robot program does, in order (see the module doc for the semantics).

    Attributes
    ----------
    station : str
        Name of the station the plan was made for.
    strokes : tuple of PlanStroke
    mode : str
        ``"adaptive"`` (speed from the measured area at each point) or ``"fixed"``.
    fixed_speed : float or None
        The speed (m/s) of a fixed-speed plan.
    T_flange_tcp : (4, 4) float
        The tool centre point the poses refer to (``set_tcp``).
    payload_mass : float
        kg. ``payload_cog`` : (3,) m, in the flange frame.
    digital_out : int
        Standard digital output that switches the extruder.
    analog_out : int or None
        Standard analog output that sets the flow (0..1), if the station has one.
    travel_speed, travel_accel : float
        TCP speed (m/s) and acceleration (m/s^2) of approach and retract moves.
    joint_speed, joint_accel : float
        rad/s and rad/s^2 of the ``movej`` between strokes.
    process_accel : float
        TCP acceleration (m/s^2) of the process moves.
    q_home : (6,) float
        Joint angles the program starts from and returns to.
    model : dict
        The extrusion model used (:meth:`crackfill.extrusion.ExtrusionModel.to_dict`).
    cycle_time : float
        Estimated program duration, s.
    volume : float
        Estimated material extruded, m^3.
    """

    station: str
    strokes: tuple[PlanStroke, ...]
    mode: str
    fixed_speed: float | None
    T_flange_tcp: np.ndarray
    payload_mass: float
    payload_cog: np.ndarray
    digital_out: int
    analog_out: int | None
    travel_speed: float
    travel_accel: float
    joint_speed: float
    joint_accel: float
    process_accel: float
    q_home: np.ndarray
    model: dict = field(default_factory=dict)
    cycle_time: float = 0.0
    volume: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "strokes", tuple(self.strokes))
        if not self.strokes:
            raise ValueError("a FillPlan needs at least one stroke")
        if self.mode not in ("adaptive", "fixed"):
            raise ValueError(f"FillPlan.mode must be 'adaptive' or 'fixed', got {self.mode!r}")
        T = np.asarray(self.T_flange_tcp, dtype=float)
        if T.shape != (4, 4):
            raise ValueError(f"FillPlan.T_flange_tcp must be (4, 4), got {T.shape}")
        object.__setattr__(self, "T_flange_tcp", T)
        object.__setattr__(self, "payload_cog", np.asarray(self.payload_cog, dtype=float))
        object.__setattr__(self, "q_home", np.asarray(self.q_home, dtype=float))

    @property
    def n_points(self) -> int:
        return sum(len(s.poses) for s in self.strokes)

    def to_dict(self) -> dict:
        return {
            "format": PLAN_FORMAT, "station": self.station, "mode": self.mode,
            "fixed_speed_m_s": self.fixed_speed, "T_flange_tcp": self.T_flange_tcp.tolist(),
            "payload_kg": self.payload_mass, "payload_cog_m": self.payload_cog.tolist(),
            "digital_out": self.digital_out, "analog_out": self.analog_out,
            "travel_speed_m_s": self.travel_speed, "travel_accel_m_s2": self.travel_accel,
            "joint_speed_rad_s": self.joint_speed, "joint_accel_rad_s2": self.joint_accel,
            "process_accel_m_s2": self.process_accel, "q_home_rad": self.q_home.tolist(),
            "model": self.model, "cycle_time_s": self.cycle_time, "volume_m3": self.volume,
            "strokes": [s.to_dict() for s in self.strokes],
        }

    @classmethod
    def from_dict(cls, data: dict, *, source: str = "plan") -> "FillPlan":
        """Inverse of :meth:`to_dict`; a missing or malformed field names ``source``."""
        if not isinstance(data, dict):
            raise CrackfillError(f"{source}: expected a JSON object")
        if data.get("format") != PLAN_FORMAT:
            raise CrackfillError(f"{source}: plan format {data.get('format')!r}, this crackfill "
                                 f"reads format {PLAN_FORMAT}: make the plan again with "
                                 "'crackfill plan'")
        try:
            strokes = []
            for k, s in enumerate(data["strokes"]):
                try:
                    strokes.append(PlanStroke.from_dict(s))
                except (KeyError, ValueError, TypeError) as exc:
                    raise CrackfillError(f"{source}: strokes[{k}]: {_why(exc)}") from None
            return cls(
                station=data["station"], strokes=tuple(strokes), mode=data["mode"],
                fixed_speed=data["fixed_speed_m_s"], T_flange_tcp=data["T_flange_tcp"],
                payload_mass=data["payload_kg"], payload_cog=data["payload_cog_m"],
                digital_out=data["digital_out"], analog_out=data["analog_out"],
                travel_speed=data["travel_speed_m_s"], travel_accel=data["travel_accel_m_s2"],
                joint_speed=data["joint_speed_rad_s"], joint_accel=data["joint_accel_rad_s2"],
                process_accel=data["process_accel_m_s2"], q_home=data["q_home_rad"],
                model=data.get("model", {}), cycle_time=data.get("cycle_time_s", 0.0),
                volume=data.get("volume_m3", 0.0))
        except (KeyError, ValueError, TypeError) as exc:
            raise CrackfillError(f"{source}: {_why(exc)}") from None

    def to_json(self) -> str:
        """Canonical JSON text (sorted keys): the same plan gives the same bytes."""
        return json.dumps(self.to_dict(), indent=1, sort_keys=True) + "\n"

    def digest(self) -> str:
        """SHA-256 of :meth:`to_json`, first 16 hex digits (names the plan in a script)."""
        return hashlib.sha256(self.to_json().encode()).hexdigest()[:16]

    def save(self, path) -> Path:
        return write_atomic(path, self.to_json())

    @classmethod
    def load(cls, path) -> "FillPlan":
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise CrackfillError(f"{path}: no such plan file: make one with 'crackfill plan'"
                                 ) from None
        except json.JSONDecodeError as exc:
            raise CrackfillError(f"{path}:{exc.lineno}:{exc.colno}: not JSON: {exc.msg}") from None
        return cls.from_dict(data, source=str(path))


def _why(exc: Exception) -> str:
    if isinstance(exc, KeyError):
        return f"missing field {exc.args[0]!r}"
    return str(exc)


#: Name of the :class:`~crackfill.motion.Event` that switches the extruder in
#: :func:`plan_items`; its value is ``(plan.digital_out, on)``, as the URScript interpreter
#: reports ``set_standard_digital_out``.
EXTRUDER_EVENT = "digital_out"


#: A bead area more than this fraction above its target counts as overfilled.
OVERFILL_TOL = 0.01


def parse_speed(text: str, *, what: str = "--speed"):
    """A speed as a person writes it (``adaptive`` or a TCP speed in mm/s, as ``--speed``
    and the RoboDK add-in's setting take it): ``"adaptive"`` or the speed in m/s.
    ``what`` names the setting in the error."""
    text = str(text).strip()
    if text == "adaptive":
        return text
    try:
        value = float(text) * 1e-3
    except ValueError:
        raise CrackfillError(f"{what} {text!r}: give 'adaptive' or a speed in mm/s "
                             f"(e.g. {what} 10)") from None
    if not (math.isfinite(value) and value > 0):
        raise CrackfillError(f"{what} {text}: a speed must be a number above 0, in mm/s "
                             f"(e.g. {what} 10)")
    return value


def _program(plan_: FillPlan) -> tuple[list, list[str]]:
    """The motion items of the program and a label for each (which stroke, what move)."""
    p = plan_
    items, labels = [], []

    def add(item, label):
        items.append(item)
        labels.append(label)

    def extruder(on: bool):
        return Event(EXTRUDER_EVENT, (p.digital_out, on))

    add(extruder(False), "setup")
    add(Move("movej", p.q_home, v=p.joint_speed, a=p.joint_accel), "movej home")
    for k, s in enumerate(p.strokes):
        name = f"plan stroke {k}"
        add(Move("movej", s.q_approach, v=p.joint_speed, a=p.joint_accel), f"{name} approach")
        if s.lead > 0.0:
            T_on, r_on = lead_pose(p, s)
            add(Move("movel", T_on, v=p.travel_speed, a=p.travel_accel, r=r_on),
                f"{name} down, to where the flow goes on")
            add(extruder(True), f"{name} flow on")
            add(Move("movel", s.poses[0], v=p.travel_speed, a=p.travel_accel), f"{name} down")
        else:
            add(Move("movel", s.poses[0], v=p.travel_speed, a=p.travel_accel), f"{name} down")
            add(extruder(True), f"{name} flow on")
        add(Wait(s.dwell - s.lead), f"{name} dwell")
        for i in range(1, len(s.poses)):
            add(Move("movep", s.poses[i], v=float(s.speed[i]), a=p.process_accel,
                     r=float(s.blend[i])), f"{name} point {i}")
            if i == s.flow_off:
                add(extruder(False), f"{name} flow off")
        if s.hold > 0.0:
            add(Wait(s.hold), f"{name} hold")
        add(Move("movel", s.retract, v=p.travel_speed, a=p.travel_accel), f"{name} retract")
    add(extruder(False), "finish")
    add(Move("movej", p.q_home, v=p.joint_speed, a=p.joint_accel), "movej home")
    return items, labels


def plan_items(plan_: FillPlan) -> list:
    """The program of a plan as motion items (:mod:`crackfill.motion`), as compiled.

    Following the module doc: extruder off, ``movej`` home; per stroke ``movej`` to
    ``q_approach``, ``movel`` down to ``poses[0]``, extruder on, ``Wait(dwell)`` (with a
    ``lead``: ``movel`` to :func:`lead_pose` blended, extruder on, ``movel`` on down,
    ``Wait(dwell - lead)``), one
    ``movep`` per point ``1 .. N-1`` (speed, blend, ``process_accel``) with the extruder-off
    event right after the move to ``poses[flow_off]``, ``Wait(hold)`` when it is above 0,
    ``movel`` up to ``retract``; then
    extruder off and ``movej`` home. The extruder events are
    ``Event("digital_out", (plan.digital_out, True/False))`` (zero-time set-up calls,
    ``textmsg`` and the analog flow output are left out: they do not change the timing).
    """
    return _program(plan_)[0]


def describe(plan_: FillPlan) -> str:
    """A few lines for people: strokes, passes, points, speeds, cycle time, volume, overfill."""
    strokes = plan_.strokes
    speeds = np.concatenate([s.speed[1:] for s in strokes])
    target = np.concatenate([s.target_area for s in strokes])
    bead = np.concatenate([s.bead_area for s in strokes])
    extra = sum(1 for s in strokes if s.pass_index > 0)
    cracks = sorted({s.component for s in strokes})
    length = sum(s.length for s in strokes)
    mode = ("adaptive speed" if plan_.mode == "adaptive"
            else f"fixed speed {plan_.fixed_speed * 1e3:g} mm/s")
    over = bead > target * (1 + OVERFILL_TOL)
    under = bead < target * (1 - OVERFILL_TOL)
    lines = [
        f"plan for station {plan_.station}: {mode}, crack{'s' if len(cracks) > 1 else ''} "
        f"{', '.join(map(str, cracks))}",
        f"  strokes   {len(strokes)} ({extra} extra pass{'es' if extra != 1 else ''}), "
        f"{plan_.n_points} points, {length * 1e3:.1f} mm of bead",
        f"  speed     {speeds.min() * 1e3:.2f}-{speeds.max() * 1e3:.2f} mm/s",
        f"  bead      {bead.min() * 1e6:.1f}-{bead.max() * 1e6:.1f} mm^2 for targets "
        f"{target.min() * 1e6:.1f}-{target.max() * 1e6:.1f} mm^2; {int(over.sum())} points "
        f"over, {int(under.sum())} under their target by more than {OVERFILL_TOL:.0%}",
        f"  cycle     {plan_.cycle_time:.1f} s, material {plan_.volume * 1e9:.0f} mm^3",
    ]
    return "\n".join(lines)


#: Blend radius (m) of the point on the descent where the flow goes on (:func:`lead_pose`):
#: small, so the event fires where the point says.
ON_BLEND = 0.001


def descent_lead_max(plan_: FillPlan, stroke: PlanStroke) -> float:
    """The longest ``lead`` (s) the stroke's descent allows: the time its last three
    quarters take (the on point's blend stays inside the move)."""
    H, v, a = _descent(plan_, stroke)
    return time_to(H, H, v, a) - time_to(0.25 * H, H, v, a)


def lead_pose(plan_: FillPlan, stroke: PlanStroke) -> tuple[np.ndarray, float]:
    """The target the descent runs through when ``stroke.lead > 0``, and its blend radius:
    the TCP enters that blend ``lead`` s before it reaches ``poses[0]`` (the descent timed
    as one ``movel`` from rest at ``approach`` to rest at ``poses[0]``, as
    :func:`crackfill.motion.run_motion` times it; the blend of two moves along one line
    does not slow it)."""
    H, v, a = _descent(plan_, stroke)
    total = time_to(H, H, v, a)
    if not 0.0 < stroke.lead <= descent_lead_max(plan_, stroke) * (1 + 1e-9):
        raise ValueError(f"PlanStroke.lead = {stroke.lead} s: the descent allows "
                         f"0..{descent_lead_max(plan_, stroke):.3f} s")
    lo, hi = 0.0, H          # the distance left to poses[0] when lead s are left
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if total - time_to(H - mid, H, v, a) < stroke.lead else (lo, mid)
    left = 0.5 * (lo + hi)
    r = min(ON_BLEND, 0.5 * left, 0.5 * (H - left))
    p0, top = stroke.poses[0][:3, 3], stroke.approach[:3, 3]
    T = stroke.poses[0].copy()
    T[:3, 3] = p0 + (top - p0) / H * (left - r)
    return T, r


def _descent(plan_: FillPlan, stroke: PlanStroke) -> tuple[float, float, float]:
    """Length (m), speed and acceleration of a stroke's ``movel`` down to ``poses[0]``."""
    H = float(np.linalg.norm(stroke.approach[:3, 3] - stroke.poses[0][:3, 3]))
    return H, float(plan_.travel_speed), float(plan_.travel_accel)
