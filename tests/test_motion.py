"""crackfill.motion: the time law of UR moves (stops, speeds, blends, accelerations, events)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from crackfill import kinematics
from crackfill.errors import CrackfillError
from crackfill.kinematics import forward_many, jacobian_many
from crackfill.motion import run_motion
from crackfill.motion_items import Event, Move, Wait
from crackfill.station import load_station

STATION = load_station()
DH = STATION.robot.dh
T_FLANGE_TCP = STATION.tool.T_flange_tcp
Q_HOME = np.array(STATION.robot.home)
T_HOME = kinematics.forward(Q_HOME, dh=DH) @ T_FLANGE_TCP
DT = 0.002


def pose(P, R=None):
    T = T_HOME.copy()
    T[:3, 3] = P
    if R is not None:
        T[:3, :3] = R
    return T


def run(items, **kw):
    return run_motion(items, q_start=Q_HOME, dh=DH, T_flange_tcp=T_FLANGE_TCP, **kw)


def fd_speed(m):
    return np.linalg.norm(np.diff(m.P_base_tcp, axis=0), axis=1) / DT


def fd_accel(m):
    return np.linalg.norm(np.diff(m.P_base_tcp, 2, axis=0), axis=1) / DT ** 2


def distance_to_polyline(P, corners):
    """Distance (K,) of each point to the polyline through ``corners``."""
    best = np.full(len(P), np.inf)
    for a, b in zip(corners[:-1], corners[1:]):
        d = b - a
        t = np.clip((P - a) @ d / (d @ d), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(P - (a + t[:, None] * d), axis=1))
    return best


P0 = T_HOME[:3, 3]
ZIGZAG = [P0 + [0.03 * i, 0.015 * (i % 2), 0.0] for i in range(1, 7)]


def test_samples_every_2_ms_and_stop_points_are_exact():
    targets = [P0 + [0.05, 0, 0], P0 + [0.05, 0.033, 0], P0 + [0.011, 0.02, -0.01]]
    m = run([Move("movel", pose(P), v=0.05, a=0.7) for P in targets])
    np.testing.assert_allclose(np.diff(m.t), DT)
    assert m.t[0] == 0.0 and m.duration == pytest.approx(m.t[-1])
    for P, t_arrive in zip(targets, m.arrive):
        k = int(math.ceil(t_arrive / DT - 1e-9))          # the first tick at rest
        assert np.linalg.norm(m.P_base_tcp[k] - P) < 1e-5
        assert m.speed[k] == 0.0
    np.testing.assert_allclose(m.P_base_tcp[-1], targets[-1], atol=1e-12)


def test_a_trapezoid_has_the_textbook_duration_and_cruises_at_v():
    v, a, L = 0.08, 0.5, 0.12
    m = run([Move("movel", pose(P0 + [L, 0, 0]), v=v, a=a)])
    assert m.arrive[0] == pytest.approx(L / v + v / a, abs=1e-12)
    speed = fd_speed(m)
    t_mid = m.t[:-1] + DT / 2
    cruise = (t_mid > v / a + DT) & (t_mid < L / v - DT)
    assert cruise.sum() > 500
    np.testing.assert_allclose(speed[cruise], v, rtol=1e-9)
    np.testing.assert_allclose(m.speed[1:-1][cruise[1:]], v, rtol=1e-9)


def test_movep_keeps_its_speed_through_blends_within_one_percent():
    v = 0.012
    m = run([Move("movep", pose(P), v=v, a=0.5, r=0.004 if i < len(ZIGZAG) - 1 else 0.0)
             for i, P in enumerate(ZIGZAG)])
    speed = fd_speed(m)
    t_mid = m.t[:-1] + DT / 2
    inside = (t_mid > v / 0.5 + 0.01) & (t_mid < m.arrive[-1] - v / 0.5 - 0.01)
    assert np.all(np.abs(speed[inside] / v - 1) < 0.01)


def test_blended_corners_stay_within_their_radius_and_do_cut_the_corner():
    r = 0.005
    m = run([Move("movel", pose(P), v=0.05, a=1.0, r=r if i < len(ZIGZAG) - 1 else 0.0)
             for i, P in enumerate(ZIGZAG)])
    corners = ZIGZAG[:-1]
    off = distance_to_polyline(m.P_base_tcp, np.array([P0] + ZIGZAG)) > 1e-9
    near = np.min([np.linalg.norm(m.P_base_tcp - c, axis=1) for c in corners], axis=0)
    assert off.any()
    assert np.all(near[off] <= r + 1e-9)              # off the polyline only inside a blend
    assert near.min() > 1e-4                          # no corner is visited
    assert len(m.arrive) == len(ZIGZAG)


def test_speed_changes_in_a_blend_and_cruises_at_each_move_speed():
    P = [P0 + [0.04, 0, 0], P0 + [0.08, 0.01, 0], P0 + [0.12, 0.0, 0]]
    speeds = [0.02, 0.008, 0.016]
    m = run([Move("movep", pose(p), v=v, a=0.3, r=0.004 if i < 2 else 0.0)
             for i, (p, v) in enumerate(zip(P, speeds))])
    speed = fd_speed(m)
    x = m.P_base_tcp[:-1, 0] - P0[0]
    for lo, hi, v in ((0.005, 0.03, speeds[0]), (0.05, 0.07, speeds[1]), (0.09, 0.11, speeds[2])):
        seg = (x > lo) & (x < hi)
        np.testing.assert_allclose(speed[seg], v, rtol=0.01)


@pytest.mark.parametrize("kind", ["movel", "movep"])
def test_acceleration_never_exceeds_a(kind):
    a = 0.25
    items = []
    for i, P in enumerate(ZIGZAG):
        items.append(Move(kind, pose(P), v=0.01 + 0.01 * (i % 3), a=a,
                          r=0.006 if i not in (2, len(ZIGZAG) - 1) else 0.0))
    items.insert(4, Wait(0.3))
    m = run(items)
    assert fd_accel(m).max() <= a * (1 + 1e-6)
    assert np.abs(np.diff(m.speed)).max() / DT <= a * (1 + 1e-6)


def test_movej_moves_the_leading_axis_on_a_trapezoid_and_ends_at_the_target():
    q1 = Q_HOME + [0.4, -0.2, 0.3, 0.1, -0.5, 0.7]
    v, a = 0.8, 1.2
    m = run([Move("movej", q1, v=v, a=a)])
    D = 0.7
    assert m.arrive[0] == pytest.approx(D / v + v / a, abs=1e-12)
    np.testing.assert_allclose(m.P_base_tcp[-1],
                               (kinematics.forward(q1, dh=DH) @ T_FLANGE_TCP)[:3, 3], atol=1e-12)
    np.testing.assert_allclose(m.q_end, q1)
    # halfway in time, every joint is halfway (synchronised)
    k = int(round(m.arrive[0] / 2 / DT))
    T_half = kinematics.forward(Q_HOME + 0.5 * (q1 - Q_HOME), dh=DH) @ T_FLANGE_TCP
    assert np.linalg.norm(m.P_base_tcp[k] - T_half[:3, 3]) < 1e-3


def test_movej_to_a_pose_solves_ik_and_linear_moves_track_the_joints():
    T = pose(P0 + [0.1, -0.2, -0.1])
    m = run([Move("movel", pose(P0 + [0.02, 0, 0]), v=0.1, a=1.0), Move("movej", T, v=1.0, a=1.4),
             Move("movej", Q_HOME, v=1.0, a=1.4)])
    np.testing.assert_allclose(m.P_base_tcp[-1], P0, atol=1e-12)
    k = int(math.ceil(m.arrive[1] / DT - 1e-9))
    np.testing.assert_allclose(m.P_base_tcp[k], T[:3, 3], atol=1e-9)


def test_events_fire_at_blend_entry_after_a_blended_move_else_at_its_end():
    r = 0.004
    items = [Move("movep", pose(ZIGZAG[0]), v=0.02, a=0.5, r=r), Event("a"),
             Move("movep", pose(ZIGZAG[1]), v=0.02, a=0.5, r=0.0), Event("b"),
             Wait(0.25), Event("c"), Move("movel", pose(ZIGZAG[2]), v=0.02, a=0.5), Event("d")]
    m = run(items)
    (t_a,), (t_b,), (t_c,), (t_d,) = (m.event_times(n) for n in "abcd")
    # a: the TCP is r before the first corner, on the incoming segment
    P_a = np.array([np.interp(t_a, m.t, m.P_base_tcp[:, j]) for j in range(3)])
    u = (ZIGZAG[0] - P0) / np.linalg.norm(ZIGZAG[0] - P0)
    np.testing.assert_allclose(P_a, ZIGZAG[0] - r * u, atol=2e-5)
    assert t_a < m.arrive[0]
    assert t_b == pytest.approx(m.arrive[1])
    assert t_c == pytest.approx(math.ceil(t_b / DT - 1e-9) * DT + 0.25)
    assert t_d == pytest.approx(m.arrive[2]) and t_d == pytest.approx(m.duration, abs=DT)
    assert [e.name for _, e in m.events] == ["a", "b", "c", "d"]


def test_wait_holds_the_position():
    T = pose(P0 + [0.03, 0, 0])
    m = run([Move("movel", T, v=0.05, a=1.0), Wait(0.5), Move("movel", T_HOME, v=0.05, a=1.0)])
    start = int(math.ceil(m.arrive[0] / DT - 1e-9))
    held = m.P_base_tcp[start:start + 250]
    np.testing.assert_allclose(held, np.tile(T[:3, 3], (250, 1)), atol=1e-12)
    assert m.spans[1, 1] - m.spans[1, 0] == pytest.approx(0.5)
    assert m.duration == pytest.approx(2 * m.arrive[0] + 0.5, abs=2 * DT)


def test_orientation_is_slerped_along_a_move():
    R1 = Rotation.from_rotvec([0, 0, 0.6]).as_matrix() @ T_HOME[:3, :3]
    T1 = pose(P0 + [0.05, 0, 0], R1)
    m = run([Move("movel", T1, v=0.05, a=1.0)], orientation=True)
    np.testing.assert_allclose(m.R_base_tcp[-1], R1, atol=1e-12)
    k = int(np.argmin(np.abs(m.P_base_tcp[:, 0] - (P0[0] + 0.025))))
    frac = (m.P_base_tcp[k, 0] - P0[0]) / 0.05
    expected = Rotation.from_rotvec([0, 0, 0.6 * frac]).as_matrix() @ T_HOME[:3, :3]
    np.testing.assert_allclose(m.R_base_tcp[k], expected, atol=1e-9)


def test_a_reversal_is_not_blended_and_zero_moves_take_no_time():
    A, B = P0 + [0.04, 0, 0], P0 + [0.0, 0, 0]
    m = run([Move("movel", pose(A), v=0.05, a=1.0, r=0.01), Move("movel", pose(B), v=0.05, a=1.0)])
    k = int(math.ceil(m.arrive[0] / DT - 1e-9))
    assert np.linalg.norm(m.P_base_tcp[k] - A) < 1e-5      # it stops at the reversal
    still = run([Move("movel", T_HOME, v=0.05, a=1.0), Wait(0.0)])
    assert still.duration == 0.0 and len(still.t) == 1


def test_bad_items_name_their_line():
    with pytest.raises(CrackfillError, match="line 7: movel v = -1"):
        run([Move("movel", T_HOME, v=-1, a=1.0, line=7)])
    with pytest.raises(CrackfillError, match="item 0: unknown move 'movec'"):
        run([Move("movec", T_HOME, v=1, a=1.0)])
    with pytest.raises(CrackfillError, match="line 3: wait of -0.5 s"):
        run([Wait(-0.5, line=3)])
    bad = T_HOME.copy()
    bad[:3, :3] *= 2
    with pytest.raises(CrackfillError, match="line 4: movep target is not a rigid transform"):
        run([Move("movep", bad, v=0.1, a=1.0, line=4)])
    with pytest.raises(CrackfillError, match="out of reach"):
        run([Move("movej", pose(P0 + [3.0, 0, 0]), v=1.0, a=1.0, line=2)])


def test_batched_kinematics_match_the_scalar_ones():
    rng = np.random.default_rng(3)
    Q = rng.uniform(-3, 3, (20, 6))
    J, T = jacobian_many(Q, dh=DH)
    for q, Jq, Tq, Tf in zip(Q, J, T, forward_many(Q, dh=DH)):
        np.testing.assert_allclose(Jq, kinematics.jacobian(q, dh=DH), atol=1e-12)
        np.testing.assert_allclose(Tq, kinematics.forward(q, dh=DH), atol=1e-12)
        np.testing.assert_allclose(Tf, Tq, atol=0)


@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_random_chains_respect_stops_blends_and_accelerations(data):
    n = data.draw(st.integers(2, 8))
    steps = data.draw(st.lists(st.tuples(st.floats(-0.05, 0.05), st.floats(-0.05, 0.05),
                                         st.floats(-0.02, 0.02)), min_size=n, max_size=n))
    points = [P0]
    for d in steps:
        if np.linalg.norm(d) < 1e-3:
            d = (0.002, 0.0, 0.0)
        points.append(points[-1] + np.array(d))
    speeds = data.draw(st.lists(st.floats(0.002, 0.2), min_size=n, max_size=n))
    radii = data.draw(st.lists(st.sampled_from([0.0, 0.0005, 0.003, 0.02]), min_size=n,
                               max_size=n))
    a = data.draw(st.floats(0.05, 2.0))
    kind = data.draw(st.sampled_from(["movel", "movep"]))
    m = run([Move(kind, pose(P), v=v, a=a, r=r) for P, v, r in zip(points[1:], speeds, radii)])
    assert fd_accel(m).max() <= a * (1 + 1e-6) + 1e-9
    assert fd_speed(m).max() <= max(speeds) * (1 + 1e-9)
    np.testing.assert_allclose(m.P_base_tcp[-1], points[-1], atol=1e-12)
    # off the polyline only within a blend radius of a corner
    far = distance_to_polyline(m.P_base_tcp, np.array(points)) > 1e-9
    if far.any():
        near = np.min([np.linalg.norm(m.P_base_tcp[far] - c, axis=1) for c in points[1:-1]],
                      axis=0)
        assert np.all(near <= max(radii) + 1e-9)
    assert np.all(np.diff(m.arrive) >= 0)
