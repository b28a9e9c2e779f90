"""crackfill.urscript.compiler and `crackfill compile`: golden files, form, semantics, limits.

The plans are built here directly from numpy (not by the planner): poses above the default
station's specimen around base (0, -0.7, 0.04) m with the tool z axis pointing down, and
q_approach from the station's inverse kinematics. `pytest --update-golden` rewrites the
golden files (tests/golden/README.md says when that is right).
"""

from __future__ import annotations

import dataclasses
import difflib
import re
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest

from crackfill import geometry, kinematics
from crackfill.errors import CrackfillError
from crackfill.fillplan import FillPlan, PlanStroke, lead_pose
from crackfill.station import load_station
from crackfill.urscript import compiler, formats
from crackfill.urscript.compiler import compile_plan, compile_programs, program_stats

GOLDEN = Path(__file__).resolve().parent / "golden"
R_DOWN = np.diag([1.0, -1.0, -1.0])  # tool z into the surface (base -z)
SURFACE_Z = 0.04                     # top face of the default specimen, m
STANDOFF = 0.001                     # nozzle tip above the surface, m
FLOW = 919e-9                        # m^3/s, the paper's mean flow
LIFT = 0.05                          # approach and retract height, m


# --- deterministic plans ------------------------------------------------------------------

@lru_cache(maxsize=1)
def _station():
    return load_station()


@lru_cache(maxsize=1)
def _work_seed() -> np.ndarray:
    """Joint angles above the specimen centre, the IK seed of every stroke: all strokes keep
    one arm configuration (elbow up, wrist down, base turned towards the table at -y)."""
    station = _station()
    T_base_tcp = geometry.make_transform(R_DOWN, [0.0, -0.7, SURFACE_Z + LIFT])
    facing_the_table = np.array([np.pi / 2, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0])
    return kinematics.solve(T_base_tcp @ geometry.invert(station.tool.T_flange_tcp),
                            seed=facing_the_table, dh=station.robot.dh,
                            limits=station.robot.limits, label="specimen centre")


def _stroke(points, *, flow_off, dwell=0.35, component=0, pass_index=0, area_scale=1.0,
            blend_max=0.001) -> PlanStroke:
    """A stroke through ``points`` (N, 3) with speeds from a synthetic area profile."""
    station = _station()
    points = np.asarray(points, dtype=float)
    n = len(points)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = R_DOWN
    poses[:, :3, 3] = points
    s = np.linspace(0.0, 1.0, n)
    area = area_scale * (90e-6 + 50e-6 * np.sin(2 * np.pi * 3 * s))
    speed = np.clip(FLOW / area, 0.006, 0.020)
    speed[0] = 0.0
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    blend = np.zeros(n)
    blend[1:-1] = np.minimum(blend_max, 0.4 * np.minimum(seg[:-1], seg[1:]))
    approach = poses[0].copy()
    approach[2, 3] += LIFT
    retract = poses[-1].copy()
    retract[2, 3] += LIFT
    q = kinematics.solve(approach @ geometry.invert(station.tool.T_flange_tcp),
                         seed=_work_seed(), dh=station.robot.dh, limits=station.robot.limits,
                         label="approach")
    bead = np.where(speed > 0, FLOW / np.maximum(speed, 1e-12), 0.0)
    return PlanStroke(poses=poses, speed=speed, blend=blend, target_area=area, bead_area=bead,
                      flow_off=flow_off, dwell=dwell, approach=approach, retract=retract,
                      q_approach=q, component=component, pass_index=pass_index)


def _plan(strokes, **overrides) -> FillPlan:
    station = _station()
    time = sum(float(np.sum(np.linalg.norm(np.diff(s.points, axis=0), axis=1)
                         / np.maximum(s.speed[1:], 1e-6)))
               + s.dwell + 2 * LIFT / 0.1 for s in strokes)
    volume = sum(float(np.sum(np.linalg.norm(np.diff(s.points, axis=0), axis=1)
                              * s.bead_area[1:])) for s in strokes)
    args = dict(
        station=station.name, strokes=tuple(strokes), mode="adaptive", fixed_speed=None,
        T_flange_tcp=station.tool.T_flange_tcp, payload_mass=station.tool.payload_mass,
        payload_cog=station.tool.payload_cog, digital_out=station.extruder.digital_out,
        analog_out=station.extruder.analog_out, travel_speed=0.1, travel_accel=0.5,
        joint_speed=0.8, joint_accel=1.2, process_accel=0.2,
        q_home=np.array(station.robot.home), model={"kind": "power"}, cycle_time=time,
        volume=volume,
    )
    args.update(overrides)
    return FillPlan(**args)


def _line(p0, p1, n):
    t = np.linspace(0.0, 1.0, n)[:, None]
    return np.asarray(p0, dtype=float) + t * (np.asarray(p1, dtype=float) - p0)


Z = SURFACE_Z + STANDOFF


def straight_plan() -> FillPlan:
    """One 150 mm horizontal stroke, 31 points; flow off 2 points before the end."""
    return _plan([_stroke(_line([-0.075, -0.7, Z], [0.075, -0.7, Z], 31), flow_off=28)])


def y_branch_plan() -> FillPlan:
    """Two strokes meeting at the junction (0, -0.7): left arm + stem, then the right arm.

    Stroke 1 turns at the junction and stops its flow at its last point (nothing after the
    flow-off); stroke 2 stops its flow exactly at a call boundary (point 8).
    """
    junction = [0.0, -0.7, Z]
    arm = _line([-0.06, -0.66, Z], junction, 13)
    stem = _line(junction, [0.0, -0.76, Z], 13)[1:]
    first = _stroke(np.vstack([arm, stem]), flow_off=24)
    second = _stroke(_line([0.06, -0.66, Z], junction, 12), flow_off=8, dwell=0.25)
    return _plan([first, second])


def multi_pass_plan() -> FillPlan:
    """A first pass and a second (pass_index 1) over the same points; analog flow out 1."""
    points = _line([-0.05, -0.72, Z], [0.05, -0.68, Z], 21)
    first = _stroke(points, flow_off=18)
    second = _stroke(points[::-1] + [0.0, 0.0, 0.002], flow_off=19, pass_index=1,
                     area_scale=0.4, dwell=0.2)
    return _plan([first, second], digital_out=2, analog_out=1)


def held_plan() -> FillPlan:
    """The Y's two strokes in the form an adaptive plan has: the flow on 0.2 s (the dead
    time) before each first point, on the way down, and the second stroke holding 0.75 s at
    its last point before the retract (crackfill.plan._with_leads, _hold_last)."""
    y = y_branch_plan()
    return dataclasses.replace(y, strokes=(
        dataclasses.replace(y.strokes[0], lead=0.2),
        dataclasses.replace(y.strokes[1], lead=0.2, hold=0.75)))


def long_plan(n: int = 5000) -> FillPlan:
    """One 5,000-point wavy crack, 0.4 m long (a stress test of the program size)."""
    s = np.linspace(0.0, 1.0, n)
    points = np.c_[-0.2 + 0.4 * s, -0.7 + 0.03 * np.sin(2 * np.pi * 2 * s), np.full(n, Z)]
    return _plan([_stroke(points, flow_off=n - 40)])


GOLDEN_CASES = {
    "straight.script": (straight_plan, "socket"),
    "straight_pendant.script": (straight_plan, "pendant"),
    "y_branch.script": (y_branch_plan, "socket"),
    "y_branch_adaptive.script": (held_plan, "socket"),
    "multi_pass.script": (multi_pass_plan, "socket"),
    "long_5000.script": (long_plan, "socket"),
}


@lru_cache(maxsize=None)
def _cached_plan(name: str) -> FillPlan:
    return {"straight": straight_plan, "y_branch": y_branch_plan,
            "multi_pass": multi_pass_plan, "long": long_plan, "held": held_plan}[name]()


def _plan_for(builder) -> FillPlan:
    return _cached_plan(builder.__name__.removesuffix("_plan"))


# --- reading a program back (only the statements this compiler writes) ---------------------

_NUM = r"-?\d+\.\d+"
_POSE = re.compile(r"p\[[^\]]*\]")


def _main_body(text: str, name: str = "crackfill_fill") -> list[str]:
    """Statements of the program's def, without comments and nested function definitions."""
    lines = text.splitlines()
    start = lines.index(f"def {name}():")
    body, depth = [], 0
    for line in lines[start + 1:]:
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        if stripped.startswith("def "):
            depth += 1
            continue
        if depth:
            if stripped in ("end",) and len(line) - len(line.lstrip()) == 2:
                depth -= 1
            continue
        if line == "end":
            return body
        body.append(stripped)
    raise AssertionError("the program's def has no end in column 1")


def _events(text: str, name: str = "crackfill_fill") -> list[tuple]:
    """What the program does, in order: moves with their numbers, extruder and sleeps."""
    events = []
    for stmt in _main_body(text, name):
        if m := re.fullmatch(rf"movej\((\[[^\]]*\]), a=({_NUM}), v=({_NUM})\)", stmt):
            q = np.array([float(v) for v in m[1][1:-1].split(", ")])
            events.append(("movej", q, float(m[2]), float(m[3])))
        elif m := re.fullmatch(rf"movel\((p\[[^\]]*\]), a=({_NUM}), v=({_NUM})(?:, r=({_NUM}))?\)",
                               stmt):
            events.append(("movel", geometry.parse_ur_pose(m[1]), float(m[2]), float(m[3]),
                           float(m[4] or 0.0)))
        elif m := re.fullmatch(r"crackfill_process\((\d+), \[(.*)\], \[(.*)\], \[(.*)\]\)",
                               stmt):
            poses = [geometry.parse_ur_pose(p) for p in _POSE.findall(m[2])]
            speeds = [float(v) for v in m[3].split(", ")]
            blends = [float(v) for v in m[4].split(", ")]
            assert int(m[1]) == len(poses) == len(speeds) == len(blends)
            events += [("movep", p, v, r) for p, v, r in zip(poses, speeds, blends)]
        elif stmt in ("extruder_on()", "extruder_off()"):
            events.append((stmt[:-2],))
        elif m := re.fullmatch(rf"sleep\(({_NUM})\)", stmt):
            events.append(("sleep", float(m[1])))
        elif m := re.fullmatch(r'textmsg\("crackfill: (stroke \d+/\d+)"\)', stmt):
            events.append(("text", m[1]))
    return events


def _expected_events(plan: FillPlan, strokes=None) -> list[tuple]:
    """plan.py's semantics, as events, for ``strokes`` (default all) of ``plan``."""
    ur = geometry.to_ur_pose
    home = ("movej", plan.q_home, plan.joint_accel, plan.joint_speed)
    events = [("extruder_off",), home]
    n = len(plan.strokes)
    for k in strokes or range(1, n + 1):
        s = plan.strokes[k - 1]
        events += [("text", f"stroke {k}/{n}"),
                   ("movej", s.q_approach, plan.joint_accel, plan.joint_speed)]
        down = ("movel", ur(s.poses[0]), plan.travel_accel, plan.travel_speed, 0.0)
        if s.lead > 0:           # on during the descent, at the blend of lead_pose
            T_on, r_on = lead_pose(plan, s)
            events += [("movel", ur(T_on), plan.travel_accel, plan.travel_speed, r_on),
                       ("extruder_on",), down, ("sleep", s.dwell - s.lead)]
        else:
            events += [down, ("extruder_on",), ("sleep", s.dwell)]
        for i in range(1, len(s.poses)):
            events.append(("movep", ur(s.poses[i]), s.speed[i], s.blend[i]))
            if i == s.flow_off:
                events.append(("extruder_off",))
        if s.hold > 0:
            events.append(("sleep", s.hold))
        events.append(("movel", ur(s.retract), plan.travel_accel, plan.travel_speed, 0.0))
    return events + [("extruder_off",), home]


def _same_pose(a, b) -> bool:
    Ta, Tb = geometry.from_ur_pose(a), geometry.from_ur_pose(b)
    return (np.allclose(Ta[:3, 3], Tb[:3, 3], atol=1e-6)
            and np.allclose(Ta[:3, :3], Tb[:3, :3], atol=2e-5))


def _assert_events_equal(got, expected):
    assert [e[0] for e in got] == [e[0] for e in expected]
    for g, e in zip(got, expected):
        if g[0] == "movej":
            assert np.allclose(g[1], e[1], atol=6e-6) and np.allclose(g[2:], e[2:], atol=6e-6)
        elif g[0] in ("movel", "movep"):
            assert _same_pose(g[1], e[1]), (g, e)
            assert np.allclose(g[2:], e[2:], atol=6e-7), (g, e)
        elif g[0] == "sleep":
            assert g[1] == pytest.approx(e[1], abs=6e-4)
        else:
            assert g == e


# --- golden files ------------------------------------------------------------------------

@pytest.mark.parametrize("name", sorted(GOLDEN_CASES))
def test_golden_file(name, update_golden):
    builder, target = GOLDEN_CASES[name]
    text = compile_plan(_plan_for(builder), target=target)
    path = GOLDEN / name
    if update_golden:
        path.write_bytes(text.encode("utf-8"))
        return
    assert path.is_file(), f"{path} is missing: run pytest --update-golden and review the diff"
    expected = path.read_bytes().decode("utf-8")
    if text != expected:
        diff = "".join(list(difflib.unified_diff(
            expected.splitlines(keepends=True), text.splitlines(keepends=True),
            fromfile=f"golden/{name}", tofile="compiled", n=1))[:40])
        pytest.fail(f"{name} differs from its golden file (pytest --update-golden rewrites it "
                    f"after review):\n{diff}")


def test_every_golden_file_has_a_case():
    assert {p.name for p in GOLDEN.glob("*.script")} == set(GOLDEN_CASES)


# --- form --------------------------------------------------------------------------------

@pytest.mark.parametrize("builder", [straight_plan, y_branch_plan, multi_pass_plan])
def test_socket_form_is_one_def_with_nothing_after_end(builder):
    text = compile_plan(_plan_for(builder))
    lines = text.split("\n")
    assert lines[0] == "def crackfill_fill():"
    assert text.endswith("\nend\n") and lines[-1] == "" and lines[-2] == "end"
    # Only def and end in column 1: everything else is indented inside the program.
    assert [i for i, line in enumerate(lines) if line and not line.startswith(" ")] == [
        0, len(lines) - 2]
    assert text.isascii() and "\t" not in text and "\r" not in text
    assert not any(line != line.rstrip() for line in lines)


def test_pendant_form_is_helpers_then_the_def_then_its_call():
    plan = _plan_for(straight_plan)
    socket, pendant = compile_plan(plan), compile_plan(plan, target="pendant")
    lines = pendant.splitlines()
    assert pendant.endswith("\nend\ncrackfill_fill()\n")
    top = [line for line in lines if line and not line.startswith((" ", "#"))]
    assert top == ["def extruder_on():", "end", "def extruder_off():", "end",
                   "def crackfill_process(n, poses, speeds, blends):", "end",
                   "def crackfill_fill():", "end", "crackfill_fill()"]
    # The same statements in the same order; only the header and the helpers' place differ.
    assert _main_body(pendant) == _main_body(socket)
    assert "pendant form" in pendant and "Script node" in pendant
    assert "socket form" in socket and "port 30002" in socket and "Script node" not in socket
    socket_helpers = [line[2:] for line in socket.splitlines()
                      if line.startswith("  def ") or line.startswith("    ")]
    pendant_helpers = [line for line in lines[:lines.index("def crackfill_fill():")]
                       if line.startswith("def ") or line.startswith("  ")]
    assert socket_helpers[:len(pendant_helpers)] == pendant_helpers


def test_extruder_helpers_switch_the_plans_outputs():
    text = compile_plan(_plan_for(multi_pass_plan))  # digital out 2, analog out 1
    on = text[text.index("def extruder_on():"):text.index("def extruder_off():")]
    off = text[text.index("def extruder_off():"):text.index("def crackfill_process(")]
    assert "set_standard_analog_out(1, 1.000000)" in on
    assert "set_standard_digital_out(2, True)" in on
    assert "set_standard_digital_out(2, False)" in off
    assert "set_standard_analog_out(1, 0.000000)" in off
    assert "set_runstate_standard_digital_output_to_value(2, 1)" in text
    assert "set_runstate_standard_analog_output_to_value(1, 1)" in text
    plain = compile_plan(_plan_for(straight_plan))  # the default station: no analog output
    assert "analog" not in plain.replace("analog out", "")
    assert "set_standard_digital_out(0, True)" in plain


def test_setup_sets_tcp_and_payload_before_any_move():
    plan = _plan_for(straight_plan)
    body = _main_body(compile_plan(plan))
    assert body[0] == "extruder_off()"
    first_move = next(i for i, s in enumerate(body) if s.startswith("move"))
    setup = body[:first_move]
    assert f"set_tcp({formats.format_pose(plan.T_flange_tcp)})" in setup
    assert "set_target_payload(2.400000, [0.000000, 0.000000, 0.070000])" in setup


# --- semantics ---------------------------------------------------------------------------

@pytest.mark.parametrize("builder", [straight_plan, y_branch_plan, multi_pass_plan, held_plan,
                                     pytest.param(long_plan, marks=pytest.mark.slow)])
def test_program_does_what_the_plan_says_in_order(builder):
    plan = _plan_for(builder)
    for target in ("socket", "pendant"):
        _assert_events_equal(_events(compile_plan(plan, target=target)), _expected_events(plan))


@pytest.mark.parametrize("builder", [straight_plan, y_branch_plan, multi_pass_plan, held_plan])
def test_the_compiled_program_runs_the_one_lowering_of_its_plan(builder):
    """One lowering: the moves, waits and extruder switches the interpreter runs from the
    compiled script are fillplan.plan_items(plan), which the planner times and the RoboDK
    add-in previews (tests/test_robodk_plugin.py holds the add-in to plan_items). The script
    writes 6 decimals (m, m/s) and 5 (rad): targets and speeds agree to that."""
    from crackfill.fillplan import EXTRUDER_EVENT, plan_items
    from crackfill.motion_items import Event, Move, Wait
    from crackfill.urscript.interpret import run

    plan = _plan_for(builder)
    station = _station()
    ran = [i for i in run(compile_plan(plan), station=station).items
           if not isinstance(i, Event) or i.name == EXTRUDER_EVENT]
    lowered = plan_items(plan)
    assert [type(i).__name__ for i in ran] == [type(i).__name__ for i in lowered]
    for k, (got, want) in enumerate(zip(ran, lowered)):
        where = f"item {k}: {want}"
        if isinstance(want, Move):
            assert got.kind == want.kind, where
            tol = 1e-5 if want.kind == "movej" else 2e-5    # rad, or the pose's m and rad
            np.testing.assert_allclose(got.target, want.target, atol=tol, err_msg=where)
            assert got.v == pytest.approx(want.v, abs=1e-5) and got.r == pytest.approx(
                want.r, abs=1e-6) and got.a == pytest.approx(want.a, abs=1e-5), where
        elif isinstance(want, Wait):
            assert got.seconds == pytest.approx(want.seconds, abs=5e-4), where
        else:
            assert got.value == want.value, where


@pytest.mark.parametrize("n, flow_off", [(9, 8), (10, 8), (9, 1), (17, 16), (20, 9), (2, 1)])
def test_flow_off_follows_the_move_to_its_point(n, flow_off):
    plan = _plan([_stroke(_line([-0.04, -0.7, Z], [0.04, -0.7, Z], n), flow_off=flow_off)])
    events = _events(compile_plan(plan))
    moves = [i for i, e in enumerate(events) if e[0] == "movep"]
    off = [i for i, e in enumerate(events) if e[0] == "extruder_off"]
    assert len(moves) == n - 1
    # first off: before any move; last off: the finish; the stroke's own off right after
    # the move to point flow_off, which is the process move number flow_off.
    assert off[0] == 0 and off[-1] == len(events) - 2 and len(off) == 3
    assert off[1] == moves[flow_off - 1] + 1
    assert _same_pose(events[off[1] - 1][1], geometry.to_ur_pose(plan.strokes[0].poses[flow_off]))
    _assert_events_equal(events, _expected_events(plan))


def test_extruder_is_off_before_the_first_move_and_at_the_end():
    for builder in (straight_plan, y_branch_plan, multi_pass_plan):
        plan = _plan_for(builder)
        events = _events(compile_plan(plan))
        kinds = [e[0] for e in events]
        assert kinds[0] == "extruder_off" and kinds.index("extruder_off") < kinds.index("movej")
        last_on = len(kinds) - 1 - kinds[::-1].index("extruder_on")
        assert "extruder_off" in kinds[last_on:]
        assert kinds[-2:] == ["extruder_off", "movej"]
        # off first, then on and off once per stroke, then off at the end
        io = [k for k in kinds if k.startswith("extruder")]
        assert io == ["extruder_off"] + ["extruder_on", "extruder_off"] * len(plan.strokes) + [
            "extruder_off"]


def test_every_strokes_speeds_and_blends_appear_in_order():
    plan = _plan_for(y_branch_plan)
    text = compile_plan(plan)
    calls = [m for m in re.finditer(r"crackfill_process\((\d+), \[.*\], \[(.*)\], \[(.*)\]\)",
                                    text)]
    speeds = [v for m in calls for v in m[2].split(", ")]
    blends = [v for m in calls for v in m[3].split(", ")]
    assert speeds == [formats.format_m(v) for s in plan.strokes for v in s.speed[1:]]
    assert blends == [formats.format_m(v) for s in plan.strokes for v in s.blend[1:]]
    for k, stroke in enumerate(plan.strokes, start=1):
        assert f'textmsg("crackfill: stroke {k}/2")' in text


def test_poses_are_written_as_geometry_writes_them():
    rng = np.random.default_rng(7)
    T = np.tile(np.eye(4), (50, 1, 1))
    T[:, :3, :3] = [geometry.rotvec_to_matrix(v) for v in rng.normal(size=(50, 3))]
    T[:, :3, 3] = rng.uniform(-1.2, 1.2, (50, 3))
    fast = [formats.format_ur_pose(p) for p in formats.ur_poses(T)]
    assert fast == [formats.format_pose(t) for t in T]
    for text, t in zip(fast, T):
        assert np.allclose(geometry.from_ur_pose(geometry.parse_ur_pose(text)), t, atol=2e-5)
    assert formats.format_m(-1e-9) == "0.000000" and formats.format_rad(-0.0) == "0.00000"


# --- determinism, header -----------------------------------------------------------------

def test_same_plan_same_bytes_even_after_a_json_round_trip():
    plan = _plan_for(y_branch_plan)
    again = FillPlan.from_dict(__import__("json").loads(plan.to_json()))
    assert compile_plan(plan) == compile_plan(plan) == compile_plan(again)
    assert compile_plan(plan, target="pendant") == compile_plan(again, target="pendant")


def test_header_names_version_station_digest_and_time_only_when_given():
    plan = _plan_for(straight_plan)
    text = compile_plan(plan, version="9.8.7", station_name="cell 4\nleft")
    head = text.splitlines()[:8]
    assert "  # crackfill 9.8.7: crack fill program for a UR10e, socket form" in head
    assert any(f"station cell 4 left; plan {plan.digest()}" in line for line in head)
    assert any("1 stroke, 31 points, mode adaptive" in line for line in head)
    assert any(f"cycle time {plan.cycle_time:.1f} s" in line for line in head)
    assert "generated" not in text
    stamped = compile_plan(plan, timestamp="2025-01-02T03:04:05+00:00")
    assert "  # generated 2025-01-02T03:04:05+00:00" in stamped.splitlines()[:8]
    assert len(stamped.splitlines()) == len(text.splitlines()) + 1


# --- size limits and long plans -----------------------------------------------------------

def test_long_plan_stays_inside_the_documented_limits():
    plan = _plan_for(long_plan)
    text = compile_plan(plan)
    stats = program_stats(text)
    assert stats.motion_statements == 3 * len(plan.strokes) + 3 == 6
    assert stats.motion_targets == plan.n_points - 1 + 3 * len(plan.strokes) + 2
    assert stats.longest_line <= compiler.MAX_LINE_CHARS
    assert stats.bytes <= compiler.MAX_PROGRAM_BYTES
    assert max(len(_POSE.findall(line)) for line in text.splitlines()) == compiler.POINTS_PER_CALL


def test_widest_possible_call_line_is_under_the_line_limit():
    good = _plan_for(straight_plan).strokes[0]
    n = 2 * compiler.POINTS_PER_CALL + 1
    poses = np.tile(np.eye(4), (n, 1, 1))
    axis = -np.ones(3) / np.sqrt(3.0)
    poses[:, :3, :3] = geometry.rotvec_to_matrix(axis * (np.pi - 1e-4))
    poses[:, :3, 3] = -9.999999
    stroke = PlanStroke(**{**_fields(good), "poses": poses, "speed": np.r_[0.0, [9.9] * (n - 1)],
                           "blend": np.r_[0.0, [9.9] * (n - 2), 0.0], "flow_off": n - 1,
                           "target_area": np.ones(n), "bead_area": np.ones(n),
                           "source": np.full(n, -1)})
    text = compile_plan(_plan([stroke]))
    widest = max(len(line) for line in text.splitlines())
    assert 700 < widest <= compiler.MAX_LINE_CHARS


def test_a_plan_over_the_limits_is_split_at_stroke_boundaries():
    plan = _plan_for(y_branch_plan)
    strokes = [plan.strokes[k % 2] for k in range(7)]
    big = _plan(strokes)
    # 7 strokes take 24 motion statements; at most 12 per program gives 3 parts of 3, 3, 1
    parts = compile_programs(big, max_motion_statements=12)
    assert len(parts) == 3
    assert [program_stats(p).motion_statements for p in parts] == [12, 12, 6]
    first = 1
    for j, text in enumerate(parts, start=1):
        assert text.startswith(f"def crackfill_fill_{j}():\n") and text.endswith("\nend\n")
        n = program_stats(text).motion_statements // 3 - 1
        assert f"part {j} of 3: strokes {first}-{first + n - 1} of 7" in text
        _assert_events_equal(_events(text, f"crackfill_fill_{j}"),
                             _expected_events(big, range(first, first + n)))
        first += n
    assert first == 8
    # by size: every part under the byte limit, and together all the strokes
    limit = program_stats(compile_plan(_plan(strokes[:2]))).bytes + 100
    parts = compile_programs(big, max_bytes=limit)
    assert len(parts) == 4 and all(program_stats(p).bytes <= limit for p in parts)
    # one program only when it fits
    assert compile_programs(plan) == [compile_plan(plan)]


def test_compile_plan_refuses_a_plan_that_needs_several_programs():
    plan = _plan_for(straight_plan)
    big = _plan([plan.strokes[0]] * 170)  # 513 motion statements > 500
    with pytest.raises(CrackfillError, match=r"into 2 programs with compile_programs"):
        compile_plan(big)
    assert len(compile_programs(big)) == 2


def test_a_stroke_too_big_for_any_program_is_an_error_naming_it():
    plan = _plan_for(y_branch_plan)
    with pytest.raises(CrackfillError, match=r"plan stroke 1 of 2 \(25 points\).*split the stroke"):
        compile_programs(plan, max_bytes=3000)


# --- errors ------------------------------------------------------------------------------

def test_bad_target_and_program_name_are_refused():
    plan = _plan_for(straight_plan)
    with pytest.raises(CrackfillError, match="unknown target 'robot'"):
        compile_plan(plan, target="robot")
    for name in ("2fill", "fill-1", "extruder_on", ""):
        with pytest.raises(CrackfillError, match="not usable as a URScript function name"):
            compile_plan(plan, program_name=name)
    assert compile_plan(plan, program_name="job_7").startswith("def job_7():\n")


def test_plan_values_urscript_cannot_take_name_the_stroke_and_point():
    good = _plan_for(straight_plan).strokes[0]
    speed = good.speed.copy()
    speed[5] = 0.0
    bad = _plan([good, PlanStroke(**{**_fields(good), "speed": speed})])
    with pytest.raises(CrackfillError, match=r"plan stroke 2 of 2: speed at point 5 is 0.0"):
        compile_plan(bad)
    poses = good.poses.copy()
    poses[3, 0, 3] = np.nan
    with pytest.raises(CrackfillError, match=r"plan stroke 1 of 1: poses holds NaN"):
        compile_plan(_plan([PlanStroke(**{**_fields(good), "poses": poses})]))
    with pytest.raises(CrackfillError, match=r"digital_out = 9"):
        compile_plan(_plan([good], digital_out=9))


def _with_point(stroke: PlanStroke, name: str, index, value) -> PlanStroke:
    array = getattr(stroke, name).copy()
    array[index] = value
    return PlanStroke(**{**_fields(stroke), name: array})


@pytest.mark.parametrize("change, expected", [
    (lambda s: _with_point(s, "speed", 5, 5.0),
     "plan stroke 2 of 2, point 5: tcp-speed: movep speed v = 5000 mm/s is above the "
     "station's TCP speed limit 250 mm/s"),
    (lambda s: _with_point(s, "poses", (7, 0, 3), s.poses[7, 0, 3] + 3.0),
     "plan stroke 2 of 2, point 7: workspace: movep target [2960.0, -700.0, 41.0] mm is "
     "outside the station's workspace box"),
    (lambda s: _with_point(s, "blend", 9, 1.0),
     "plan stroke 2 of 2, point 8: blend-overlap: blend r = 1 mm here and r = 1000 mm at the "
     "next target"),
    (lambda s: PlanStroke(**{**_fields(s), "dwell": 40.0}),
     "plan stroke 2 of 2, the priming dwell at point 0: extruder-dwell: the extruder output "
     "(standard digital out 0) is on while the TCP stands still for 40.00 s"),
])
def test_compile_refuses_what_check_refuses_naming_the_stroke_and_point(change, expected):
    good = _plan_for(straight_plan).strokes[0]
    bad = _plan([good, change(good)])
    compile_programs(bad)  # without a station: the language only
    with pytest.raises(CrackfillError) as info:
        compile_programs(bad, station=_station())
    text = str(info.value)
    assert text.startswith(expected), text
    assert "\n" not in text
    assert text.endswith("the program breaks the rules of station ur10e_bench (program line "
                         f"{text.rsplit('program line ', 1)[1].split(')')[0]}): nothing "
                         "written, fix the plan or the station")
    with pytest.raises(CrackfillError, match=re.escape(expected)):
        compile_plan(bad, station=_station())
    assert compile_programs(_plan([good, good]), station=_station())  # the good plan passes


def test_compile_names_the_move_whose_target_is_out_of_reach_and_travel_speeds():
    good = _plan_for(straight_plan).strokes[0]
    far = good.retract.copy()
    far[:3, 3] = [0.85, -1.15, 0.85]  # inside the box, beyond the arm's reach
    unreachable = _plan([PlanStroke(**{**_fields(good), "retract": far}), good])
    with pytest.raises(CrackfillError) as info:
        compile_programs(unreachable, station=_station())
    assert str(info.value).startswith("plan stroke 1 of 2, the retract movel: runtime: ")
    fast = _plan([good], travel_speed=5.0)
    with pytest.raises(CrackfillError) as info:
        compile_programs(fast, station=_station())
    assert str(info.value).startswith(
        "plan stroke 1 of 1, point 0 (the movel down to it): tcp-speed: movel speed v = "
        "5000 mm/s is above the station's TCP speed limit 250 mm/s")
    assert "1 more finding (tcp-speed)" in str(info.value)  # the retract movel too


def test_cli_compile_refuses_a_5_m_s_plan_in_one_error_line_and_writes_nothing(tmp_path,
                                                                                capsys):
    from crackfill.cli import main

    good = _plan_for(straight_plan).strokes[0]
    plan_path = _plan([good, _with_point(good, "speed", 5, 5.0)]).save(tmp_path / "plan.json")
    out = tmp_path / "fill.script"
    assert main(["compile", str(plan_path), "-o", str(out)]) == 1
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert len(lines) == 1 and lines[0].startswith(
        "crackfill: error: plan stroke 2 of 2, point 5: tcp-speed: movep speed v = 5000 mm/s")
    assert "Traceback" not in captured.err and captured.out == ""
    assert not out.exists() and not list(tmp_path.glob("*.script"))
    assert main(["compile", str(_plan([good]).save(tmp_path / "ok.json")), "-o", str(out),
                 "--station", "ur10e_bench"]) == 0
    assert "station rules: ur10e_bench, no error" in capsys.readouterr().out


def _fields(stroke: PlanStroke) -> dict:
    return {name: getattr(stroke, name) for name in (
        "poses", "speed", "blend", "target_area", "bead_area", "flow_off", "dwell",
        "approach", "retract", "q_approach", "component", "pass_index", "source")}


# --- the command -------------------------------------------------------------------------

def test_cli_compile_writes_the_program_and_prints_its_size(tmp_path, capsys):
    from crackfill.cli import main

    plan = _plan_for(multi_pass_plan)
    plan_path = plan.save(tmp_path / "plan.json")
    out = tmp_path / "fill.script"
    assert main(["compile", str(plan_path), "-o", str(out)]) == 0
    assert out.read_text() == compile_plan(plan)
    printed = capsys.readouterr().out
    stats = program_stats(out.read_text())
    assert (f"wrote {out}: {stats.lines} lines, {stats.motion_statements} motion statements"
            in printed)
    assert "socket" in printed
    assert main(["compile", str(plan_path), "-o", str(out), "--target", "pendant",
                 "--timestamp"]) == 0
    text = out.read_text()
    assert text.endswith("crackfill_fill()\n") and "# generated 20" in text
    assert not list(tmp_path.glob(".*.tmp"))


def test_cli_compile_in_another_process_writes_the_same_bytes(tmp_path):
    import os
    import subprocess
    import sys

    plan = _plan_for(y_branch_plan)
    plan_path = plan.save(tmp_path / "plan.json")
    out = tmp_path / "fill.script"
    result = subprocess.run(
        [sys.executable, "-m", "crackfill", "compile", str(plan_path), "-o", str(out)],
        capture_output=True, text=True, timeout=120,
        env={**os.environ, "PYTHONHASHSEED": "12345"})
    assert result.returncode == 0, result.stderr
    assert out.read_bytes() == compile_plan(plan).encode("utf-8")


def test_cli_compile_splits_a_long_plan_into_numbered_files(tmp_path, capsys):
    from crackfill.cli import main

    big = _plan([_plan_for(straight_plan).strokes[0]] * 170)
    plan_path = big.save(tmp_path / "plan.json")
    assert main(["compile", str(plan_path), "-o", str(tmp_path / "fill.script")]) == 0
    assert not (tmp_path / "fill.script").exists()
    written = sorted(p.name for p in tmp_path.glob("fill_*.script"))
    assert written == ["fill_1.script", "fill_2.script"]
    assert [(tmp_path / n).read_text() for n in written] == compile_programs(big)
    assert "2 programs" in capsys.readouterr().out


def test_cli_compile_errors_are_one_line(tmp_path, capsys):
    from crackfill.cli import main

    assert main(["compile", str(tmp_path / "none.json"), "-o", str(tmp_path / "x.script")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("crackfill: error: ") and "no such plan file" in err
    assert "Traceback" not in err
    with pytest.raises(SystemExit):
        main(["compile", "--help"])
    help_text = capsys.readouterr().out
    assert "crackfill compile plan.json -o fill.script" in help_text


# --- the checker ------------------------------------------------------------------------

def test_every_golden_file_passes_crackfill_check():
    from crackfill.urscript.check import check

    for name, (builder, target) in sorted(GOLDEN_CASES.items()):
        path = GOLDEN / name
        diagnostics = check(path.read_text(), filename=str(path), station=_station(),
                            target=target)
        errors = [d.format(str(path)) for d in diagnostics if d.severity == "error"]
        assert not errors, f"{name}: {errors[:5]}"


def test_split_parts_pass_crackfill_check():
    from crackfill.urscript.check import check

    big = _plan([_plan_for(y_branch_plan).strokes[k % 2] for k in range(5)])
    parts = compile_programs(big, max_motion_statements=12)
    assert len(parts) == 2
    for j, text in enumerate(parts, start=1):
        errors = [d.format(f"part {j}") for d in check(text, filename=f"part {j}",
                                                       station=_station(), target="socket")
                  if d.severity == "error"]
        assert not errors, errors[:5]


# --- --polyscope: set_payload below 5.10 --------------------------------------------------

def test_payload_call_follows_the_polyscope_version():
    assert compiler.payload_call(None) == "set_target_payload"
    assert compiler.payload_call((5, 10)) == compiler.payload_call((5, 24)) == \
        "set_target_payload"
    assert compiler.payload_call((5, 9)) == compiler.payload_call((5, 0)) == "set_payload"
    assert compiler.parse_polyscope("5.8") == (5, 8)
    for bad in ("5", "5.8.1", "10.7", "x.y"):
        with pytest.raises(CrackfillError, match="--polyscope"):
            compiler.parse_polyscope(bad)


def test_cli_compile_polyscope_5_8_writes_set_payload_and_checks_clean(tmp_path, capsys):
    from crackfill.cli import main

    plan = _plan_for(straight_plan)
    plan_path = plan.save(tmp_path / "plan.json")
    default, old = tmp_path / "default.script", tmp_path / "old.script"
    assert main(["compile", str(plan_path), "-o", str(default)]) == 0
    assert default.read_text() == compile_plan(plan)  # the default is unchanged
    assert main(["compile", str(plan_path), "-o", str(old), "--polyscope", "5.8"]) == 0
    text = old.read_text()
    assert "  set_payload(2.400000, [0.000000, 0.000000, 0.070000])\n" in text
    assert "set_target_payload" not in text
    assert text.count("# for PolyScope 5.8 or later\n") == 1
    # the only differences: the header line and the payload call
    assert text.replace("  # for PolyScope 5.8 or later\n", "").replace(
        "set_payload(", "set_target_payload(") == default.read_text()
    capsys.readouterr()
    assert main(["check", str(old)]) == 0
    assert main(["check", str(default)]) == 0
    new = compile_plan(plan, polyscope=(5, 10))
    assert "# for PolyScope 5.10 or later" in new and "set_target_payload(" in new
    assert main(["compile", str(plan_path), "-o", str(old), "--polyscope", "5"]) == 1
    (error,) = [line for line in capsys.readouterr().err.splitlines()
                if line.startswith("crackfill: error:")]
    assert "--polyscope '5'" in error
