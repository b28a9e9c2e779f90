"""The side-by-side bench: crackfill's method against the paper's, on the same specimens,
seeds, sensors, noise and calibration (``crackfill bench --out DIR``).

For every specimen and seed the extrusion is calibrated on the simulated station (once per
seed in fact: the model is cached by the plate station, which the specimen does not
change), then each method runs on a fresh simulator with that seed: crackfill's default
(adaptive), the paper's adaptive mode and the paper's fixed speeds (Table 2). The paper's
six runs share everything before the plan (capture, detection, route, laser stage; none of
it reads the speed): a process runs that once and finishes each speed on a copy of it,
simulator and random state included (:func:`crackfill.workflow.prepare_run`), so each row
is the one a run from the start would give. bench.json holds one row per run and a summary:

* ``eps_ratio_worst``: the largest, over specimens, of crackfill's mean fill error divided by
  the paper's adaptive mean fill error (each averaged over the seeds);
* ``cycle_ratio_worst``: the same for the cycle time;
* ``open_volume_fraction_worst``, ``eps_mean_dense_worst``: the largest over specimens of
  crackfill's seed-mean groove volume left open and fill error along the whole true crack
  (``fill.truth`` of the run report: the simulator's truth, not crackfill's waypoints);
* ``coverage_worst``: the smallest over specimens of crackfill's seed-mean ``fill.coverage``
  (its own re-scan, past the strokes' ends too: :mod:`crackfill.rescan`);
* ``touch_up_open_volume_fraction_worst``, ``touch_up_eps_mean_dense_worst``,
  ``touch_up_cycle_over_ideal_worst``: the worst run of crackfill with one touch-up round
  (:mod:`crackfill.touchup`; the fill's and the touch-up's cycle over the ideal), None when
  that method did not run; a row of it also has ``rounds`` (report.json's ``fill.rounds``)
  and ``touch_up_s``;
* ``failed_runs``: the runs that ended in an error (``error`` in the row), and
  ``skipped_runs``: those a setting stopped with nothing to fill (``skipped`` in the row:
  every crack a hairline with ``[plan] hairline = "skip"``, :class:`NothingToFill`).
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from crackfill.errors import CrackfillError, CrackfillWarning, NothingToFill

__all__ = ["compare", "check_methods", "specimen_files", "default_jobs", "PAPER_FIXED_SPEEDS", "table2", "table3"]

#: The paper's fixed speeds (Table 2), mm/s.
PAPER_FIXED_SPEEDS = (6, 8, 10, 15, 20)
CRACKFILL = "crackfill adaptive"
TOUCH_UP = "crackfill touch-up"
PAPER = "paper adaptive"


#: The groups of methods ``compare(methods=...)`` (``crackfill bench --methods``) can run.
METHOD_GROUPS = ("crackfill", "touch-up", "paper", "paper-fixed")


def _methods(groups=METHOD_GROUPS) -> list[tuple[str, str, object, int]]:
    """``(label, method, speed, touch-up rounds)`` of each run: crackfill's adaptive method,
    the same with one touch-up round, the paper's adaptive mode, the paper's fixed speeds
    (Table 2), as ``groups`` chooses."""
    methods = [(CRACKFILL, "crackfill", "adaptive", 0)] if "crackfill" in groups else []
    methods += [(TOUCH_UP, "crackfill", "adaptive", 1)] if "touch-up" in groups else []
    methods += [(PAPER, "paper", "adaptive", 0)] if "paper" in groups else []
    if "paper-fixed" in groups:
        methods += [(f"paper {v} mm/s", "paper", v * 1e-3, 0) for v in PAPER_FIXED_SPEEDS]
    return methods


def specimen_files(selection=None) -> list[Path]:
    """The specimen files a comparison runs on (``crackfill bench --specimens``).

    ``selection``: None for every shipped specimen, or a list whose items are each a folder
    (its ``*.toml`` files but the calibration plate, in name order), a specimen file, or a
    shipped specimen's name (``y_branch``). Each file comes once, in the order named.

    Raises
    ------
    CrackfillError
        An item that is none of those, or a folder without specimen files.
    """
    from crackfill import resources

    items = [resources.specimens_dir()] if selection is None else list(selection)
    if not items:
        raise CrackfillError("no specimens selected: name specimen files, shipped specimens "
                             "or folders of specimen files (*.toml)")
    files: dict[Path, None] = {}
    for item in items:
        path = Path(item)
        if path.is_dir():
            found = sorted(p for p in path.glob("*.toml") if p.stem != "calibration_plate")
            if not found:
                raise CrackfillError(f"{path}: no specimen files (*.toml)")
            files |= dict.fromkeys(found)
        elif path.is_file() or (path.suffix in ("", ".toml") and path.parent == Path(".")):
            files[resources.find_shipped(path, resources.specimens_dir(), "specimen")] = None
        else:
            raise CrackfillError(f"{path}: not a folder of specimen files (*.toml), a "
                                 "specimen file or a shipped specimen's name")
    return list(files)


def default_jobs() -> int:
    """Worker processes of a comparison when none are asked for: the CPUs this process may
    run on."""
    import os

    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except AttributeError:              # not on Linux
        return max(os.cpu_count() or 1, 1)


def check_methods(methods) -> None:
    """Refuse a method group that is not one of :data:`METHOD_GROUPS`, naming it."""
    unknown = [m for m in methods if m not in METHOD_GROUPS]
    if unknown:
        raise CrackfillError(f"unknown method {', '.join(unknown)}; choose from "
                             f"{', '.join(METHOD_GROUPS)}")


def compare(specimens: list[str], seeds: list[int], *, station: str | None = None,
            methods=METHOD_GROUPS, jobs: int = 1,
            progress: Callable[[str], None] | None = print) -> dict:
    """Run the ``methods`` (groups of :data:`METHOD_GROUPS`) on every specimen and seed;
    return the bench.json dict.

    ``jobs`` > 1 runs the calibrations and runs in that many worker processes; every run
    draws only from its own seed, so the rows (kept in the order one process makes them) are
    the same as with ``jobs=1``. ``progress`` gets one line per finished run, with how many
    are done and the expected time left.
    """
    check_methods(methods)
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise CrackfillError(f"jobs = {jobs!r}: give a whole number of processes >= 1")
    tasks = [(specimen, seed) for specimen in specimens for seed in seeds]
    runs_of = _methods(methods)
    clock = _Progress(len(tasks) * len(runs_of), progress)
    if jobs == 1 or len(tasks) * len(runs_of) <= 1:
        runs = []
        for specimen, seed in tasks:
            model = _calibrate(station, specimen, seed)
            for first, end in _groups(runs_of):
                group = runs_of[first:end]
                prepared = _prepare(station, specimen, seed, group[0][1], model)
                for run in group:
                    runs.append(_finish(prepared, specimen, seed, run))
                    clock.done(runs[-1])
    else:
        runs = _run_parallel(tasks, runs_of, station, jobs, clock)
    return {"runs": runs, "summary": _summary(runs)}


def _groups(runs_of: list[tuple]) -> list[tuple[int, int]]:
    """``(first, end)`` of each stretch of :func:`_methods` entries with one method: the runs
    that share one run up to the plan (:func:`_prepare`)."""
    starts = [k for k, run in enumerate(runs_of) if k == 0 or run[1] != runs_of[k - 1][1]]
    return list(zip(starts, starts[1:] + [len(runs_of)]))


def _calibrate(station, specimen: str, seed: int):
    """The extrusion model every method of one specimen and seed is given: calibrated on the
    simulated plate, or as calibrated before (:func:`crackfill.sim.calibration.calibrated_model`,
    kept in the user's cache)."""
    from crackfill.sim.calibration import calibrated_model
    from crackfill.station import load_station

    return calibrated_model(load_station(station, specimen=specimen), seed=seed)


def _prepare(station, specimen: str, seed: int, method: str, model) -> tuple:
    """The run of ``method`` up to the plan on a fresh simulator
    (:func:`crackfill.workflow.prepare_run`), for :func:`_finish` at each speed: ``(prepared
    or the CrackfillError it raised, the messages of the CrackfillWarnings it gave)``."""
    import numpy.random

    from crackfill.sim.station import SimStation
    from crackfill.station import load_station
    from crackfill.workflow import prepare_run

    st = load_station(station, specimen=specimen)
    sim = SimStation(st, rng=numpy.random.default_rng(seed))
    try:
        with _kept_warnings() as messages:
            prepared = prepare_run(st, seed=seed, method=method, model=model, sim=sim,
                                   progress=None)
    except CrackfillError as exc:
        return exc, []
    return prepared, messages


def _finish(prepared: tuple, specimen: str, seed: int, method: tuple) -> dict:
    """One bench.json row: ``method`` (a :func:`_methods` entry) from the plan on, on a copy
    of what :func:`_prepare` gave (which stays as it was, for the next speed).

    The stages before the plan do not read the speed, so the row is the one
    :func:`crackfill.workflow.run_workflow` from the start on a fresh simulator gives; the
    warnings those stages gave are in it.
    """
    from crackfill.workflow import finish_run

    label, _, speed, touch_up = method
    head = {"specimen": Path(str(specimen)).stem, "seed": seed, "method": label}
    before_plan, messages = prepared
    if isinstance(before_plan, CrackfillError):
        return _failed_row(head, before_plan)
    try:
        with _kept_warnings() as caught:
            result = finish_run(before_plan.copy(), speed=speed, touch_up=touch_up,
                                progress=None)
    except CrackfillError as exc:
        return _failed_row(head, exc)
    return _row(head, messages + caught, result)


def _row(head: dict, messages: list[str], result) -> dict:
    """The bench.json row of a finished run (:class:`crackfill.workflow.RunResult`) that gave
    the warnings ``messages``."""
    fill = result.fill.summary()
    loc = result.localization
    return head | {"warnings": messages,
                   "eps_mean": fill["eps_mean"], "eps_median": fill["eps_median"],
                   "eps_std": fill["eps_std"],
                   "eps_signed_mean": fill["eps_signed_mean"],
                   "coverage": result.coverage,
                   "open_past_ends_mm": sum(e.length for e in result.end_rescans) * 1e3,
                   "cycle_s": result.timing["cycle_s"],
                   "ideal_cycle_s": result.timing["ideal_cycle_s"],
                   "touch_up_s": result.timing["touch_up_s"],
                   "rounds": [r.summary() for r in result.rounds],
                   "laser_vs_truth_rms_mm": loc["laser_vs_truth_rms_mm"],
                   "rgbd_vs_laser_mean_abs_mm": loc["rgbd_vs_laser_mean_abs_mm"],
                   "truth": result.truth.summary()}


def _failed_row(head: dict, exc: CrackfillError) -> dict:
    """The row of a run that ended in ``exc``: ``skipped`` (its message) where a setting left
    nothing to fill, else ``error``."""
    return head | {"eps_mean": None, "eps_median": None, "eps_std": None, "coverage": None,
                   "cycle_s": None, "laser_vs_truth_rms_mm": None, "truth": None,
                   ("skipped" if isinstance(exc, NothingToFill) else "error"): str(exc)}


@contextmanager
def _kept_warnings():
    """The messages of the CrackfillWarnings given inside, each time one is given."""
    messages = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", CrackfillWarning)
        yield messages
    messages.extend(str(w.message) for w in caught if issubclass(w.category, CrackfillWarning))


#: In a worker process of :func:`_run_parallel`: the run up to the plan it made last, under
#: its group's key (one pool per comparison, so a key names one group).
_PREPARED: dict = {}


def _run_in_worker(group: tuple, station, specimen: str, seed: int, method: tuple,
                   model) -> tuple[dict, int]:
    """:func:`_finish` in a worker process, from the run up to the plan this worker made
    last when that was ``group``'s, else from a new one (kept instead); and the worker's
    process id."""
    if group not in _PREPARED:
        _PREPARED.clear()
        _PREPARED[group] = _prepare(station, specimen, seed, method[1], model)
    return _finish(_PREPARED[group], specimen, seed, method), os.getpid()


def _calibrate_in_worker(station, specimen: str, seed: int) -> tuple[object, int]:
    return _calibrate(station, specimen, seed), os.getpid()


def _run_parallel(tasks, runs_of, station, jobs: int, clock: "_Progress") -> list[dict]:
    """:func:`compare`'s loop on ``jobs`` worker processes.

    At most ``jobs`` pieces of work are in flight. A worker keeps the run up to the plan it
    made last (:func:`_run_in_worker`), so a free worker takes, in this order: a run of the
    group it keeps (the paper's next speed, without its capture, detection and laser stage
    again); a run of a group no other worker keeps; the next calibration; a run of another
    worker's group (in the last minutes: it makes that group's run up to the plan again).
    Rows come in from the start, and the rows do not depend on which worker made them.
    Workers are started with "spawn" (a fresh interpreter: no thread pool of OpenCV or BLAS
    inherited half-way through a fork).
    """
    import concurrent.futures as cf
    import multiprocessing

    group_of = [g for g, (first, end) in enumerate(_groups(runs_of)) for _ in range(first, end)]
    rows: dict[tuple[int, int], dict] = {}
    ready: list[tuple[int, int, object]] = []   # (task, method, model) waiting for a worker
    kept: dict[int, tuple[int, int]] = {}       # worker's pid -> (task, group) it keeps
    free: list[int] = []                        # pids of the workers without work
    next_task = 0
    in_flight: dict[cf.Future, tuple] = {}

    def pick(pid) -> int | None:
        """Where in ``ready`` the next run of worker ``pid`` is (None: the next calibration)."""
        mine = kept.get(pid)
        others = {group for p, group in kept.items() if p != pid}
        groups = [(t, group_of[m]) for t, m, _ in ready]
        for wanted in (lambda group: group == mine, lambda group: group not in others):
            found = next((i for i, group in enumerate(groups) if wanted(group)), None)
            if found is not None:
                return found
        return None if next_task < len(tasks) else 0

    context = multiprocessing.get_context("spawn")
    with cf.ProcessPoolExecutor(max_workers=jobs, mp_context=context) as pool:
        try:
            while next_task < len(tasks) or ready or in_flight:
                while len(in_flight) < jobs and (ready or next_task < len(tasks)):
                    pid = free.pop(0) if free else None     # None: one not started yet
                    i = pick(pid)
                    if i is not None:
                        t, m, model = ready.pop(i)
                        specimen, seed = tasks[t]
                        future = pool.submit(_run_in_worker, (t, group_of[m]), station,
                                             specimen, seed, runs_of[m], model)
                        in_flight[future] = ("run", t, m)
                    else:
                        specimen, seed = tasks[next_task]
                        future = pool.submit(_calibrate_in_worker, station, specimen, seed)
                        in_flight[future] = ("calibrate", next_task, None)
                        next_task += 1
                finished, _ = cf.wait(in_flight, return_when=cf.FIRST_COMPLETED)
                for future in sorted(finished, key=lambda f: in_flight[f][1:]):
                    kind, t, m = in_flight.pop(future)
                    value, pid = future.result()
                    free.append(pid)
                    if kind == "calibrate":
                        ready.extend((t, k, value) for k in range(len(runs_of)))
                        ready.sort(key=lambda item: item[:2])
                    else:
                        rows[t, m] = value
                        kept[pid] = (t, group_of[m])
                        clock.done(rows[t, m])
        except BaseException:
            for future in in_flight:
                future.cancel()
            raise
    return [rows[key] for key in sorted(rows)]


class _Progress:
    """One line per finished run: the run's figures, how many are done, the time left
    (the mean time per finished run so far times the runs to go)."""

    def __init__(self, total: int, emit):
        import time

        self.total, self.emit, self.n = total, emit, 0
        self._clock = time.perf_counter
        self.start = self._clock()

    def done(self, row: dict) -> None:
        self.n += 1
        if not self.emit:
            return
        elapsed = self._clock() - self.start
        left = elapsed / self.n * (self.total - self.n)
        self.emit(f"[{self.n:{len(str(self.total))}d}/{self.total}] {_row_line(row)}  "
                  f"({_duration(elapsed)} in, about {_duration(left)} left)")


def _duration(seconds: float) -> str:
    seconds = int(round(seconds))
    return f"{seconds // 60}:{seconds % 60:02d}" if seconds >= 60 else f"{seconds} s"


def _row_line(row: dict) -> str:
    head = f"{row['specimen']:<20s} seed {row['seed']:<3d} {row['method']:<19s}"
    if row.get("error"):
        return f"{head} failed: {row['error']}"
    if row.get("skipped"):
        return f"{head} skipped: {row['skipped']}"
    truth = row["truth"]
    return (f"{head} eps mean {row['eps_mean']:.3f} median {row['eps_median']:.3f} "
            f"cycle {row['cycle_s']:6.2f} s  laser {row['laser_vs_truth_rms_mm']:.3f} mm  "
            f"truth: open {truth['open_volume_fraction']:.3f} dense eps "
            f"{truth['eps_mean_dense']:.3f}")


def _mean(rows, key):
    values = [r[key] for r in rows if r.get(key) is not None]
    return float(np.mean(values)) if values else math.nan


def _truth_mean(rows, key):
    values = [r["truth"][key] for r in rows if r.get("truth")]
    return float(np.mean(values)) if values else math.nan


def _summary(runs: list[dict]) -> dict:
    ratios_eps, ratios_cycle, per_specimen = [], [], {}
    open_worst, dense_worst, coverage_worst = [], [], []
    for specimen in dict.fromkeys(r["specimen"] for r in runs):
        mine = [r for r in runs if r["specimen"] == specimen and r["method"] == CRACKFILL]
        paper = [r for r in runs if r["specimen"] == specimen and r["method"] == PAPER]
        if mine and all(r.get("skipped") for r in mine):
            # nothing to fill, by the setting (a hairline specimen): not a worst case
            per_specimen[specimen] = {"skipped": mine[0]["skipped"]}
            continue
        e_ratio = _mean(mine, "eps_mean") / _mean(paper, "eps_mean")
        c_ratio = _mean(mine, "cycle_s") / _mean(paper, "cycle_s")
        open_fraction = _truth_mean(mine, "open_volume_fraction")
        dense = _truth_mean(mine, "eps_mean_dense")
        coverage = _mean(mine, "coverage")
        per_specimen[specimen] = {"eps_ratio": e_ratio, "cycle_ratio": c_ratio,
                                  "open_volume_fraction": open_fraction,
                                  "eps_mean_dense": dense, "coverage": coverage}
        touched = [r for r in runs if r["specimen"] == specimen and r["method"] == TOUCH_UP
                   and r.get("truth")]
        if touched:
            per_specimen[specimen]["touch_up"] = {
                "open_volume_fraction_worst": max(r["truth"]["open_volume_fraction"]
                                                  for r in touched),
                "eps_mean_dense_worst": max(r["truth"]["eps_mean_dense"] for r in touched),
                "cycle_over_ideal_worst": max(r["cycle_s"] / r["ideal_cycle_s"]
                                              for r in touched)}
        coverage_worst.append(-coverage)     # the lowest coverage is the worst
        open_worst.append(open_fraction)
        dense_worst.append(dense)
        ratios_eps.append(e_ratio)
        ratios_cycle.append(c_ratio)

    def worst(values):
        # a failed paper run makes the ratio NaN: it is not a win to hide
        return float(max(values)) if values and not any(math.isnan(v) for v in values) else None

    touched = [v["touch_up"] for v in per_specimen.values() if "touch_up" in v]

    def touch_up_worst(key):
        return max(t[key] for t in touched) if touched else None

    return {"eps_ratio_worst": worst(ratios_eps), "cycle_ratio_worst": worst(ratios_cycle),
            "touch_up_open_volume_fraction_worst":
                touch_up_worst("open_volume_fraction_worst"),
            "touch_up_eps_mean_dense_worst": touch_up_worst("eps_mean_dense_worst"),
            "touch_up_cycle_over_ideal_worst": touch_up_worst("cycle_over_ideal_worst"),
            "open_volume_fraction_worst": worst(open_worst),
            "eps_mean_dense_worst": worst(dense_worst),
            "coverage_worst": None if worst(coverage_worst) is None else -worst(coverage_worst),
            "per_specimen": per_specimen,
            "failed_runs": sum(1 for r in runs if r.get("error")),
            "skipped_runs": sum(1 for r in runs if r.get("skipped"))}


def table2(bench: dict) -> str:
    """Table 2 style: fill error and time per method, averaged over seeds, per specimen, with
    the truth's groove volume left open and fill error along the whole true crack."""
    lines = []
    runs = bench["runs"]
    for specimen in dict.fromkeys(r["specimen"] for r in runs):
        lines.append(f"{specimen}")
        lines.append(f"  {'method':<19s} {'eps mean':>9s} {'std':>7s} {'median':>7s} "
                     f"{'time s':>7s} {'failed':>6s} {'open':>6s} {'dense eps':>9s}")
        for label in dict.fromkeys(r["method"] for r in runs):
            rows = [r for r in runs if r["specimen"] == specimen and r["method"] == label]
            failed = sum(1 for r in rows if r.get("error"))
            skipped = [r["skipped"] for r in rows if r.get("skipped")]
            if skipped and len(skipped) == len(rows):
                lines.append(f"  {label:<19s} skipped ({len(rows)} runs): {skipped[0]}")
                continue
            lines.append(f"  {label:<19s} {_mean(rows, 'eps_mean'):9.3f} "
                         f"{_mean(rows, 'eps_std'):7.3f} {_mean(rows, 'eps_median'):7.3f} "
                         f"{_mean(rows, 'cycle_s'):7.2f} {failed:6d} "
                         f"{_truth_mean(rows, 'open_volume_fraction'):6.3f} "
                         f"{_truth_mean(rows, 'eps_mean_dense'):9.3f}")
    return "\n".join(lines)


def table3(bench: dict) -> str:
    """Table 3 style: RGB-D-only minus laser-refined (mean abs, mm) and laser vs truth."""
    lines = [f"{'specimen':<20s} {'method':<16s} {'|dx|':>6s} {'|dy|':>6s} {'|dz|':>6s} "
             f"{'dist':>6s} {'laser-truth RMS':>16s}"]
    runs = bench["runs"]
    for specimen in dict.fromkeys(r["specimen"] for r in runs):
        for label in (CRACKFILL, PAPER):
            if not any(r["method"] == label for r in runs):
                continue                      # not run (bench --methods)
            rows = [r for r in runs if r["specimen"] == specimen and r["method"] == label
                    and r.get("truth")]
            if not rows:
                lines.append(f"{specimen:<20s} {label:<16s} (every run failed)")
                continue
            d = {k: float(np.mean([r["rgbd_vs_laser_mean_abs_mm"][k] for r in rows]))
                 for k in ("x", "y", "z", "distance")}
            lines.append(f"{specimen:<20s} {label:<16s} {d['x']:6.2f} {d['y']:6.2f} "
                         f"{d['z']:6.2f} {d['distance']:6.2f} "
                         f"{_mean(rows, 'laser_vs_truth_rms_mm'):13.3f} mm")
    return "\n".join(lines)
