"""Resuming a stopped fill: `crackfill compile PLAN --from-stroke K` (issue 18, item 3).

The resumed program holds strokes K..N numbered as in the whole plan, stroke K with its own
approach and a first stroke's priming; run on the simulator after a run stopped at the start
of stroke K, what the two runs leave in the groove is what one uninterrupted run leaves.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from crackfill.extrusion import ExtrusionModel
from crackfill.cli import main
from crackfill.errors import CrackfillError
from crackfill.fillplan import FillPlan
from crackfill.plan import plan
from crackfill.refine import RefinedStroke
from crackfill.sim.station import SimStation
from crackfill.station import load_station
from crackfill.trajectory import Trajectory
from crackfill.urscript.compiler import compile_plan, compile_programs, resume_stroke
from crackfill.urscript.interpret import interpret

CENTRE = np.array([0.0, -0.7, 0.04])       # the default specimen's top face, base frame
GROOVE_AREA = 0.5 * 12e-3 * 9e-3           # its V groove, 12 mm wide and 9 mm deep
REPO = Path(__file__).resolve().parents[1]
MODEL = ExtrusionModel("flow", {"Q": 919e-9 * 1.04}, {"Q": 0.0}, 0.006, 0.030,
                       source="the simulator's true flow")


def refined(x0: float, x1: float, n: int) -> RefinedStroke:
    P = CENTRE + np.column_stack([np.linspace(x0, x1, n), np.zeros(n), np.zeros(n)])
    return RefinedStroke(P, P.copy(), np.tile([0.0, 0.0, 1.0], (n, 1)),
                         np.full(n, GROOVE_AREA), np.full(n, 0.012), np.full(n, 0.009),
                         np.ones(n, bool), ("",) * n, 0)


@pytest.fixture(scope="module")
def exact_station(tmp_path_factory):
    """The default station with a simulator that repeats itself run after run: no flow
    scatter, ripple, robot repeatability or sensor noise (only the resume differs)."""
    import shutil

    folder = tmp_path_factory.mktemp("resume")
    shutil.copytree(REPO / "stations" / "specimens", folder / "specimens")
    text = (REPO / "stations" / "ur10e_bench.toml").read_text()
    assert "flow_cv = 0.02" in text
    text = text.replace("flow_cv = 0.02", "flow_cv = 0.0")
    head = text.split("\n[sim]\n")[0]
    text = head.rstrip("\n") + ("\n\n[sim]\nrepeatability_mm = 0.0\nflow_error = 0.04\n"
                                "flow_ripple = 0.0\nnoise = false\n")
    path = folder / "exact.toml"
    path.write_text(text)
    return load_station(path)


@pytest.fixture(scope="module")
def three_strokes(exact_station) -> FillPlan:
    """Three strokes along the 160 mm groove, end to end (their joined ends get no end
    share: the next stroke lays the node)."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return plan([refined(-0.078, -0.026, 14), refined(-0.026, 0.026, 14),
                     refined(0.026, 0.078, 14)], MODEL, exact_station)


def _cut_before_stroke(trajectory: Trajectory, motion, k: int, n: int) -> Trajectory:
    """The trajectory as far as the program ran when it was stopped as stroke ``k`` began
    (its progress line ``crackfill: stroke k/n``): strokes before ``k`` were done."""
    (t_stop,) = [t for t, e in motion.events if e.name == "textmsg"
                 and e.value == f"crackfill: stroke {k}/{n}"]
    keep = trajectory.t <= t_stop
    switched = trajectory.extruder_t <= t_stop
    assert not trajectory.extruder_command([t_stop])[0]    # stopped with the extruder off
    return Trajectory(t=trajectory.t[keep], P_base_tcp=trajectory.P_base_tcp[keep],
                      extruder_t=trajectory.extruder_t[switched],
                      extruder_on=trajectory.extruder_on[switched])


@pytest.mark.parametrize("k", [2, 3])
def test_a_resumed_fill_lays_what_an_uninterrupted_one_lays(exact_station, three_strokes, k):
    station, fill = exact_station, three_strokes
    n = len(fill.strokes)
    whole_text = compile_plan(fill, station=station)
    whole, motion = interpret(whole_text, station=station, filename="fill.script")

    once = SimStation(station, rng=np.random.default_rng(0))
    once.execute(whole)
    expected = once.truth_fill().summary()

    stopped = SimStation(station, rng=np.random.default_rng(0))
    stopped.execute(_cut_before_stroke(whole, motion, k, n))
    partial = stopped.truth_fill().summary()
    assert partial["open_volume_fraction"] > expected["open_volume_fraction"] + 0.2

    resumed_text = compile_plan(fill, station=station, from_stroke=k,
                                first_dwell_extra=station.plan.first_dwell_extra)
    resumed, _ = interpret(resumed_text, station=station, filename="resume.script")
    stopped.execute(resumed)
    got = stopped.truth_fill().summary()

    # the same groove volume filled, the same Eq. 11 error along the whole groove
    assert got["open_volume_fraction"] == pytest.approx(expected["open_volume_fraction"],
                                                        abs=0.005)
    assert got["eps_mean_dense"] == pytest.approx(expected["eps_mean_dense"], abs=0.005)
    assert got["eps_p95_dense"] == pytest.approx(expected["eps_p95_dense"], abs=0.02)
    assert got["length_found_fraction"] == pytest.approx(expected["length_found_fraction"],
                                                         abs=0.01)
    # every stroke's bead laid exactly once: the extruder ran as long in total
    on = [np.diff(tr.extruder_t)[tr.extruder_on[:-1]].sum() for tr in (whole, resumed)]
    before = _cut_before_stroke(whole, motion, k, n)
    on_before = np.diff(before.extruder_t)[before.extruder_on[:-1]].sum()
    assert on_before + on[1] == pytest.approx(on[0], rel=1e-6)
    assert expected["open_volume_fraction"] < 0.1               # and the fill is a fill


def test_the_resumed_program_holds_strokes_k_to_n_numbered_as_in_the_plan(three_strokes):
    fill = three_strokes
    text = compile_plan(fill, from_stroke=2)
    assert re.findall(r'textmsg\("crackfill: stroke (\d+)/3"\)', text) == ["2", "3"]
    assert 'textmsg("crackfill: plan ' + fill.digest() + ', strokes 2-3 of 3")' in text
    assert "# resumed at stroke 2 of 3 (crackfill compile --from-stroke 2): strokes 1-1 " \
           "were filled by an earlier run" in text
    # stroke 2's block is the whole program's, statement for statement (no extra dwell)
    whole = compile_plan(fill)
    block = whole[whole.index("  # == stroke 2/3"):whole.index("  # -- finish")]
    assert block in text
    # from stroke 1 it is the whole program, byte for byte
    assert compile_plan(fill, from_stroke=1) == whole
    assert compile_programs(fill, from_stroke=1, first_dwell_extra=0.3) == [whole]


def test_stroke_k_primes_as_a_first_stroke(three_strokes):
    fill = three_strokes
    own = fill.strokes[2].dwell
    text = compile_plan(fill, from_stroke=3, first_dwell_extra=0.25)
    block = text[text.index("  # == stroke 3/3"):]
    # on during the descent, lead s before point 0: the wait there is the rest of the dwell
    lead = fill.strokes[2].lead
    dwell = re.search(r"extruder_on\(\)\n(?:  movel\([^\n]*\)\n)?  sleep\(([0-9.]+)\)", block)
    assert float(dwell.group(1)) == pytest.approx(own + 0.25 - lead, abs=5e-4)
    assert f"dwell {own + 0.25:.3f} s = its {own:.3f} s + first_dwell_extra 0.250 s" in text
    # the approach of stroke 3: its movej, then the descent to its first point
    assert resume_stroke(fill, 3, 0.25).q_approach is fill.strokes[2].q_approach
    assert resume_stroke(fill, 1, 0.25) is fill.strokes[0]       # stroke 1 has it already


@pytest.mark.parametrize("k", [0, 4, -1, True])
def test_a_stroke_outside_the_plan_is_refused(three_strokes, k):
    with pytest.raises(CrackfillError, match=r"--from-stroke .*strokes 1\.\.3"):
        compile_plan(three_strokes, from_stroke=k)


def test_split_parts_of_a_resumed_plan_keep_the_plan_numbers(three_strokes):
    texts = compile_programs(three_strokes, from_stroke=2, max_motion_statements=8)
    assert len(texts) == 2
    assert ", strokes 2-2 of 3\")" in texts[0] and ", strokes 3-3 of 3\")" in texts[1]
    assert all("# resumed at stroke 2 of 3" in t for t in texts)


def test_compile_from_stroke_on_the_command_line(tmp_path, capsys, exact_station,
                                                 three_strokes):
    plan_path = three_strokes.save(tmp_path / "plan.json")
    station = str(exact_station.source)
    out = tmp_path / "resume.script"
    assert main(["compile", str(plan_path), "-o", str(out), "--from-stroke", "3",
                 "--station", station]) == 0
    printed = capsys.readouterr().out
    assert "resumed at stroke 3 of 3" in printed and "strokes 1-2 are left out" in printed
    assert re.findall(r'textmsg\("crackfill: stroke (\d+)/3"\)', out.read_text()) == ["3"]
    assert main(["compile", str(plan_path), "-o", str(out), "--from-stroke", "5",
                 "--station", station]) == 1
    assert "--from-stroke 5: the plan has strokes 1..3" in capsys.readouterr().err
