"""End to end: `crackfill run` on a small station, and what its outputs promise."""

import json

import pytest

from crackfill.cli import main

# every test shares one `crackfill run` (6-10 s)
pytestmark = pytest.mark.slow

@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    """The bench station with a 70 mm crack, a half-resolution camera and three speeds."""
    from conftest import HALF_CAMERA, SHORT_CRACK, small_station

    folder = tmp_path_factory.mktemp("small")
    station = small_station(
        folder, SHORT_CRACK,
        replace=HALF_CAMERA + (("speeds_mm_s = [6, 8, 10, 15, 20, 30, 45]",
                                "speeds_mm_s = [6, 10, 20, 30]"),))
    out = folder / "out"
    assert main(["run", str(station), "--out", str(out), "--seed", "1"]) == 0
    return out


def test_run_writes_every_promised_output(small_run):
    names = {p.name for p in small_run.iterdir()}
    assert {"fill.script", "plan.json", "report.json", "report.html", "preview.html", "waypoints.json",
            "model.json", "detection.png", "path_speed.png", "profiles.png",
            "filled_specimen.png", "fill_error.png", "fill_truth.png", "calibration.png"} <= names
    assert not [n for n in names if n.endswith(".tmp")]
    assert '<iframe src="preview.html"' in (small_run / "report.html").read_text()
    html = (small_run / "report.html").read_text()
    for figure in ("detection.png", "calibration.png", "path_speed.png", "profiles.png",
                   "fill_truth.png"):
        assert f'src="{figure}"' in html


def test_report_json_has_the_documented_keys_and_meets_the_targets(small_run):
    report = json.loads((small_run / "report.json").read_text())
    assert report["station"] == "small" and report["seed"] == 1
    assert set(report["fill"]) == {"eps_mean", "eps_std", "eps_median", "eps_signed_mean",
                                   "n_points", "coverage", "open_past_ends_mm", "truth",
                                   "rounds"}
    # the default run touches up once: the fill, then a round that ran or said why not
    fill, touch = report["fill"]["rounds"]
    assert fill["kind"] == "fill" and fill["ran"] and touch["kind"] == "touch-up"
    assert touch["ran"] or touch["note"].startswith("nothing to lay")
    assert 0.9 <= report["fill"]["coverage"] <= 1 and report["fill"]["open_past_ends_mm"] < 5
    assert set(report["fill"]["truth"]) == {
        "open_volume_fraction", "spill_mm3", "groove_volume_mm3", "eps_mean_dense",
        "eps_p95_dense", "length_found_fraction", "n_dense"}
    assert set(report["localization"]) == {"rgbd_vs_truth_rms_mm", "laser_vs_truth_rms_mm",
                                           "rgbd_vs_laser_mean_abs_mm"}
    assert set(report["localization"]["rgbd_vs_laser_mean_abs_mm"]) == {"x", "y", "z",
                                                                        "distance"}
    assert set(report["timing"]) == {"cycle_s", "ideal_cycle_s", "pipeline_s", "touch_up_s"}
    assert set(report["script"]) == {"path", "lines", "check_errors"}
    assert report["script"]["check_errors"] == 0
    assert report["fill"]["n_points"] >= 10
    assert report["fill"]["eps_mean"] < 0.2
    assert report["localization"]["laser_vs_truth_rms_mm"] < 0.3
    assert report["localization"]["rgbd_vs_truth_rms_mm"] > 1.0   # the laser had work to do
    assert report["timing"]["cycle_s"] <= 1.1 * report["timing"]["ideal_cycle_s"]
    script = (small_run / "fill.script").read_text()
    assert report["script"]["lines"] == script.count("\n")


def test_the_written_program_passes_check_and_replays_the_plan(small_run, capsys):
    from crackfill.fillplan import FillPlan

    assert main(["check", str(small_run / "fill.script")]) == 0
    plan = FillPlan.load(small_run / "plan.json")
    assert plan.station == "small" and plan.cycle_time > 0
    report = json.loads((small_run / "report.json").read_text())
    assert report["timing"]["cycle_s"] == pytest.approx(plan.cycle_time, rel=0.02)
