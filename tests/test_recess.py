"""Wide cracks: the floor between marked walls found in the depth image (crackfill.recess)."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import small_station
from crackfill.errors import CrackfillError
from crackfill.pipeline import capture_pose, find_cracks
from crackfill.recess import fill_recesses
from crackfill.sim.station import SimStation
from crackfill.station import load_station

PX_PER_MM = 2.8          # the default camera at its capture height
SHAPE = (400, 600)
NOISE = 0.0028           # the simulated D435's per-pixel depth noise there, m


def scene(rng, *, tilt=0.0):
    """A flat surface 0.45 m away (optionally tilted along the columns), with noise."""
    cols = np.arange(SHAPE[1])[None, :]
    depth = np.full(SHAPE, 0.45) + tilt * cols / PX_PER_MM * 1e-3
    return depth + rng.normal(0.0, NOISE, SHAPE)


def mm(value):
    return int(round(value * PX_PER_MM))


@pytest.mark.parametrize("tilt", [0.0, 0.15])
def test_a_floor_marked_on_one_side_only_is_added_up_to_its_walls(tilt):
    rng = np.random.default_rng(0)
    depth = scene(rng, tilt=tilt)
    top, bottom, left, right = mm(50), mm(70), mm(30), mm(180)   # 20 mm x 150 mm, 2 mm deep
    depth[top:bottom, left:right] += 0.002
    mask = np.zeros(SHAPE, dtype=bool)
    mask[top - 2:top + 2, left:right] = True         # only the upper wall looks like a crack
    filled, added = fill_recesses(mask, depth, px_per_mm=PX_PER_MM)
    assert len(added) == 1 and 1.5 < added[0].depth_mm < 2.5
    inner = filled[top + mm(3):bottom - mm(3), left + mm(3):right - mm(3)]
    assert inner.all()
    # within 1.5 mm of the true walls, nothing on the surface beyond
    rows = np.flatnonzero(filled[:, (left + right) // 2])
    assert abs(rows.max() - bottom) <= mm(1.5)
    assert not filled[bottom + mm(2):].any()
    assert not filled[:, right + mm(2):].any() and not filled[:, :left - mm(2)].any()


def test_the_surface_between_two_cracks_and_an_island_inside_a_ring_stay_out():
    rng = np.random.default_rng(1)
    depth = scene(rng)
    mask = np.zeros(SHAPE, dtype=bool)
    # two narrow grooves (4 mm wide, 5 mm deep) 8 mm apart, both marked
    for top in (mm(40), mm(52)):
        depth[top:top + mm(4), mm(20):mm(150)] += 0.005
        mask[top:top + mm(4), mm(20):mm(150)] = True
    # a closed ring groove around an island of intact surface (25 mm across)
    ring = np.zeros(SHAPE, dtype=bool)
    ring[mm(90):mm(125), mm(40):mm(75)] = True
    ring[mm(95):mm(120), mm(45):mm(70)] = False
    depth[ring] += 0.005
    mask |= ring
    filled, added = fill_recesses(mask, depth, px_per_mm=PX_PER_MM)
    assert added == []
    assert np.array_equal(filled, mask)


def test_the_table_beside_the_block_is_not_a_floor():
    rng = np.random.default_rng(2)
    depth = scene(rng)
    depth[:, mm(160):] += 0.040                      # the block's edge, the table 40 mm down
    mask = np.zeros(SHAPE, dtype=bool)
    depth[mm(60):mm(64), mm(60):mm(157)] += 0.006    # a crack ending 1 mm from the edge
    mask[mm(60):mm(64), mm(60):mm(157)] = True
    filled, added = fill_recesses(mask, depth, px_per_mm=PX_PER_MM)
    assert added == [] and np.array_equal(filled, mask)


def test_gaps_in_a_marked_floor_are_filled():
    rng = np.random.default_rng(3)
    depth = scene(rng)
    box = (slice(mm(40), mm(60)), slice(mm(30), mm(160)))
    depth[box] += 0.003
    mask = np.zeros(SHAPE, dtype=bool)
    mask[box] = True
    speckle = np.zeros(SHAPE, dtype=bool)
    inside = (slice(mm(40) + 1, mm(60) - 1), slice(mm(30) + 1, mm(160) - 1))
    speckle[inside] = rng.random(mask[inside].shape) < 0.2   # a fifth of the floor unmarked
    speckle[mm(45):mm(52), mm(80):mm(100)] = True        # and one large gap
    filled, _ = fill_recesses(mask & ~speckle, depth, px_per_mm=PX_PER_MM)
    assert filled[box].all()


def test_a_mask_and_depth_of_different_sizes_or_no_scale_are_refused():
    with pytest.raises(CrackfillError, match="same 2-D size"):
        fill_recesses(np.zeros((4, 5), bool), np.zeros((5, 4)), px_per_mm=1.0)
    with pytest.raises(CrackfillError, match="px_per_mm"):
        fill_recesses(np.zeros((4, 5), bool), np.zeros((4, 5)), px_per_mm=0.0)


def test_a_wide_flat_groove_is_found_as_one_crack_of_its_width_on_its_centreline(tmp_path):
    # 22 mm wide and 2 mm deep along an arc: the segmenter marks little more than its walls
    specimen = '''name = "wide"
[block]
size_mm = [200, 120, 40]

[[crack]]
id = "main"
centerline_mm = [[-60, -25], [-20, 5], [25, 10], [60, -10]]
smooth = true
shape = "rect"
width_mm = 22
depth_mm = 2
'''
    station = load_station(small_station(tmp_path, specimen, name="wide"))
    sim = SimStation(station, rng=np.random.default_rng(4))
    found = find_cracks(sim.capture(capture_pose(station)), station)
    assert found.recesses, "the floor was not found"
    assert found.graph.n_components == 1 and len(found.graph.branches) == 1
    branch = found.graph.branches[0]
    # the path runs down the middle of the floor (its width there is the groove's), not along
    # a wall (a few mm); the camera's own offset (~5-10 mm, which the laser corrects) keeps
    # it from being compared with the true centreline here: tests/test_whole_crack.py does
    assert 17e-3 < np.median(branch.width) < 27e-3
    length = np.linalg.norm(np.diff(branch.path, axis=0), axis=1).sum()
    assert length > 0.8 * sim.specimen.length(0)
