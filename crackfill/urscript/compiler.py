"""Compile a :class:`~crackfill.fillplan.FillPlan` into a URScript program.

The compiler makes no decision of its own: it writes fillplan.py's program semantics (approach,
flow on, dwell, process moves, flow off, retract, per stroke) with the jinja2 templates in
``urscript_templates/`` (layout, the movel/movep choice and the size limits are explained in
that folder's README.md). The same plan always gives the same bytes: numbers are written with
fixed decimals by the filters below, and the clock appears only when ``timestamp`` is given.

Program form
------------
* ``socket``: ``def NAME():`` in column 1, the whole program inside, ``end`` in column 1 and a
  final newline; nothing after ``end`` (a call there is a parse error on the socket).
* ``pendant``: for a PolyScope Script node (File): the helper functions and ``def NAME(): ...
  end`` at the top level of the file, then the call ``NAME()``. PolyScope inserts the file
  inside its own program, so the helpers sit one level deep there, as in the socket form.

Process moves are data-driven: each stroke passes its waypoints to one helper function,
``crackfill_process(n, poses, speeds, blends)``, in calls of at most :data:`POINTS_PER_CALL`
points, and the helper's ``while`` loop issues one ``movep`` per point. A program therefore
holds 3 motion statements per stroke (4 with a ``lead``) plus 3, whatever the number of
points, and its lines stay short. A plan too big for one program (:data:`MAX_MOTION_STATEMENTS`,
:data:`MAX_PROGRAM_BYTES`) is split at stroke boundaries by :func:`compile_programs`.
"""

from __future__ import annotations

import dataclasses
import math
import re
import time
from dataclasses import dataclass

import numpy as np

import crackfill
from crackfill.errors import CrackfillError
from crackfill.fillplan import FillPlan, PlanStroke, descent_lead_max, lead_pose
from crackfill.motion_items import Event, Move, Wait
from crackfill.urscript import interpret
from crackfill.urscript.check import check, incomplete
from crackfill.urscript.formats import (environment, fixed, format_m, format_s, format_ur_pose,
                                        ur_poses)

__all__ = [
    "TARGETS",
    "POINTS_PER_CALL",
    "MAX_LINE_CHARS",
    "MAX_MOTION_STATEMENTS",
    "MAX_PROGRAM_BYTES",
    "FLOW_SETPOINT",
    "ProgramStats",
    "CheckedProgram",
    "make_program",
    "compile_calibration",
    "OUTPUT_FUNCTIONS",
    "RUNSTATE_FUNCTIONS",
    "compile_plan",
    "compile_programs",
    "TARGET_PAYLOAD_FROM",
    "parse_polyscope",
    "payload_call",
    "resume_stroke",
    "program_stats",
]

#: Program forms: ``socket`` (def ... end, sent to port 30001-30003) and ``pendant`` (a file
#: for a PolyScope Script node: def ... end plus its call).
TARGETS = ("socket", "pendant")


#: Waypoints per ``crackfill_process`` call, i.e. per line. 8 poses with their speeds and
#: blends make a line of about 700 characters.
POINTS_PER_CALL = 8


#: Longest line the compiler may write. The widest call line, 8 poses with coordinates
#: of -9.999999 m and rotation-vector components of -3.14159 plus speeds and blends under
#: 10, is 716 characters; comments stay under 150.
MAX_LINE_CHARS = 1000


#: Most motion statements (movej/movel/movep written in the text) in one program. Failures
#: are reported above about 1,000-2,500 motion targets per program (FACTS.md); half the
#: lowest figure leaves a margin. Each stroke takes 3, the program 3 more.
MAX_MOTION_STATEMENTS = 500


#: Largest program in bytes (about 90 bytes per waypoint: some 6,500 points). Files of
#: several MB have crashed controllers (FACTS.md).
MAX_PROGRAM_BYTES = 600_000


#: Analog flow output while the extruder is on (fraction of full scale). The extrusion model
#: assumes one constant flow, so full scale is taken to be the calibrated flow; FillPlan
#: carries no setpoint of its own.
FLOW_SETPOINT = 1.0


#: First PolyScope (e-Series) version with ``set_target_payload(m, cog, inertia=[0]*6,
#: transition_time=0)``. Source: the URScript manual (e-Series, SW 5.x), Module interfaces:
#: set_target_payload (new in 5.10.0) and set_payload(m, cog) (mass in kg, CoG [x, y, z] in m
#: from the tool mount; deprecated since SW 5.10.0 in favour of set_target_payload). Programs
#: for PolyScope 5.0-5.9 therefore call ``set_payload(m, cog)``; the plan carries no inertia
#: (the fill template passes m and cog only), so nothing is lost.
TARGET_PAYLOAD_FROM = (5, 10)


_POLYSCOPE = re.compile(r"^(\d+)\.(\d+)$")


def parse_polyscope(text: str) -> tuple[int, int]:
    """``"5.8"`` -> ``(5, 8)``: a PolyScope 5 version as ``X.Y`` (``--polyscope``)."""
    found = _POLYSCOPE.match(str(text).strip())
    if not found or int(found.group(1)) != 5:
        raise CrackfillError(f"--polyscope {text!r}: give the robot's PolyScope 5 version as "
                             "X.Y, e.g. 5.8 (a UR10e runs e-Series PolyScope 5)")
    return int(found.group(1)), int(found.group(2))


def payload_call(polyscope: tuple[int, int] | None) -> str:
    """The payload built-in a program for ``polyscope`` calls (None: 5.10 or later)."""
    if polyscope is not None and tuple(polyscope[:2]) < TARGET_PAYLOAD_FROM:
        return "set_payload"
    return "set_target_payload"


#: The built-in that switches each kind of extruder output (station ``[extruder] output``).
OUTPUT_FUNCTIONS = {"standard": "set_standard_digital_out",
                    "configurable": "set_configurable_digital_out",
                    "tool": "set_tool_digital_out"}


#: ... and the one that keeps that output low whenever no program runs (a stop, a
#: protective stop, a fault, a runtime error).
RUNSTATE_FUNCTIONS = {"standard": "set_runstate_standard_digital_output_to_value",
                      "configurable": "set_runstate_configurable_digital_output_to_value",
                      "tool": "set_runstate_tool_digital_output_to_value"}


_IDENTIFIER = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


_HELPER_NAMES = ("extruder_on", "extruder_off", "crackfill_process")


_MOTION = re.compile(r"\b(movej|movel|movep|movec|servoj|speedl|speedj)\(")


_PROCESS_CALL = re.compile(r"^\s*crackfill_process\((\d+),")


@dataclass(frozen=True)
class ProgramStats:
    """Size of a program text, against the limits in this module.

    Attributes
    ----------
    lines : int
        Number of lines.
    bytes : int
        Size in bytes (UTF-8).
    longest_line : int
        Characters in the longest line.
    motion_statements : int
        movej/movel/movep/... calls written in the text.
    motion_targets : int
        Targets the program moves to when it runs: the motion statements outside
        ``crackfill_process`` plus the points passed to its calls.
    """

    lines: int
    bytes: int
    longest_line: int
    motion_statements: int
    motion_targets: int


def program_stats(text: str) -> ProgramStats:
    """Count lines, bytes, motion statements and motion targets of a compiled program."""
    lines = text.splitlines()
    statements = targets = 0
    helper_indent = None  # indentation of "def crackfill_process(" while inside it
    for line in lines:
        stripped = line.strip()
        indent = len(line) - len(line.lstrip())
        if stripped.startswith("#"):
            continue
        if stripped.startswith("def crackfill_process("):
            helper_indent = indent
        moves = len(_MOTION.findall(stripped))
        statements += moves
        if helper_indent is None:
            targets += moves
        elif stripped == "end" and indent == helper_indent:
            helper_indent = None
        call = _PROCESS_CALL.match(line)
        if call:
            targets += int(call.group(1))
    return ProgramStats(lines=len(lines), bytes=len(text.encode("utf-8")),
                        longest_line=max((len(line) for line in lines), default=0),
                        motion_statements=statements, motion_targets=targets)


def _check_inputs(plan: FillPlan, target: str, program_name: str) -> None:
    if target not in TARGETS:
        raise CrackfillError(f"unknown target {target!r}: choose one of {', '.join(TARGETS)}")
    if not _IDENTIFIER.match(program_name) or program_name in _HELPER_NAMES:
        raise CrackfillError(
            f"program name {program_name!r} is not usable as a URScript function name: use "
            "letters, digits and _ (not first a digit), and none of " + ", ".join(_HELPER_NAMES))
    if not 0 <= int(plan.digital_out) <= 7:
        raise CrackfillError(f"plan field digital_out = {plan.digital_out}: a standard digital "
                             "output is 0..7; fix the station's extruder.digital_out")
    if plan.analog_out is not None and not 0 <= int(plan.analog_out) <= 1:
        raise CrackfillError(f"plan field analog_out = {plan.analog_out}: a standard analog "
                             "output is 0 or 1; fix the station's extruder.analog_out")
    scalars = {"travel_speed": plan.travel_speed, "travel_accel": plan.travel_accel,
               "joint_speed": plan.joint_speed, "joint_accel": plan.joint_accel,
               "process_accel": plan.process_accel}
    for name, value in scalars.items():
        if not (math.isfinite(value) and value > 0):
            raise CrackfillError(f"plan field {name} = {value}: must be a number above 0; "
                                 "make the plan again with 'crackfill plan'")
    for k, stroke in enumerate(plan.strokes):
        where = f"plan stroke {k + 1} of {len(plan.strokes)}"
        arrays = {"poses": stroke.poses, "speed": stroke.speed, "blend": stroke.blend,
                  "approach": stroke.approach, "retract": stroke.retract,
                  "q_approach": stroke.q_approach}
        for name, value in arrays.items():
            if not np.all(np.isfinite(value)):
                raise CrackfillError(f"{where}: {name} holds NaN or infinite values")
        bad = np.flatnonzero(stroke.speed[1:] <= 0)
        if bad.size:
            i = int(bad[0]) + 1
            raise CrackfillError(f"{where}: speed at point {i} is {stroke.speed[i]} m/s; a "
                                 "process move needs a speed above 0")
        bad = np.flatnonzero(stroke.blend < 0)
        if bad.size:
            i = int(bad[0])
            raise CrackfillError(f"{where}: blend at point {i} is {stroke.blend[i]} m; a blend "
                                 "radius cannot be negative")
        for name in ("dwell", "hold", "lead"):
            value = getattr(stroke, name)
            if not (math.isfinite(value) and value >= 0):
                raise CrackfillError(f"{where}: {name} = {value} s must be 0 or more")
        if stroke.lead > 0 and stroke.lead > descent_lead_max(plan, stroke) * (1 + 1e-9):
            raise CrackfillError(f"{where}: lead = {stroke.lead} s is longer than its descent "
                                 f"allows ({descent_lead_max(plan, stroke):.3f} s); make the "
                                 "plan again with 'crackfill plan'")


def _process_calls(stroke: PlanStroke, lo: int, hi: int, poses_text: list[str]) -> list[dict]:
    """Calls of ``crackfill_process`` for points ``lo .. hi - 1``, POINTS_PER_CALL each."""
    calls = []
    for start in range(lo, hi, POINTS_PER_CALL):
        idx = range(start, min(start + POINTS_PER_CALL, hi))
        calls.append({
            "n": len(idx),
            "poses": ", ".join(poses_text[i] for i in idx),
            "speeds": ", ".join(format_m(stroke.speed[i]) for i in idx),
            "blends": ", ".join(format_m(stroke.blend[i]) for i in idx),
        })
    return calls


def _on_context(plan: FillPlan, stroke: PlanStroke) -> dict | None:
    """Where the flow goes on, on the way down, when the stroke has a ``lead``
    (:func:`crackfill.fillplan.lead_pose`): the pose, its blend and height above point 0."""
    if stroke.lead <= 0:
        return None
    T, r = lead_pose(plan, stroke)
    height = float(np.linalg.norm(T[:3, 3] - stroke.poses[0][:3, 3])) + r
    return {"pose": T, "blend": r, "height_mm": fixed(height * 1e3, 1)}


def _stroke_block(plan: FillPlan, k: int, stroke: PlanStroke) -> str:
    """The program text of stroke ``k`` (1-based), indented for the def's body."""
    n = len(stroke.poses)
    poses_text = [format_ur_pose(pose) for pose in ur_poses(stroke.poses)]
    off = stroke.flow_off
    r_off = float(stroke.blend[off])
    context = {
        "plan": plan, "s": stroke, "k": k, "n_total": len(plan.strokes), "n_points": n,
        "length_mm": fixed(stroke.length * 1e3, 1),
        "v_min_mm_s": fixed(float(stroke.speed[1:].min()) * 1e3, 1),
        "v_max_mm_s": fixed(float(stroke.speed[1:].max()) * 1e3, 1),
        "flow_off_blend_mm": fixed(r_off * 1e3, 3),
        "on": _on_context(plan, stroke),
        "before": _process_calls(stroke, 1, off + 1, poses_text),
        "after": _process_calls(stroke, off + 1, n, poses_text),
    }
    return environment().get_template("_stroke.script.j2").render(context).rstrip("\n")


def _render(plan: FillPlan, blocks: list[str], first: int, *, target: str, name: str,
            version: str, station: str, timestamp: str | None, part: dict | None,
            digest: str, resume: dict | None = None,
            polyscope: tuple[int, int] | None = None) -> str:
    strokes = plan.strokes[first - 1:first - 1 + len(blocks)]
    context = {
        "plan": plan, "target": target, "name": name, "version": version,
        "station": station, "timestamp": timestamp, "part": part, "resume": resume,
        "digest": digest, "stroke_blocks": blocks, "first": first,
        "last": first + len(blocks) - 1, "n_total": len(plan.strokes),
        "n_strokes": len(blocks), "n_points": sum(len(s.poses) for s in strokes),
        "volume_cm3": fixed(plan.volume * 1e6, 3),
        "flow_setpoint": format_m(FLOW_SETPOINT),
        "polyscope": None if polyscope is None else f"{polyscope[0]}.{polyscope[1]}",
        "payload_call": payload_call(polyscope),
    }
    return environment().get_template("fill.script.j2").render(context)


def _station_text(plan: FillPlan, station_name: str | None) -> str:
    text = plan.station if station_name is None else station_name
    return " ".join(str(text).split())  # one line: it goes into a comment


_STROKE_TEXT = re.compile(r"crackfill: stroke (\d+)/(\d+)")


_STROKE_COMMENT = re.compile(r"^  # == stroke (\d+)/(\d+):")


class _Places:
    """Names what wrote each item of a compiled program's run: the stroke and point, from
    the ``textmsg("crackfill: stroke K/N")`` that opens every stroke and the order of the
    template's moves (movej to the approach, movel down to point 0, one movep per point
    1..n-1, the retract movel; the movej home before the first stroke and after the last)."""

    def __init__(self, plan: FillPlan):
        self.plan = plan
        self.stroke = None   # 1-based, None before the first stroke
        self.moves = 0       # moves since the stroke's textmsg

    def where(self, what: str = "") -> str:
        n = len(self.plan.strokes)
        return f"plan stroke {self.stroke} of {n}" + (f", {what}" if what else "")

    def move(self, advance: bool = True) -> str:
        """The place of the next move (``advance``: and count it)."""
        moves = self.moves + 1
        if advance:
            self.moves = moves
        if self.stroke is None:
            return "the movej home at the start"
        points = len(self.plan.strokes[self.stroke - 1].poses)
        if moves == 1:
            return self.where("the movej to its approach")
        if moves == 2:
            return self.where("point 0 (the movel down to it)")
        if moves <= points + 1:
            return self.where(f"point {moves - 2}")
        if moves == points + 2:
            return self.where("the retract movel")
        return "the movej home at the end"

    def labels(self, items) -> list[str]:
        out = []
        for item in items:
            if isinstance(item, Move):
                out.append(self.move())
                continue
            if isinstance(item, Event) and item.name == "textmsg":
                m = _STROKE_TEXT.fullmatch(str(item.value))
                if m and 1 <= int(m[1]) <= len(self.plan.strokes):
                    self.stroke, self.moves = int(m[1]), 0
            if isinstance(item, Wait) and self.stroke is not None and self.moves == 2:
                out.append(self.where("the priming dwell at point 0"))
            else:
                out.append(self.where() if self.stroke is not None else "the program's setup")
        return out


def _stroke_of_line(text: str, line: int, plan: FillPlan) -> str:
    """``plan stroke K of N`` whose block holds program line ``line``, else ``the program``."""
    found = None
    for number, content in enumerate(text.splitlines()[:line], start=1):
        m = _STROKE_COMMENT.match(content)
        if m:
            found = int(m[1])
        elif content.startswith("  # -- finish"):
            found = None
    return f"plan stroke {found} of {len(plan.strokes)}" if found else "the program"


def _refuse_station_errors(plan: FillPlan, text: str, station, target: str,
                           part: str, found=None) -> None:
    """Raise CrackfillError when ``crackfill check`` with ``station`` finds errors in
    ``text`` or cannot check it in full (``found``: its diagnostics, when already checked):
    one line naming the first finding's stroke and point, its rule and message, and how many
    more there are."""
    if found is None:
        found = check(text, filename=part or "program", station=station, target=target)
    bad = [d for d in found if d.severity == "error"] or incomplete(found)
    if not bad:
        return
    first = bad[0]
    try:
        items = interpret.run(text, station=station, filename=part or "program").items
        stopped = None
    except (interpret.ProgramError, interpret.TooLong) as exc:
        items = exc.partial.items if exc.partial is not None else ()
        stopped = exc
    except CrackfillError:
        items, stopped = (), None
    places = _Places(plan)
    labels = places.labels(items)
    if first.item is not None and first.item < len(labels):
        where = labels[first.item]
    elif stopped is not None and first.rule == "runtime":
        # a target out of reach is found at the next statement that needs the joints
        last_move = max((k for k, i in enumerate(items) if type(i).__name__ == "Move"),
                        default=None)
        if "the move target before this line" in first.message and last_move is not None:
            where = labels[last_move]
        else:
            where = places.move(advance=False)
    else:
        where = _stroke_of_line(text, first.line, plan)
    message = re.sub(r" \(and (\d+) more from this line\)$", r" (and \1 more)", first.message)
    rest = ""
    if len(bad) > 1:
        rules = ", ".join(sorted({d.rule for d in bad[1:]}))
        rest = f"; {len(bad) - 1} more finding{'s' if len(bad) > 2 else ''} ({rules})"
    verdict = ("breaks the rules of" if first.severity == "error"
               else "cannot be checked in full with")
    line = f"{part}, line {first.line}" if part else f"program line {first.line}"
    raise CrackfillError(f"{where}: {first.rule}: {message}{rest}; the program {verdict} "
                         f"station {station.name} ({line}): nothing written, fix the plan or "
                         "the station")


def compile_programs(
    plan: FillPlan,
    *,
    target: str = "socket",
    program_name: str = "crackfill_fill",
    version: str = crackfill.__version__,
    station_name: str | None = None,
    timestamp: str | None = None,
    max_motion_statements: int = MAX_MOTION_STATEMENTS,
    max_bytes: int = MAX_PROGRAM_BYTES,
    station=None,
    from_stroke: int = 1,
    first_dwell_extra: float = 0.0,
    polyscope: tuple[int, int] | None = None,
) -> list[str]:
    """The programs that carry out ``plan``: one, or several when it exceeds the limits.

    A plan that fits the limits gives ``[compile_plan(plan, ...)]``. A longer one is split
    at stroke boundaries, in order, into as few parts as the limits allow; part ``j``
    (1-based) is named ``{program_name}_{j}``, starts with the extruder off, moves home
    first and last, and says in its header which strokes it holds. Run them in order.

    Parameters
    ----------
    plan : FillPlan
    target : {"socket", "pendant"}
    program_name : str
        Name of the program's function (a URScript identifier).
    version, station_name, timestamp
        Written in the header comments; ``station_name`` defaults to ``plan.station``;
        no clock time is written unless ``timestamp`` is given.
    max_motion_statements, max_bytes
        Limits per program (defaults :data:`MAX_MOTION_STATEMENTS`, :data:`MAX_PROGRAM_BYTES`).
    station : crackfill.station.Station, optional
        Check every program with ``crackfill check``'s station rules (speeds, workspace,
        blends, extruder dwell...) before returning it, and refuse what the check refuses
        (``crackfill compile`` always gives one).
    from_stroke : int
        Resume a stopped fill: the programs hold only strokes ``from_stroke .. N`` (1-based,
        as the program's ``crackfill: stroke K/N`` progress lines and ``crackfill upload``'s
        stop messages count them), numbered as in the whole plan; see :func:`resume_stroke`.
    first_dwell_extra : float
        With ``from_stroke`` > 1: seconds added to stroke ``from_stroke``'s priming dwell, the
        station's ``[plan] first_dwell_extra_s`` (the extruder rested since the stop, as
        before a first stroke).
    polyscope : (int, int), optional
        The robot's PolyScope version (``--polyscope``): written in the header (``# for
        PolyScope X.Y or later``, which ``crackfill upload`` compares with the robot's), and
        below 5.10 the payload is set with ``set_payload`` (:func:`payload_call`). None: no
        such line, ``set_target_payload`` (PolyScope 5.10 or later).

    Returns
    -------
    list of str
        Program texts, each ending with a newline.

    Raises
    ------
    CrackfillError
        For a bad target or name, a plan value URScript cannot take, a single stroke
        larger than ``max_bytes`` (the planner must split it: a program cannot stop and
        start mid-bead), or, with ``station``, a program with an error under its rules or
        one that cannot be checked in full: the message names the plan stroke and point
        (or the stroke, or the program's line), the rule and the check's message.
    """
    texts = _compile_programs(plan, target=target, program_name=program_name,
                              version=version, station_name=station_name, timestamp=timestamp,
                              max_motion_statements=max_motion_statements, max_bytes=max_bytes,
                              from_stroke=from_stroke, first_dwell_extra=first_dwell_extra,
                              polyscope=polyscope)
    if station is not None:
        for j, text in enumerate(texts, start=1):
            part = "" if len(texts) == 1 else f"program {j} of {len(texts)}"
            _refuse_station_errors(plan, text, station, target, part)
    return texts


def resume_stroke(plan: FillPlan, from_stroke: int, first_dwell_extra: float = 0.0
                  ) -> PlanStroke:
    """Stroke ``from_stroke`` (1-based) as a resumed program lays it first: its own approach,
    descent and process moves, its priming dwell plus ``first_dwell_extra`` (the station's
    ``[plan] first_dwell_extra_s``: after a stop the extruder has rested, as before the
    plan's first stroke, whose dwell already holds it). Stroke 1 is returned unchanged.

    The stroke's speeds stay as planned: an adaptive stroke K > 1 was planned for its own
    dwell, so a non-zero extra lays a little more at its start than the plan predicts.
    """
    n = len(plan.strokes)
    if isinstance(from_stroke, bool) or not isinstance(from_stroke, (int, np.integer)) \
            or not 1 <= from_stroke <= n:
        raise CrackfillError(f"--from-stroke {from_stroke}: the plan has strokes 1..{n} "
                             "(numbered as the program's 'crackfill: stroke K/N' lines and "
                             "upload's stop messages)")
    if not (math.isfinite(first_dwell_extra) and first_dwell_extra >= 0):
        raise CrackfillError(f"first_dwell_extra = {first_dwell_extra} s must be 0 or more")
    stroke = plan.strokes[from_stroke - 1]
    if from_stroke == 1 or first_dwell_extra == 0:
        return stroke
    # rounded to 1 ms as the planner rounds every dwell (the program writes 3 decimals)
    return dataclasses.replace(stroke, dwell=round(stroke.dwell + first_dwell_extra, 3))


def _compile_programs(plan: FillPlan, *, target, program_name, version, station_name,
                      timestamp, max_motion_statements, max_bytes, from_stroke: int = 1,
                      first_dwell_extra: float = 0.0,
                      polyscope: tuple[int, int] | None = None) -> list[str]:
    _check_inputs(plan, target, program_name)
    station = _station_text(plan, station_name)
    first = resume_stroke(plan, from_stroke, first_dwell_extra)
    strokes = [first, *plan.strokes[from_stroke:]]
    blocks = [_stroke_block(plan, k, s) for k, s in enumerate(strokes, start=from_stroke)]
    resume = None
    if from_stroke > 1:
        own = plan.strokes[from_stroke - 1].dwell
        resume = {"k": from_stroke, "done": from_stroke - 1, "dwell": format_s(first.dwell),
                  "own": format_s(own), "extra": format_s(first.dwell - own)}
    common = {"target": target, "version": str(version), "station": station,
              "timestamp": timestamp, "digest": plan.digest(), "resume": resume,
              "polyscope": polyscope}

    whole = _render(plan, blocks, from_stroke, name=program_name, part=None, **common)
    stats = program_stats(whole)
    if stats.motion_statements <= max_motion_statements and stats.bytes <= max_bytes:
        return [whole]

    # Split: a part is the frame (header, helpers, setup, finish) plus its strokes' blocks,
    # each block taking its size + 2 bytes (a blank line and a newline). The frame is
    # measured with the largest part and stroke numbers; 32 bytes cover the other numbers
    # of its header that grow with the strokes (point count, plural, stroke range).
    n = len(blocks)
    frame = program_stats(_render(plan, [], len(plan.strokes), name=f"{program_name}_{n}",
                                  part={"k": n, "n": n}, **common))
    frame_bytes = frame.bytes + 32
    parts: list[list[int]] = [[]]
    used_bytes, used_moves = frame_bytes, frame.motion_statements
    for i, block in enumerate(blocks):
        size = len(block.encode("utf-8")) + 2
        moves = len(_MOTION.findall(block))
        alone_moves = frame.motion_statements + moves
        if frame_bytes + size > max_bytes or alone_moves > max_motion_statements:
            k = from_stroke + i
            raise CrackfillError(
                f"plan stroke {k} of {len(plan.strokes)} ({len(plan.strokes[k - 1].poses)} points) "
                f"needs a program of about {(frame_bytes + size) / 1e3:.0f} kB, over the limit "
                f"of {max_bytes / 1e3:.0f} kB per program: split the stroke in the planner "
                "(a program cannot stop and restart in the middle of a bead)")
        if parts[-1] and (used_bytes + size > max_bytes
                          or used_moves + moves > max_motion_statements):
            parts.append([])
            used_bytes, used_moves = frame_bytes, frame.motion_statements
        parts[-1].append(i)
        used_bytes += size
        used_moves += moves

    texts = []
    for j, indices in enumerate(parts, start=1):
        text = _render(plan, [blocks[i] for i in indices], from_stroke + indices[0],
                       name=f"{program_name}_{j}", part={"k": j, "n": len(parts)}, **common)
        got = program_stats(text)
        if got.bytes > max_bytes or got.motion_statements > max_motion_statements:
            raise AssertionError(f"split part {j} exceeds the limits: {got}")  # a compiler bug
        texts.append(text)
    return texts


def compile_plan(
    plan: FillPlan,
    *,
    target: str = "socket",
    program_name: str = "crackfill_fill",
    version: str = crackfill.__version__,
    station_name: str | None = None,
    timestamp: str | None = None,
    station=None,
    from_stroke: int = 1,
    first_dwell_extra: float = 0.0,
    polyscope: tuple[int, int] | None = None,
) -> str:
    """The URScript program of ``plan`` as one text (see the module doc for the forms).

    Parameters
    ----------
    plan : FillPlan
        The plan; its semantics are in :mod:`crackfill.fillplan`.
    target : {"socket", "pendant"}
        ``socket``: ``def NAME(): ... end`` to send to the robot; ``pendant``: a file for a
        PolyScope Script node (the def followed by its call).
    program_name : str
        Name of the program's function (a URScript identifier).
    version : str
        crackfill version written in the header.
    station_name : str, optional
        Station named in the header (default ``plan.station``).
    timestamp : str, optional
        Written in the header when given; without it the text depends on the plan only.
    station : crackfill.station.Station, optional
        Refuse a program that breaks this station's rules (see :func:`compile_programs`).
    from_stroke, first_dwell_extra
        Resume a stopped fill at stroke ``from_stroke`` (see :func:`compile_programs`).
    polyscope : (int, int), optional
        The robot's PolyScope version (see :func:`compile_programs`).

    Returns
    -------
    str
        The program, ending with a newline. The same arguments give the same bytes.

    Raises
    ------
    CrackfillError
        For a bad target or name, a plan value URScript cannot take, or a plan larger than
        one program may be (:data:`MAX_MOTION_STATEMENTS`, :data:`MAX_PROGRAM_BYTES`): use
        :func:`compile_programs` (``crackfill compile`` does), which splits it.

    Examples
    --------
    >>> text = compile_plan(plan)  # doctest: +SKIP
    >>> text.splitlines()[0]  # doctest: +SKIP
    'def crackfill_fill():'
    """
    texts = _compile_programs(plan, target=target, program_name=program_name, version=version,
                              station_name=station_name, timestamp=timestamp,
                              max_motion_statements=MAX_MOTION_STATEMENTS,
                              max_bytes=MAX_PROGRAM_BYTES, from_stroke=from_stroke,
                              first_dwell_extra=first_dwell_extra, polyscope=polyscope)
    if len(texts) > 1:
        stats = program_stats("".join(texts))
        raise CrackfillError(
            f"the plan ({len(plan.strokes)} strokes, {plan.n_points} points) is too big for one "
            f"program ({stats.motion_statements} motion statements, {stats.bytes / 1e3:.0f} kB; "
            f"limits {MAX_MOTION_STATEMENTS} and {MAX_PROGRAM_BYTES / 1e3:.0f} kB): compile it "
            f"into {len(texts)} programs with compile_programs or 'crackfill compile'")
    if station is not None:
        _refuse_station_errors(plan, texts[0], station, target, "")
    return texts[0]


@dataclass(frozen=True)
class CheckedProgram:
    """A plan's program as :func:`make_program` makes it: the text, what ``crackfill
    check`` said of it on the station (warnings and notes: errors are refused), and the
    seconds each step took."""

    text: str
    diagnostics: tuple
    compile_seconds: float
    check_seconds: float


def make_program(plan: FillPlan, station, *, target: str = "socket", from_stroke: int = 1,
                 polyscope: tuple[int, int] | None = None,
                 filename: str = "fill.script") -> CheckedProgram:
    """Plan -> program -> check, as the workflow, ``crackfill run`` and the RoboDK add-in make
    a fill program: :func:`compile_plan` for ``station`` (its name in the header, its
    ``[plan] first_dwell_extra_s`` when resuming at ``from_stroke``), then ``crackfill
    check`` on its rules; a program with an error, or one that cannot be checked in full, is
    refused naming the plan stroke and point (as :func:`compile_programs` refuses).

    Raises
    ------
    CrackfillError
        As :func:`compile_plan`, and for a program the station's rules refuse.
    """
    start = time.perf_counter()
    text = compile_plan(plan, target=target, station_name=station.name,
                        from_stroke=from_stroke,
                        first_dwell_extra=station.plan.first_dwell_extra, polyscope=polyscope)
    compiled = time.perf_counter()
    found = check(text, filename=filename, station=station, target=target)
    checked = time.perf_counter()
    _refuse_station_errors(plan, text, station, target, "", found=found)
    return CheckedProgram(text, tuple(found), compiled - start, checked - compiled)


def compile_calibration(station, *, strips: list[dict], accel: float, travel_speed: float,
                        joint_speed: float, polyscope: tuple[int, int] | None = None) -> str:
    """The extrusion calibration program (``def calibration_strips(): ... end``, socket
    form) from ``calibration.script.j2``, with the fill's formats and safety calls: the
    extruder output kept low by the runstate call, the payload call for ``polyscope``.

    ``strips``: per strip (in order) ``number``, ``speed`` (m/s), ``q_above`` (rad),
    ``start``, ``end``, ``end_above`` (``T_base_tcp``), ``lead`` and ``dwell`` (s): the
    calibration's layout (:func:`crackfill.strips.strips_script` makes them).
    """
    cfg, ex = station.calibration, station.extruder
    return environment().get_template("calibration.script.j2").render(
        station=station.name,
        strips=strips,
        speeds_mm_s=", ".join(f"{s['speed'] * 1e3:g}" for s in strips),
        strip_length_mm=f"{cfg.strip_length * 1e3:g}",
        scan_length_mm=f"{cfg.scan_length * 1e3:g}",
        tool=station.tool,
        payload_call=payload_call(polyscope),
        output=OUTPUT_FUNCTIONS[ex.output],
        runstate=RUNSTATE_FUNCTIONS[ex.output],
        digital_out=ex.digital_out,
        accel=accel,
        travel_speed=travel_speed,
        joint_speed=joint_speed,
        joint_accel=cfg.joint_accel,
        settle_lags=f"{cfg.settle_lags:g}",
        extruder=ex,
    )
