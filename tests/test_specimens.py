"""The shipped specimen files: they load, have realistic sizes, and bad tables are refused."""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from crackfill.errors import CrackfillError
from crackfill.sim.specimen import load_specimen, specimen_from_table

FOLDER = Path(__file__).resolve().parents[1] / "stations" / "specimens"
SPECIMENS = sorted(FOLDER.glob("*.toml"))
IDS = [p.stem for p in SPECIMENS]

GOOD = {
    "name": "good",
    "block": {"size_mm": [240, 120, 40]},
    "crack": [{"id": "main", "centerline_mm": [[-80, 0], [80, 0]], "shape": "V",
               "width_mm": 12, "depth_mm": 9}],
}


def _samples(specimen, i, n=401):
    return np.linspace(0.0, specimen.length(i), n)


def test_the_expected_specimens_ship():
    assert {"straight_horizontal", "vertical", "diagonal", "s_curve", "y_branch",
            "tapered_width", "varying_depth"} <= set(IDS)


@pytest.mark.parametrize("path", SPECIMENS, ids=IDS)
def test_specimen_loads_with_realistic_sizes(path):
    specimen = load_specimen(path)
    assert specimen.name == path.stem
    assert specimen.spec.description.strip()
    assert path.read_text().lstrip().startswith("#"), "a comment header explains the specimen"
    assert specimen.n_cracks >= 1
    sx, sy, sz = specimen.size
    assert sx >= 0.24 - 1e-12 and sy >= 0.12 - 1e-12 and sz >= 0.04 - 1e-12
    for i in range(specimen.n_cracks):
        assert specimen.length(i) > 0
        assert 0.1 - 1e-9 <= specimen.length(i) <= 0.2 + 1e-9
        s = _samples(specimen, i)
        area_mm2 = specimen.area(i, s) * 1e6
        assert area_mm2.min() >= 30 and area_mm2.max() <= 180, (i, area_mm2.min(), area_mm2.max())
        width, depth = specimen.width(i, s), specimen.depth(i, s)
        assert width.min() >= 5e-3 - 1e-12 and width.max() <= 15e-3 + 1e-12
        assert depth.min() >= 4e-3 - 1e-12 and depth.max() <= 12e-3 + 1e-12
        assert depth.max() < sz


@pytest.mark.parametrize("path", SPECIMENS, ids=IDS)
def test_grooves_fit_in_the_top_face(path):
    """Also between the file's points: a smooth curve may swing past them."""
    specimen = load_specimen(path)
    half = specimen.size[:2] / 2
    for i in range(specimen.n_cracks):
        s = _samples(specimen, i, 2001)
        P, t = specimen.point_at(i, s)
        normal = np.column_stack([-t[:, 1], t[:, 0]])
        w = specimen.width(i, s)[:, None] / 2
        for side in (-1, 1):
            edge = P[:, :2] + side * w * normal
            assert np.all(np.abs(edge) < half), f"crack {i} leaves the top face"


def test_shipped_specimens_cover_every_shape_and_profile():
    shapes, widths, depths, smooth = set(), set(), set(), False
    for path in SPECIMENS:
        for crack in load_specimen(path).spec.cracks:
            shapes.add(crack.shape)
            widths.add(crack.width.kind)
            depths.add(crack.depth.kind)
            smooth |= crack.smooth
    assert shapes == {"V", "U", "rect"}
    assert "taper" in widths and ({"wave", "values"} & depths) and smooth


def test_named_specimens_have_their_geometry():
    vertical = load_specimen("vertical")
    _, t = vertical.point_at(0, vertical.length(0) / 2)
    assert abs(t[1]) == pytest.approx(1.0)
    diagonal = load_specimen("diagonal")
    _, t = diagonal.point_at(0, diagonal.length(0) / 2)
    assert np.degrees(np.arctan2(t[1], t[0])) == pytest.approx(35.0, abs=0.01)
    s_curve = load_specimen("s_curve")
    _, t = s_curve.point_at(0, _samples(s_curve, 0))
    heading = np.unwrap(np.arctan2(t[:, 1], t[:, 0]))
    turn = np.diff(heading)
    assert turn.max() > 0 and turn.min() < 0, "an S turns both ways"
    tapered = load_specimen("tapered_width")
    assert tapered.width(0, 0.0) == pytest.approx(14e-3)
    assert tapered.width(0, tapered.length(0)) == pytest.approx(5e-3)
    varying = load_specimen("varying_depth")
    depth = varying.depth(0, _samples(varying, 0))
    assert depth.max() - depth.min() > 4e-3
    assert np.ptp(varying.width(0, _samples(varying, 0))) == 0


def test_y_branch_starts_on_the_main_centreline():
    specimen = load_specimen("y_branch")
    assert specimen.n_cracks == 2
    ids = [c.id for c in specimen.spec.cracks]
    main, branch = ids.index("main"), ids.index("branch")
    start, _ = specimen.point_at(branch, 0.0)
    distance, _ = cKDTree(specimen.centerline(main)[:, :2]).query(start[:2])
    assert distance < 1e-4
    # and it really leaves the main crack: its end is far from it
    end, _ = specimen.point_at(branch, specimen.length(branch))
    assert cKDTree(specimen.centerline(main)[:, :2]).query(end[:2])[0] > 0.03
    # where they overlap, the deeper groove wins
    z = specimen.surface_height(start[0], start[1])
    assert z == pytest.approx(-specimen.depth(main, 0.0), abs=1e-4)


def test_the_good_table_loads():
    specimen = specimen_from_table(copy.deepcopy(GOOD), source="test")
    assert specimen.length(0) == pytest.approx(0.16)


def _crack_edit(**changes):
    raw = copy.deepcopy(GOOD)
    raw["crack"][0].update(changes)
    return raw


@pytest.mark.parametrize("raw, key, words", [
    (_crack_edit(width_mm=-12), "crack[0].width_mm", "> 0"),
    (_crack_edit(width_mm={"mean": 10, "amplitude": 10, "period_mm": 50}),
     "crack[0].width_mm", "amplitude"),
    (_crack_edit(depth_mm={"mean": 8, "amplitude": -9, "period_mm": 50}),
     "crack[0].depth_mm", "amplitude"),
    (_crack_edit(shape="W"), "crack[0].shape", "'rect'"),
    (_crack_edit(centerline_mm=[[-116, 0], [80, 0]]), "crack[0].centerline_mm", "top face"),
    (_crack_edit(centerline_mm=[[-80, 0], [80, 57]]), "crack[0].centerline_mm", "top face"),
    (_crack_edit(depth_mm=40), "crack[0].depth_mm", "block height"),
    ({k: v for k, v in GOOD.items() if k != "crack"}, "crack", "missing"),
    ({**GOOD, "crack": []}, "crack", "at least one"),
], ids=["negative-width", "wave-amplitude", "wave-amplitude-depth", "unknown-shape",
        "outside-x", "outside-y", "too-deep", "no-crack-array", "empty-crack-array"])
def test_bad_tables_are_refused_naming_the_key(raw, key, words):
    with pytest.raises(CrackfillError) as info:
        specimen_from_table(raw, source="bad.toml")
    message = str(info.value)
    assert f"{key}:" in message and words in message and "bad.toml" in message, message


def test_shipped_files_are_plain_toml_with_name_matching_the_file():
    for path in SPECIMENS:
        raw = tomllib.loads(path.read_text())
        assert raw["name"] == path.stem
        assert isinstance(raw["crack"], list) and raw["crack"]


@pytest.mark.parametrize("name", ["y_branch", "tapered_width", "s_curve"])
def test_surface_height_is_the_heightfield_without_texture(name):
    raw = tomllib.loads((FOLDER / f"{name}.toml").read_text())
    raw["block"]["roughness_um"] = 0
    specimen = specimen_from_table(raw, source="test")
    field = specimen.heightfield(cell=5e-4, margin=0.005)
    x, y = field.coords()
    X, Y = np.meshgrid(x, y)
    np.testing.assert_allclose(specimen.surface_height(X, Y), field.z, atol=1e-6)
    assert specimen.surface_height(X, Y).shape == X.shape
    assert specimen.surface_height(0.3, 0.0) == pytest.approx(-specimen.size[2])
