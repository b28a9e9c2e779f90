"""crackfill.plan.plan: speeds from the extrusion model and the robot's limits, passes,
blends, flow events, poses, the program items and the `crackfill plan` command."""

import dataclasses
import json
import math
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from crackfill import kinematics
from crackfill.cli import main
from crackfill.errors import CrackfillError, NothingToFill
from crackfill.extrusion import CalibrationRow, ExtrusionModel, after_run, after_run_hold
from crackfill.fillplan import EXTRUDER_EVENT, FillPlan, plan_items
from crackfill.limits import BLEND_DEVIATION_MAX, BLEND_FRACTION, BLEND_TURN_MAX
from crackfill.motion import run_motion
from crackfill.motion_items import Event, Move, Wait
from crackfill.plan import PlanWarning, plan
from crackfill.refine import RefinedStroke, save_waypoints
from crackfill.station import load_station

STATION = load_station()
Q = 919e-9
MODEL = ExtrusionModel("flow", {"Q": Q}, {"Q": 0.0}, 0.006, 0.020, source="synthetic model")
CAPACITY = Q / 0.006                      # most one pass lays, m^2 (153 mm^2)
CENTRE = STATION.specimen.T_base_specimen[:3, 3]   # the specimen's top face, (0, -0.7, 0.04)
T_TCP_FLANGE = np.linalg.inv(STATION.tool.T_flange_tcp)


def refined(P, area, component=0, normals=None) -> RefinedStroke:
    P = np.asarray(P, dtype=float)
    n = len(P)
    N = np.tile([0.0, 0.0, 1.0], (n, 1)) if normals is None else np.asarray(normals, float)
    return RefinedStroke(P, P.copy(), N, np.broadcast_to(np.asarray(area, float), (n,)).copy(),
                         np.full(n, 0.01), np.full(n, 0.006), np.ones(n, bool), ("",) * n,
                         component)


def line(n=33, length=0.16, start=(-0.08, 0.0), angle=0.0):
    s = np.linspace(0.0, length, n)
    return CENTRE + np.column_stack([start[0] + s * math.cos(angle),
                                     start[1] + s * math.sin(angle), np.zeros(n)])


def arc(n=41, radius=0.06, sweep=2.0):
    a = np.linspace(-sweep / 2, sweep / 2, n)
    return CENTRE + np.column_stack([radius * np.sin(a), radius * (1 - np.cos(a)) - 0.03,
                                     np.zeros(n)])


def quiet(*args, **kwargs) -> FillPlan:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PlanWarning)
        return plan(*args, **kwargs)


def with_plan(station=STATION, **changes):
    return dataclasses.replace(station, plan=dataclasses.replace(station.plan, **changes))


def segment_lengths(s):
    return np.linalg.norm(np.diff(s.points, axis=0), axis=1)


def joints_along(s):
    q = kinematics.solve(s.poses[0] @ T_TCP_FLANGE, seed=s.q_approach, dh=STATION.robot.dh)
    out = [q]
    for T in s.poses[1:]:
        out.append(kinematics.solve(T @ T_TCP_FLANGE, seed=out[-1], dh=STATION.robot.dh))
    return np.array(out)


def flow_fraction(t, t_on, t_off, dead, lag):
    """The extruder's flow as a fraction of its steady flow (dead time, first-order lag),
    switched on at t_on and off at t_off: written here from the model, not the planner's."""
    rising = np.clip(t - t_on - dead, 0.0, None)
    held = np.minimum(rising, t_off - t_on)
    return (1 - np.exp(-held / lag)) * np.exp(-(rising - held) / lag)


def laid(result, station=STATION):
    """What the timed program lays, stroke by stroke, by the model's flow: per segment the
    material of its passage (from the start of the process moves, then from arrival to
    arrival at each point) over its length; the material laid at point 0 before the moves
    start, and onto the last point during the retract."""
    ex = station.extruder
    items = plan_items(result)
    motion = run_motion(items, q_start=result.q_home, dh=station.robot.dh,
                        T_flange_tcp=result.T_flange_tcp)
    switches = [t for t, e in motion.events if e.name == EXTRUDER_EVENT][1:]
    arrive = dict(zip([i for i, item in enumerate(items) if isinstance(item, Move)],
                      motion.arrive))
    process = [i for i, item in enumerate(items) if isinstance(item, Move)
               and item.kind == "movep"]
    ups = [s.retract for s in result.strokes]
    retracts = [i for i, item in enumerate(items) if isinstance(item, Move)
                and item.kind == "movel" and any(np.array_equal(item.target, T) for T in ups)]
    out, first = [], 0
    for k, s in enumerate(result.strokes):
        n = len(s.poses)
        moves = process[first:first + n - 1]
        first += n - 1
        t_on, t_off = switches[2 * k], switches[2 * k + 1]
        t = np.array([motion.spans[moves[0]][0]] + [arrive[i] for i in moves])

        def volume(a, b):
            g = np.linspace(a, b, max(int((b - a) / 2e-4), 3))
            return Q * np.trapezoid(flow_fraction(g, t_on, t_off, ex.dead_time, ex.lag), g)

        seg = np.array([volume(t[j], t[j + 1]) for j in range(n - 1)]) / segment_lengths(s)
        out.append((seg, volume(t_on, t[0]), volume(t[-1], motion.spans[retracts[k]][1])))
    return out


def segment_targets(s):
    return 0.5 * (s.target_area[:-1] + s.target_area[1:])


def end_share(area, station=STATION):
    """Material an end point needs from the nozzle resting there: pi D A / 8 (the half of
    the nozzle's disc beyond the end of a moving bead)."""
    return math.pi * station.tool.nozzle_diameter * area / 8


# ---- the fill law -------------------------------------------------------------------------

@pytest.mark.parametrize("overfill", [1.0, 1.2])
def test_bead_area_equals_the_target_within_one_percent(overfill):
    straight = refined(line(), np.linspace(60e-6, 90e-6, 33), component=1)
    curved = refined(arc(), 80e-6, component=2)
    result = plan([straight, curved], MODEL, STATION, overfill=overfill)
    assert result.mode == "adaptive" and len(result.strokes) == 2
    for s, area in zip(result.strokes, (straight.area, curved.area)):
        given = s.source >= 0
        np.testing.assert_array_equal(s.source[given], np.arange(len(area)))
        np.testing.assert_allclose(s.target_area[given], area * overfill, rtol=1e-12)
        # the points the planner inserts lie between their neighbours, the area interpolated
        for i in np.flatnonzero(~given):
            a, b = s.points[i] - s.points[i - 1], s.points[i + 1] - s.points[i]
            assert np.linalg.norm(np.cross(a, b)) <= 1e-9 * np.linalg.norm(a + b) ** 2
            f = np.linalg.norm(a) / np.linalg.norm(a + b)
            assert s.target_area[i] == pytest.approx((1 - f) * s.target_area[i - 1]
                                                     + f * s.target_area[i + 1], rel=1e-9)
        # the prediction, the rising and falling flow included; the ends are off by half a
        # step of the area, and the last segment is laid at v_min while the flow falls (its
        # lack goes to what oozes onto the last point: see the next test)
        np.testing.assert_allclose(s.bead_area[1:-2], s.target_area[1:-2], rtol=0.01)
        np.testing.assert_allclose(s.bead_area[[0, -2, -1]], s.target_area[[0, -2, -1]],
                                   rtol=0.04)
        assert s.speed[0] == 0 and MODEL.in_range(s.speed[1:]).all()
        # where the flow is steady, each segment is laid at the speed of its middle's area
        # (to the 1 % by which the speed changes in the blends shift each passage)
        along = np.concatenate([[0.0], np.cumsum(segment_lengths(s))])
        middle = (along[1:] > along[-1] / 3) & (along[1:] < 2 * along[-1] / 3)
        np.testing.assert_allclose(s.speed[1:][middle], Q / segment_targets(s)[middle],
                                   rtol=0.01)
    assert result.strokes[0].component == 1 and result.strokes[1].component == 2


@pytest.mark.parametrize("area", [np.linspace(60e-6, 90e-6, 33), np.full(33, 140e-6)])
def test_speeds_follow_the_rising_and_the_falling_flow(area):
    station = with_plan(first_dwell_extra=0.0)
    ex = station.extruder
    result = plan([refined(line(), area), refined(arc(), 80e-6, component=1)], MODEL, station)
    for s, (seg, start, end) in zip(result.strokes, laid(result, station)):
        target = segment_targets(s)
        v = s.speed[1:]
        slowest = v <= MODEL.v_min * (1 + 1e-9)
        # every segment gets its area from the predicted flow, first and last included,
        # unless the flow is too low for it even at v_min (never slower: clipped)
        assert np.all(v >= MODEL.v_min * (1 - 1e-9))
        np.testing.assert_allclose(seg[~slowest], target[~slowest], rtol=0.02)
        assert np.all(seg[slowest] <= target[slowest] * 1.02)
        lack = np.clip(target - seg, 0.0, None) * segment_lengths(s) * slowest
        # the ends: the nozzle resting on the first point (the dwell) and oozing onto the
        # last (the retract) gives each the half of its disc that the moving bead lacks
        # there, plus what the segments at v_min lack near it
        half = len(v) // 2
        assert start == pytest.approx(end_share(s.target_area[0]) + lack[:half].sum(), rel=0.05)
        assert end == pytest.approx(end_share(s.target_area[-1]) + lack[half:].sum(), rel=0.05)
        # speeds rise with the flow after the dwell and fall with it after the off event
        assert v[0] < v[len(v) // 2] and v[-1] < v[len(v) // 2]
        assert 1 <= s.flow_off < len(s.poses) - 1
        assert s.dwell < ex.dead_time + 3 * ex.lag


def test_a_point_needing_more_than_one_pass_gets_a_second_pass():
    area = np.full(33, 100e-6)
    area[10:15] = 250e-6                     # over one pass at 6 mm/s (153 mm^2)
    area[25] = 200e-6                        # alone: a neighbour comes along
    result = plan([refined(line(), area)], MODEL, STATION)
    passes = sorted((s.pass_index, *sorted((int(s.source[0]), int(s.source[-1]))))
                    for s in result.strokes)
    assert passes[0] == (0, 0, 32)
    assert (1, 10, 14) in passes
    # a pass after the first starts at its end nearer where the one before ended
    assert [(int(s.source[0]), int(s.source[-1])) for s in result.strokes][:2] == [(0, 32),
                                                                                   (14, 10)]
    single = [p for p in passes if p[0] == 1 and p[1] <= 25 <= p[2] and p[1] != 10]
    assert single and single[0][2] - single[0][1] == 1
    shared = np.zeros(33)
    for s in result.strokes:
        given = s.source >= 0                # not the points the planner inserted
        np.add.at(shared, s.source[given], s.target_area[given])
        assert np.all(s.target_area <= CAPACITY * (1 + 1e-9))
        assert MODEL.in_range(s.speed[1:]).all()
    np.testing.assert_allclose(shared, area, rtol=1e-12)   # the passes share each point's area


def test_extra_passes_can_be_forbidden_or_limited():
    area = np.full(33, 100e-6)
    area[7] = 300e-6
    with pytest.raises(CrackfillError, match=r"stroke 0 \(crack 4\) point 7: needs 300.0 mm\^2"
                       r".*allow_extra_passes = false"):
        plan([refined(line(), area, component=4)], MODEL, with_plan(allow_extra_passes=False))
    area[7] = 500e-6                         # 4 passes
    with pytest.raises(CrackfillError, match=r"point 7: .* 4 passes, more than \[plan\] "
                       "max_passes = 3"):
        plan([refined(line(), area, component=4)], MODEL, STATION)


def test_too_little_material_is_laid_at_the_fastest_speed_and_reported():
    area = np.full(33, 80e-6)
    area[20:] = 20e-6                        # 20 mm/s lays 46 mm^2
    # points 20-30 (point 20 half: its other side lays 50 mm^2 at 18.4 mm/s; the falling
    # flow at the end lays less than 46 mm^2 at 20 mm/s on points 31 and 32)
    with pytest.warns(PlanWarning, match=r"overfill: 11 need less material than one pass at "
                      r"the fastest calibrated speed \(20 mm/s\) lays and are laid at that "
                      r"speed; the most, at stroke 0 \(crack 0\) point 20, by 2[78].\d mm\^2, "
                      "1[34]\\d %"):
        result = plan([refined(line(), area)], MODEL, STATION)
    s = result.strokes[0]
    assert s.speed.max() == pytest.approx(0.020)
    given = s.source >= 0
    bead = dict(zip(s.source[given], s.bead_area[given]))
    assert all(bead[i] > 20e-6 * 2 for i in range(20, 29))
    np.testing.assert_allclose([bead[i] for i in range(19)], 80e-6, rtol=0.01)  # step at 19-20


def test_fixed_speed_is_kept_clipped_to_limits_and_warned_outside_the_range():
    stroke = refined(line(), 80e-6)
    result = plan([stroke], MODEL, STATION, speed=0.010)
    s = result.strokes[0]
    assert result.mode == "fixed" and result.fixed_speed == 0.010
    np.testing.assert_allclose(s.speed[1:], 0.010)
    np.testing.assert_allclose(s.bead_area, Q / 0.010)
    with pytest.warns(PlanWarning, match="fixed speed 25 mm/s is outside the calibrated range"):
        plan([stroke], MODEL, STATION, speed=0.025)
    with pytest.warns(PlanWarning):
        fast = plan([stroke], MODEL, STATION, speed=0.4)
    assert fast.strokes[0].speed.max() <= STATION.tcp_speed_max
    with pytest.raises(CrackfillError, match="fixed speed -1"):
        plan([stroke], MODEL, STATION, speed=-1)


def test_joint_speed_limits_slow_the_tool_and_are_reported():
    slow_robot = dataclasses.replace(STATION.robot, joint_speed_max=(0.004,) * 6)
    station = dataclasses.replace(STATION, robot=slow_robot)
    with pytest.warns(PlanWarning) as caught:
        result = plan([refined(line(), 80e-6)], MODEL, station)
    text = " ".join(str(w.message) for w in caught)
    assert "slowed by a robot limit" in text and "extrapolated" in text
    s = result.strokes[0]
    q = joints_along(s)
    dt = segment_lengths(s) / s.speed[1:]
    rates = np.abs(np.diff(q, axis=0)) / dt[:, None]
    assert rates.max() <= 0.004 * (1 + 1e-3)
    assert s.speed[1:].max() < MODEL.v_min


# ---- limits hold for any crack in reach ------------------------------------------------------

@st.composite
def crack_sets(draw):
    strokes = []
    for c in range(draw(st.integers(1, 3))):
        n = draw(st.integers(2, 40))
        spacing = draw(st.floats(0.002, 0.008))
        x0, y0 = draw(st.floats(-0.1, 0.1)), draw(st.floats(-0.05, 0.05))
        heading = draw(st.floats(-math.pi, math.pi))
        bend = draw(st.sampled_from([0.0, 0.0, 5.0, 20.0, -40.0]))       # 1/m
        kink = draw(st.integers(0, n))                                    # a sharp turn
        turn = draw(st.sampled_from([0.0, 0.9, -1.4]))
        angles = heading + bend * spacing * np.arange(n - 1) + turn * (np.arange(n - 1) >= kink)
        steps = spacing * np.column_stack([np.cos(angles), np.sin(angles), np.zeros(n - 1)])
        P = CENTRE + [x0, y0, 0.0] + np.vstack([[0.0, 0.0, 0.0], np.cumsum(steps, axis=0)])
        area = np.array(draw(st.lists(st.floats(10e-6, 400e-6), min_size=n, max_size=n)))
        strokes.append(refined(P, area, component=c))
    accel = draw(st.floats(0.005, 1.0))
    return strokes, accel


@pytest.mark.slow
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(crack_sets())
def test_no_planned_speed_breaks_a_limit(case):
    strokes, accel = case
    station = with_plan(process_accel=accel)
    result = quiet(strokes, MODEL, station)
    jmax = np.array(station.joint_speed_max)
    a = result.process_accel
    assert a == pytest.approx(accel)
    for s in result.strokes:
        v = s.speed[1:]
        ds = segment_lengths(s)
        assert np.all(v > 0) and v.max() <= min(MODEL.v_max, station.tcp_speed_max) * (1 + 1e-12)
        assert np.all(s.target_area <= CAPACITY * (1 + 1e-9))
        # acceleration: speeds change by at most 2 a (distance between segment middles);
        # next to a stop, from rest in half a segment
        stop = s.blend == 0
        near = stop[:-1] | stop[1:]
        assert np.all(v[near] ** 2 <= a * ds[near] * (1 + 1e-9))
        free = ~stop[1:-1]
        jump = np.abs(np.diff(v ** 2))
        assert np.all(jump[free] <= a * (ds[:-1] + ds[1:])[free] * (1 + 1e-9) + 1e-15)
        # blends
        assert s.blend[0] == 0 and s.blend[-1] == 0
        if len(ds) > 1:
            assert np.all(s.blend[1:-1] <= BLEND_FRACTION * np.minimum(ds[:-1], ds[1:]) + 1e-15)
            u = np.diff(s.points, axis=0) / ds[:, None]
            turn = np.arccos(np.clip(np.sum(u[:-1] * u[1:], axis=1), -1, 1))
            assert np.all(s.blend[1:-1][turn > BLEND_TURN_MAX] == 0)
            assert np.all(s.blend[1:-1] * np.tan(turn / 4) <= BLEND_DEVIATION_MAX + 1e-12)
        # every pose reachable, joints continuous and below their speed limits
        q = joints_along(s)
        for T, qi in zip(s.poses, q):
            np.testing.assert_allclose(kinematics.forward(qi) @ STATION.tool.T_flange_tcp, T,
                                       atol=1e-9)
        rates = np.abs(np.diff(q, axis=0)) * (v / ds)[:, None]
        assert np.all(rates <= jmax)
        np.testing.assert_allclose(kinematics.forward(s.q_approach) @ STATION.tool.T_flange_tcp,
                                   s.approach, atol=1e-9)
        np.testing.assert_allclose(s.poses[:, :3, 2], np.tile([0, 0, -1.0], (len(ds) + 1, 1)),
                                   atol=1e-12)
        assert STATION.safety.contains(s.points).all()


# ---- poses, blends, flow events ---------------------------------------------------------------

def test_poses_point_into_the_surface_without_spinning_about_the_nozzle():
    N = np.column_stack([np.linspace(-0.2, 0.2, 41), np.zeros(41), np.ones(41)])
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    result = plan([refined(arc(), 80e-6, normals=N)], MODEL, STATION)
    s = result.strokes[0]
    given = s.source >= 0
    np.testing.assert_allclose(s.poses[given, :3, 2], -N[s.source[given]], atol=1e-12)
    z = s.poses[:, :3, 2]                         # inserted points: between their neighbours
    for i in np.flatnonzero(~given):
        assert z[i] @ z[i - 1] >= z[i - 1] @ z[i + 1] - 1e-12
        assert z[i] @ z[i + 1] >= z[i - 1] @ z[i + 1] - 1e-12
    x = s.poses[:, :3, 0]
    turn = np.degrees(np.arccos(np.clip(np.sum(x[:-1] * x[1:], axis=1), -1, 1)))
    assert turn.max() < 1.0                       # the arc turns 2 rad; the tool does not
    np.testing.assert_allclose(s.approach[:3, 3], s.points[0] + 0.03 * N[0], atol=1e-12)
    np.testing.assert_allclose(s.retract[:3, 3], s.points[-1] + 0.03 * N[-1], atol=1e-12)


def test_sharp_corners_are_not_blended_and_gentle_ones_are():
    # a 90 deg corner is blended within BLEND_DEVIATION_MAX of it; one turning 120 deg
    # (over BLEND_TURN_MAX) is a stop
    right = np.vstack([line(11, 0.05), line(11, 0.05, start=(-0.03, 0.0), angle=math.pi / 2)[1:]])
    s = plan([refined(right, 80e-6)], MODEL, STATION).strokes[0]
    corner = int(np.flatnonzero(s.source == 10)[0])
    ds = segment_lengths(s)
    assert s.blend[corner] == pytest.approx(min(BLEND_FRACTION * min(ds[corner - 1], ds[corner]),
                                                BLEND_DEVIATION_MAX / math.tan(math.pi / 8)))
    assert s.blend[corner] > 0
    for i in range(1, len(s.poses) - 1):         # elsewhere 40 % of the shorter neighbour
        if i not in (corner, s.flow_off):        # (the off event's point: up to that)
            assert s.blend[i] == pytest.approx(BLEND_FRACTION * min(ds[i - 1], ds[i]))
    assert 0 < s.blend[s.flow_off] <= BLEND_FRACTION * min(ds[s.flow_off - 1: s.flow_off + 1])
    assert BLEND_TURN_MAX < math.radians(120)
    hairpin = np.vstack([line(11, 0.05), line(11, 0.05, start=(-0.03, 0.0),
                                               angle=math.radians(120))[1:]])
    sharp = plan([refined(hairpin, 80e-6)], MODEL, STATION).strokes[0]
    assert sharp.blend[int(np.flatnonzero(sharp.source == 10)[0])] == 0
    curve = plan([refined(arc(), 80e-6)], MODEL, STATION).strokes[0]
    assert np.all(curve.blend[1:-1] > 0)


def test_a_waypoint_crowding_a_sharp_corner_is_dropped_so_the_corner_can_be_blended():
    # legs of 5 mm waypoints meeting at 90 deg, and one more waypoint 1.5 mm before the apex
    # (where the laser walked into the corner): kept, it would cut the blend to 0.6 mm
    first = line(11, 0.05)
    apex = first[-1]
    crowd = apex - [0.0015, 0.0, 0.0]
    P = np.vstack([first[:-1], crowd, apex,
                   line(11, 0.05, start=(-0.03, 0.0), angle=math.pi / 2)[1:]])
    s = plan([refined(P, 80e-6)], MODEL, STATION).strokes[0]
    assert 10 not in s.source.tolist()                  # the crowding point
    assert {9, 11, 12}.issubset(s.source.tolist())
    corner = int(np.flatnonzero(s.source == 11)[0])
    assert s.blend[corner] == pytest.approx(BLEND_DEVIATION_MAX / math.tan(math.pi / 8))


def test_fixed_speed_plans_go_off_early_so_the_after_run_fills_the_end():
    result = plan([refined(line(), 80e-6), refined(line(start=(-0.08, 0.03)), 60e-6, 1)],
                  MODEL, STATION, speed=0.012)
    ex = STATION.extruder
    for k, s in enumerate(result.strokes):
        ds = segment_lengths(s)
        seg_bead = Q / s.speed[1:]
        f = s.flow_off
        remaining = (seg_bead[f:] * ds[f:]).sum() + s.blend[f] * seg_bead[f - 1]
        after = Q * (ex.dead_time + ex.lag)
        assert abs(remaining - after) <= 0.5 * (seg_bead * ds).max() + 1e-15
        assert 1 <= f < len(s.poses) - 1
        extra = STATION.plan.first_dwell_extra if k == 0 else 0.0
        assert s.dwell == pytest.approx(ex.dead_time + ex.lag + extra)
        assert np.all(s.source >= 0)             # a fixed-speed plan inserts no points


def test_the_dwell_can_be_set_and_the_first_stroke_primes_longer():
    strokes = [refined(line(), 80e-6), refined(line(start=(-0.08, 0.03)), 80e-6, 1)]
    plain = plan(strokes, MODEL, with_plan(first_dwell_extra=0.0))
    extra = plan(strokes, MODEL, with_plan(first_dwell_extra=0.3))
    assert plain.strokes[0].dwell == plain.strokes[1].dwell < 1.0
    assert extra.strokes[0].dwell == pytest.approx(plain.strokes[0].dwell + 0.3)
    assert extra.strokes[1].dwell == plain.strokes[1].dwell
    # the longer wait raises the flow the first moves start with, and their speeds with it
    assert extra.strokes[0].speed[1] > plain.strokes[0].speed[1]
    fixed = plan(strokes[:1], MODEL, with_plan(dwell=1.25, first_dwell_extra=0.0))
    assert fixed.strokes[0].dwell == 1.25
    # a dwell shorter than the dead time: the start waits for the flow at v_min, never slower,
    # and is predicted to lack material
    short = quiet(strokes[:1], MODEL, with_plan(dwell=0.05, first_dwell_extra=0.0)).strokes[0]
    assert short.speed[1] == pytest.approx(MODEL.v_min)
    assert np.all(short.speed[1:] >= MODEL.v_min * (1 - 1e-9))
    assert short.bead_area[0] < 0.9 * short.target_area[0]


def test_plan_items_follow_the_program_semantics_and_give_the_cycle_time():
    result = plan([refined(line(), 80e-6), refined(arc(), 70e-6, 1)], MODEL, STATION)
    items = plan_items(result)
    off, on = Event(EXTRUDER_EVENT, (0, False)), Event(EXTRUDER_EVENT, (0, True))
    assert items[0] == off and items[1].kind == "movej"
    np.testing.assert_allclose(items[1].target, result.q_home)
    i, leads = 2, []
    for s in result.strokes:
        approach, via, flow_on, down, dwell = items[i:i + 5]
        assert approach.kind == "movej" and np.array_equal(approach.target, s.q_approach)
        assert approach.v == result.joint_speed and approach.a == result.joint_accel
        # the flow goes on during the descent, the extruder's dead time before point 0
        assert s.lead == STATION.extruder.dead_time and s.lead <= s.dwell
        assert via.kind == "movel" and via.r > 0 and np.array_equal(via.target[:3, :3],
                                                                    s.poses[0][:3, :3])
        np.testing.assert_allclose(np.cross(via.target[:3, 3] - s.poses[0][:3, 3],
                                            s.approach[:3, 3] - s.poses[0][:3, 3]), 0,
                                   atol=1e-12)                    # on the line down
        assert down.kind == "movel" and np.array_equal(down.target, s.poses[0]) and down.r == 0
        assert down.v == via.v == result.travel_speed and down.a == result.travel_accel
        assert flow_on == on and dwell == Wait(s.dwell - s.lead)
        leads.append((i + 2, i + 3))
        i += 5
        for j in range(1, len(s.poses)):
            m = items[i]
            assert m.kind == "movep" and np.array_equal(m.target, s.poses[j])
            assert (m.v, m.r, m.a) == (s.speed[j], s.blend[j], result.process_accel)
            i += 1
            if j == s.flow_off:
                assert items[i] == off
                i += 1
        assert items[i].kind == "movel" and np.array_equal(items[i].target, s.retract)
        i += 1
    assert items[i] == off and items[i + 1].kind == "movej" and len(items) == i + 2
    motion = run_motion(items, q_start=result.q_home, dh=STATION.robot.dh,
                        T_flange_tcp=result.T_flange_tcp)
    assert motion.duration == result.cycle_time
    switches = [(t, e.value[1]) for t, e in motion.events if e.name == EXTRUDER_EVENT]
    on_time = sum(t1 - t0 for (t0, a), (t1, b) in zip(switches[1::2], switches[2::2]))
    assert result.volume == pytest.approx(Q * on_time, rel=1e-9)
    # each on event fires lead s before the TCP reaches point 0, and the process moves start
    # dwell s after it (to the interpreter's 2 ms ticks: one, and one more for the wait)
    moves = [j for j, item in enumerate(items) if isinstance(item, Move)]
    arrive = dict(zip(moves, motion.arrive))
    for s, (t_on, _), (on_item, down) in zip(result.strokes, switches[1::2], leads):
        assert arrive[down] - t_on == pytest.approx(s.lead, abs=0.0021)
        assert motion.spans[down + 2][0] - t_on == pytest.approx(s.dwell, abs=0.0041)
    assert all(isinstance(item, (Move, Wait, Event)) for item in items)


def test_the_compiled_program_runs_as_long_as_the_plan_says():
    from crackfill.urscript.compiler import compile_plan
    from crackfill.urscript.interpret import interpret

    area = 70e-6 + 50e-6 * np.sin(np.linspace(0, 6, 41))
    result = quiet([refined(arc(), area), refined(line(start=(-0.08, 0.04)), 220e-6, 1)],
                   MODEL, STATION)
    trajectory, motion = interpret(compile_plan(result), station=STATION)
    assert motion.duration == pytest.approx(result.cycle_time, rel=0.02)
    on = trajectory.extruder_t[trajectory.extruder_on]
    assert len(on) == len(result.strokes)


def _deposit_plan(result, station, specimen):
    """Run a plan's program and lay its paste on the specimen (no run-to-run flow scatter)."""
    from crackfill.sim.deposition import deposit
    from crackfill.trajectory import Trajectory

    motion = run_motion(plan_items(result), q_start=result.q_home, dh=station.robot.dh,
                        T_flange_tcp=result.T_flange_tcp)
    sw = [(t, e.value[1]) for t, e in motion.events if e.name == EXTRUDER_EVENT]
    traj = Trajectory(motion.t, motion.P_base_tcp, np.array([t for t, _ in sw]),
                      np.array([b for _, b in sw]))
    extruder = dataclasses.replace(station.extruder, flow_cv=0.0)
    return deposit(specimen, specimen.heightfield(), traj,
                   T_base_specimen=station.specimen.T_base_specimen, extruder=extruder,
                   nozzle_diameter=station.tool.nozzle_diameter, rng=np.random.default_rng(0))


def test_the_planned_program_fills_the_simulated_groove():
    from crackfill.sim.station import station_specimen

    specimen = station_specimen(STATION)
    P = CENTRE + specimen.centerline(0, 0.005) * [1, 1, 0]
    area = np.array([float(specimen.area(0, s)) for s in np.linspace(0, specimen.length(0),
                                                                       len(P))])
    result = plan([refined(P, area)], MODEL, STATION)
    dep = _deposit_plan(result, STATION, specimen)
    hf = dep.heightfield
    assert dep.deposited_volume == pytest.approx(result.volume, rel=1e-6)
    cells = hf.crack == 0
    s, fill = hf.s[cells], hf.fill[cells]
    edges = np.arange(0.0, specimen.length(0) + 1e-9, 0.01)
    held = np.bincount(np.digitize(s, edges) - 1, fill * hf.cell ** 2)[:len(edges) - 1]
    ratio = held / (float(specimen.area(0, 0.08)) * 0.01)
    np.testing.assert_allclose(ratio[1:-1], 1.0, atol=0.06)   # past the start and end


def test_the_ends_of_a_stroke_fill_the_simulated_groove_flush():
    from crackfill.sim.station import station_specimen

    station = with_plan(first_dwell_extra=0.0)
    specimen = station_specimen(station)
    along = np.arange(0.010, 0.150 + 1e-9, 0.005)        # inside the groove (160 mm, along x)
    P = CENTRE + np.column_stack([specimen.centerline(0, 0.005)[0, 0] + along,
                                  np.zeros_like(along), np.zeros_like(along)])
    area = np.array([float(specimen.area(0, x)) for x in along])
    result = plan([refined(P, area)], MODEL, station)
    dep = _deposit_plan(result, station, specimen)
    hf = dep.heightfield
    held = [hf.fill[(hf.crack == 0) & (np.abs(hf.s - x) < 0.25e-3)].sum() * hf.cell ** 2 / 0.5e-3
            for x in along]
    # the first and the last points too: the dwell and the ooze make up the nozzle's half disc
    np.testing.assert_allclose(held / area, 1.0, atol=0.05)


def test_the_last_stroke_holds_so_its_after_run_lands_in_the_groove_not_along_the_way_home():
    """The paste still coming after the last retract falls along the move home, beside the
    crack (the simulator's volume balance counts it on the block's face or off it): the
    last stroke holds at its end until at most [plan] air_ooze of the plan's volume is to
    come after the retract; strokes before it do not hold (the arm reaches the next start
    in about a second)."""
    from crackfill.sim.station import station_specimen

    specimen = station_specimen(STATION)
    along = np.arange(0.010, 0.150 + 1e-9, 0.005)
    x0 = specimen.centerline(0, 0.005)[0, 0]
    P = CENTRE + np.column_stack([x0 + along, np.zeros_like(along), np.zeros_like(along)])
    area = np.array([float(specimen.area(0, x)) for x in along])
    halves = [refined(P[:14], area[:14]), refined(P[15:], area[15:])]
    spill, after = {}, {}
    held = 0.002
    for air in (held, 1.0):
        station = with_plan(air_ooze=air)
        result = plan(halves, MODEL, station)
        assert result.strokes[0].hold == 0.0
        dep = _deposit_plan(result, station, specimen)
        spill[air] = dep.volume_on_surface + dep.volume_off_specimen
        motion = run_motion(plan_items(result), q_start=result.q_home, dh=STATION.robot.dh,
                            T_flange_tcp=result.T_flange_tcp)
        last_retract = [span for span, item in zip(motion.spans, plan_items(result))
                        if isinstance(item, Move) and item.kind == "movel"][-1]
        late = dep.t >= last_retract[1]
        after[air] = float(np.sum(dep.q[late]) * (dep.t[1] - dep.t[0])) / result.volume
        if air == 1.0:
            assert result.strokes[-1].hold == 0.0
        else:
            assert result.strokes[-1].hold > 0.0
    assert after[held] <= held * 1.03 < after[1.0] / 2, after
    assert spill[held] < spill[1.0] - 0.5 * (after[1.0] - after[held]) * result.volume, spill
    # the stroke chosen last left out (one point): the one before it is last, and holds
    with pytest.warns(PlanWarning, match="stroke 2 left out"):
        result = plan(halves + [refined(P[-1:], area[-1:])], MODEL, with_plan(air_ooze=held))
    assert len(result.strokes) == 2 and result.strokes[0].hold == 0 < result.strokes[1].hold



@pytest.mark.parametrize("most", [2e-9, 300e-9, 500e-9])   # m^3: the last in the dead time
def test_the_hold_is_the_shortest_that_leaves_at_most_the_budget_to_come(most):
    # 919 mm^3/s, off 0.05 s before the end, the dead time 0.2 s, the lag 0.5 s: 460 mm^3
    # come after the dead time, 550 after the retract's end
    ex = STATION.extruder
    t_end, t_off, t_retract = 7.95, 7.9, 0.05
    hold = after_run_hold(MODEL, ex, 0.01, t_end, t_off, t_retract, most)
    later = t_end + t_retract + hold
    assert after_run(MODEL, ex, 0.01, later, t_off) <= most * (1 + 1e-9)
    assert after_run(MODEL, ex, 0.01, later - 0.0015, t_off) > most        # 1 ms rounding
    # a retract that ends late enough already: no hold
    assert after_run_hold(MODEL, ex, 0.01, later, t_off, t_retract, most) == 0.0



def test_a_zero_area_asks_an_infinite_speed_and_no_warning():
    """A point with nothing left to lay (its share of a node laid by another stroke)."""
    power = ExtrusionModel("power", {"c": 9.6e-7, "p": 1.0}, {"c": 0.0, "p": 0.0}, 0.006, 0.045)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for model in (MODEL, power):
            speeds = model.speed(np.array([0.0, 32e-6]))
            assert np.isinf(speeds[0]) and speeds[1] == pytest.approx(0.03, rel=0.05)


# ---- files and bad input ----------------------------------------------------------------

def test_plan_json_round_trips():
    result = plan([refined(line(), np.linspace(60e-6, 250e-6, 33))], MODEL,
                  with_plan(air_ooze=0.001))
    again = FillPlan.from_dict(json.loads(result.to_json()))
    assert again.to_json() == result.to_json()
    for a, b in zip(again.strokes, result.strokes):
        np.testing.assert_array_equal(a.poses, b.poses)
        np.testing.assert_array_equal(a.source, b.source)
        assert a.hold == b.hold
    assert result.strokes[-1].hold > 0          # the last stroke holds ([plan] air_ooze)
    assert again.cycle_time == result.cycle_time > 0 and again.volume == result.volume > 0
    assert ExtrusionModel.from_dict(again.model).params["Q"] == pytest.approx(Q)


def test_a_waypoint_out_of_reach_or_of_the_workspace_names_the_stroke_and_point():
    P = line(8, 0.035)
    far = P.copy()
    far[5:] = [0.85, -1.15, 0.04]             # inside the safety box, 1.43 m from the shoulder
    far[6:] += [[0.0, -0.005 * i, 0.0] for i in range(1, 3)]
    # the stroke out of reach is named and left out; the other is planned
    with pytest.warns(PlanWarning, match=r"stroke 1 \(crack 3\) point 5 .*out of reach.*; "
                      r"stroke 1 \(crack 3\) is left out and the others are planned"):
        result = plan([refined(line(), 80e-6), refined(far, 80e-6, component=3)], MODEL,
                      STATION)
    assert [s.component for s in result.strokes] == [0]
    with pytest.raises(CrackfillError, match=r"stroke 0 \(crack 3\) point 5 .*out of reach"):
        plan([refined(far, 80e-6, component=3)], MODEL, STATION)
    low = P.copy()
    low[4, 2] = -0.05
    with pytest.raises(CrackfillError, match=r"stroke 0 \(crack 0\) point 4 at .* outside the "
                       "safety workspace"):
        plan([refined(low, 80e-6)], MODEL, STATION)


def test_a_model_of_another_station_or_in_other_units_is_refused():
    litres = ExtrusionModel("flow", {"Q": Q * 1e3}, {"Q": 0.0}, 0.006, 0.020, source="m.json")
    with pytest.raises(CrackfillError, match="m.json: it lays 9.19e\\+05 mm\\^3/s .* another "
                       "extruder or is in other units"):
        plan([refined(line(), 80e-6)], litres, STATION)
    metres = ExtrusionModel("flow", {"Q": Q}, {"Q": 0.0}, 6.0, 20.0, source="mm.json")
    with pytest.raises(CrackfillError, match="mm.json: calibrated from 6000 mm/s"):
        plan([refined(line(), 80e-6)], metres, STATION)


def test_bad_selections_and_inputs_are_refused_with_what_to_do():
    strokes = [refined(line(), 80e-6, component=1), refined(arc(), 80e-6, component=3)]
    with pytest.raises(CrackfillError, match="crack id 2 not in the waypoints; available: 1, 3"):
        plan(strokes, MODEL, STATION, cracks=[2])
    only = plan(strokes, MODEL, STATION, cracks=[3])
    assert [s.component for s in only.strokes] == [3]
    with pytest.raises(CrackfillError, match="no strokes"):
        plan([], MODEL, STATION)
    bad = refined(line(), 80e-6)
    bad.area[3] = np.nan
    with pytest.raises(CrackfillError, match=r"stroke 0 \(crack 0\) point 3: the area is not"):
        plan([bad], MODEL, STATION)
    with pytest.raises(CrackfillError, match="overfill 0"):
        plan(strokes, MODEL, STATION, overfill=0)
    doubled = refined(np.repeat(line(9, 0.04), 2, axis=0), 80e-6)
    s = plan([doubled], MODEL, STATION).strokes[0]
    np.testing.assert_array_equal(s.source[s.source >= 0], np.arange(0, 18, 2))  # dropped
    with pytest.warns(PlanWarning, match="stroke 1 left out"):
        plan([strokes[0], refined(line(1), 80e-6)], MODEL, STATION)


# ---- the command ------------------------------------------------------------------------

def test_crackfill_plan_writes_the_plan_and_prints_a_summary(tmp_path, capsys):
    waypoints = tmp_path / "waypoints.json"
    save_waypoints(waypoints, [refined(line(), np.linspace(60e-6, 200e-6, 33), component=1)],
                   station=STATION.name)
    MODEL.save(tmp_path / "model.json")
    out = tmp_path / "plan.json"
    assert main(["plan", str(waypoints), "--model", str(tmp_path / "model.json"),
                 "-o", str(out)]) == 0
    text = capsys.readouterr().out
    loaded = FillPlan.load(out)
    assert len(loaded.strokes) == 2 and loaded.strokes[1].pass_index == 1
    assert "strokes   2 (1 extra pass), " in text and "cycle" in text and "wrote" in text
    assert f"{loaded.cycle_time:.1f} s" in text
    assert main(["plan", str(waypoints), "--model", str(tmp_path / "model.json"), "--speed",
                 "10", "-o", str(tmp_path / "p10.json")]) == 0
    np.testing.assert_allclose(FillPlan.load(tmp_path / "p10.json").strokes[0].speed[1:], 0.01)
    assert main(["plan", str(waypoints), "--model", str(tmp_path / "model.json"), "--cracks",
                 "1,3", "-o", str(tmp_path / "x.json")]) == 1
    assert "crack id 3 not in the waypoints; available: 1" in capsys.readouterr().err
    other = tmp_path / "other.json"
    save_waypoints(other, [refined(line(), 80e-6)], station="elsewhere")
    assert main(["plan", str(other), "--model", str(tmp_path / "model.json"), "--station",
                 "ur10e_bench", "-o", str(tmp_path / "y.json")]) == 1
    err = capsys.readouterr().err
    assert "measured on station 'elsewhere', not 'ur10e_bench'" in err
    assert not (tmp_path / "x.json").exists() and not (tmp_path / "y.json").exists()


def test_a_hairline_is_reported_and_left_out_unless_the_station_fills_it():
    # a 0.6 x 1.5 mm V (0.45 mm^2) beside a 10 mm wide crack; the nozzle's bore is 4 mm
    wide = refined(line(start=(-0.08, -0.02)), 54e-6, component=0)
    hair = refined(line(start=(-0.08, 0.03)), 0.45e-6, component=1)
    hair.width[:] = 0.6e-3
    with pytest.warns(PlanWarning, match=r"stroke 1 \(crack 1\) is a hairline: 160 mm long, "
                      r"0.6 mm wide, 0.45 mm\^2 open.*left out"):
        skipped = plan([wide, hair], MODEL, STATION)
    assert [s.component for s in skipped.strokes] == [0]
    with pytest.warns(PlanWarning, match="laid anyway"):
        filled = plan([wide, hair], MODEL, with_plan(hairline="fill"))
    assert sorted(s.component for s in filled.strokes) == [0, 1]
    # nothing left to fill, by the setting: its own error type (the bench skips, not fails)
    with pytest.warns(PlanWarning), pytest.raises(NothingToFill, match="every chosen crack is "
                                                                       "a hairline"):
        plan([hair], MODEL, STATION)
    # a fixed speed is what the user asked for: no hairline rule
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PlanWarning)
        assert len(plan([hair], MODEL, STATION, speed=0.01).strokes) == 1


def wide_model():
    """MODEL with bead widths measured at its calibration speeds (40, 28, 17 mm)."""
    rows = tuple(CalibrationRow(v, Q / v, 0.0, 10, w)
                 for v, w in ((0.006, 0.040), (0.010, 0.028), (0.020, 0.017)))
    return dataclasses.replace(MODEL, rows=rows)


def wide(P, area, width, component=0):
    r = refined(P, area, component)
    return dataclasses.replace(r, width=np.full(len(P), width))


def test_a_crack_wider_than_its_bead_is_laid_by_passes_side_by_side():
    model = wide_model()
    # 100 mm^2 in one pass: 9.2 mm/s, a bead 30 mm wide: not enough for 32 mm
    result = quiet([wide(line(), 100e-6, 0.032)], model, STATION)
    assert len(result.strokes) == 2
    shared = np.zeros(33)
    for s in result.strokes:
        given = s.source >= 0
        np.add.at(shared, s.source[given], s.target_area[given])
        assert MODEL.in_range(s.speed[1:]).all()
    np.testing.assert_allclose(shared, 100e-6, rtol=1e-12)    # each lays half the section
    offsets = sorted(float(np.median(s.points[:, 1] - CENTRE[1])) for s in result.strokes)
    np.testing.assert_allclose(offsets, [-0.008, 0.008], atol=1e-9)     # W / 4 to each side
    # the second pass comes back from where the first ended, 16 mm across, not 160 along
    first, second = result.strokes
    assert np.linalg.norm(second.points[0] - first.points[-1]) < 0.017
    # 50 mm^2 each at 18.4 mm/s: two 18 mm beads cover it; a 10 mm crack is one pass
    assert len(quiet([wide(line(), 100e-6, 0.010)], model, STATION).strokes) == 1
    # a section that two passes would overfill (each under the 46 mm^2 of v_max) is one
    # pass, with a warning that says why
    with pytest.warns(PlanWarning, match=r"32.0 mm wide and 2 beads .* calibrate faster"):
        result = plan([wide(line(), 80e-6, 0.032)], model, STATION)
    assert len(result.strokes) == 1


def test_a_model_without_bead_widths_lays_one_pass_and_a_crack_no_passes_cover_is_named():
    assert len(quiet([wide(line(), 90e-6, 0.030)], MODEL, STATION).strokes) == 1
    with pytest.raises(CrackfillError, match=r"stroke 0 \(crack 2\) point 0: the crack is "
                       r"200.0 mm wide; 3 beads .* raise \[plan\] max_passes"):
        quiet([wide(line(), 90e-6, 0.200, component=2)], wide_model(), STATION)
    # beside a crack it can fill, it is left out with a warning and the other is planned
    with pytest.warns(PlanWarning, match=r"200.0 mm wide.*stroke 1 \(crack 2\) is left out"):
        result = plan([wide(line(), 90e-6, 0.010),
                       wide(line(start=(-0.08, 0.03)), 90e-6, 0.200, component=2)],
                      wide_model(), STATION)
    assert {s.component for s in result.strokes} == {0}


def test_bead_widths_round_trip_through_the_model_file_and_are_checked():
    model = wide_model()
    again = ExtrusionModel.from_dict(model.to_dict())
    assert [r.width for r in again.rows] == pytest.approx([0.040, 0.028, 0.017])
    assert float(again.bead_width(0.010)) == pytest.approx(0.028)
    assert float(again.bead_width(0.050)) == pytest.approx(0.017)      # the nearest row's
    assert math.isnan(float(MODEL.bead_width(0.010)))
    data = model.to_dict()
    data["rows"][1]["width_mm"] = -3
    with pytest.raises(CrackfillError, match=r"rows\[1\]: width_mm = -3"):
        ExtrusionModel.from_dict(data, source="m.json")
