"""Deposition: flow dynamics, where the material lands, and exact volume bookkeeping."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from crackfill.errors import CrackfillError
from crackfill.geometry import apply
from crackfill.bench import bench_deposit
from crackfill.sim.deposition import Deposit, deposit
from crackfill.sim.slump import YIELD_LENGTH, nye_width
from crackfill.sim.specimen import load_specimen
from crackfill.station import load_station
from crackfill.trajectory import Trajectory

Z_TCP = 0.005  # m above the top face (ignored by the model: paste drops straight down)


@pytest.fixture(scope="module")
def station():
    return load_station()


@pytest.fixture(scope="module")
def specimen():
    return load_specimen("straight_horizontal")


@pytest.fixture(scope="module")
def hf(specimen):
    return specimen.heightfield()


def straight_pass(station, *, speed, y=0.0, x_start=-0.075, x_end=0.075, on=(0.0,), off=None,
                  hold=0.0):
    """A pass along x at height Z_TCP in the specimen frame, given in the base frame.

    The nozzle moves from ``x_start`` to ``x_end`` at ``speed`` (m/s), then rests for ``hold``
    s; the extruder is switched on at the times ``on`` and off at ``off`` (default: at arrival).
    """
    T = station.specimen.T_base_specimen
    t_move = (x_end - x_start) / speed
    t = np.linspace(0.0, t_move, 400)
    if hold > 0:
        t = np.append(t, t_move + hold)
    x = x_start + speed * np.minimum(t, t_move)
    P = np.column_stack([x, np.full_like(t, y), np.full_like(t, Z_TCP)])
    off = (t_move,) if off is None else off
    times = np.array(list(on) + list(off), dtype=float)
    states = np.array([True] * len(on) + [False] * len(off))
    order = np.argsort(times, kind="stable")
    return Trajectory(t=t, P_base_tcp=apply(T, P), extruder_t=times[order],
                      extruder_on=states[order])


def run(station, specimen, hf, traj, *, seed=0, yield_length=YIELD_LENGTH, **extruder_changes):
    ex = dataclasses.replace(station.extruder, **extruder_changes)
    return deposit(specimen, hf, traj, T_base_specimen=station.specimen.T_base_specimen,
                   extruder=ex, nozzle_diameter=station.tool.nozzle_diameter,
                   rng=np.random.default_rng(seed), yield_length=yield_length)


def parts(dep: Deposit) -> float:
    return (dep.volume_in_grooves + dep.volume_above_grooves + dep.volume_on_surface
            + dep.volume_off_specimen)


def fill_volume(dep: Deposit) -> float:
    return float(dep.heightfield.fill.astype(float).sum()) * dep.heightfield.cell ** 2


def middle_cols(h, x_lo=-0.01, x_hi=0.01):
    """Columns of the grid with x in [x_lo, x_hi): the middle of the crack."""
    xs, _ = h.coords()
    return (xs >= x_lo) & (xs < x_hi)


def slab(dep: Deposit):
    """Fill (rows, cols) and groove mask over the middle of the crack, and the slab's length."""
    h = dep.heightfield
    cols = middle_cols(h)
    return h.fill[:, cols].astype(float), h.crack[:, cols] >= 0, cols.sum() * h.cell


# --------------------------------------------------------------------------------------------
# Flow and conservation


def test_flow_history_and_volume_balance_match_the_analytic_response(station, specimen, hf):
    lag, dead = 0.3, 0.15
    t_on, t_off = 1.0, 6.0
    traj = straight_pass(station, speed=0.010, on=(t_on,), off=(t_off,))
    dep = run(station, specimen, hf, traj, seed=3, lag=lag, dead_time=dead)
    q_run = dep.q_run
    assert q_run != station.extruder.flow       # flow_cv = 6.6 %: this run's own flow

    # the flow follows the delayed first-order response exactly
    a, b = t_on + dead, t_off + dead
    rise = q_run * -np.expm1(-np.clip(dep.t - a, 0.0, None) / lag)
    q_b = q_run * -math.expm1(-(b - a) / lag)
    expected = np.where(dep.t <= b, rise, q_b * np.exp(-np.clip(dep.t - b, 0.0, None) / lag))
    np.testing.assert_allclose(dep.q, expected, rtol=0, atol=1e-9 * q_run)

    # what left the nozzle until the off command: Q_run (D - dead - lag (1 - exp(-(D - dead)/lag)))
    D = t_off - t_on
    until_off = q_run * (D - dead - lag * -math.expm1(-(D - dead) / lag))
    before = dep.t <= t_off
    assert np.trapezoid(dep.q[before], dep.t[before]) == pytest.approx(until_off, rel=5e-3)
    # all of it, the oozing after the stop included: the lag keeps the pulse's area
    assert dep.deposited_volume == pytest.approx(q_run * D, rel=5e-3)
    assert dep.deposited_volume == pytest.approx(np.trapezoid(dep.q, dep.t), rel=5e-3)

    # bookkeeping: the parts and the fill map both hold what was deposited
    assert parts(dep) == pytest.approx(dep.deposited_volume, rel=5e-3)
    assert fill_volume(dep) == pytest.approx(dep.deposited_volume, rel=5e-3)
    assert dep.volume_in_grooves > 0 and dep.volume_off_specimen == 0.0


def test_a_starved_stroke_gets_its_share_of_the_flow_and_the_others_all_of_it(
        station, specimen, hf):
    # two strokes of 4 s each (on at 1 and 7 s); a clog in the second ([sim] starve_*)
    traj = straight_pass(station, speed=0.010, on=(1.0, 7.0), off=(5.0, 11.0))
    ex = dataclasses.replace(station.extruder, lag=0.3, dead_time=0.1)

    def volume(starve):
        dep = deposit(specimen, hf, traj, T_base_specimen=station.specimen.T_base_specimen,
                      extruder=ex, nozzle_diameter=station.tool.nozzle_diameter,
                      rng=np.random.default_rng(0), starve=starve)
        return dep.deposited_volume, dep.q_run

    full, q_run = volume(None)
    assert full == pytest.approx(q_run * 8.0, rel=5e-3)
    assert volume((1, 0.25))[0] == pytest.approx(q_run * (4.0 + 0.25 * 4.0), rel=5e-3)
    assert volume((0, 0.0))[0] == pytest.approx(q_run * 4.0, rel=5e-3)
    assert volume((2, 0.0))[0] == pytest.approx(full, rel=1e-12)   # no third stroke


def test_program_end_switches_the_extruder_off(station, specimen, hf):
    traj = straight_pass(station, speed=0.010, off=())          # never commanded off
    dep = run(station, specimen, hf, traj, lag=0.2, dead_time=0.1)
    assert dep.deposited_volume == pytest.approx(dep.q_run * traj.duration, rel=5e-3)
    assert dep.q[-1] < 1e-5 * dep.q_run


def test_extruder_off_deposits_nothing(station, specimen, hf):
    traj = straight_pass(station, speed=0.010, on=(), off=(0.0,))
    dep = run(station, specimen, hf, traj)
    assert dep.deposited_volume == 0.0
    assert np.all(dep.q == 0.0)
    assert not np.any(dep.heightfield.fill)
    assert parts(dep) == 0.0
    np.testing.assert_array_equal(dep.heightfield.z, hf.z)


@pytest.mark.parametrize("lag, dead", [(0.5, 0.2), (0.0, 0.3)])
def test_dead_time_delays_the_first_material(station, specimen, hf, lag, dead):
    t_on, speed, y = 2.0, 0.010, 0.030           # beside the groove: the footprint shows
    traj = straight_pass(station, speed=speed, y=y, x_start=-0.09, x_end=0.05, on=(t_on,))
    # where the paste lands, before it slumps (slumping spreads it ~1 mm further back)
    dep = run(station, specimen, hf, traj, lag=lag, dead_time=dead, yield_length=math.inf)
    dt = dep.t[1] - dep.t[0]
    first = dep.t[np.argmax(dep.q > 0)]
    assert dead - 1e-9 <= first - t_on <= dead + dt + 1e-9
    # the first material lands where the nozzle was dead_time after the command
    h = dep.heightfield
    xs, _ = h.coords()
    leftmost = xs[np.flatnonzero(h.fill.any(axis=0))[0]]
    x_first = -0.09 + speed * (t_on + dead)
    assert leftmost == pytest.approx(x_first - station.tool.nozzle_diameter / 2, abs=3e-4)


def test_same_seed_same_result_other_seed_other_flow(station, specimen, hf):
    traj = straight_pass(station, speed=0.030)
    one = run(station, specimen, hf, traj, seed=11)
    two = run(station, specimen, hf, traj, seed=11)
    other = run(station, specimen, hf, traj, seed=12)
    assert one.q_run == two.q_run
    assert one.heightfield.fill.tobytes() == two.heightfield.fill.tobytes()
    assert one.q.tobytes() == two.q.tobytes()
    assert other.q_run != one.q_run
    assert abs(other.deposited_volume / one.deposited_volume - other.q_run / one.q_run) < 1e-9


def test_no_flow_variation_gives_the_nominal_flow(station, specimen, hf):
    traj = straight_pass(station, speed=0.030)
    for seed in (0, 1, 2):
        dep = run(station, specimen, hf, traj, seed=seed, flow_cv=0.0)
        assert dep.q_run == station.extruder.flow


# --------------------------------------------------------------------------------------------
# Where the material goes


def test_slow_pass_fills_the_groove_and_leaves_a_bead(station, specimen, hf):
    area = float(specimen.area(0, 0.08))
    speed = 0.010                                            # Q/v ~ 92 mm^2 > 54 mm^2
    traj = straight_pass(station, speed=speed)
    dep = run(station, specimen, hf, traj, lag=0.1, dead_time=0.05, flow_cv=0.0)
    assert dep.q_run / speed > 1.5 * area
    fill, groove, length = slab(dep)
    z = dep.heightfield.z[:, middle_cols(hf)]
    # every groove cell is filled up to the top face (the texture is 20 um RMS)
    assert z[groove].min() > -1e-4
    # the rest stands as a bead on the crack
    _, ys = hf.coords()
    centre_row = np.argmin(np.abs(ys))
    assert z[centre_row].min() > 1e-3
    per_length = fill.sum() * hf.cell ** 2 / length
    assert per_length == pytest.approx(dep.q_run / speed, rel=0.02)
    assert dep.volume_above_grooves > 0.2 * dep.deposited_volume
    assert dep.volume_on_surface == 0.0                     # the 4 mm disc stays in the groove
    assert parts(dep) == pytest.approx(dep.deposited_volume, rel=5e-3)
    assert fill_volume(dep) == pytest.approx(dep.deposited_volume, rel=5e-3)


def test_fast_pass_fills_the_groove_half_from_the_bottom(station, specimen, hf):
    area = float(specimen.area(0, 0.08))
    flow = station.extruder.flow
    speed = flow / (0.5 * area)                              # Q/v = half the section
    t_move = 0.150 / speed
    traj = straight_pass(station, speed=speed, off=(t_move - 0.3,))  # stop before the end
    dep = run(station, specimen, hf, traj, lag=0.1, dead_time=0.05, flow_cv=0.0)
    fill, groove, length = slab(dep)
    per_length = fill.sum() * hf.cell ** 2 / length
    assert per_length == pytest.approx(dep.q_run / speed, rel=0.03)
    assert per_length == pytest.approx(0.5 * area, rel=0.03)
    assert dep.volume_above_grooves == 0.0                   # no bead anywhere
    filled = fill > 0
    assert dep.heightfield.z[:, middle_cols(hf)][filled].max() < -1e-3
    assert not np.any(fill[~groove])                          # nothing outside the groove here
    # from the bottom: a V groove half full holds material only where it is deeper than
    # depth * (1 - 1/sqrt(2)) below the top, i.e. |u| < w/2 / sqrt(2)
    _, ys = hf.coords()
    half_w = 0.5 * float(specimen.width(0, 0.08))
    inner = np.abs(ys) < 0.9 * half_w / math.sqrt(2)
    outer = (np.abs(ys) > 1.1 * half_w / math.sqrt(2)) & (np.abs(ys) < half_w)
    assert np.all(fill[inner] > 0)
    assert not np.any(fill[outer])
    # and the filled surface is level across the section
    level = dep.heightfield.z[:, middle_cols(hf)][inner]
    expected = -float(specimen.depth(0, 0.08)) * (1 - 1 / math.sqrt(2))
    assert np.median(level) == pytest.approx(expected, abs=2e-4)
    assert np.ptp(level) < 3e-4
    assert parts(dep) == pytest.approx(dep.deposited_volume, rel=5e-3)
    assert fill_volume(dep) == pytest.approx(dep.deposited_volume, rel=5e-3)


def test_offset_pass_misses_the_groove(station, specimen, hf):
    half_w = 0.5 * float(specimen.width(0, 0.08))
    y = half_w + station.tool.nozzle_diameter / 2 + 0.002
    traj = straight_pass(station, speed=0.020, y=y)
    # the footprint misses the groove; without slumping the paste stays there (with it, the
    # bead spreads into the groove: test_paste_slumping_over_a_groove_edge_runs_into_it)
    dep = run(station, specimen, hf, traj, yield_length=math.inf)
    assert dep.deposited_volume > 0
    assert dep.volume_in_grooves == 0.0 and dep.volume_above_grooves == 0.0
    assert dep.volume_on_surface == pytest.approx(dep.deposited_volume, rel=1e-9)
    assert not np.any(dep.heightfield.fill[hf.crack >= 0])
    assert fill_volume(dep) == pytest.approx(dep.deposited_volume, rel=5e-3)


def test_material_beside_the_block_falls_on_the_table(station, specimen, hf):
    y = specimen.size[1] / 2 + 0.010                           # 10 mm past the block's edge
    traj = straight_pass(station, speed=0.020, y=y)
    dep = run(station, specimen, hf, traj)
    assert dep.volume_off_specimen == pytest.approx(dep.deposited_volume, rel=1e-9)
    assert dep.volume_on_surface == 0.0 and dep.volume_in_grooves == 0.0
    far = straight_pass(station, speed=0.020, y=0.5)            # beyond the grid altogether
    dep = run(station, specimen, hf, far)
    assert dep.volume_off_specimen == pytest.approx(dep.deposited_volume, rel=1e-9)
    assert not np.any(dep.heightfield.fill)


def test_second_pass_adds_to_the_first(station, specimen, hf):
    area = float(specimen.area(0, 0.08))
    speed = station.extruder.flow / (0.4 * area)
    traj = straight_pass(station, speed=speed)
    first = run(station, specimen, hf, traj, lag=0.1, dead_time=0.05, flow_cv=0.0)
    second = run(station, specimen, first.heightfield, traj, lag=0.1, dead_time=0.05,
                 flow_cv=0.0)
    assert fill_volume(second) == pytest.approx(
        first.deposited_volume + second.deposited_volume, rel=5e-3)
    fill, _, length = slab(second)
    assert fill.sum() * hf.cell ** 2 / length == pytest.approx(0.8 * area, rel=0.03)
    assert parts(second) == pytest.approx(second.deposited_volume, rel=5e-3)
    # the surface under the filler is unchanged
    np.testing.assert_allclose(second.heightfield.z - second.heightfield.fill, hf.z, atol=1e-6)


# --------------------------------------------------------------------------------------------
# Slumping beside the grooves


def cross_section(dep: Deposit, x_lo=-0.01, x_hi=0.01):
    """Mean fill thickness (rows,) across the middle of the pass, and the cell centres' y."""
    h = dep.heightfield
    _, ys = h.coords()
    return h.fill[:, middle_cols(h, x_lo, x_hi)].astype(float).mean(axis=1), ys


@pytest.mark.parametrize("speed", [0.020, 0.006])
def test_surface_bead_slumps_to_the_plastic_profile(station, specimen, hf, speed):
    y = 0.035                                               # well beside the groove
    traj = straight_pass(station, speed=speed, y=y)
    dep = run(station, specimen, hf, traj, lag=0.1, dead_time=0.05, flow_cv=0.0)
    area = dep.q_run / speed                                # 46 and 153 mm^2
    assert dep.volume_on_surface == pytest.approx(dep.deposited_volume, rel=1e-9)
    assert dep.volume_in_grooves == 0.0 and dep.volume_off_specimen < 1e-12 * area
    assert fill_volume(dep) == pytest.approx(dep.deposited_volume, rel=1e-6)
    prof, ys = cross_section(dep)
    cell = dep.heightfield.cell
    assert prof.sum() * cell == pytest.approx(area, rel=1e-3)          # nothing runs along it
    on = prof > 1e-6
    width = on.sum() * cell
    # the Nye profile h = sqrt(2 L (w/2 - |u|)) of the same area, far wider than the nozzle
    w = float(nye_width(area))
    assert width == pytest.approx(w, rel=0.03) and width > 4 * station.tool.nozzle_diameter
    assert prof.max() == pytest.approx(math.sqrt(YIELD_LENGTH * w), rel=0.02)
    assert ys[on].mean() == pytest.approx(y, abs=2 * cell)                # symmetric about it
    u = np.abs(ys - y)
    inside = u < 0.45 * w
    expected = np.sqrt(2 * YIELD_LENGTH * np.clip(0.5 * w - u, 0, None))
    assert np.abs(prof - expected)[inside].max() < 0.05 * prof.max()
    # at rest and at the limit: h |dh/du| = |d(h^2/2)/du| = L across the whole bead, to the
    # tolerance of the 0.4 mm grid it was relaxed on
    span = 4
    phi = 0.5 * prof ** 2
    grad = np.abs(phi[span:] - phi[:-span]) / (span * cell) / YIELD_LENGTH
    grad = grad[on[span:] & on[:-span]]
    assert np.median(grad) == pytest.approx(1.0, abs=0.05)
    assert np.quantile(grad, 0.99) < 1.25


def test_yield_length_sets_how_far_the_paste_spreads(station, specimen, hf):
    traj = straight_pass(station, speed=0.010, y=0.030)
    widths, heights = [], []
    for L in (0.5e-3, 1e-3, 2e-3, math.inf):
        dep = run(station, specimen, hf, traj, lag=0.1, dead_time=0.05, flow_cv=0.0,
                  yield_length=L)
        prof, _ = cross_section(dep)
        widths.append((prof > 1e-6).sum() * dep.heightfield.cell)
        heights.append(prof.max())
        assert fill_volume(dep) == pytest.approx(dep.deposited_volume, rel=1e-6)
    assert widths[0] > widths[1] > widths[2] > widths[3]
    assert heights[0] < heights[1] < heights[2] < heights[3]
    # no slumping: the nozzle's disc, as the paste landed
    assert widths[3] == pytest.approx(station.tool.nozzle_diameter, abs=3e-4)


def test_paste_slumping_over_a_groove_edge_runs_into_it(station, specimen, hf):
    half_w = 0.5 * float(specimen.width(0, 0.08))
    y = half_w + station.tool.nozzle_diameter / 2 + 0.002      # the footprint misses it
    traj = straight_pass(station, speed=0.020, y=y)
    dep = run(station, specimen, hf, traj, lag=0.1, dead_time=0.05, flow_cv=0.0)
    assert dep.volume_in_grooves > 0.1 * dep.deposited_volume   # ran in over the edge
    assert dep.volume_on_surface > 0.3 * dep.deposited_volume   # the rest stays beside it
    assert dep.volume_above_grooves == 0.0
    assert parts(dep) == pytest.approx(dep.deposited_volume, rel=1e-9)
    assert fill_volume(dep) == pytest.approx(dep.deposited_volume, rel=1e-6)
    fill, groove, length = slab(dep)
    assert fill[groove].sum() * hf.cell ** 2 / length == pytest.approx(
        dep.volume_in_grooves / 0.150, rel=0.1)                  # the pass is 150 mm long
    # in the groove it lies levelled at the bottom; beside it, the bead starts at the edge
    z = dep.heightfield.z[:, middle_cols(hf)]
    assert z[groove & (fill > 0)].max() < -1e-3
    prof, ys = cross_section(dep)
    beside = (ys > half_w) & (prof > 1e-6)
    assert ys[beside].min() < half_w + 3 * hf.cell
    assert not np.any(prof[(ys < -half_w)])                  # nothing on the far side


def test_paste_over_the_block_edge_falls_on_the_table(station, specimen, hf):
    edge = specimen.size[1] / 2
    traj = straight_pass(station, speed=0.010, y=edge - 0.006)  # lands on the block
    dep = run(station, specimen, hf, traj, lag=0.1, dead_time=0.05, flow_cv=0.0)
    assert dep.volume_off_specimen > 0.1 * dep.deposited_volume
    assert dep.volume_on_surface > 0.3 * dep.deposited_volume
    assert parts(dep) == pytest.approx(dep.deposited_volume, rel=1e-9)
    assert fill_volume(dep) == pytest.approx(dep.deposited_volume, rel=1e-6)
    prof, ys = cross_section(dep)
    table = ys > edge
    assert prof[table].sum() * hf.cell == pytest.approx(
        dep.volume_off_specimen / 0.150, rel=0.1)
    assert ys[table & (prof > 0)].max() < edge + 2e-3          # at the foot of the edge


def test_second_surface_pass_adds_to_the_first(station, specimen, hf):
    traj = straight_pass(station, speed=0.020, y=0.030)
    first = run(station, specimen, hf, traj, lag=0.1, dead_time=0.05, flow_cv=0.0)
    second = run(station, specimen, first.heightfield, traj, lag=0.1, dead_time=0.05,
                 flow_cv=0.0)
    assert fill_volume(second) == pytest.approx(
        first.deposited_volume + second.deposited_volume, rel=1e-6)
    np.testing.assert_allclose(second.heightfield.z - second.heightfield.fill, hf.z, atol=1e-6)


# --------------------------------------------------------------------------------------------
# Errors and the bench


def test_bad_inputs_raise_crackfill_errors(station, specimen, hf):
    traj = straight_pass(station, speed=0.020)
    kw = dict(T_base_specimen=station.specimen.T_base_specimen, extruder=station.extruder,
              nozzle_diameter=station.tool.nozzle_diameter, rng=np.random.default_rng(0))
    with pytest.raises(CrackfillError, match="nozzle_diameter"):
        deposit(specimen, hf, traj, **{**kw, "nozzle_diameter": 0.0})
    with pytest.raises(CrackfillError, match="dt"):
        deposit(specimen, hf, traj, dt=0.0, **kw)
    with pytest.raises(CrackfillError, match="T_base_specimen"):
        deposit(specimen, hf, traj, **{**kw, "T_base_specimen": np.ones((4, 4))})
    for bad in (0.0, -1e-3, float("nan"), "1 mm"):
        with pytest.raises(CrackfillError, match="yield_length"):
            deposit(specimen, hf, traj, yield_length=bad, **kw)


def test_bench_reports_seconds():
    result = bench_deposit()
    assert set(result) >= {"deposit_s", "heightfield_s", "steps"}
    assert result["deposit_s"] > 0 and result["steps"] > 8000


def test_the_flow_wanders_within_a_run_by_its_ripple(station, specimen, hf):
    traj = straight_pass(station, speed=0.002)          # 75 s with the extruder on
    ex = dataclasses.replace(station.extruder, flow_cv=0.0, lag=0.05, dead_time=0.0)
    kwargs = dict(T_base_specimen=station.specimen.T_base_specimen, extruder=ex,
                  nozzle_diameter=station.tool.nozzle_diameter, yield_length=math.inf)
    steady = deposit(specimen, hf, traj, rng=np.random.default_rng(1), **kwargs)
    wander = deposit(specimen, hf, traj, rng=np.random.default_rng(1), ripple=0.03,
                     ripple_time=1.0, **kwargs)
    on = (steady.t > 1.0) & (steady.t < 70.0)
    ratio = wander.q[on] / steady.q[on]
    assert ratio.std() == pytest.approx(0.03, rel=0.35)
    assert abs(ratio.mean() - 1.0) < 0.02
    # slow: neighbouring 2 ms samples hardly differ, a few seconds apart they are unrelated
    assert np.corrcoef(ratio[:-1], ratio[1:])[0, 1] > 0.99
    assert abs(np.corrcoef(ratio[:-2500], ratio[2500:])[0, 1]) < 0.3
    assert wander.deposited_volume == pytest.approx(parts(wander), rel=1e-9)
    with pytest.raises(CrackfillError, match="ripple"):
        deposit(specimen, hf, traj, rng=np.random.default_rng(1), ripple=1.5, **kwargs)
