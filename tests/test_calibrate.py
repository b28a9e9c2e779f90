"""Extrusion calibration: the fits, the strip procedure on the simulated station, recorded
profiles, the command and the robot program."""

from __future__ import annotations

import dataclasses
import json
import math
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from crackfill import calibrate as cal
from crackfill import strips as calstrips
from crackfill.calibrate import fit, fit_models
from crackfill.cli import main
from crackfill.errors import CrackfillError
from crackfill.extrusion import CalibrationRow, ExtrusionModel
from crackfill.sim import calibration as sim_calibration
from crackfill.sim.calibration import plate_station
from crackfill.sim.station import SimStation
from crackfill.station import load_station
from crackfill.urscript.interpret import interpret

#: The paper's Table 1 (speed mm/s, mean area mm^2, std mm^2).
PAPER = [(6, 165.764, 18.44), (8, 111.977, 10.807), (10, 91.448, 8.111), (15, 63.561, 7.003),
         (20, 41.713, 7.936)]


def rows_mm(data, n=10):
    return [CalibrationRow(v * 1e-3, a * 1e-6, s * 1e-6, n) for v, a, s in data]


# --------------------------------------------------------------------------------------------
# Fitting


def test_exact_continuity_rows_give_their_flow_in_both_models():
    Q = 919e-9
    rows = [CalibrationRow(v, Q / v, 0.0, 11) for v in (0.006, 0.008, 0.010, 0.015, 0.020)]
    result = fit_models(rows, source="exact")
    flow = result.models["flow"]
    assert flow.params["Q"] == pytest.approx(Q, rel=1e-12)
    power = result.models["power"]
    assert power.params["p"] == pytest.approx(1.0, abs=1e-9)
    assert power.area(0.012) == pytest.approx(Q / 0.012, rel=1e-9)
    assert flow.v_min == 0.006 and flow.v_max == 0.020 and flow.source == "exact"
    assert flow.rows == tuple(rows)


def test_the_paper_table_prefers_the_power_law():
    result = fit_models(rows_mm(PAPER))
    model = result.chosen
    assert model.kind == "power" and result.alternative.kind == "flow"
    assert result.stderr["power"] < result.stderr["flow"]
    # the paper fits A = 1143 v^-1.093 with residuals up to 5.8 mm^2
    d = model.to_dict()
    assert abs(d["params"]["p"] - 1.093) < d["param_std"]["p"]
    assert np.abs(result.residuals["power"]).max() * 1e6 < 6.5
    assert model.residual_rms == pytest.approx(
        math.sqrt(np.mean(result.residuals["power"] ** 2)))
    # residuals are measured - model, at the rows
    v = np.array([r.speed for r in result.rows])
    A = np.array([r.area_mean for r in result.rows])
    np.testing.assert_allclose(result.residuals["power"], A - model.area(v))
    np.testing.assert_allclose(result.residuals["flow"], A - result.alternative.area(v))
    # the flow law's Q is the geometric mean of Table 1's A*v (917 mm^3/s: 968 at 6 mm/s to
    # 866 at 20 mm/s)
    assert result.alternative.params["Q"] == pytest.approx(np.exp(np.mean(np.log(A * v))))
    assert result.alternative.params["Q"] * 1e9 == pytest.approx(917, abs=1)
    # the paper's own fit, reproduced: A = 1143 v^-1.093
    assert d["params"]["c_mm2"] == pytest.approx(1143, abs=1)
    assert d["params"]["p"] == pytest.approx(1.093, abs=5e-4)
    assert "power law" in result.note and "dof" in result.note


def test_flow_law_data_with_little_noise_keep_the_flow_law():
    Q = 900e-9
    wobble = [+0.004, -0.004, +0.004, -0.004, +0.004]        # no trend with speed
    rows = [CalibrationRow(v, Q / v * (1 + w), 1e-6, 10)
            for v, w in zip((0.006, 0.008, 0.010, 0.015, 0.020), wobble)]
    result = fit_models(rows)
    assert result.chosen.kind == "flow"
    assert result.chosen.params["Q"] == pytest.approx(Q, rel=0.004)
    assert 0 < result.chosen.param_std["Q"] < 0.01 * Q
    assert fit(rows).kind == "flow"


@settings(max_examples=60, deadline=None)
@given(Q_mm3_s=st.floats(300, 2000), noise=st.floats(0.0, 0.02),
       speeds=st.lists(st.floats(4, 30), min_size=2, max_size=6, unique=True),
       seed=st.integers(0, 2 ** 16))
def test_flow_fit_stays_within_the_noise_of_the_flow(Q_mm3_s, noise, speeds, seed):
    speeds = sorted(speeds)
    if min(b / a for a, b in zip(speeds[:-1], speeds[1:])) < 1.2:
        speeds = [speeds[0] * 1.3 ** k for k in range(len(speeds))]    # clearly apart
    rng = np.random.default_rng(seed)
    Q = Q_mm3_s * 1e-9
    rows = [CalibrationRow(v * 1e-3, Q / (v * 1e-3) * (1 + rng.uniform(-noise, noise)), 0.0, 5)
            for v in speeds]
    result = fit_models(rows)
    # Q is a weighted mean of the rows' A*v, each within the noise of Q
    assert abs(result.models["flow"].params["Q"] / Q - 1) <= noise + 1e-12
    assert (result.alternative is None) == (len(speeds) < 3)


@settings(max_examples=60, deadline=None)
@given(c_mm=st.floats(300, 3000), p=st.floats(0.7, 1.4), noise=st.floats(0.0, 0.01),
       n=st.integers(3, 6), seed=st.integers(0, 2 ** 16))
def test_power_fit_recovers_its_exponent(c_mm, p, noise, n, seed):
    rng = np.random.default_rng(seed)
    v_mm = np.geomspace(5.0, 25.0, n)
    A_mm = c_mm * v_mm ** -p * (1 + rng.uniform(-noise, noise, n))
    rows = [CalibrationRow(v * 1e-3, a * 1e-6, 0.0, 5) for v, a in zip(v_mm, A_mm)]
    power = fit_models(rows).models["power"]
    assert power.params["p"] == pytest.approx(p, abs=0.05)
    # the curve stays within the noise of the truth over the calibrated range
    grid = np.linspace(5e-3, 25e-3, 9)
    truth = c_mm * 1e-6 * (grid * 1e3) ** -p
    assert np.all(np.abs(power.area(grid) / truth - 1) <= 3 * noise + 1e-9)
    std = power.to_dict()["param_std"]
    assert np.isfinite(std["c_mm2"]) and std["c_mm2"] >= 0 and std["p"] >= 0


def test_area_that_does_not_fall_with_speed_is_refused_naming_the_speeds():
    data = [(6, 160, 2), (10, 90, 2), (15, 95, 2), (20, 45, 2)]
    with pytest.raises(CrackfillError, match=r"10 mm/s.*15 mm/s|does not fall"):
        fit_models(rows_mm(data), source="table.csv")
    with pytest.raises(CrackfillError) as info:
        fit_models(rows_mm(data), source="table.csv")
    message = str(info.value)
    assert "table.csv" in message and "10 mm/s" in message and "15 mm/s" in message
    # equal areas at two speeds do not fall either
    with pytest.raises(CrackfillError, match="does not fall"):
        fit_models(rows_mm([(6, 100, 1), (8, 100, 1), (10, 80, 1)]))


def test_too_few_speeds_and_bad_rows_are_refused():
    with pytest.raises(CrackfillError, match="at least 2 speeds"):
        fit_models(rows_mm([(10, 90, 1)]))
    with pytest.raises(CrackfillError, match="at least 2 speeds"):
        fit_models(rows_mm([(10, 90, 1), (10, 91, 1)]))     # one speed twice
    with pytest.raises(CrackfillError, match="row 2.*speed"):
        fit_models([CalibrationRow(0.006, 1e-4, 0, 3), CalibrationRow(-0.01, 5e-5, 0, 3)])
    with pytest.raises(CrackfillError, match="mean area"):
        fit_models([CalibrationRow(0.006, 1e-4, 0, 3), CalibrationRow(0.01, 0.0, 0, 3)])
    with pytest.raises(CrackfillError, match="n = 0"):
        fit_models([CalibrationRow(0.006, 1e-4, 0, 3), CalibrationRow(0.01, 5e-5, 0, 0)])
    with pytest.raises(CrackfillError, match="finite"):
        fit_models([CalibrationRow(0.006, float("nan"), 0, 3), CalibrationRow(0.01, 5e-5, 0, 3)])


def test_two_speeds_fit_the_flow_law_only():
    result = fit_models(rows_mm([(6, 150, 1), (12, 76, 1)]))
    assert result.chosen.kind == "flow" and result.alternative is None
    assert "at least 3" in result.note


def test_rows_of_one_speed_are_merged_with_all_their_profiles():
    rng = np.random.default_rng(4)
    a = rng.normal(90e-6, 2e-6, 6)
    b = rng.normal(93e-6, 3e-6, 4)
    rows = [CalibrationRow(0.010, a.mean(), a.std(ddof=1), 6),
            CalibrationRow(0.020, 45e-6, 1e-6, 5),
            CalibrationRow(0.010, b.mean(), b.std(ddof=1), 4)]
    merged = cal.merge_rows(rows)
    assert [r.speed for r in merged] == [0.010, 0.020]
    both = np.concatenate([a, b])
    assert merged[0].n == 10
    assert merged[0].area_mean == pytest.approx(both.mean(), rel=1e-12)
    assert merged[0].area_std == pytest.approx(both.std(ddof=1), rel=1e-12)
    assert fit_models(rows).rows == merged


def test_a_model_file_without_its_calibrated_range_is_refused(tmp_path):
    data = fit(rows_mm(PAPER)).to_dict()
    del data["speed_range_mm_s"]
    with pytest.raises(CrackfillError, match="speed_range_mm_s.*crackfill calibrate"):
        ExtrusionModel.from_dict(data, source="old.json")
    path = tmp_path / "old.json"
    path.write_text(json.dumps(data))
    with pytest.raises(CrackfillError, match="old.json.*speed_range_mm_s"):
        ExtrusionModel.load(path)


@pytest.mark.parametrize("data", [PAPER, [(6, 153.2, 1.0), (10, 91.9, 1.0), (20, 46.0, 1.0)]])
def test_fitted_models_survive_their_file(tmp_path, data):
    for model in fit_models(rows_mm(data)).models.values():
        back = ExtrusionModel.load(model.save(tmp_path / f"{model.kind}.json"))
        assert back.kind == model.kind and len(back.rows) == len(model.rows)
        for got, want in zip(back.rows, model.rows):
            np.testing.assert_allclose(dataclasses.astuple(got), dataclasses.astuple(want),
                                       rtol=1e-12)
        for k, value in model.params.items():
            assert back.params[k] == pytest.approx(value, rel=1e-12)
            assert back.param_std[k] == pytest.approx(model.param_std[k], rel=1e-9, abs=1e-30)
        assert back.residual_rms == pytest.approx(model.residual_rms, rel=1e-12)


# --------------------------------------------------------------------------------------------
# The strips, their program and the robot script (no simulation)


@pytest.fixture(scope="module")
def station():
    return load_station()


def test_strips_lie_side_by_side_with_steady_flow_over_the_scans(station):
    strips = calstrips.strip_layout(station)
    cfg, ex = station.calibration, station.extruder
    assert [s.speed for s in strips] == list(cfg.speeds)
    T = calstrips.surface_pose(station)
    offsets = [s.offset for s in strips]
    np.testing.assert_allclose(np.diff(offsets), cfg.strip_spacing)
    assert sum(offsets) == pytest.approx(0.0, abs=1e-12)
    for s in strips:
        start = np.linalg.solve(T, np.append(s.T_base_start[:3, 3], 1))[:3]
        end = np.linalg.solve(T, np.append(s.T_base_end[:3, 3], 1))[:3]
        np.testing.assert_allclose(end - start, [cfg.strip_length, 0, 0], atol=1e-12)
        assert start[2] == pytest.approx(cfg.print_height)
        # the nozzle points into the surface
        np.testing.assert_allclose(s.T_base_start[:3, 2], -T[:3, 2], atol=1e-12)
        assert len(s.scan_x) == 11
        np.testing.assert_allclose(s.scan_x[[0, -1]], [-0.05, 0.05], atol=1e-12)
    # the program a robot gets, timed by the interpreter (what the simulated calibration runs)
    traj = interpret(calstrips.strips_script(station), station=station)[0]
    t_on, t_off = on_off(traj)
    assert len(t_on) == len(strips)
    settle = ex.dead_time + cfg.settle_lags * ex.lag
    P = np.linalg.solve(T, np.column_stack([traj.P_base_tcp, np.ones(len(traj.t))]).T)[:3].T
    for i, s in enumerate(strips):
        # on early enough: dead time + settle_lags lags before the first scanned point
        along = (traj.t >= t_on[i]) & (traj.t <= t_off[i])
        x, t = P[along, 0], traj.t[along]
        moving = np.flatnonzero(x > x[0] + 1e-9)
        t_start = t[moving[0] - 1]
        t_first = np.interp(s.scan_x[0], x[moving[0] - 1:], t[moving[0] - 1:])
        assert t_first - t_on[i] >= settle - 2e-3
        if s.lead > 0:
            # two 2 ms ticks: where the sleep ends and where the move's first sample falls
            assert t_first - t_on[i] == pytest.approx(settle, abs=4e-3)
        # constant speed over the strip's middle
        middle = (x > -0.07) & (x < 0.07)
        speed = np.diff(x[middle]) / np.diff(t[middle])
        np.testing.assert_allclose(speed, s.speed, rtol=1e-6)
        # off at its end, resting there for the dwell
        assert t_off[i] - t_start > cfg.strip_length / s.speed
        assert s.dwell == pytest.approx(settle)
    on = traj.extruder_command(traj.t)
    assert not on[-1]
    # the extruder is off whenever the nozzle is up
    height = P[:, 2]
    assert not np.any(on & (height > cfg.print_height + 1e-9))


def on_off(traj):
    """The times the extruder was switched on and off, one pair per strip."""
    states = np.asarray(traj.extruder_on, dtype=bool)
    t = np.asarray(traj.extruder_t, dtype=float)
    rises = np.flatnonzero(states[1:] & ~states[:-1]) + 1
    falls = np.flatnonzero(~states[1:] & states[:-1]) + 1
    return t[rises], t[falls]


def test_layout_errors_name_the_setting(station):
    with pytest.raises(CrackfillError, match="at least 2 strips"):
        calstrips.strip_layout(station, [0.010])
    with pytest.raises(CrackfillError, match="TCP speed limit"):
        calstrips.strip_layout(station, [0.010, 0.5])
    wide = dataclasses.replace(station, calibration=dataclasses.replace(
        station.calibration, strip_spacing=0.08))
    with pytest.raises(CrackfillError, match=r"strip 1 \(6 mm/s\) at y = -240 mm.*plate's edge.*strip_spacing_mm"):
        sim_calibration.calibrate_on_sim(wide)


def test_calibration_table_of_the_station_file_is_checked(write_station, bench_toml):
    assert "[calibration]" in bench_toml
    bad = bench_toml.replace("scan_length_mm = 100", "scan_length_mm = 200")
    with pytest.raises(CrackfillError, match=r"calibration\.scan_length_mm.*strip_length_mm"):
        load_station(write_station(bad))
    bad = bench_toml.replace("strip_spacing_mm = 45", "strip_spacng_mm = 45")
    with pytest.raises(CrackfillError, match="did you mean 'calibration.strip_spacing_mm'"):
        load_station(write_station(bad))
    bad = bench_toml.replace("speeds_mm_s = [6, 8, 10, 15, 20, 30, 45]", "speeds_mm_s = [6, -8]")
    with pytest.raises(CrackfillError, match=r"calibration\.speeds_mm_s\[1\]"):
        load_station(write_station(bad))
    # without the table: the default layout, on the specimen's pose
    start = bench_toml.index("[calibration]")
    end = bench_toml.index("\n[", start) + 1
    plain = load_station(write_station(bench_toml[:start] + bench_toml[end:]))
    np.testing.assert_array_equal(calstrips.surface_pose(plain), plain.specimen.T_base_specimen)
    assert plain.calibration.speeds == pytest.approx((0.006, 0.008, 0.010, 0.015, 0.020))


def test_scan_poses_put_the_line_across_each_strip_at_mid_range(station):
    strips = calstrips.strip_layout(station)
    T_surface = calstrips.surface_pose(station)
    for s in strips[::2]:
        poses, joints = calstrips.scan_poses(station, s)
        assert len(poses) == len(s.scan_x) and joints.shape == (len(poses), 6)
        for T, x in zip(poses, s.scan_x):
            T_laser = T @ station.tool.T_flange_laser
            P = np.linalg.solve(T_surface, T_laser[:, 3])[:3]
            np.testing.assert_allclose(P, [x, s.offset, station.laser.standoff], atol=1e-9)
            R = T_surface[:3, :3].T @ T_laser[:3, :3]
            assert abs(R[1, 0]) == pytest.approx(1.0)              # line across the strip
            np.testing.assert_allclose(R[:, 2], [0, 0, -1], atol=1e-12)  # looking down


def test_emitted_script_prints_every_strip_and_ends_with_the_extruder_off(station):
    text = calstrips.strips_script(station)
    assert text == calstrips.strips_script(station)                  # same inputs, same bytes
    lines = text.splitlines()
    assert lines[0] == "def calibration_strips():" and lines[-1] == "end"
    out = station.extruder.digital_out
    for v in station.calibration.speeds:
        assert f", v={v:.6f})" in text
        assert f"{v * 1e3:g} mm/s" in text
    switches = re.findall(rf"set_standard_digital_out\({out}, (True|False)\)", text)
    assert switches[0] == "False" and switches[-1] == "False"
    assert switches.count("True") == len(station.calibration.speeds)
    for name in ("set_tcp(p[", "set_target_payload(", "movej([", "textmsg(", "sleep("):
        assert name in text
    assert text.count("movej(") == len(station.calibration.speeds)
    other = calstrips.strips_script(station, [0.006, 0.012, 0.018])
    assert "v=0.012000)" in other and other.count("movej(") == 3


def test_emitted_script_passes_the_checker_and_is_what_the_simulated_calibration_runs(station):
    from crackfill.urscript.check import check

    text = calstrips.strips_script(station)
    # no error, and no warning either (TCP speed of the movej, extruder on at the end, ...)
    found = [d for d in check(text, filename="strips.script", station=station)
             if d.severity in ("error", "warning")]
    assert not found, found
    traj = interpret(text, station=station, filename="strips.script")[0]

    class Cell:                     # records what run_strips executes; profiles of a plate
        def __init__(self):
            self.sim = SimStation(plate_station(station), rng=np.random.default_rng(0))
            self.ran = []

        def execute(self, trajectory):
            self.ran.append(trajectory)
            return self.sim.execute(trajectory)

        def profile(self, T):
            return self.sim.profile(T)

    cell = Cell()
    run = calstrips.run_strips(plate_station(station), cell)
    assert run.script == calstrips.strips_script(plate_station(station))
    (ran,) = cell.ran
    for name in ("t", "P_base_tcp", "extruder_t", "extruder_on"):
        np.testing.assert_array_equal(getattr(ran, name), getattr(run.trajectory, name))
    # and the nozzle runs along each strip at its speed
    t_on, t_off = on_off(traj)
    T = calstrips.surface_pose(station)
    P = (np.column_stack([traj.P_base_tcp, np.ones(len(traj.t))]) @ np.linalg.inv(T).T)[:, :3]
    for t0, t1, strip in zip(t_on, t_off, calstrips.strip_layout(station)):
        middle = (traj.t > t0) & (traj.t < t1) & (np.abs(P[:, 0]) < 0.06)
        speed = np.diff(P[middle, 0]) / np.diff(traj.t[middle])
        np.testing.assert_allclose(speed, strip.speed, rtol=1e-3)
        np.testing.assert_allclose(P[middle, 1], strip.offset, atol=1e-6)


# --------------------------------------------------------------------------------------------
# The procedure on the simulated station (one run, shared)


def with_runs(station, n: int):
    return dataclasses.replace(station, calibration=dataclasses.replace(station.calibration,
                                                                        runs=n))


@pytest.fixture(scope="module")
def sim_run(station):
    return sim_calibration.calibrate_on_sim(with_runs(station, 1), seed=0)


@pytest.mark.slow
def test_runs_are_pooled_each_with_its_own_flow(sim_run, station):
    """[calibration] runs = 2: the program runs twice, each run its own flow; Table 1 pools
    their profiles, the first run being the one-run calibration of the same seed."""
    pooled = sim_calibration.calibrate_on_sim(with_runs(station, 2), seed=0)
    q_runs = [e.q_run for e in pooled.executed]
    assert len(q_runs) == 2 and abs(q_runs[0] / q_runs[1] - 1) > 1e-3
    assert q_runs[0] == sim_run.executed[0].q_run
    for one, both, m in zip(sim_run.profiles, pooled.profiles, pooled.measurements):
        assert len(both) == 2 * len(one) and all(
            np.array_equal(a.z, b.z, equal_nan=True) for a, b in zip(one, both))
        assert m.row.n == 22 and m.row.area_mean == pytest.approx(m.areas.mean())
    model = pooled.model
    v_mid = 0.5 * (model.v_min + model.v_max)
    assert float(model.flow(v_mid)) == pytest.approx(np.mean(q_runs), rel=0.03)
    assert model.source.endswith("2 runs pooled")
    assert pooled.script == sim_run.script                     # one program, run twice


@pytest.mark.slow
def test_simulated_calibration_recovers_the_flow_of_the_run(sim_run, station):
    run = sim_run
    (executed,) = run.executed                  # the default station: one run
    q_run = executed.q_run
    rows = run.rows
    assert [r.speed for r in rows] == list(station.calibration.speeds)
    assert all(r.n == 11 for r in rows)                       # every profile saw its bead
    areas = [r.area_mean for r in rows]
    assert all(b < a for a, b in zip(areas[:-1], areas[1:]))
    # the flow wanders by 3 % within the run ([sim] flow_ripple): a few mm^2 of spread per
    # strip, as in the paper's Table 1, and the strips' flows scatter by about as much
    for r in rows:
        assert 0.1e-6 < r.area_std < 5e-6
        assert r.area_mean * r.speed == pytest.approx(q_run, rel=0.05)
    model = run.model
    v_mid = 0.5 * (model.v_min + model.v_max)
    assert float(model.flow(v_mid)) == pytest.approx(q_run, rel=0.03)
    assert run.fit.models["flow"].params["Q"] == pytest.approx(q_run, rel=0.03)
    assert model.source.startswith("crackfill calibrate: simulated")
    # one program, one flow: every strip switched on and off once
    t_on, t_off = on_off(run.trajectory)
    assert len(t_on) == len(t_off) == len(rows)
    assert executed.deposited_volume == pytest.approx(
        q_run * float(np.sum(t_off - t_on)), rel=0.02)
    # the beads lie on the plate, none in its groove, and the laser was aimed at each
    assert executed.volume_in_grooves == 0.0
    assert executed.volume_off_specimen < 1e-15                # m^3: 1e-6 mm^3, rounding
    for m in run.measurements:
        centres = np.array([p.centre_x for p in m.measurements])
        assert np.abs(centres).max() < 1e-3
        widths = np.array([p.width for p in m.measurements])
        assert widths.min() > 2 * station.tool.nozzle_diameter  # slumped, not a 4 mm disc


@pytest.mark.slow
def test_recorded_profiles_give_the_same_table(sim_run, tmp_path):
    for strip, profiles in zip(sim_run.strips, sim_run.profiles):
        (tmp_path / calstrips.speed_file_name(strip.speed)).write_text(calstrips.profiles_csv(profiles))
    loaded = calstrips.load_strip_profiles(tmp_path)
    assert sorted(loaded) == sorted(s.speed for s in sim_run.strips)
    _, rows = calstrips.rows_from_profiles(tmp_path)
    for got, want in zip(rows, sim_run.rows):
        assert got.speed == pytest.approx(want.speed)
        assert got.n == want.n
        assert got.area_mean == pytest.approx(want.area_mean, rel=1e-4)
    # one folder per run ([calibration] runs): each strip's profiles of every folder pooled
    again = tmp_path / "again"
    again.mkdir()
    for path in tmp_path.glob("speed_*.csv"):
        (again / path.name).write_text(path.read_text())
    _, both = calstrips.rows_from_profiles(tmp_path, again)
    assert [r.n for r in both] == [2 * r.n for r in rows]
    assert [r.area_mean for r in both] == pytest.approx([r.area_mean for r in rows])
    next(again.glob("speed_*.csv")).unlink()
    with pytest.raises(CrackfillError, match=r"again: strips at .* mm/s, .*: at .* every "
                                             "run's folder needs the same speeds"):
        calstrips.rows_from_profiles(tmp_path, again)
        assert got.area_std == pytest.approx(want.area_std, rel=0.02, abs=2e-9)
    assert fit(rows).kind == sim_run.model.kind


def test_profile_folders_with_bad_names_or_no_files_are_refused(tmp_path):
    with pytest.raises(CrackfillError, match="no speed_"):
        calstrips.load_strip_profiles(tmp_path)
    (tmp_path / "strip_6.csv").write_text("x_mm,z_mm\n" + "".join(f"{i},300\n" for i in range(20)))
    with pytest.raises(CrackfillError, match="strip_6.csv.*speed_<mm/s>.csv"):
        calstrips.load_strip_profiles(tmp_path)
    with pytest.raises(CrackfillError, match="not a folder"):
        calstrips.load_strip_profiles(tmp_path / "missing")
    flat = tmp_path / "flat"
    flat.mkdir()
    for v in (6, 10):
        (flat / f"speed_{v}.csv").write_text(
            "x_mm,z_mm\n" + "".join(f"{i * 0.1:.1f},300\n" for i in range(200)))
    with pytest.raises(CrackfillError, match="speed_6.csv.*no profile shows a bead"):
        calstrips.rows_from_profiles(flat)


# --------------------------------------------------------------------------------------------
# The command


@pytest.mark.slow
def test_calibrate_command_writes_the_model_table_figure_and_profiles(tmp_path, capsys):
    out = tmp_path / "cal"
    assert main(["calibrate", "--speeds", "6,10,20", "--seed", "2", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "Table 1" in text and "speed mm/s" in text
    # the default station runs the program 3 times ([calibration] runs): a line per strip
    # and run, Table 1 over all 33 profiles of a strip
    assert text.count("profiles, area") == 9 and "run 3 of 3 ([calibration] runs)" in text
    flow_line = next(line for line in text.splitlines() if line.startswith("flow: fitted"))
    error = float(re.search(r"\(([-+]\d+\.\d+) %\)", flow_line).group(1))
    assert abs(error) < 3.0
    model = ExtrusionModel.load(out / "model.json")
    assert (model.v_min, model.v_max) == pytest.approx((0.006, 0.020))
    table = (out / "table1.csv").read_text().splitlines()
    assert table[0] == "speed_mm_s,area_mean_mm2,area_std_mm2,n,flow_mm3_s"
    assert [float(line.split(",")[0]) for line in table[1:]] == [6.0, 10.0, 20.0]
    assert [int(line.split(",")[3]) for line in table[1:]] == [33, 33, 33]
    assert (out / "calibration.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    files = sorted(p.name for p in (out / "profiles").iterdir())
    assert files == ["speed_10.csv", "speed_20.csv", "speed_6.csv"]
    # the same fit from the recorded profiles
    again = tmp_path / "again"
    assert main(["calibrate", "--from-profiles", str(out / "profiles"), "--out", str(again)]) == 0
    refit = ExtrusionModel.load(again / "model.json")
    assert refit.kind == model.kind
    for k in model.params:
        assert refit.params[k] == pytest.approx(model.params[k], rel=1e-3)


def test_calibrate_command_emits_the_script_and_reports_errors(tmp_path, capsys):
    script = tmp_path / "strips.script"
    assert main(["calibrate", "--speeds", "6,12", "--emit-script", str(script)]) == 0
    assert "wrote" in capsys.readouterr().out
    assert "v=0.012000)" in script.read_text()
    assert main(["calibrate"]) == 1
    assert "--out" in capsys.readouterr().err
    assert main(["calibrate", "--from-profiles", str(tmp_path / "none"), "--out",
                 str(tmp_path / "o")]) == 1
    assert "not a folder" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["calibrate", "--speeds", "6,fast", "--out", str(tmp_path / "o")])
    assert "fast" in capsys.readouterr().err


# --------------------------------------------------------------------------------------------
# Implausible calibrations are refused, naming the file or setting (issue 22, items 6 and 7)


def _bead_profiles(n, *, seed=0):
    """``n`` profiles across a 30 mm wide, 4 mm tall bead at 310 mm range (laser frame)."""
    rng = np.random.default_rng(seed)
    x = np.linspace(-0.05, 0.05, 1024)
    bead = np.maximum(0.004 * (1.0 - (2.0 * x / 0.030) ** 2), 0.0)
    return [(x, 0.310 - bead + rng.normal(0.0, 1e-5, x.size)) for _ in range(n)]


def test_a_row_needs_three_profiles_with_a_bead(tmp_path):
    assert calstrips.MIN_ROW_PROFILES == 3
    assert calstrips.measure_strip(_bead_profiles(3), speed=0.010).row.n == 3
    with pytest.raises(CrackfillError, match=r"strip at 10 mm/s: 2 of 2 profile\(s\) show a bead; "
                       r"a row of Table 1 needs 3 at least.*cut short"):
        calstrips.measure_strip(_bead_profiles(2), speed=0.010)
    # a truncated recording: the file is named, the rest of the folder is fine
    for v in (6, 10, 20):
        (tmp_path / f"speed_{v}.csv").write_text(calstrips.profiles_csv(_bead_profiles(11, seed=v)))
    text = calstrips.profiles_csv(_bead_profiles(11, seed=6))
    (tmp_path / "speed_6.csv").write_text("\n".join(text.splitlines()[:1500]) + "\n")
    with pytest.raises(CrackfillError, match=r"speed_6.csv: only 1 of 2 profile\(s\) show a bead"):
        calstrips.rows_from_profiles(tmp_path)


def test_speeds_are_named_where_they_came_from(station):
    one = dataclasses.replace(station, calibration=dataclasses.replace(
        station.calibration, speeds=(0.010,)))
    with pytest.raises(CrackfillError, match=r"ur10e_bench.toml: \[calibration\] speeds_mm_s = "
                       r"\[10\]: 1 speed\(s\): print at least 2 strips"):
        calstrips.check_speeds(one)
    with pytest.raises(CrackfillError, match=r"^--speeds 10: 1 speed\(s\)"):
        calstrips.check_speeds(station, [0.010], source="--speeds")
    with pytest.raises(CrackfillError, match=r"^--speeds 10,400: speed 400 mm/s is above the "
                       r"station's TCP speed limit 250 mm/s \(.*\[safety\] tcp_speed_max_mm_s\)"):
        calstrips.check_speeds(station, [0.010, 0.400], source="--speeds")
    assert calstrips.check_speeds(station) == station.calibration.speeds


def test_check_layout_refuses_strips_out_of_reach_before_printing(station):
    from crackfill import geometry

    assert len(calstrips.check_layout(station)) == len(station.calibration.speeds)
    far = dataclasses.replace(station, calibration=dataclasses.replace(
        station.calibration, T_base_surface=geometry.make_transform(np.eye(3), [0.0, -3.0, 0.04])))
    with pytest.raises(CrackfillError, match=r"calibration strip 1 \(6 mm/s\) start.*out of "
                       "reach of the UR10e"):
        calstrips.check_layout(far)
    with pytest.raises(CrackfillError, match="out of reach"):
        sim_calibration.check_simulated(far)


@pytest.mark.parametrize("change, message", [
    (lambda d: d.update(kind="flow", params={"flow_mm3_s": -5}),
     r"params\.flow_mm3_s = -5 mm\^3/s: must be a positive number"),
    (lambda d: d["params"].update(c_mm2=-5), r"params\.c_mm2 = -5 mm\^2: must be a positive"),
    (lambda d: d["params"].update(p="x"), r"params\.p = 'x': must be a positive number"),
    (lambda d: d.update(speed_range_mm_s=[30, 6]), r"speed_range_mm_s = \[30, 6\]: .*lowest first"),
    (lambda d: d.update(speed_range_mm_s=[True, 30]), r"speed_range_mm_s must be \[lowest"),
    (lambda d: d["rows"][0].pop("n"), r"rows\[0\]: missing n"),
    (lambda d: d["rows"][0].update(n="x"), r"rows\[0\]: n = 'x': must be a number"),
    (lambda d: d.update(rows=5), r"rows must be a list"),
    (lambda d: d.update(residual_rms_mm2="x"), r"residual_rms_mm2 = 'x'"),
    (lambda d: d.update(params=[1]), r"params must be an object with c_mm2, p"),
])
def test_model_file_errors_name_the_file_in_its_units(tmp_path, change, message):
    rows = [CalibrationRow(v * 1e-3, 950e-9 / (v * 1e-3), 1e-6, 11) for v in (6, 10, 20)]
    model = dataclasses.replace(fit(rows), kind="power", params={"c": 950e-9 * 1e-3 ** -1.0,
                                                                 "p": 1.0},
                                param_std={"c": 0.0, "p": 0.0},
                                source="crackfill calibrate: simulated ur10e_bench, seed 0")
    data = model.to_dict()
    change(data)
    path = tmp_path / "model.json"
    path.write_text(json.dumps(data))
    with pytest.raises(CrackfillError) as info:
        ExtrusionModel.load(path)
    text = str(info.value)
    assert text.startswith(f"{path}: "), text        # the file, not the model's source text
    assert "simulated ur10e_bench" not in text and "e-09" not in text
    assert re.search(message, text), text


def test_the_calibration_program_has_the_fills_safety_calls(station):
    """One URScript writer: the strips program keeps the extruder output low whenever no
    program runs (the runstate call the fill makes, before any motion) and sets the payload
    with the call the controller's PolyScope has."""
    text = calstrips.strips_script(station)
    out = station.extruder.digital_out
    runstate = text.index(f"set_runstate_standard_digital_output_to_value({out}, 1)")
    assert runstate < text.index("movej(") and runstate < text.index(", True)")
    assert "set_target_payload(" in text and "set_payload(" not in text
    old = calstrips.strips_script(station, polyscope=(5, 8))
    assert "set_payload(2.400000, [" in old and "set_target_payload(" not in old
