"""The touch-up from the re-scan (crackfill.touchup, crackfill run --touch-up): what it lays,
what it leaves and why, and a clogged stroke brought within tolerance by one round."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import small_station
from crackfill.extrusion import ExtrusionModel
from crackfill.refine import RefinedStroke
from crackfill.station import load_station
from crackfill.touchup import select
from crackfill.validate import FillErrors
from crackfill.workflow import run_workflow


def _model() -> ExtrusionModel:
    """A constant-flow model near the simulated paste's: 21 mm^2 at 45 mm/s."""
    return ExtrusionModel("flow", {"Q": 951.7e-9}, {"Q": 0.0}, 0.006, 0.045)


def _line(n: int = 11, spacing: float = 0.005) -> RefinedStroke:
    points = np.column_stack([np.arange(n) * spacing, np.zeros(n), np.zeros(n)])
    return RefinedStroke(points, points.copy(), np.tile([0.0, 0.0, 1.0], (n, 1)),
                         np.full(n, 40e-6), np.full(n, 8e-3), np.full(n, 6e-3),
                         np.ones(n, bool), ("",) * n, 0)


def _fill(stroke: RefinedStroke, below, above=None, centre=None) -> FillErrors:
    n = len(stroke.points)
    below = np.asarray(below, dtype=float)
    above = np.zeros(n) if above is None else np.asarray(above, dtype=float)
    pre = stroke.area
    return FillErrors(stroke.points, pre, below, above, (below + above) / pre,
                      (above - below) / pre, ("",) * n,
                      np.zeros(n) if centre is None else np.asarray(centre, dtype=float))


def test_an_open_stretch_becomes_one_stroke_reaching_half_way_to_its_neighbours():
    station, stroke = load_station(), _line()
    below = np.zeros(11)
    below[3:6] = 30e-6                                    # 75 % of 40 mm^2 still open
    sel = select([stroke], _fill(stroke, below), _model(), station)
    assert sel.spans == [(0, 3, 6)] and sel.n_open == 3 and sel.n_touched == 3
    (touch,) = sel.strokes
    np.testing.assert_allclose(touch.points[:, 0], [0.0125, 0.015, 0.02, 0.025, 0.0275])
    np.testing.assert_allclose(touch.area, 30e-6)
    assert not any(sel.skipped.values())


def test_level_and_overfilled_points_get_nothing_and_small_or_risky_ones_are_said():
    station, stroke = load_station(), _line()
    below, above = np.zeros(11), np.zeros(11)
    below[1] = 1.5e-6            # within the 5 % tolerance of 40 mm^2 (2 mm^2): level
    below[3] = 8e-6              # open, but less than half the 21 mm^2 bead: would overfill
    below[6] = 30e-6             # open, next to an overfilled point
    above[7] = 20e-6
    below[9] = 30e-6             # open beside the point (another groove on its line)
    centre = np.zeros(11)
    centre[9] = 0.012
    fill = _fill(stroke, below, above, centre)
    fill.post_below[10] = np.nan                        # a re-scan that failed
    sel = select([stroke], fill, _model(), station)
    assert sel.strokes == [] and sel.n_open == 3
    assert sel.skipped["small"] == [(0, 3)]
    assert sel.skipped["beside_overfill"] == [(0, 6)]
    assert sel.skipped["beside"] == [(0, 9)]
    assert sel.skipped["not_measured"] == [(0, 10)]
    assert "would overfill" in sel.describe() and "0 touched up" in sel.describe()


def test_the_share_of_a_node_is_what_a_point_gets():
    station, stroke = load_station(), _line()
    stroke = RefinedStroke(**{**stroke.__dict__, "share": np.r_[np.ones(8), 0.3, 0.3, 0.3]})
    below = np.full(11, 30e-6)
    sel = select([stroke], _fill(stroke, below), _model(), station)
    # 9 mm^2 at the shared points is less than half the smallest bead (21 mm^2): said
    assert sel.spans == [(0, 0, 8)] and sel.skipped["small"] == [(0, 8), (0, 9), (0, 10)]


def test_a_stretch_the_planner_refuses_is_left_out_and_said():
    from crackfill.plan import PlanWarning
    from crackfill.touchup import plan_touch_up

    station, stroke = load_station(), _line()        # at the robot's base: out of the cell
    below = np.zeros(11)
    below[3:6] = 30e-6
    sel = select([stroke], _fill(stroke, below), _model(), station)
    with pytest.warns(PlanWarning, match="touch-up of stroke 0 points 3-5"):
        result, kept = plan_touch_up(sel, [stroke], _model(), station)
    assert result is None and kept.strokes == []
    assert kept.skipped["not_plannable"] == [(0, 3), (0, 4), (0, 5)]
    assert "the planner refused" in kept.describe()


#: Two straight V grooves side by side, each its own crack: two strokes.
TWO_CRACKS = '''name = "two"
[block]
size_mm = [200, 160, 40]
[[crack]]
id = "upper"
centerline_mm = [[-45, 25], [45, 25]]
shape = "V"
width_mm = 8
depth_mm = 7
[[crack]]
id = "lower"
centerline_mm = [[-45, -25], [45, -25]]
shape = "V"
width_mm = 8
depth_mm = 7
'''


@pytest.mark.slow
def test_one_round_brings_a_clogged_stroke_within_tolerance_and_leaves_the_other(tmp_path):
    path = small_station(tmp_path, TWO_CRACKS)
    text = path.read_text() + "starve_stroke = 1\nstarve_flow = 0.35\n"   # [sim] is last
    path.write_text(text)
    station = load_station(path)
    result = run_workflow(station, seed=0, touch_up=1, progress=None)
    fill, touch = result.rounds
    assert len(fill.plan.strokes) == 2 and touch.ran
    # which refined stroke the clogged second plan stroke laid
    second = fill.plan.strokes[1].points
    clogged = int(np.argmin([np.min(np.linalg.norm(r.points[:, None] - second[None], axis=2))
                             for r in result.refined]))
    n = [len(r.points) for r in result.refined]
    parts = np.split(np.arange(sum(n)), np.cumsum(n)[:-1])
    tol = station.plan.touch_up_tolerance
    before = fill.fill.post_below[parts[clogged]] / fill.fill.pre_area[parts[clogged]]
    assert np.nanmedian(before) > 0.4                 # the clog left most of it open
    # the touch-up lays along the clogged stroke only
    assert {k for k, _, _ in touch.selection.spans} == {clogged}
    after = touch.fill.post_below[parts[clogged]] / touch.fill.pre_area[parts[clogged]]
    inner = after[2:-2]                               # its end points meet the tips' walls
    assert np.mean(inner <= tol) >= 0.9, np.round(after, 3)
    assert abs(np.nanmean(touch.fill.eps_signed[parts[clogged]])) < 0.1
    # the other stroke is as the fill left it
    other = parts[1 - clogged]
    np.testing.assert_allclose(touch.fill.eps[other], fill.fill.eps[other], atol=0.02)
    # the report keeps both rounds and the total cycle
    rounds = [r.summary() for r in result.rounds]
    assert [r["kind"] for r in rounds] == ["fill", "touch-up"]
    assert rounds[1]["open_volume_fraction"] < rounds[0]["open_volume_fraction"] / 5
    assert result.timing["cycle_s"] == pytest.approx(rounds[0]["cycle_s"] + rounds[1]["cycle_s"])
    # what crackfill run writes of it: the touch-up's program and plan, the rounds' table
    from crackfill.report.run_report import write_run

    out = tmp_path / "out"
    write_run(result, out)
    assert (out / "touch_up_1.script").read_text() == touch.script
    assert (out / "touch_up_1.plan.json").exists()
    html = (out / "report.html").read_text()
    assert "Rounds: the fill and its touch-ups" in html and "touch-up 1" in html


def _recorded_line(station, n: int = 9) -> RefinedStroke:
    """A line of waypoints on the default station's specimen top face, 5 mm apart."""
    from crackfill import geometry

    T = station.specimen.T_base_specimen
    local = np.column_stack([np.linspace(-20e-3, 20e-3, n), np.zeros(n), np.zeros(n)])
    points = geometry.apply(T, local)
    return RefinedStroke(points, points.copy(), np.tile(T[:3, 2], (n, 1)), np.full(n, 40e-6),
                         np.full(n, 10e-3), np.full(n, 8e-3), np.ones(n, bool), ("",) * n, 0)


def _write_scans(folder, n: int, open_points=()):
    """stroke_0.csv: a level profile at every point but ``open_points``, where a 12 x 6 mm V
    (36 mm^2) is still open."""
    x = np.linspace(-50.0, 50.0, 512)
    rows = ["profile,x_mm,z_mm"]
    for i in range(n):
        dip = 6.0 * np.clip(1 - np.abs(x) / 6.0, 0, None) if i in open_points else 0 * x
        rows += [f"{i},{a:.4f},{150 + b:.4f}" for a, b in zip(x, dip)]
    folder.mkdir()
    (folder / "stroke_0.csv").write_text("\n".join(rows) + "\n")


def test_touch_up_command_from_recorded_rescans(tmp_path, capsys):
    from crackfill.cli import main
    from crackfill.fillplan import FillPlan
    from crackfill.refine import save_waypoints

    station = load_station()
    stroke = _recorded_line(station)
    waypoints = save_waypoints(tmp_path / "waypoints.json", [stroke], station=station.name)
    model = _model().save(tmp_path / "model.json")
    assert main(["touch-up", "--waypoints", str(waypoints), "--scan-poses",
                 str(tmp_path / "poses.csv")]) == 0
    assert "9 re-scan poses" in capsys.readouterr().out
    _write_scans(tmp_path / "level", 9)
    out_plan = tmp_path / "touch.json"
    assert main(["touch-up", str(tmp_path / "level"), "--waypoints", str(waypoints),
                 "--model", str(model), "-o", str(out_plan)]) == 0
    assert "nothing to touch up" in capsys.readouterr().out and not out_plan.exists()
    _write_scans(tmp_path / "open", 9, open_points=range(3, 7))
    assert main(["touch-up", str(tmp_path / "open"), "--waypoints", str(waypoints),
                 "--model", str(model), "-o", str(out_plan)]) == 0
    out = capsys.readouterr().out
    assert "4 of 9 points open; 4 touched up in 1 stroke(s)" in out, out
    (laid,) = FillPlan.load(out_plan).strokes
    # from half way before point 3 to half way after point 6
    span = np.linalg.norm(laid.points[-1] - laid.points[0])
    assert span == pytest.approx(0.020, abs=1e-4)


def test_touch_up_command_says_what_it_needs(tmp_path, capsys):
    from crackfill.cli import main

    assert main(["touch-up", "--waypoints", str(tmp_path / "w.json")]) == 1
    assert "give POST_SCANS" in capsys.readouterr().err
    assert main(["touch-up", str(tmp_path), "--waypoints", str(tmp_path / "w.json")]) == 1
    assert "POST_SCANS needs --model MODEL.json and -o PLAN.json" in capsys.readouterr().err


@pytest.mark.slow
def test_a_refused_touch_up_ends_the_rounds_and_the_run_is_reported(tmp_path, monkeypatch):
    from conftest import SHORT_CRACK
    from crackfill import touchup
    from crackfill.errors import CrackfillError, CrackfillWarning
    from crackfill.report.run_report import write_run

    def refuse(*args, **kwargs):
        raise CrackfillError("touch-up stroke 0 point 2: out of reach")

    monkeypatch.setattr(touchup, "plan_touch_up", refuse)
    station = load_station(small_station(tmp_path, SHORT_CRACK))
    with pytest.warns(CrackfillWarning, match="touch-up 1: touch-up stroke 0 point 2"):
        result = run_workflow(station, seed=0, touch_up=2, progress=None)
    fill, refused = result.rounds
    assert fill.ran and not refused.ran and refused.note.startswith("refused: ")
    assert result.fill is fill.fill and result.timing["touch_up_s"] == 0.0
    write_run(result, tmp_path / "out")
    assert "refused: touch-up stroke 0 point 2" in (tmp_path / "out" / "report.html").read_text()
