"""The side-by-side bench's bookkeeping: ratios and tables from run rows."""

import json
import math

import numpy as np
import pytest
from conftest import SHORT_CRACK, small_station

from crackfill import compare
from crackfill.cli import main
from crackfill.compare import (CRACKFILL, PAPER, TOUCH_UP, _groups, _methods, _summary, table2,
                               table3)
from crackfill.errors import CrackfillError, NothingToFill
from crackfill.extrusion import ExtrusionModel
from crackfill.sim.station import SimStation
from crackfill.station import load_station
from crackfill.workflow import run_workflow


def row(specimen, seed, method, eps, cycle, error=None, open_fraction=0.01):
    base = {"specimen": specimen, "seed": seed, "method": method}
    if error:
        return base | {"eps_mean": None, "eps_median": None, "eps_std": None, "cycle_s": None,
                       "laser_vs_truth_rms_mm": None, "truth": None, "error": error}
    return base | {"eps_mean": eps, "eps_median": eps, "eps_std": 0.1, "cycle_s": cycle,
                   "laser_vs_truth_rms_mm": 0.02,
                   "truth": {"open_volume_fraction": open_fraction, "eps_mean_dense": 2 * eps},
                   "rgbd_vs_laser_mean_abs_mm": {"x": 1.0, "y": 2.0, "z": 3.0, "distance": 4.0}}


def test_worst_ratios_are_taken_over_specimens_of_seed_means():
    runs = [row("a", 0, CRACKFILL, 0.05, 20, open_fraction=0.10),
            row("a", 1, CRACKFILL, 0.07, 22, open_fraction=0.20),
            row("a", 0, PAPER, 0.30, 25, open_fraction=0.5), row("a", 1, PAPER, 0.30, 25),
            row("b", 0, CRACKFILL, 0.10, 30), row("b", 0, PAPER, 0.20, 24)]
    summary = _summary(runs)
    # the truth's worst figures are crackfill's, seed means, worst specimen
    assert summary["open_volume_fraction_worst"] == pytest.approx(0.15)      # specimen a
    assert summary["eps_mean_dense_worst"] == pytest.approx(0.20)            # specimen b
    assert summary["per_specimen"]["a"]["eps_ratio"] == pytest.approx(0.2)
    assert summary["eps_ratio_worst"] == pytest.approx(0.5)          # specimen b
    assert summary["cycle_ratio_worst"] == pytest.approx(30 / 24)
    assert summary["failed_runs"] == 0
    text = table2({"runs": runs})
    # a method that did not run gets no row
    assert "crackfill adaptive" in text and "paper 6 mm/s" not in text
    assert "1.00   2.00   3.00   4.00" in table3({"runs": runs})


def test_a_failed_paper_run_is_not_hidden_in_the_ratio():
    runs = [row("a", 0, CRACKFILL, 0.05, 20), row("a", 0, PAPER, None, None, error="x")]
    summary = _summary(runs)
    assert summary["eps_ratio_worst"] is None and summary["failed_runs"] == 1
    assert math.isnan(summary["per_specimen"]["a"]["eps_ratio"])
    assert "(every run failed)" in table3({"runs": runs})


def test_a_run_a_setting_left_with_nothing_to_fill_is_skipped_not_failed():
    head = {"specimen": "h", "seed": 0, "method": CRACKFILL}
    skipped = compare._failed_row(head, NothingToFill("plan: every chosen crack is a hairline"))
    failed = compare._failed_row(head, CrackfillError("laser: no crack under the line"))
    assert "error" not in skipped and skipped["skipped"].startswith("plan: every chosen")
    assert failed["error"].startswith("laser:") and "skipped" not in failed
    runs = [row("a", 0, CRACKFILL, 0.05, 20), row("a", 0, PAPER, 0.10, 22), skipped,
            dict(skipped, method=PAPER)]
    summary = _summary(runs)
    # the hairline specimen is not a worst case, nor a failure, and it is counted
    assert summary["failed_runs"] == 0 and summary["skipped_runs"] == 2
    assert summary["eps_ratio_worst"] == pytest.approx(0.5)
    assert summary["open_volume_fraction_worst"] == pytest.approx(0.01)
    assert summary["per_specimen"]["h"] == {"skipped": skipped["skipped"]}
    assert "skipped (1 runs): plan: every chosen crack is a hairline" in table2({"runs": runs})
    assert compare._row_line(skipped).endswith("skipped: plan: every chosen crack is a hairline")
    # a failed run among them still makes the ratio unknown
    assert _summary(runs + [failed])["failed_runs"] == 1


def test_the_speed_bench_and_the_comparison_keep_their_options_apart(capsys, tmp_path):
    assert main(["bench", "--seeds", "2"]) == 1
    assert "add --out DIR" in capsys.readouterr().err
    assert main(["bench", "--methods", "crackfill"]) == 1
    assert "add --out DIR" in capsys.readouterr().err
    assert main(["bench", "--jobs", "2"]) == 1
    assert "--jobs belong to the method comparison: add --out DIR" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exited:
        main(["bench", "--out", str(tmp_path), "--jobs", "0"])
    assert exited.value.code == 2
    assert "--jobs: '0': give a whole number of processes" in capsys.readouterr().err
    assert main(["bench", "--out", str(tmp_path), "--only", "laser"]) == 1
    assert "leave out --out" in capsys.readouterr().err
    assert main(["bench", "--out", str(tmp_path), "--specimens", str(tmp_path / "none")]) == 1
    assert "not a folder of specimen files" in capsys.readouterr().err


def test_the_touch_up_rows_give_their_worst_run():
    def touched(seed, open_fraction, cycle):
        return row("a", seed, TOUCH_UP, 0.05, cycle, open_fraction=open_fraction) | {
            "ideal_cycle_s": 20.0}

    runs = [row("a", 0, CRACKFILL, 0.05, 20), row("a", 0, PAPER, 0.30, 25),
            touched(0, 0.004, 22.0), touched(1, 0.002, 25.0)]
    summary = _summary(runs)
    assert summary["touch_up_open_volume_fraction_worst"] == pytest.approx(0.004)
    assert summary["touch_up_eps_mean_dense_worst"] == pytest.approx(0.10)
    assert summary["touch_up_cycle_over_ideal_worst"] == pytest.approx(1.25)
    assert _summary(runs[:2])["touch_up_open_volume_fraction_worst"] is None


def test_a_method_that_did_not_run_gets_no_row_in_table3():
    text = table3({"runs": [row("a", 0, CRACKFILL, 0.05, 20)]})
    assert "crackfill adaptive" in text and "paper adaptive" not in text


def test_method_groups_choose_the_runs():
    assert [m[0] for m in _methods(("crackfill",))] == [CRACKFILL]
    assert [m[0] for m in _methods(("paper",))] == [PAPER]
    assert [m[0] for m in _methods(("touch-up",))] == [TOUCH_UP]
    assert len(_methods(("paper-fixed",))) == 5 and len(_methods()) == 8


def test_the_runs_of_one_method_are_grouped_to_share_the_stages_before_the_plan():
    assert _groups(_methods()) == [(0, 2), (2, 8)]          # crackfill's two; the paper's six
    assert _groups(_methods(("crackfill", "paper-fixed"))) == [(0, 1), (1, 6)]
    assert _groups(_methods(("paper",))) == [(0, 1)]


def test_speeds_finished_from_one_run_up_to_the_plan_give_the_rows_of_runs_from_the_start(
        tmp_path):
    path = small_station(tmp_path, SHORT_CRACK)
    station = load_station(path)
    # a model as calibrated (its rows are only read by the paper's adaptive speeds)
    model = ExtrusionModel("flow", {"Q": 919e-9}, {"Q": 0.0}, 0.006, 0.030, source="given")
    runs = [("paper 10 mm/s", "paper", 0.010, 0), ("paper 20 mm/s", "paper", 0.020, 0)]
    prepared = compare._prepare(str(path), tmp_path / "small_specimen.toml", 1, "paper", model)
    sim = prepared[0].result.sim
    state = sim.rng.bit_generator.state
    shared = [compare._finish(prepared, "small_specimen", 1, run) for run in runs]
    # each finish filled a copy's simulator and drew from a copy's random state
    assert sim.rng.bit_generator.state == state and sim.surface is sim.pristine
    assert not sim.deposits and prepared[0].result.plan is None
    alone = []
    for label, method, speed, _ in runs:
        with compare._kept_warnings() as caught:
            result = run_workflow(station, seed=1, speed=speed, method=method, model=model,
                                  sim=SimStation(station, rng=np.random.default_rng(1)),
                                  progress=None)
        alone.append(compare._row({"specimen": "small_specimen", "seed": 1, "method": label},
                                  caught, result))
    assert json.dumps(shared) == json.dumps(alone)
    assert alone[0]["cycle_s"] > alone[1]["cycle_s"] and not alone[0].get("error")



def test_specimens_are_chosen_by_folder_file_or_shipped_name(tmp_path):
    from crackfill import resources
    from crackfill.compare import specimen_files

    shipped = specimen_files()
    assert [p.stem for p in shipped] == sorted(p.stem for p in shipped)
    assert "calibration_plate" not in {p.stem for p in shipped} and len(shipped) == 7
    own = tmp_path / "mine.toml"
    own.write_text((resources.specimens_dir() / "vertical.toml").read_text())
    chosen = specimen_files(["y_branch", str(own), "y_branch", str(tmp_path)])
    assert chosen == [resources.specimens_dir() / "y_branch.toml", own]
    with pytest.raises(CrackfillError, match="nope: no such specimen file.*shipped specimens"):
        specimen_files(["nope"])
    with pytest.raises(CrackfillError, match="none: not a folder of specimen files"):
        specimen_files([str(tmp_path / "none")])
    (tmp_path / "empty").mkdir()
    with pytest.raises(CrackfillError, match="empty: no specimen files"):
        specimen_files([str(tmp_path / "empty")])


def test_jobs_must_be_a_whole_number_of_processes():
    from crackfill.compare import compare

    for jobs in (0, 1.5, True):
        with pytest.raises(CrackfillError, match="jobs = .*whole number of processes >= 1"):
            compare(["y_branch"], [0], jobs=jobs)


def test_progress_lines_count_the_runs_and_the_time_left():
    from crackfill import compare

    lines = []
    clock = compare._Progress(4, lines.append)
    ticks = iter([0.0, 30.0, 150.0])
    clock._clock = lambda: next(ticks)
    clock.start = clock._clock()
    clock.done(row("a", 0, CRACKFILL, 0.05, 20))
    clock.done(row("a", 1, CRACKFILL, None, None, error="no crack found"))
    assert lines[0].startswith("[1/4] a ") and lines[0].endswith("(30 s in, about 1:30 left)")
    assert lines[1].startswith("[2/4] a ") and "failed: no crack found" in lines[1]
    assert lines[1].endswith("(2:30 in, about 2:30 left)")


@pytest.mark.slow
def test_two_processes_write_the_same_bench_json_as_one():
    import json

    from crackfill.compare import compare

    lines = {1: [], 2: []}
    # two processes first, so that they calibrate (one process then reads the cache)
    benches = {jobs: compare(["straight_horizontal"], [0, 1], methods=("crackfill",),
                             jobs=jobs, progress=lines[jobs].append) for jobs in (2, 1)}
    assert json.dumps(benches[1]) == json.dumps(benches[2])
    assert [r["seed"] for r in benches[2]["runs"]] == [0, 1]
    assert benches[2]["summary"]["failed_runs"] == 0
    for jobs in (1, 2):
        assert [line[:5] for line in lines[jobs]] == ["[1/2]", "[2/2]"]
        assert lines[jobs][-1].endswith("about 0 s left)")


@pytest.mark.slow
def test_two_processes_share_the_stages_before_the_plan_as_one_does(tmp_path):
    path = small_station(tmp_path, SHORT_CRACK)
    lines = {1: [], 2: []}
    benches = {jobs: compare.compare([tmp_path / "small_specimen.toml"], [0], station=str(path),
                                     methods=("crackfill", "paper-fixed"), jobs=jobs,
                                     progress=lines[jobs].append) for jobs in (2, 1)}
    assert json.dumps(benches[1]) == json.dumps(benches[2])
    assert [r["method"] for r in benches[2]["runs"]] == [m[0] for m in _methods(
        ("crackfill", "paper-fixed"))]
    assert benches[2]["summary"]["failed_runs"] == 0
    for jobs in (1, 2):                     # a line per run as it finishes
        assert [line[:5] for line in lines[jobs]] == [f"[{k}/6]" for k in range(1, 7)]
