"""crackfill run's figures: drawn in worker processes or here, the same bytes, in one order."""

from __future__ import annotations

import os

import numpy as np
import pytest

from crackfill.report import run_report
from crackfill.report.run_figures import fill_error_figure, profile_overlay_figure

_PARENT = os.getpid()


def _series(seed: int):
    rng = np.random.default_rng(seed)
    s = np.sort(rng.random(40)) * 0.15
    return [("crackfill", s, rng.normal(0.0, 0.05, 40))]


def _profiles(seed: int):
    rng = np.random.default_rng(seed)
    x = np.linspace(-0.02, 0.02, 400)
    return [(f"point {i}", (x, 0.4 + 1e-3 * rng.random(400)), (x, 0.4 + 1e-3 * rng.random(400)))
            for i in range(3)]


def _dies_in_a_worker(*args, **kwargs):
    if os.getpid() != _PARENT:
        os._exit(3)                          # a worker killed half-way
    return fill_error_figure(*args, **kwargs)


def _jobs(draw_error=fill_error_figure):
    F = run_report._Figure
    return [F("profiles.png", profile_overlay_figure, (_profiles(1),), {"title": "p"}),
            F("fill_error.png", draw_error, (_series(2),), {"title": "e"}),
            F("path_speed.png", fill_error_figure, (_series(3),), {"title": "s"})]


@pytest.fixture
def fake_jobs(monkeypatch):
    def use(jobs):
        monkeypatch.setattr(run_report, "_figure_jobs", lambda result: jobs)
    return use


def test_workers_and_this_process_draw_the_same_bytes_in_the_report_order(fake_jobs):
    fake_jobs(_jobs())
    ran = []
    here, extra = run_report._figures(None, processes=1, meanwhile=lambda: ran.append(1) or 7)
    if not run_report._workers(2):
        pytest.skip("no fork on this platform: figures are drawn here only")
    away, extra_away = run_report._figures(None, processes=2,
                                           meanwhile=lambda: ran.append(2) or 8)
    assert (extra, extra_away, ran) == (7, 8, [1, 2])
    assert list(here) == ["path_speed.png", "fill_error.png", "profiles.png"]   # _ORDER
    assert list(away) == list(here)
    for name in here:
        assert here[name][:8] == b"\x89PNG\r\n\x1a\n"
        assert away[name] == here[name], name


def test_a_worker_that_dies_leaves_its_figures_to_this_process(fake_jobs):
    if not run_report._workers(2):
        pytest.skip("no fork on this platform")
    fake_jobs(_jobs(draw_error=_dies_in_a_worker))
    drawn, _ = run_report._figures(None, processes=2)
    fake_jobs(_jobs())
    expected, _ = run_report._figures(None, processes=1)
    assert drawn == expected


def _no_data(*args, **kwargs):
    raise ValueError("no data to draw")


def test_an_error_in_a_figure_comes_out_of_the_worker(fake_jobs):
    if not run_report._workers(2):
        pytest.skip("no fork on this platform")
    fake_jobs(_jobs() + [run_report._Figure("calibration.png", _no_data, ())])
    with pytest.raises(ValueError, match="no data to draw"):
        run_report._figures(None, processes=2)


def test_one_cpu_draws_here():
    assert run_report._workers(1) == 0
    assert run_report._workers(0) == 0
    assert run_report._workers(3) in (0, 3)


@pytest.mark.slow
def test_the_default_runs_figures_are_the_same_drawn_here_or_in_workers():
    from crackfill.station import load_station
    from crackfill.workflow import run_workflow

    result = run_workflow(load_station(), seed=0, progress=None)
    here, _ = run_report._figures(result, processes=1)
    away, _ = run_report._figures(result, processes=2)
    assert list(here) == list(away) == [n for n in run_report._ORDER if n in here]
    assert set(here) == set(run_report._ORDER)
    for name in here:
        assert away[name] == here[name], name
