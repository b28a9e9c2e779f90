"""crackfill.centerline: binary mask -> graph of branches and junctions (pixels).

Synthetic masks are drawn with cv2 (8-connected, no anti-aliasing). cv2 draws a thick line
with round caps of radius ~t/2 centred on its end points, so the medial axis of the band is
the segment between the end points: the rule used below is "expected length = |p1 - p0|"
(the band's full extent |p1 - p0| + t, less the half width t/2 at each end). Square ends
(the simulator's grooves) lose their half width at each end instead.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from crackfill import centerline, geometry, skeleton, tracing
from crackfill.crackgraph import BASE, CrackGraph
from crackfill.errors import CrackfillError

SHAPE = (300, 400)


# ---- helpers ------------------------------------------------------------------------------

def canvas(shape=SHAPE) -> np.ndarray:
    return np.zeros(shape, dtype=np.uint8)


def polar(c, angle_deg, r):
    a = math.radians(angle_deg)
    return (int(round(c[0] + r * math.cos(a))), int(round(c[1] - r * math.sin(a))))


def band(p0, p1, t, shape=SHAPE) -> np.ndarray:
    m = canvas(shape)
    cv2.line(m, p0, p1, 1, thickness=t, lineType=cv2.LINE_8)
    return m.astype(bool)


def band_width(mask: np.ndarray, length: float) -> float:
    """True width of a round-capped band from its area: A = L w + pi w^2 / 4."""
    a = math.pi / 4
    return (-length + math.sqrt(length ** 2 + 4 * a * mask.sum())) / (2 * a)


def check_invariants(mask, graph: CrackGraph, **kw) -> None:
    """What every graph must satisfy (called on every synthetic mask of this file)."""
    sk = skeleton.skeleton(mask, fill_holes_px=kw.get("fill_holes_px", 64))
    assert not (sk[:-1, :-1] & sk[1:, :-1] & sk[:-1, 1:] & sk[1:, 1:]).any(), "2x2 block"
    raw = centerline.extract(mask, smoothing=0, **kw)
    assert len(raw.branches) == len(graph.branches)
    for g, max_step in ((raw, 1.5), (graph, 2.0)):
        assert g.frame == "image" and g.nodes.shape[1] == 2
        for b in g.branches:
            step = np.linalg.norm(np.diff(b.path, axis=0), axis=1)
            assert step.max() <= max_step + 1e-9
            np.testing.assert_allclose(b.path[0], g.nodes[b.start], atol=1e-9)
            np.testing.assert_allclose(b.path[-1], g.nodes[b.end], atol=1e-9)
            assert b.width.shape == (len(b.path),) and np.all(b.width > 0)
            assert np.all(b.path >= -0.5) and np.all(b.path <= np.array(mask.shape) - 0.5)
    comps = graph.components()
    assert [c.id for c in comps] == list(range(graph.n_components))
    for c in comps:
        assert c.length == pytest.approx(sum(graph.branches[i].length for i in c.branches))
    lengths = [c.length for c in comps]
    assert lengths == sorted(lengths, reverse=True)
    deg = graph.degree()
    assert np.all(deg >= 1)
    assert np.all(deg != 2) or all(b.start == b.end for b in graph.branches
                                    if deg[b.start] == 2)


def extract(mask, **kw) -> CrackGraph:
    g = centerline.extract(mask, **kw)
    check_invariants(mask, g, **kw)
    return g


# ---- input checks ---------------------------------------------------------------------------

@pytest.mark.parametrize("mask, word", [
    (np.zeros((4, 4, 3), dtype=bool), "2-D"),
    (np.full((4, 4), 255, dtype=np.uint8), "0 and 1"),
    (np.array([["a"]]), "dtype"),
])
def test_bad_mask_is_named(mask, word):
    with pytest.raises(CrackfillError, match="mask") as err:
        centerline.extract(mask)
    assert word in str(err.value)


@pytest.mark.parametrize("kw, name", [
    ({"min_length_px": -1}, "min_length_px"),
    ({"spur_length_px": float("nan")}, "spur_length_px"),
    ({"fill_holes_px": "many"}, "fill_holes_px"),
    ({"width_map": np.ones((3, 3))}, "width_map"),
    ({"smoothing": -1}, "smoothing"),
])
def test_bad_option_is_named(kw, name):
    with pytest.raises(CrackfillError, match=name):
        centerline.extract(np.zeros((8, 8), dtype=bool), **kw)


def test_zero_one_integer_mask_is_accepted():
    m = band((50, 150), (350, 150), 15)
    a = centerline.extract(m)
    b = centerline.extract(m.astype(np.uint8))
    assert len(a.branches) == len(b.branches) == 1
    np.testing.assert_array_equal(a.branches[0].path, b.branches[0].path)


# ---- synthetic shapes -----------------------------------------------------------------------

@pytest.mark.parametrize("angle", [0, 10, 30, 45, 80, 90])
def test_straight_band(angle):
    t = 16
    c = (200, 150)
    p0, p1 = polar(c, angle, -100), polar(c, angle, 100)
    m = band(p0, p1, t)
    g = extract(m)
    assert g.n_components == 1 and len(g.branches) == 1
    assert sorted(g.degree().tolist()) == [1, 1]
    drawn = math.dist(p0, p1)
    assert g.components()[0].length == pytest.approx(drawn, rel=0.03)
    # tips at the cap centres
    tips = sorted(map(tuple, g.nodes))
    ends = sorted((float(p[1]), float(p[0])) for p in (p0, p1))
    np.testing.assert_allclose(tips, ends, atol=3.0)
    # widths: within 15 % of what was drawn (cv2 draws a 16 px line ~17 px wide, diagonal
    # ones wider still) and of the nominal thickness where the drawing is true to it
    w = float(np.median(g.branches[0].width))
    assert w == pytest.approx(band_width(m, drawn), rel=0.15)
    if angle in (0, 90):
        assert w == pytest.approx(t, rel=0.15)
    # a straight crack gives a straight path
    b = g.branches[0]
    d = b.path - b.path[0]
    u = (b.path[-1] - b.path[0]) / np.linalg.norm(b.path[-1] - b.path[0])
    assert np.abs(d[:, 0] * u[1] - d[:, 1] * u[0]).max() < 1.0


def test_square_ended_band_loses_half_its_width_at_each_end():
    m = np.zeros(SHAPE, dtype=bool)
    m[140:161, 50:351] = True                     # 21 px wide, 301 px long
    g = extract(m)
    assert len(g.branches) == 1
    assert g.components()[0].length == pytest.approx(301 - 21, rel=0.03)
    assert float(np.median(g.branches[0].width)) == pytest.approx(21, rel=0.05)


def test_y_meets_at_one_junction_near_the_drawn_point():
    c = (200, 150)
    m = canvas()
    for a in (90, 210, 330):
        cv2.line(m, c, polar(c, a, 110), 1, 14, lineType=cv2.LINE_8)
    g = extract(m.astype(bool))
    assert len(g.branches) == 3 and g.n_components == 1
    deg = g.degree()
    assert sorted(deg.tolist()) == [1, 1, 1, 3]
    junction = g.nodes[deg == 3][0]
    assert np.linalg.norm(junction - (c[1], c[0])) <= 3.0
    for b in g.branches:
        assert g.degree()[b.start] == 3 or g.degree()[b.end] == 3
        assert b.length == pytest.approx(110, rel=0.08)


def test_asymmetric_y_keeps_its_topology():
    # arms 40 deg apart: the medial axis junction sits where the inscribed disc touches
    # both arms, ~ (w/2) / sin(20 deg) from the drawn meeting point, so only topology here
    c = (200, 150)
    m = canvas()
    for a in (90, 250, 290):
        cv2.line(m, c, polar(c, a, 110), 1, 14, lineType=cv2.LINE_8)
    g = extract(m.astype(bool))
    assert len(g.branches) == 3
    assert sorted(g.degree().tolist()) == [1, 1, 1, 3]


@pytest.mark.parametrize("angle", [90, 60])
def test_cross_is_one_node_of_degree_four(angle):
    c = (200, 150)
    m = canvas()
    for a in (0, angle):
        cv2.line(m, polar(c, a, 130), polar(c, a + 180, 130), 1, 14, lineType=cv2.LINE_8)
    m = m.astype(bool)
    g = extract(m)
    assert len(g.branches) == 4
    assert sorted(g.degree().tolist()) == [1, 1, 1, 1, 4]
    assert np.linalg.norm(g.nodes[g.degree() == 4][0] - (c[1], c[0])) <= 3.0
    if angle == 60:
        # the skeleton itself has two junctions a few px apart: they are merged because
        # their inscribed discs overlap
        raw = tracing._trace(skeleton.skeleton(m))
        assert sum(1 for n in raw.pos if raw.degree(n) >= 3) == 2


def test_shallow_crossing_keeps_two_junctions():
    # at 30 deg the overlap is long: two junctions more than a disc apart, linked by a branch
    c = (200, 150)
    m = canvas()
    for a in (0, 30):
        cv2.line(m, polar(c, a, 130), polar(c, a + 180, 130), 1, 14, lineType=cv2.LINE_8)
    g = extract(m.astype(bool))
    assert len(g.branches) == 5
    assert sorted(g.degree().tolist()) == [1, 1, 1, 1, 3, 3]


def test_ring_is_one_closed_branch():
    m = canvas()
    cv2.circle(m, (200, 150), 80, 1, 12, lineType=cv2.LINE_8)
    g = extract(m.astype(bool))
    assert len(g.branches) == 1
    b = g.branches[0]
    assert b.start == b.end
    np.testing.assert_allclose(b.path[0], b.path[-1])
    assert g.degree().tolist() == [2]
    assert b.length == pytest.approx(2 * math.pi * 80, rel=0.03)
    r = np.linalg.norm(b.path - (150, 200), axis=1)
    assert np.abs(r - 80).max() < 2.0


def test_bumps_on_the_edge_leave_no_spurs():
    m = canvas()
    cv2.line(m, (50, 150), (350, 150), 1, 16, lineType=cv2.LINE_8)
    for i, x in enumerate(range(70, 340, 25)):
        cv2.circle(m, (x, 141 if i % 2 else 159), 5, 1, -1, lineType=cv2.LINE_8)
    m = m.astype(bool)
    unpruned = centerline.extract(m, spur_length_px=0)
    assert len(unpruned.branches) > 3                 # the bumps do make spurs
    g = extract(m)
    assert len(g.branches) == 1 and sorted(g.degree().tolist()) == [1, 1]
    assert g.components()[0].length == pytest.approx(300, rel=0.03)


def test_a_bump_near_an_end_does_not_shorten_the_crack():
    m = canvas()
    cv2.line(m, (50, 150), (350, 150), 1, 16, lineType=cv2.LINE_8)
    cv2.circle(m, (335, 141), 5, 1, -1, lineType=cv2.LINE_8)
    g = extract(m.astype(bool))
    assert len(g.branches) == 1
    assert g.components()[0].length == pytest.approx(300, rel=0.03)


def test_two_cracks_two_components_longest_first():
    m = band((220, 60), (380, 240), 12) | band((20, 40), (150, 40), 10)
    g = extract(m)
    assert g.n_components == 2
    comps = g.components()
    assert comps[0].length > comps[1].length
    assert comps[0].length == pytest.approx(math.dist((220, 60), (380, 240)), rel=0.03)
    assert comps[1].length == pytest.approx(130, rel=0.03)
    # the longer crack (lower right) is component 0
    b0 = g.branches[comps[0].branches[0]]
    assert b0.path[:, 1].mean() > 200
    one = g.select([1])
    assert one.n_components == 1 and len(one.branches) == 1


def test_short_blobs_are_dropped():
    m = canvas()
    cv2.circle(m, (100, 100), 12, 1, -1)
    cv2.line(m, (250, 200), (275, 200), 1, 9)
    m = m.astype(bool)
    g = extract(m)
    assert len(g.branches) == 0 and g.n_components == 0
    kept = extract(m, min_length_px=5)
    assert kept.n_components >= 1
    assert any(c.length == pytest.approx(25, abs=4) for c in kept.components())


def test_empty_mask_gives_an_empty_graph():
    for m in (np.zeros(SHAPE, dtype=bool), np.zeros(SHAPE, dtype=np.uint8), np.zeros((0, 0))):
        g = centerline.extract(m)
        assert g.branches == () and g.nodes.shape == (0, 2) and g.n_components == 0
    assert not centerline.draw_graph(SHAPE, g).any()


def test_pinholes_do_not_change_the_graph():
    m = canvas()
    cv2.polylines(m, [np.array([[40, 200], [180, 90], [360, 160]])], False, 1, 22,
                  lineType=cv2.LINE_8)
    m = m.astype(bool)
    holed = m.copy()
    rng = np.random.default_rng(3)
    rows, cols = np.nonzero(skeleton.skeleton(m))
    pick = rng.choice(len(rows), 8, replace=False)
    for k, i in enumerate(pick):
        s = 3 + k % 4                                 # 3x3 .. 6x6 px holes (<= 36 px)
        r, c = rows[i] - s // 2, cols[i] - s // 2
        holed[r:r + s, c:c + s] = False
    assert (holed != m).sum() > 80
    a = extract(m)
    b = extract(holed)
    assert len(a.branches) == len(b.branches) == 1
    np.testing.assert_allclose(a.nodes, b.nodes)
    np.testing.assert_allclose(a.branches[0].path, b.branches[0].path)
    np.testing.assert_allclose(a.branches[0].width, b.branches[0].width)
    # without filling, the holes become loops of the skeleton
    assert len(centerline.extract(holed, fill_holes_px=0).branches) > 1


def test_tapering_crack_keeps_its_thin_tip():
    # 13 px wide at x = 50 (square end), a point at x = 350: the thin end (narrower than the
    # 3x3 smoothing opening) stays, and the axis of a wedge runs to its point
    m = canvas()
    cv2.fillPoly(m, [np.array([[50, 144], [350, 150], [50, 156]])], 1, lineType=cv2.LINE_8)
    g = extract(m.astype(bool))
    assert len(g.branches) == 1
    assert g.components()[0].length == pytest.approx(300 - 13 / 2, rel=0.03)
    assert g.nodes[:, 1].max() >= 347
    w = g.branches[0].width
    assert w[g.branches[0].path[:, 1].argmin()] > 10 and w[g.branches[0].path[:, 1].argmax()] < 3


def test_thinning_removes_redundant_pixels_and_keeps_topology():
    from skimage.measure import euler_number, label

    sk = np.zeros((40, 60), dtype=bool)
    for k in range(20):                               # a 4-connected staircase
        sk[5 + k, 5 + k] = sk[5 + k, 6 + k] = True
    sk[24, 26:50] = True                              # goes on to the right
    sk[10:24, 40] = True                              # a T junction from above
    sk[1:4, 30] = True                                # an L: its corner [3, 30] is redundant
    sk[3, 31:40] = True
    sk[30:32, 10:12] = True                           # a lone 2x2 block
    thin = skeleton._thin_minimal(sk.copy())
    assert not (thin[:-1, :-1] & thin[1:, :-1] & thin[:-1, 1:] & thin[1:, 1:]).any()
    assert label(thin, connectivity=2).max() == label(sk, connectivity=2).max()
    assert euler_number(thin, connectivity=2) == euler_number(sk, connectivity=2)
    assert thin[5, 5] and thin[24, 49] and thin[10, 40] and thin[1, 30]   # tips stay
    assert not thin[3, 30]
    k = np.arange(19)                                 # the staircase is now a diagonal
    assert thin[5 + k, 5 + k].all() and not thin[5 + k, 6 + k].any()
    raw, clean = tracing._trace(sk), tracing._trace(thin)
    assert sum(1 for n in raw.pos if raw.degree(n) >= 3) > 1   # corners look like junctions
    degrees = sorted(clean.degree(n) for n in clean.pos)
    assert degrees == [1, 1, 1, 1, 1, 1, 1, 3]        # (the 2x2 block: a 2-pixel segment)


def test_width_map_is_sampled():
    m = band((50, 150), (350, 150), 15)
    g = extract(m, width_map=np.full(SHAPE, 7.0))
    np.testing.assert_allclose(g.branches[0].width, 7.0)


def test_draw_graph_and_json():
    m = band((60, 60), (340, 240), 14)
    g = extract(m)
    drawn = centerline.draw_graph(m.shape, g)
    assert drawn.sum() >= 0.9 * g.components()[0].length / math.sqrt(2)
    assert (drawn & ~m).sum() == 0
    back = CrackGraph.from_json(g.to_json())
    np.testing.assert_allclose(back.branches[0].path, g.branches[0].path)
    with pytest.raises(CrackfillError, match="frame"):
        centerline.draw_graph(m.shape, CrackGraph(BASE, np.zeros((0, 3)), ()))


def test_crack_leaving_the_image_ends_on_the_border():
    m = band((-40, 150), (300, 150), 16)
    g = extract(m)
    assert len(g.branches) == 1
    assert g.nodes[:, 1].min() == pytest.approx(0.0, abs=1.0)
    assert g.components()[0].length == pytest.approx(300, rel=0.03)


# ---- property: random polylines -------------------------------------------------------------

def _segment_distance(a, b, c, d) -> float:
    a, b, c, d = (np.asarray(p, dtype=float) for p in (a, b, c, d))

    def point_seg(p, q, r):
        v = r - q
        t = np.clip(np.dot(p - q, v) / max(np.dot(v, v), 1e-12), 0, 1)
        return float(np.linalg.norm(p - (q + t * v)))

    return min(point_seg(a, c, d), point_seg(b, c, d), point_seg(c, a, b), point_seg(d, a, b))


@st.composite
def polylines(draw):
    t = draw(st.integers(5, 15))
    n = draw(st.integers(1, 4))
    x = draw(st.floats(60, 340))
    y = draw(st.floats(60, 240))
    heading = draw(st.floats(0, 360))
    pts = [(x, y)]
    for _ in range(n):
        heading += draw(st.floats(-110, 110)) if len(pts) > 1 else 0.0
        L = draw(st.floats(max(4 * t + 10, 50), 140))
        x, y = x + L * math.cos(math.radians(heading)), y + L * math.sin(math.radians(heading))
        pts.append((x, y))
    return t, np.rint(np.array(pts)).astype(np.int32)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(polylines())
def test_property_polyline_is_one_crack_of_its_length(case):
    t, pts = case
    margin = t
    assume(np.all(pts >= margin) and np.all(pts[:, 0] <= SHAPE[1] - margin)
           and np.all(pts[:, 1] <= SHAPE[0] - margin))
    segs = list(zip(pts[:-1], pts[1:]))
    for i in range(len(segs)):                       # not self-touching
        for j in range(i + 2, len(segs)):
            assume(_segment_distance(*segs[i], *segs[j]) > 2 * t + 4)
    length = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
    m = canvas()
    cv2.polylines(m, [pts], False, 1, t, lineType=cv2.LINE_8)
    g = extract(m.astype(bool))
    assert g.n_components == 1
    assert g.components()[0].length == pytest.approx(length, rel=0.10)


# ---- the simulator's specimens ----------------------------------------------------------------

SPECIMENS = ["straight_horizontal", "vertical", "diagonal", "s_curve", "y_branch",
             "tapered_width", "varying_depth"]
_VIEWS: dict[str, dict] = {}


def sim_view(name: str) -> dict:
    """Truth mask of a 960x540 top view and what the truth predicts for its graph.

    The heightfield is built at 0.3 mm (half a pixel of this view, 0.65 mm) instead of the
    default 0.1 mm, to keep the file fast; the masks differ by a few edge pixels.
    """
    if name in _VIEWS:
        return _VIEWS[name]
    from crackfill.sim.config import sim_config
    from crackfill.sim.station import SimStation
    from crackfill.station import load_station

    stn = load_station(specimen=name)
    stn = dataclasses.replace(stn, camera=dataclasses.replace(
        stn.camera, width=960, height=540, fx=687.5, fy=687.5, cx=480.0, cy=270.0))
    sim = SimStation(stn, rng=np.random.default_rng(0),
                     config=dataclasses.replace(sim_config(stn), grid=3e-4))
    T_base_camera = geometry.looking_down(stn.specimen.T_base_specimen[:3, 3], standoff=0.45)
    T_base_flange = geometry.flange_pose_for_sensor(stn.tool.T_flange_camera, T_base_camera)
    mask = sim.truth_mask(T_base_flange)
    # project the true centrelines with K and the true camera pose (as truth_mask renders)
    T_camera_base = geometry.invert(T_base_flange @ sim.T_flange_camera_true)
    K = stn.camera.K
    sp = sim.specimen
    expected, widths = 0.0, []
    lines = [sim.truth_centerline(c, spacing=0.0005) for c in range(sp.n_cracks)]
    for c, P in enumerate(lines):
        Pc = geometry.apply(T_camera_base, P)
        uv = (K @ (Pc / Pc[:, 2:3]).T).T[:, :2]
        px_per_m = K[0, 0] / Pc[:, 2]
        s = np.linspace(0.0, sp.length(c), len(P))
        widths.append(np.asarray(sp.width(c, s)) * px_per_m)
        expected += float(np.linalg.norm(np.diff(uv, axis=0), axis=1).sum())
        for end in (0, -1):                         # a free square end loses w/2
            inside_other = any(
                np.min(np.linalg.norm(lines[o] - P[end], axis=1)) < float(sp.width(o, 0.0)) / 2
                for o in range(sp.n_cracks) if o != c)
            if not inside_other:
                expected -= widths[-1][end] / 2
    _VIEWS[name] = {"mask": mask, "expected_length": expected,
                    "mean_width": float(np.mean(np.concatenate(widths))),
                    "n_cracks": sp.n_cracks}
    return _VIEWS[name]


@pytest.mark.parametrize("name", SPECIMENS)
def test_simulated_specimen(name):
    view = sim_view(name)
    g = extract(view["mask"])
    assert g.n_components == 1
    if name == "y_branch":
        assert len(g.branches) == 3
        assert sorted(g.degree().tolist()) == [1, 1, 1, 3]
    else:
        assert len(g.branches) == 1
        assert sorted(g.degree().tolist()) == [1, 1]
        assert g.components()[0].mean_width == pytest.approx(view["mean_width"], rel=0.15)
    # total length against the projected true centrelines less w/2 at each free end
    assert g.components()[0].length == pytest.approx(view["expected_length"], rel=0.05)


# ---- the crack's window gives what the whole image gives -----------------------------------

def _random_crack_mask(rng) -> np.ndarray:
    """Random walks of random width, some crossing the image's edge, specks and holes."""
    H, W = (int(v) for v in rng.integers(20, 160, 2))
    m = np.zeros((H, W), bool)
    for _ in range(int(rng.integers(1, 4))):
        r, c, a = rng.uniform(0, H), rng.uniform(0, W), rng.uniform(0, 2 * np.pi)
        for _ in range(int(rng.integers(10, 250))):
            a += rng.normal(0, 0.3)
            r, c = r + np.sin(a), c + np.cos(a)
            w = int(rng.integers(0, 4))
            m[max(int(r) - w, 0):max(int(r) + w + 1, 0), max(int(c) - w, 0):max(int(c) + w + 1, 0)] = True
    return m ^ (rng.random((H, W)) < rng.choice([0.0, 0.002, 0.02]))


def test_the_graph_built_on_the_cracks_window_is_the_whole_images(monkeypatch):
    rng = np.random.default_rng(7)
    masks = [_random_crack_mask(rng) for _ in range(60)]
    assert sum(m[[0, -1]].any() or m[:, [0, -1]].any() for m in masks) >= 20  # edges too
    options = [dict(min_length_px=float(rng.choice([0.0, 10.0, 40.0])),
                    smoothing=int(rng.integers(0, 4))) for _ in masks]
    windowed = [centerline.extract(m, **kw) for m, kw in zip(masks, options)]
    monkeypatch.setattr(centerline, "_window", lambda m: (slice(0, m.shape[0]),
                                                          slice(0, m.shape[1]))
                        if m.any() else None)
    for m, kw, got in zip(masks, options, windowed):
        whole = centerline.extract(m, **kw)
        assert np.array_equal(got.nodes, whole.nodes)
        assert np.array_equal(got.component, whole.component)
        assert len(got.branches) == len(whole.branches)
        for a, b in zip(got.branches, whole.branches):
            assert (a.start, a.end) == (b.start, b.end)
            assert np.array_equal(a.path, b.path) and np.array_equal(a.width, b.width)
    assert sum(len(g.branches) for g in windowed) > 60


def test_the_window_is_the_bounding_box_with_a_margin_clipped_to_the_image():
    m = np.zeros((50, 80), bool)
    assert skeleton._window(m) is None
    m[10:20, 30:40] = True
    m[1, 78] = True
    k = skeleton._WINDOW_MARGIN_PX
    assert skeleton._window(m) == (slice(0, 20 + k), slice(30 - k, 80))


# ---- weak evidence ------------------------------------------------------------------------

def test_weak_fraction_of_a_crack_partly_below_the_threshold():
    # a probability map: one crack band strong (0.9) over cols 20-119 and weak (0.35,
    # between the hysteresis thresholds 0.3 and 0.5) over cols 120-179, kept by connectivity;
    # a second crack strong all along. Square ends lose half the 11 px width each: the first
    # centreline runs from col 25.5 to 174.5, its weak part (no strong pixel within 1 px)
    # from col 121 on.
    from skimage.filters import apply_hysteresis_threshold

    from crackfill.detect import CrackMask

    prob = np.full(SHAPE, 0.05, np.float32)
    prob[25:36, 20:120] = 0.9
    prob[25:36, 120:180] = 0.35
    prob[200:211, 50:350] = 0.8
    seg = CrackMask(prob=prob, mask=apply_hysteresis_threshold(prob, 0.3, 0.5),
                    backend="classical", threshold=0.5)
    assert seg.mask[30, 150] and not seg.strong[30, 150]
    g = centerline.extract(seg.mask, strong=seg.strong)
    comps = g.components()
    assert [round(c.length) for c in comps] == [289, 149]
    assert comps[0].weak_fraction == 0.0
    assert comps[1].weak_fraction == pytest.approx((174.5 - 120.5) / (174.5 - 25.5), abs=0.02)
    # without the evidence the graph does not claim to know
    assert centerline.extract(seg.mask).weak_fraction is None
    assert centerline.extract(seg.mask).components()[0].weak_fraction is None


def test_weak_fraction_needs_a_bool_map_of_the_masks_shape():
    m = canvas()
    m[25:36, 20:180] = True
    with pytest.raises(CrackfillError, match="strong must be a bool array of the mask's shape"):
        centerline.extract(m, strong=np.ones((10, 10), bool))
    with pytest.raises(CrackfillError, match="strong must be a bool array"):
        centerline.extract(m, strong=m.astype(np.uint8))
    assert centerline.extract(canvas(), strong=canvas() > 0).weak_fraction.shape == (0,)
