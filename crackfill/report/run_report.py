"""The outputs of ``crackfill run``: report.json (stable keys), report.html, figures, files.

report.json keys (documented in the README; stable once published)::

    station, seed
    fill: eps_mean, eps_std, eps_median, eps_signed_mean, n_points, coverage, open_past_ends_mm,
          truth {open_volume_fraction, spill_mm3, groove_volume_mm3, eps_mean_dense,
                 eps_p95_dense, length_found_fraction, n_dense}  (the simulator's truth),
          rounds [{round, kind ("fill" | "touch-up"), ran, strokes, cycle_s, planned_mm3,
                   extruded_mm3, eps_mean, eps_signed_mean, coverage, eps_mean_dense,
                   eps_signed_mean_dense, open_volume_fraction, spill_mm3; a touch-up also
                   points_open, points_touched, skipped {reason: points}, and note when it
                   laid nothing}]   (fill.* above: after the last round)
    localization: rgbd_vs_truth_rms_mm, laser_vs_truth_rms_mm,
                  rgbd_vs_laser_mean_abs_mm {x, y, z, distance}
    timing: cycle_s (the fill and every touch-up), ideal_cycle_s, pipeline_s, touch_up_s
    script: path, lines, check_errors

and, beside them, ``method``, ``speed``, ``stages`` and ``material`` (may grow).
"""

from __future__ import annotations

import concurrent.futures as cf
import json
import multiprocessing
import os
from collections.abc import Callable
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from crackfill import geometry
from crackfill.fileio import output_folder, write_atomic
from crackfill.localize import project
from crackfill.preview import build_scene, render_page
from crackfill.refine import save_waypoints
from crackfill.report.figures import calibration_figure, detection_figure
from crackfill.report.html import render_html
from crackfill.report.run_figures import (fill_error_figure, fill_truth_figure,
                                          filled_surface_figure, path_speed_figure,
                                          profile_overlay_figure)

__all__ = ["report_dict", "write_run", "FIGURE_WORKERS"]

#: Most worker processes the figures are drawn in (fewer on fewer CPUs; none on one CPU or
#: where processes cannot be forked).
FIGURE_WORKERS = 4


def report_dict(result, *, script_path: str) -> dict:
    """report.json of a :class:`crackfill.workflow.RunResult`."""
    summary = result.fill.summary()
    loc = result.localization
    return {
        "station": result.station.name,
        "seed": result.seed,
        "fill": {k: summary[k] for k in ("eps_mean", "eps_std", "eps_median",
                                         "eps_signed_mean", "n_points")}
        | {"coverage": result.coverage,
           "open_past_ends_mm": sum(e.length for e in result.end_rescans) * 1e3,
           "truth": result.truth.summary(),
           "rounds": [r.summary() for r in result.rounds]},
        "localization": {k: loc[k] for k in ("rgbd_vs_truth_rms_mm", "laser_vs_truth_rms_mm",
                                             "rgbd_vs_laser_mean_abs_mm")},
        "timing": dict(result.timing),
        "script": {"path": script_path, "lines": result.script.count("\n"),
                   "check_errors": result.check_errors},
        "method": result.method,
        "speed": result.speed if isinstance(result.speed, str) else result.speed * 1e3,
        "stages": [{"name": s.name, "seconds": round(s.seconds, 4), "note": s.note,
                    "sim_seconds": round(s.sim_seconds, 4)}
                   for s in result.stages],
        "material": {"planned_mm3": result.plan.volume * 1e9,
                     "extruded_mm3": result.deposit.deposited_volume * 1e9,
                     "in_crack_mm3": result.deposit.volume_in_grooves * 1e9,
                     "above_crack_mm3": result.deposit.volume_above_grooves * 1e9,
                     "beside_crack_mm3": (result.deposit.volume_on_surface
                                          + result.deposit.volume_off_specimen) * 1e9},
    }


@dataclass(frozen=True, eq=False)
class _Figure:
    """One figure to draw: ``draw(*args, **kwargs)`` gives its PNG bytes; ``travels``: its
    inputs are small enough to send to a worker process."""

    name: str
    draw: Callable[..., bytes]
    args: tuple
    kwargs: dict = field(default_factory=dict)
    travels: bool = True

    def png(self) -> bytes:
        return self.draw(*self.args, **self.kwargs)


def _figure_jobs(result) -> list[_Figure]:
    """The figures of a run, the slowest to draw first (the default run's: 0.3-0.5 s each
    for the first five, 0.15-0.3 s for the others)."""
    station, sim, det = result.station, result.sim, result.detection
    name = f"{station.name}, seed {result.seed}, {result.method}"
    hf = sim.surface
    x, y = hf.coords()
    fill = hf.fill if hf.fill is not None else np.zeros_like(hf.z)
    jobs = [_Figure("filled_specimen.png", filled_surface_figure,
                    (hf.z, fill, (x[0], x[-1], y[0], y[-1])),
                    {"title": f"after the fill ({name})"}, travels=False)]   # 40 MB in
    pairs = []
    for k, i, pre in result.pre_profiles:
        post = result.post_profiles[k][i]
        offset = sum(len(r.points) for r in result.refined[:k]) + i
        pairs.append((f"stroke {k} point {i}: eps {result.fill.eps[offset]:.3f}",
                      (pre.x, pre.z), (post.x, post.z)))
    jobs.append(_Figure("profiles.png", profile_overlay_figure, (pairs,),
                        {"title": "pre- and post-fill profiles"}))
    truth = result.truth
    jobs.append(_Figure("fill_truth.png", fill_truth_figure,
                        (truth.points, truth.status(), truth.eps_signed, truth.s, truth.crack,
                         tuple(sim.specimen.size[:2])),
                        {"title": f"the fill against the true crack ({name})"}))
    T_camera_base = geometry.invert(det.frame.T_base_flange @ station.tool.T_flange_camera)
    waypoints_rc = [project(geometry.apply(T_camera_base, b.path), det.frame.K)
                    for b in det.graph.branches]
    labels = [f"crack {c.id}: {c.length * 1e3:.0f} mm" for c in det.graph.components()]
    jobs.append(_Figure("detection.png", detection_figure,
                        (det.frame.rgb, det.mask, det.graph_image, waypoints_rc, labels),
                        {"title": name}))
    true_lines = [sim.truth_centerline(i) for i in range(sim.specimen.n_cracks)]
    rgbd = np.concatenate([r.rgbd_points for r in result.refined])
    jobs.append(_Figure("path_speed.png", path_speed_figure,
                        ([(s.points, s.speed) for s in result.plan.strokes], rgbd, true_lines),
                        {"title": f"planned path and speed ({name})"}))
    if result.model is not None and result.model.rows:
        jobs.append(_Figure("calibration.png", calibration_figure, (result.model,)))
    arcs, start = [], 0.0
    for r in result.refined:
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(r.points, axis=0), axis=1))])
        arcs.append(start + s)
        start += s[-1]
    series = [(("fill" if r.index == 0 else f"after touch-up {r.index}"),
               np.concatenate(arcs), r.fill.eps_signed) for r in result.rounds if r.ran]
    jobs.append(_Figure("fill_error.png", fill_error_figure,
                        (series or [(result.method, np.concatenate(arcs),
                                     result.fill.eps_signed)],),
                        {"title": f"signed fill error per point after each round ({name})"}))
    return jobs


#: The order the figures are written in (and report.html lists the folder in).
_ORDER = ("detection.png", "path_speed.png", "fill_error.png", "fill_truth.png",
          "profiles.png", "filled_specimen.png", "calibration.png")


def _workers(processes: int | None) -> int:
    """Worker processes to draw in: ``processes`` (None: one per CPU this process may use,
    at most FIGURE_WORKERS), none on one CPU or where a process cannot be forked."""
    if processes is None:
        cpus = (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
                else os.cpu_count() or 1)
        processes = min(cpus, FIGURE_WORKERS)
    if processes < 2 or "fork" not in multiprocessing.get_all_start_methods():
        return 0
    return processes


def _figures(result, *, processes: int | None = None,
             meanwhile: Callable[[], object] = lambda: None) -> tuple[dict[str, bytes], object]:
    """The run's figures ``{file name: PNG bytes}`` and what ``meanwhile()`` returns.

    Worker processes (:func:`_workers`) and this one draw the figures at once, the slowest
    first, each taking the next when it is done; this process runs ``meanwhile`` (the
    preview) first and draws the figures whose inputs are too large to send. On one CPU
    all of it is done here, one after the other. A figure's bytes depend only on its
    inputs: the same in any process, and the dict is in the same order. The workers are
    forked (they start in milliseconds, with matplotlib already imported) and only draw,
    with matplotlib and numpy: no OpenCV or network runs in them, whose thread pools a
    fork could catch half-way (crackfill.compare spawns its workers for that reason). A
    worker that dies leaves its figures to this process; an error in a figure comes out
    here as it would without workers.
    """
    jobs = _figure_jobs(result)
    workers = min(_workers(processes), sum(job.travels for job in jobs))
    if not workers:
        extra = meanwhile()
        drawn = {job.name: job.png() for job in jobs}
        return {name: drawn[name] for name in _ORDER if name in drawn}, extra
    todo, away, drawn = list(jobs), {}, {}
    context = multiprocessing.get_context("fork")
    with cf.ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        def feed():
            """Give each idle worker the next figure that travels."""
            while sum(not f.done() for _, f in away.values()) < workers:
                job = next((j for j in todo if j.travels), None)
                if job is None:
                    return
                todo.remove(job)
                try:
                    away[job.name] = (job, pool.submit(job.draw, *job.args, **job.kwargs))
                except BrokenProcessPool:
                    todo.append(job)            # drawn here below
                    return

        feed()
        extra = meanwhile()
        while todo:
            job = todo.pop(0)
            drawn[job.name] = job.png()
            feed()
        for name, (job, future) in away.items():
            try:
                drawn[name] = future.result()
            except BrokenProcessPool:           # its worker died (killed): drawn here
                drawn[name] = job.png()
    return {name: drawn[name] for name in _ORDER if name in drawn}, extra


def write_run(result, out) -> list[Path]:
    """Write fill.script, plan.json, waypoints.json, report.json, report.html, preview.html
    (the 3D preview of the run, :mod:`crackfill.preview`) and the figures into ``out``: all
    of them or none (everything is computed first, then written into a
    temporary folder that is moved into place, see :func:`crackfill.fileio.output_folder`).
    Returns the paths in ``out``."""
    out = Path(out)
    report = report_dict(result, script_path=str(out / "fill.script"))
    figures, preview = _figures(result, meanwhile=lambda: render_page(build_scene(
        result.script, station=result.station, filename=str(out / "fill.script"),
        plan=result.plan, run=result)))
    model = result.model
    extra = {
        "mode": result.speed if isinstance(result.speed, str)
        else f"fixed {result.speed * 1e3:g} mm/s",
        "stages": [{"name": s.name, "seconds": s.seconds, "note": s.note}
                   for s in result.stages],
        "rgbd_vs_laser_std_mm": result.localization["rgbd_vs_laser_std_mm"],
        "model_text": model.describe(),
        "calibration_rows": model.to_dict()["rows"],
        "has_calibration_figure": "calibration.png" in figures,
        "plan_text": (f"{len(result.plan.strokes)} stroke(s), {result.plan.n_points} points, "
                      f"estimated cycle {result.plan.cycle_time:.2f} s, material "
                      f"{result.plan.volume * 1e9:.0f} mm^3."),
    }
    html = render_html(report, extra)
    with output_folder(out) as tmp:
        written = [write_atomic(tmp / "fill.script", result.script),
                   result.plan.save(tmp / "plan.json"),
                   *[path for r in result.rounds[1:] if r.ran for path in (
                       write_atomic(tmp / f"touch_up_{r.index}.script", r.script),
                       r.plan.save(tmp / f"touch_up_{r.index}.plan.json"))],
                   save_waypoints(tmp / "waypoints.json", result.refined,
                                  station=result.station.name),
                   model.save(tmp / "model.json")]
        written += [write_atomic(tmp / name, data) for name, data in figures.items()]
        written.append(write_atomic(tmp / "report.html", html))
        written.append(write_atomic(tmp / "preview.html", preview))
        written.append(write_atomic(tmp / "report.json", json.dumps(report, indent=2) + "\n"))
    return [out / path.name for path in written]
