"""The whole crack filled, judged by the simulator's truth rather than crackfill's waypoints.

Each case is a small station of its own (half-resolution camera, one specimen); what is
asserted is what the deposition left in the true groove (crackfill.sim.truth).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from conftest import small_station
from crackfill import resources
from crackfill.sim.calibration import calibrate_on_sim
from crackfill.errors import CrackfillWarning
from crackfill.geometry import apply, invert
from crackfill.sensors import LaserProfile
from crackfill.station import load_station
from crackfill.walk import _groove_under
from crackfill.workflow import run_workflow

BLOCK = '[block]\nsize_mm = [200, 120, 40]\n'
SPECIMENS = {
    # a straight V groove whose tips lie well inside the block
    "straight": 'name = "straight"\n' + BLOCK + '''
[[crack]]
id = "main"
centerline_mm = [[-50, 10], [45, 10]]
shape = "V"
width_mm = 10
depth_mm = 8
''',
    # a groove that ends 3 mm from the block's edge (x = 100 mm)
    "near_edge": 'name = "near_edge"\n' + BLOCK + '''
[[crack]]
id = "main"
centerline_mm = [[-40, -5], [92, -5]]
shape = "V"
width_mm = 10
depth_mm = 8
''',
    # an arc: the tip search must follow the crack as it curves
    "arc": 'name = "arc"\n' + BLOCK + '''
[[crack]]
id = "main"
centerline_mm = [[-60, -20], [-30, 10], [0, 20], [30, 10], [60, -20]]
smooth = true
shape = "U"
width_mm = 9
depth_mm = 7
''',
    # a branch forking off a straight crack at 40 deg (the grooves merge near the node)
    "fork": 'name = "fork"\n' + BLOCK + '''
[[crack]]
id = "main"
centerline_mm = [[-60, -20], [60, -20]]
shape = "V"
width_mm = 10
depth_mm = 8

[[crack]]
id = "branch"
centerline_mm = [[-15, -20], [45, 30]]
shape = "U"
width_mm = 8
depth_mm = 6
''',
    # a T: a stem that ends square on a straight crack at (0, -20)
    "t": 'name = "t"\n' + BLOCK + '''
[[crack]]
id = "main"
centerline_mm = [[-60, -20], [60, -20]]
shape = "V"
width_mm = 10
depth_mm = 8

[[crack]]
id = "stem"
centerline_mm = [[0, -20], [0, 40]]
shape = "U"
width_mm = 8
depth_mm = 6
''',
    # an X: two cracks crossing at about 60 deg at the origin, four arms
    "x": 'name = "x"\n' + BLOCK + '''
[[crack]]
id = "long"
centerline_mm = [[-60, -10], [60, 10]]
shape = "V"
width_mm = 10
depth_mm = 8

[[crack]]
id = "cross"
centerline_mm = [[-20, -45], [20, 45]]
shape = "V"
width_mm = 9
depth_mm = 7
''',
    # a zig-zag with two sharp corners (legs at 90 deg)
    "corner": 'name = "corner"\n' + BLOCK + '''
[[crack]]
id = "main"
centerline_mm = [[-60, -15], [-25, 20], [10, -15], [45, 20]]
shape = "V"
width_mm = 9
depth_mm = 7
''',
    # a wide flat-floored groove along an arc (25 mm, 1.5 mm deep): the segmenter marks
    # little more than its walls, the depth image finds the floor
    "wide": 'name = "wide"\n' + BLOCK + '''
[[crack]]
id = "main"
centerline_mm = [[-60, -25], [-20, 5], [25, 10], [60, -10]]
smooth = true
shape = "rect"
width_mm = 25
depth_mm = 1.5
''',
    # 30 mm wide and 3 mm deep: wider than the bead that lays its 90 mm^2 (~28 mm)
    "wider": 'name = "wider"\n' + BLOCK + '''
[[crack]]
id = "main"
centerline_mm = [[-60, -5], [0, 5], [60, -5]]
smooth = true
shape = "rect"
width_mm = 30
depth_mm = 3
''',
}
TIPS = ("straight", "near_edge", "arc")


@pytest.fixture(scope="module")
def model():
    return calibrate_on_sim(load_station(), seed=3, progress=None).model


@pytest.fixture(scope="module")
def runs(tmp_path_factory, model):
    folder = tmp_path_factory.mktemp("whole")
    out = {}
    for name, text in SPECIMENS.items():
        station = load_station(small_station(folder, text, name=name))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", CrackfillWarning)
            out[name] = run_workflow(station, seed=3, model=model, progress=None)
    return out


def tip_gaps(result):
    """Distance (m) from each true tip to the nearest end of the extruding path."""
    sim = result.sim
    T = invert(sim.T_base_specimen)
    ends = np.array([apply(T, s.points[[0, -1]])[:, :2] for s in result.plan.strokes]).reshape(-1, 2)
    tips = np.array([sim.specimen.centerline(0)[[0, -1], :2]]).reshape(-1, 2)
    return np.min(np.linalg.norm(tips[:, None] - ends[None], axis=2), axis=1)


@pytest.mark.slow
@pytest.mark.parametrize("name", TIPS)
def test_the_fill_reaches_both_tips_of_the_true_groove(runs, name):
    result = runs[name]
    truth = result.truth
    summary = truth.summary()
    # the stroke stops the nozzle's radius (2 mm) short of each measured end
    assert np.all(tip_gaps(result) < 3.5e-3), tip_gaps(result)
    assert summary["open_volume_fraction"] <= 0.04, summary
    # the last 3 mm at each tip are filled, not left open
    length = result.sim.specimen.length(0)
    at_tips = (truth.s <= 3e-3) | (truth.s >= length - 3e-3)
    assert np.mean(truth.below[at_tips] / truth.pre[at_tips]) < 0.2


@pytest.mark.slow
def test_the_tip_search_follows_a_curve_and_stays_on_the_block(runs):
    for name in ("arc", "near_edge"):
        result = runs[name]
        for stroke in result.refined:
            _, _, u, _ = result.sim.truth_nearest(stroke.points)
            assert np.max(np.abs(u)) < 1e-3, (name, np.abs(u).max())
        T = invert(result.sim.T_base_specimen)
        xy = np.concatenate([apply(T, s.points)[:, :2] for s in result.plan.strokes])
        assert np.all(np.abs(xy[:, 0]) < 0.1 - 2e-3)    # the nozzle never passes the edge


@pytest.mark.slow
def test_a_fork_is_filled_once_and_its_strokes_stay_on_their_arms(runs):
    result = runs["fork"]
    truth = result.truth
    # every refined point lies on a true centreline: no detour into the other arm
    for stroke in result.refined:
        _, _, u, _ = result.sim.truth_nearest(stroke.points)
        assert np.max(np.abs(u)) < 1.5e-3, np.abs(u).max()
    # the fork (20 mm around the node on both cracks) is laid once: not twice its section
    node = np.array([-0.015, -0.020])
    fork = np.linalg.norm(truth.points[:, :2] - node, axis=1) < 0.02
    assert np.mean(truth.eps_signed[fork]) < 0.5, np.round(truth.eps_signed[fork], 2)
    assert truth.summary()["open_volume_fraction"] <= 0.02
    assert truth.summary()["eps_mean_dense"] <= 0.15


def near(truth, centre_mm, radius_mm):
    """The dense true stations within ``radius_mm`` of a point of the specimen (mm)."""
    return np.linalg.norm(truth.points[:, :2] - np.asarray(centre_mm) * 1e-3, axis=1) \
        < radius_mm * 1e-3


def dense_path(result, step=0.5e-3):
    """The planned path of every stroke, a point every ``step`` (base frame, m)."""
    out = []
    for s in result.plan.strokes:
        P = s.points
        for a, b in zip(P[:-1], P[1:]):
            n = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
            out.append(a + np.linspace(0, 1, n, endpoint=False)[:, None] * (b - a))
        out.append(P[-1:])
    return np.concatenate(out)


@pytest.mark.slow
def test_a_t_junction_is_filled_at_its_node_and_the_stem_ends_on_the_main_crack(runs):
    result = runs["t"]
    truth = result.truth
    node = near(truth, (0, -20), 12)
    # the node and the 12 mm around it on both cracks: neither left open nor laid twice
    assert np.mean(truth.below[node] / truth.pre[node]) < 0.1, np.round(truth.eps_signed[node], 2)
    assert np.mean(truth.eps_signed[node]) < 0.5
    # the stem just off the node, where its line runs inside the main crack's groove (no
    # surface of its own to measure its share from): not left open either
    stem = (truth.crack == 1) & near(truth, (0, -20), 11) & ~near(truth, (0, -20), 3)
    assert np.mean(truth.below[stem] / truth.pre[stem]) < 0.05, np.round(truth.eps_signed[stem], 2)
    assert truth.summary()["open_volume_fraction"] <= 0.03
    # one stroke runs the straight crack through the node; the stem's ends on its centreline
    T = invert(result.sim.T_base_specimen)
    ends = [apply(T, s.points[[0, -1]]) for s in result.plan.strokes]
    assert len(ends) == 2
    stem = min(range(2), key=lambda k: abs(ends[k][:, 0]).max())
    at_node = ends[stem][np.argmin(ends[stem][:, 1])]
    assert abs(at_node[1] + 0.020) < 1.5e-3 and abs(at_node[0]) < 1.5e-3, at_node


@pytest.mark.slow
def test_an_x_is_one_node_of_four_arms_crossed_by_two_straight_strokes(runs):
    from crackfill.crackgraph import JUNCTION_MERGE_MARGIN

    result = runs["x"]
    merged, _ = result.detection.graph.merge_junctions(margin=JUNCTION_MERGE_MARGIN)
    degree = merged.degree()
    assert sorted(degree.tolist()) == [1, 1, 1, 1, 4]
    # two strokes, each on one true crack from end to end, the two on different cracks
    cracks = []
    for stroke in result.refined:
        crack, _, u, _ = result.sim.truth_nearest(stroke.points)
        assert len(set(crack.tolist())) == 1
        assert np.max(np.abs(u)) < 1.5e-3, np.abs(u).max()
        cracks.append(int(crack[0]))
    assert sorted(cracks) == [0, 1]
    truth = result.truth
    node = near(truth, (0, 0), 12)
    assert np.mean(truth.below[node] / truth.pre[node]) < 0.1
    assert np.mean(truth.eps_signed[node]) < 0.5
    assert truth.summary()["eps_mean_dense"] <= 0.15


@pytest.mark.slow
def test_a_sharp_corner_is_followed_within_1_mm_and_never_turned_back(runs):
    result = runs["corner"]
    _, _, u, _ = result.sim.truth_nearest(dense_path(result))
    assert np.max(np.abs(u)) <= 1e-3, np.abs(u).max()
    for s in result.plan.strokes:
        a, b = np.diff(s.points, axis=0)[:-1], np.diff(s.points, axis=0)[1:]
        cos = np.einsum("ij,ij->i", a, b) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
        assert np.all(cos > np.cos(np.radians(120))), np.degrees(np.arccos(cos)).max()
    truth = result.truth
    for apex in ((-25, 20), (10, -15)):
        here = near(truth, apex, 5)
        assert np.mean(truth.below[here] / truth.pre[here]) < 0.1, apex


@pytest.mark.slow
def test_a_wide_flat_groove_is_found_from_depth_and_filled_across_its_floor(runs):
    result = runs["wide"]
    assert result.detection.recesses
    # 37.5 mm^2 would need two ~15 mm beads for 25 mm, but each would lay less than the
    # fastest calibrated speed lays: one pass, down the middle (not along a wall, 12.5 mm aside)
    assert len(result.plan.strokes) == 1
    _, _, u, _ = result.sim.truth_nearest(result.plan.strokes[0].points)
    assert np.max(np.abs(u)) < 2e-3, np.abs(u).max()
    summary = result.truth.summary()
    assert summary["open_volume_fraction"] <= 0.03, summary
    assert summary["eps_mean_dense"] <= 0.08, summary
    assert summary["spill_mm3"] < 0.02 * summary["groove_volume_mm3"], summary


@pytest.mark.slow
def test_a_crack_wider_than_one_bead_is_filled_by_passes_side_by_side(runs):
    result = runs["wider"]
    strokes = result.plan.strokes
    assert len(strokes) == 2
    sides = [np.median(result.sim.truth_nearest(s.points)[2]) for s in strokes]
    assert sorted(np.sign(sides)) == [-1, 1] and all(3e-3 < abs(u) < 12e-3 for u in sides)
    summary = result.truth.summary()
    assert summary["open_volume_fraction"] <= 0.03, summary
    assert summary["eps_mean_dense"] <= 0.08, summary
    assert summary["length_found_fraction"] >= 0.9, summary
    assert summary["spill_mm3"] < 0.02 * summary["groove_volume_mm3"], summary


def _profile(z):
    x = np.linspace(-0.05, 0.05, len(z))
    return LaserProfile(x=x, z=np.asarray(z, dtype=float), T_base_flange=np.eye(4))


def test_groove_under_the_line_tells_a_groove_from_flat_ground_and_the_block_edge():
    x = np.linspace(-0.05, 0.05, 1001)
    flat = np.full_like(x, 0.1)
    groove = 0.1 + np.clip(0.008 * (1 - np.abs(x) / 0.005), 0, None)   # V, 10 x 8 mm
    assert not _groove_under(_profile(flat), 0.005, 0.008)
    assert _groove_under(_profile(groove), 0.005, 0.008)
    shadowed = np.where(np.abs(x) < 0.003, np.nan, groove)              # the floor in shadow
    assert _groove_under(_profile(shadowed), 0.005, 0.008)
    edge = np.where(x > 0.007, 0.14, flat)                              # the block ends beside
    assert not _groove_under(_profile(edge), 0.005, 0.008)
    off_block = np.full_like(x, np.nan)
    assert not _groove_under(_profile(off_block), 0.005, 0.008)


def planned_target_volume(result):
    """What the plan sets out to lay (m^3): each segment's target area (its two points'
    mean) times its length, over every stroke and pass; the flow's start and end left out."""
    total = 0.0
    for s in result.plan.strokes:
        ds = np.linalg.norm(np.diff(s.points, axis=0), axis=1)
        total += float(np.sum(0.5 * (s.target_area[:-1] + s.target_area[1:]) * ds))
    return total


@pytest.mark.slow
def test_every_part_of_a_sharply_cornered_groove_is_planned_once(model):
    # the hard-case zig-zag (full size, V 7-12 mm wide, 80 deg turns): near each apex a
    # point's line also crosses the other leg; counted twice there, the plan set out to lay
    # 3.8 % more than the groove holds (the groove's own volume, from the simulator)
    zigzag = resources.stations_dir() / "hard_cases" / "zigzag.toml"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CrackfillWarning)
        result = run_workflow(load_station(specimen=zigzag), seed=3, model=model,
                              progress=None)
    ratio = planned_target_volume(result) / result.truth.groove_volume
    assert abs(ratio - 1) <= 0.015, ratio
