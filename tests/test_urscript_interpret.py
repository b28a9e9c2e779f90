"""crackfill.urscript.interpret: what a program does (items), its timing, and refusals."""

from __future__ import annotations

import numpy as np
import pytest

from crackfill import geometry, kinematics
from crackfill.cli import main
from crackfill.motion_items import Event, Move, Wait
from crackfill.station import load_station
from crackfill.urscript.interpret import (
    Pose, ProgramError, TooLong, Unsupported, execute, interpret, run, time_execution,
)

# Above the default station's specimen (around base (0, -0.7, 0.04) m), tool z down.
Q_WORK = np.array([1.5708, -1.5708, 1.5708, -1.5708, -1.5708, 0.0])
DOWN = "0.000000, 3.141593, 0.000000"


@pytest.fixture(scope="module")
def station():
    return load_station()


def program(body: str) -> str:
    return "def main():\n" + body + "end\n"


def joints_text(q) -> str:
    return "[" + ", ".join(f"{v:.6f}" for v in q) + "]"


def test_a_movel_sequence_gives_moves_with_targets_speeds_blends_and_lines(station):
    items = execute(program(
        f"  movel(p[0.1, -0.7, 0.1, {DOWN}], a=1.0, v=0.05)\n"
        f"  movel(p[0.12, -0.7, 0.1, {DOWN}], v=0.02, r=0.002)\n"
        f"  movep(p[0.14, -0.71, 0.1, {DOWN}], 0.4, 0.01)\n"), station=station)
    assert [type(i) for i in items] == [Move, Move, Move]
    assert [(m.kind, m.v, m.a, m.r, m.line) for m in items] == [
        ("movel", 0.05, 1.0, 0.0, 2), ("movel", 0.02, 1.2, 0.002, 3),
        ("movep", 0.01, 0.4, 0.0, 4)]
    T = items[2].target
    assert T.shape == (4, 4)
    assert np.allclose(T[:3, 3], [0.14, -0.71, 0.1])
    assert np.allclose(T[:3, 2], [0.0, 0.0, -1.0], atol=1e-5)  # tool z points down


def test_io_wait_and_text_statements_map_to_events_and_waits(station):
    items = execute(program(
        "  set_standard_digital_out(0, True)\n  set_standard_analog_out(1, 0.25)\n"
        "  sleep(0.3)\n  sync()\n  textmsg(\"stroke \", 2)\n  set_tool_digital_out(1, False)\n"
        "  set_configurable_digital_out(3, True)\n"), station=station)
    assert items == [Event("digital_out", (0, True), 2), Event("analog_out", (1, 0.25), 3),
                     Wait(0.3, 4), Wait(0.002, 5), Event("textmsg", "stroke 2", 6),
                     Event("tool_digital_out", (1, False), 7),
                     Event("configurable_digital_out", (3, True), 8)]


def test_data_driven_loop_over_global_lists_in_a_function_inside_main(station):
    text = program(
        f"  global poses = [p[0.0, -0.7, 0.05, {DOWN}], p[0.01, -0.7, 0.05, {DOWN}],\n"
        f"                  p[0.02, -0.7, 0.05, {DOWN}]]\n"
        "  global speeds = [0.006, 0.01, 0.02]\n  global blends = [0.0, 0.002, 0.0]\n"
        "  def process(n, first=0):\n    local i = first\n    while i < n:\n"
        "      movep(poses[i], a=0.5, v=speeds[i], r=blends[i])\n      i = i + 1\n"
        "    end\n  end\n  process(3, first=1)\n")
    moves = execute(text, station=station)
    assert [(m.kind, m.v, m.r, m.line) for m in moves] == [
        ("movep", 0.01, 0.002, 9), ("movep", 0.02, 0.0, 9)]
    assert np.allclose([m.target[0, 3] for m in moves], [0.01, 0.02])


def test_functions_defaults_keywords_returns_and_arithmetic(station):
    items = execute(program(
        "  def f(a, b=2, c=3):\n    return a + b * 10 + c * 100\n  end\n"
        "  textmsg(f(1, c=5))\n  textmsg(7 % 3 - -2)\n  textmsg(5 / 2.0)\n"
        "  textmsg([1, 2, 3] * 2 - [1, 1, 1])\n  textmsg(sqrt(16) + pow(2, 3) + floor(2.7))\n"
        "  textmsg(not (1 < 2) or 3 >= 3 and 2 != 2 xor True)\n"), station=station)
    assert [e.value for e in items] == ["521", "3", "2.5", "[1, 3, 5]", "14", "True"]


def test_scope_follows_the_manual_first_level_global_local_masks(station):
    items = execute(program(
        "  g = 1\n  def set_free():\n    g = 2\n  end\n"
        "  def set_local():\n    local g = 30\n    textmsg(g)\n  end\n"
        "  def make():\n    global made = 7\n  end\n"
        "  set_free()\n  textmsg(g)\n  set_local()\n  textmsg(g)\n  make()\n  textmsg(made)\n"),
        station=station)
    # a free variable that is a global is the global; 'local' masks it; 'global' creates one
    assert [e.value for e in items] == ["2", "30", "2", "7"]


def test_lists_and_poses_are_values_with_element_assignment(station):
    items = execute(program(
        "  a = [1, 2]\n  b = a\n  b[0] = 5\n  textmsg(a[0], b[0])\n"
        "  pose = p[0.1, -0.7, 0.2, 0, 0, 0]\n  pose[2] = pose[2] - 0.05\n"
        "  textmsg(pose[2])\n  nested = [[1, 2], [3, 4]]\n  nested[1][0] = 9\n"
        "  textmsg(nested)\n  textmsg(length(nested), get_list_length(a))\n"), station=station)
    assert [e.value for e in items] == ["15", "0.15", "[[1, 2], [9, 4]]", "22"]


def test_movej_to_a_pose_is_solved_with_the_program_tcp(station):
    tcp = "p[0.0, 0.0, 0.25, 0.0, 0.0, 0.0]"
    execution = run(program(f"  set_tcp({tcp})\n  movej(p[0.05, -0.7, 0.2, {DOWN}], v=0.5)\n"),
                    station=station)
    (move,) = execution.items
    assert move.kind == "movej" and move.target.shape == (6,)
    T_base_tcp = kinematics.forward(move.target, dh=station.robot.dh) @ execution.T_flange_tcp
    assert np.allclose(T_base_tcp[:3, 3], [0.05, -0.7, 0.2], atol=1e-9)
    assert np.allclose(execution.T_flange_tcp[:3, 3], [0, 0, 0.25])
    assert execution.first_motion_is_movej and execution.tcp_line == 2
    assert np.allclose(execution.q_before[0], station.robot.home)


def test_pose_functions_forward_kinematics_and_current_pose(station):
    execution = run(program(
        f"  movej({joints_text(Q_WORK)})\n  here = get_actual_tcp_pose()\n"
        "  up = pose_trans(here, p[0, 0, -0.03, 0, 0, 0])\n  movel(up, v=0.1)\n"
        "  q = get_actual_joint_positions()\n  movel(q, v=0.1)\n"
        "  back = pose_trans(up, pose_inv(p[0, 0, -0.03, 0, 0, 0]))\n  movel(back, v=0.1)\n"
        "  fk = get_forward_kin()\n  movel(pose_add(fk, p[0.01, 0, 0, 0, 0, 0]), v=0.1)\n"
        "  textmsg(point_dist(fk, up))\n"), station=station)
    moves = [i for i in execution.items if isinstance(i, Move)]
    T_work = kinematics.forward(Q_WORK, dh=station.robot.dh) @ station.tool.T_flange_tcp
    up, via_q, back, shifted = (m.target for m in moves[1:])
    assert np.allclose(up[:3, 3], T_work[:3, 3] + 0.03 * T_work[:3, 2] * -1, atol=1e-9)
    assert np.allclose(via_q, up, atol=1e-9)       # movel(q): forward kinematics of q
    assert np.allclose(back, T_work, atol=1e-9)
    assert np.allclose(shifted[:3, 3], T_work[:3, 3] + [0.01, 0, 0], atol=1e-9)
    assert float(execution.items[-1].value) == pytest.approx(0.03, abs=1e-6)


def test_halt_and_return_end_the_program_where_they_are(station):
    halted = run(program("  i = 0\n  while i < 10:\n    i = i + 1\n    if i == 3:\n"
                         "      set_standard_digital_out(0, True)\n      halt\n    end\n"
                         "  end\n  sleep(1)\n"), station=station)
    assert halted.exit.kind == "halt" and (halted.exit.line, halted.exit.col) == (7, 7)
    assert halted.exit.outputs == {("digital_out", 0): True}
    assert not any(isinstance(i, Wait) for i in halted.items)
    returned = run(program("  sleep(1)\n  return\n  sleep(2)\n"), station=station)
    assert returned.exit.kind == "return" and returned.exit.line == 3
    assert returned.items == (Wait(1, 2),)
    ended = run(program("  set_standard_digital_out(0, False)\n"), station=station)
    assert (ended.exit.kind, ended.exit.line, ended.exit.col) == ("end", 3, 1)


def test_a_pendant_file_runs_its_top_level_statements(station):
    text = "def helper(t):\n  sleep(t)\nend\ndef fill():\n  helper(0.5)\nend\nfill()\n"
    execution = run(text, station=station)
    assert execution.items == (Wait(0.5, 2),)
    assert (execution.exit.kind, execution.exit.line) == ("end", 7)


@pytest.mark.parametrize("body, construct, line", [
    ("  thread t():\n    sync()\n  end\n  h = run t()\n", "'run t()'", 5),
    ("  popup(\"check the nozzle\")\n", "the built-in 'popup'", 2),
    ("  movec(p[0, -0.7, 0.1, 0, 3.14, 0], p[0.1, -0.7, 0.1, 0, 3.14, 0])\n",
     "the built-in 'movec'", 2),
    ("  servoj([0, 0, 0, 0, 0, 0], 0, 0, 0.008)\n", "the built-in 'servoj'", 2),
    ("  while True:\n    sync()\n  end\n", "a loop that never ends", 2),
    ("  movel(p[0, -0.7, 0.1, 0, 3.14, 0], t=2)\n", "movel with a time t=2", 2),
    ("  x = 5 / 2\n", "'5 / 2' on two ints", 2),
    ("  x = rpc.get(1)\n", "a method call (obj.m(...))", 2),
    ("  s = struct(a=1)\n  x = s.a\n", "the built-in 'struct'", 2),
    ("  x = p[0, 0, 0, 0, 0, 0] + p[0, 0, 0, 0, 0, 0]\n", "'+' on a pose", 2),
    ("  x = get_actual_tcp_pose()\n", "'get_actual_tcp_pose()' before the first move", 2),
    (f"  movel(p[0, -0.7, 0.1, {DOWN}], r=0.01)\n  x = get_actual_tcp_pose()\n",
     "'get_actual_tcp_pose()' after a blended move", 3),
    ("  set_tcp(p[0, 0, 0.19, 0, 0, 0])\n  movel(p[0, -0.7, 0.1, 0, 3.14, 0])\n"
     "  set_tcp(p[0, 0, 0.2, 0, 0, 0])\n", "set_tcp changing the TCP between moves", 4),
])
def test_constructs_outside_the_subset_are_refused_by_name_and_line(station, body, construct,
                                                                     line):
    with pytest.raises(Unsupported) as info:
        run(program(body), station=station, filename="fill.script")
    assert info.value.construct == construct
    assert info.value.line == line
    assert str(info.value).startswith(f"fill.script:{line}:")
    assert f"{construct} is outside the interpretable subset" in str(info.value)


def test_a_run_past_the_limits_is_too_long_and_keeps_what_ran(station):
    looping = program("  i = 0\n  while i >= 0:\n    sync()\n    i = i + 1\n  end\n")
    with pytest.raises(TooLong) as info:
        run(looping, station=station, filename="fill.script", max_steps=10_000)
    assert str(info.value).startswith("fill.script:")
    assert info.value.reason.endswith(", in the while at line 3: the program is too long to "
                                      "interpret in full, or that loop does not end")
    assert not isinstance(info.value, Unsupported)
    partial = info.value.partial
    assert partial.exit.kind == "cut" and len(partial.items) > 3000
    assert all(isinstance(i, Wait) for i in partial.items)
    # a program without a loop ends: it is only too long (not 'a program that does not end')
    straight = program("  sync()\n" * 30)
    with pytest.raises(TooLong) as info:
        run(straight, station=station, filename="fill.script", max_items=20)
    assert info.value.line == 23
    assert info.value.reason == (
        "the run was stopped here after 22 statements and 21 moves, waits and events (the "
        "interpreter's limits: 1,000,000 and 20): the program is too long to interpret in full")
    assert "does not end" not in str(info.value)
    assert len(run(straight, station=station, max_items=30).items) == 30


def test_an_error_keeps_the_part_of_the_run_before_it(station):
    with pytest.raises(ProgramError) as info:
        run(program("  sleep(1)\n  set_standard_digital_out(0, True)\n  x = [1][3]\n"),
            station=station, filename="fill.script")
    partial = info.value.partial
    assert [type(i).__name__ for i in partial.items] == ["Wait", "Event"]
    assert (partial.exit.kind, partial.exit.line) == ("cut", 4)


@pytest.mark.parametrize("seconds", [1e5, 1e9])
def test_a_long_wait_costs_two_samples_not_one_per_2_ms(station, seconds):
    T0 = kinematics.forward(Q_WORK, dh=station.robot.dh) @ station.tool.T_flange_tcp
    T1 = T0.copy()
    T1[0, 3] += 0.02
    text = program(f"  movej({joints_text(Q_WORK)})\n  set_standard_digital_out(0, True)\n"
                   f"  sleep({seconds:g})\n  movel({geometry.format_ur_pose(T1)}, v=0.05)\n"
                   "  set_standard_digital_out(0, False)\n")
    trajectory, motion = interpret(text, station=station)
    moving = round((motion.duration - seconds) / 0.002)  # ticks of the movel (and its end)
    assert len(trajectory.t) <= moving + 3
    assert trajectory.duration == pytest.approx(seconds + 0.02 / 0.05 + 0.05 / 1.2, abs=0.004)
    assert trajectory.extruder_t.tolist() == [0.0, pytest.approx(motion.arrive[1])]
    # the rest is held: both ends of the wait at the movej's target
    assert np.allclose(trajectory.P_base_tcp[:2], T0[:3, 3], atol=1e-9)
    assert trajectory.t[1] == pytest.approx(seconds - 0.002)


def test_sparse_waits_give_every_tick_of_the_dense_trajectory(station):
    """A consumer interpolating the samples (the deposition, every 2 ms) sees exactly the
    path sampled on every tick, waits included."""
    from crackfill.motion import run_motion

    T0 = kinematics.forward(Q_WORK, dh=station.robot.dh) @ station.tool.T_flange_tcp
    Ts = [T0.copy() for _ in range(3)]
    Ts[0][0, 3] += 0.03
    Ts[1][1, 3] -= 0.02
    Ts[2][0, 3] -= 0.01
    text = program(
        f"  movej({joints_text(Q_WORK)})\n  set_standard_digital_out(0, True)\n"
        "  sleep(0.3511)\n"
        f"  movep({geometry.format_ur_pose(Ts[0])}, a=0.5, v=0.02, r=0.004)\n"
        f"  movep({geometry.format_ur_pose(Ts[1])}, a=0.5, v=0.02)\n  sleep(1.25)\n  sync()\n"
        f"  movel({geometry.format_ur_pose(Ts[2])}, a=0.5, v=0.05)\n"
        "  set_standard_digital_out(0, False)\n  sleep(0.5)\n")
    trajectory, motion = interpret(text, station=station)
    dense = run_motion(list(run(text, station=station).items), q_start=Q_WORK,
                       dh=station.robot.dh, T_flange_tcp=station.tool.T_flange_tcp,
                       limits=station.robot.limits)
    assert len(trajectory.t) < len(dense.t) - 800
    assert motion.duration == dense.duration
    np.testing.assert_array_equal(motion.spans, dense.spans)
    assert [t for t, _ in motion.events] == [t for t, _ in dense.events]
    for j in range(3):
        got = np.interp(dense.t, trajectory.t, trajectory.P_base_tcp[:, j])
        np.testing.assert_allclose(got, dense.P_base_tcp[:, j], atol=1e-12)
    on = trajectory.extruder_command(trajectory.t)
    on_dense = trajectory.extruder_command(dense.t)
    assert np.sum(np.diff(trajectory.t) * on[:-1]) == pytest.approx(
        np.sum(np.diff(dense.t) * on_dense[:-1]), abs=1e-9)


def test_a_timing_past_the_sample_limit_is_too_long_at_its_line(station):
    T0 = kinematics.forward(Q_WORK, dh=station.robot.dh) @ station.tool.T_flange_tcp
    T1 = T0.copy()
    T1[0, 3] += 0.3
    text = program(f"  movej({joints_text(Q_WORK)})\n  sleep(1e6)\n"
                   f"  movel({geometry.format_ur_pose(T1)}, v=0.000001)\n")  # 3.5 days
    execution = run(text, station=station, filename="slow.script")
    with pytest.raises(TooLong) as info:
        time_execution(execution, station=station, filename="slow.script")
    assert str(info.value).startswith("slow.script:4:1: the motion up to here needs more than "
                                      "3,000,000 samples (6,000 s of moving at one every 2 ms)")
    import tracemalloc

    tracemalloc.start()
    try:
        with pytest.raises(TooLong):  # refused before the samples are made
            interpret(text, station=station, filename="slow.script")
        assert tracemalloc.get_traced_memory()[1] < 50e6
    finally:
        tracemalloc.stop()
    # for timing only (check), it costs a few samples
    timed = time_execution(execution, station=station, sampling="timing", max_samples=None)
    assert len(timed.t) < 10 and timed.duration == pytest.approx(1e6 + 3e5, rel=1e-6)


@pytest.mark.parametrize("body, message", [
    ("  x = y + 1\n", "fill.script:2:7: variable 'y' is used before it is assigned"),
    ("  x = [1][3]\n", "fill.script:2:7: index 3 is out of range for a list of 1"),
    ("  x = 1 / 0\n", "fill.script:2:7: division by zero ('/')"),
    ("  set_standard_digital_out(9, True)\n",
     "fill.script:2:3: set_standard_digital_out: output number 9 is not in 0..7"),
    ("  set_standard_analog_out(0, 1.5)\n",
     "fill.script:2:3: set_standard_analog_out(0, 1.5): the value must be in 0..1"),
    ("  movel(p[0, -0.7, 0.1, 0, 3.14, 0], v=0)\n",
     "fill.script:2:3: movel needs v > 0, a > 0 and r >= 0, all finite (got v=0, a=1.2, "
     "r=0)"),
    ("  sleep(1e400)\n",
     "fill.script:2:3: sleep(inf): the time must be a finite number of seconds, 0 or more"),
    ("  sleep(-1)\n",
     "fill.script:2:3: sleep(-1): the time must be a finite number of seconds, 0 or more"),
    ("  movel(p[0, -0.7, 0.1, 0, 3.14, 0], speed=0.1)\n",
     "fill.script:2:3: 'movel' has no parameter 'speed' (parameters: pose, a, v, t, r)"),
    ("  if 1:\n  end\n", "fill.script:2:6: expected True or False, got an int"),
])
def test_errors_the_robot_would_stop_on_name_file_line_and_column(station, body, message):
    with pytest.raises(ProgramError) as info:
        run(program(body), station=station, filename="fill.script")
    assert str(info.value) == message


def test_an_unreachable_movej_pose_is_an_error_at_its_line(station):
    with pytest.raises(ProgramError) as info:
        run(program("  sleep(0.1)\n  movej(p[3.0, 0, 0.2, 0, 3.14, 0])\n"), station=station,
            filename="fill.script")
    assert str(info.value).startswith(
        "fill.script:3:3: movej target p[3.000000, 0.000000, 0.200000, 0.000000, 3.140000, "
        "0.000000] (TCP): its flange pose p[")
    assert "out of reach of the UR10e" in str(info.value)


def test_pose_values_match_geometry():
    rng = np.random.default_rng(4)
    for _ in range(20):
        pose = rng.normal(size=6)
        assert np.allclose(Pose(pose).transform(), geometry.from_ur_pose(pose), atol=1e-12)
    assert np.allclose(Pose([0.1, 0.2, 0.3, 0, 0, 0]).transform()[:3, 3], [0.1, 0.2, 0.3])


# --- timing with crackfill.motion ---------------------------------------------------------

def test_interpret_times_a_movel_sequence_and_builds_the_extruder_timeline(station):
    T0 = kinematics.forward(Q_WORK, dh=station.robot.dh) @ station.tool.T_flange_tcp
    T1 = T0.copy()
    T1[0, 3] += 0.1
    T2 = T1.copy()
    T2[1, 3] -= 0.05
    text = program(
        "  set_tcp(p[0, 0, 0.19, 0, 0, 0])\n"
        f"  movej({joints_text(Q_WORK)}, a=1.4, v=1.05)\n"
        "  set_standard_digital_out(0, True)\n"
        f"  movel({geometry.format_ur_pose(T1)}, a=1.2, v=0.1)\n"
        f"  movel({geometry.format_ur_pose(T2)}, a=1.2, v=0.1)\n"
        "  set_standard_digital_out(0, False)\n  set_standard_digital_out(1, True)\n"
        "  sleep(0.5)\n")
    trajectory, motion = interpret(text, station=station, filename="t.script")
    # the first move is a movej: the robot starts at its target, so it takes no time
    assert np.allclose(trajectory.P_base_tcp[0], T0[:3, 3], atol=1e-9)
    # 100 mm at 0.1 m/s, a = 1.2 m/s^2 from and to rest: d / v + v / a
    assert motion.arrive[1] == pytest.approx(0.1 / 0.1 + 0.1 / 1.2, abs=0.003)
    assert motion.arrive[2] - motion.arrive[1] == pytest.approx(0.05 / 0.1 + 0.1 / 1.2, abs=0.005)
    assert trajectory.duration == pytest.approx(motion.arrive[2] + 0.5, abs=0.003)
    assert np.allclose(trajectory.P_base_tcp[-1], T2[:3, 3], atol=1e-6)
    # only output 0 (the station's extruder) makes the timeline; on at 0, off on arrival
    assert trajectory.extruder_on.tolist() == [True, False]
    assert trajectory.extruder_t == pytest.approx([0.0, motion.arrive[2]], abs=1e-9)
    speed = np.linalg.norm(np.diff(trajectory.P_base_tcp, axis=0), axis=1) / np.diff(trajectory.t)
    assert speed.max() <= 0.1 + 1e-6


def test_interpret_starts_from_home_when_the_first_move_is_linear(station):
    T_home = kinematics.forward(np.array(station.robot.home), dh=station.robot.dh) \
        @ station.tool.T_flange_tcp
    T1 = T_home.copy()
    T1[2, 3] -= 0.02
    trajectory, _ = interpret(program(f"  movel({geometry.format_ur_pose(T1)}, v=0.05)\n"),
                              station=station)
    assert np.allclose(trajectory.P_base_tcp[0], T_home[:3, 3], atol=1e-9)
    assert len(trajectory.extruder_t) == 0


def test_simulate_command_interprets_a_program_and_writes_its_trajectory(station, tmp_path,
                                                                         capsys):
    T0 = kinematics.forward(Q_WORK, dh=station.robot.dh) @ station.tool.T_flange_tcp
    T1 = T0.copy()
    T1[0, 3] += 0.05
    script = tmp_path / "short.script"
    script.write_text(program(
        "  set_tcp(p[0, 0, 0.19, 0, 0, 0])\n"
        f"  movej({joints_text(Q_WORK)})\n  set_standard_digital_out(0, True)\n"
        f"  movel({geometry.format_ur_pose(T1)}, a=1.2, v=0.05)\n"
        "  set_standard_digital_out(0, False)\n"))
    out = tmp_path / "sim"
    assert main(["simulate", str(script), "--station", "ur10e_bench", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "cycle time 1.04 s" in printed  # 50 mm at 0.05 m/s: 1 s + v / a
    rows = (out / "short.trajectory.csv").read_text().splitlines()
    assert rows[0] == "t_s,x_m,y_m,z_m,extruder"
    first, last = rows[1].split(","), rows[-1].split(",")
    assert first[0] == "0.000" and first[4] == "1" and last[4] == "0"
    assert float(last[1]) == pytest.approx(T1[0, 3], abs=1e-6)
    assert len(rows) - 1 == round(float(last[0]) / 0.002) + 1
    assert "samples: every 2 ms while moving" in printed


def test_simulate_command_on_a_27_hour_wait_is_small_and_quick(tmp_path, capsys):
    script = tmp_path / "wait.script"
    script.write_text(program(f"  movej({joints_text(Q_WORK)})\n  sleep(1e5)\n"
                              f"  movej({joints_text(Q_WORK + 0.01)})\n"))
    assert main(["simulate", str(script), "--out", str(tmp_path)]) == 0
    printed = capsys.readouterr().out
    assert "cycle time 100000.17 s" in printed  # 1e5 s and a 0.17 s movej
    rows = (tmp_path / "wait.trajectory.csv").read_text().splitlines()
    assert len(rows) < 100


def test_simulate_command_refuses_a_program_outside_the_subset(tmp_path, capsys):
    script = tmp_path / "ask.script"
    script.write_text(program("  popup(\"ready?\")\n"))
    assert main(["simulate", str(script)]) == 1
    err = capsys.readouterr().err
    assert f"{script}:2:3: the built-in 'popup' is outside the interpretable subset" in err
