"""The main job, ``crackfill run``: the whole workflow on the embedded simulated station.

capture -> detect -> route -> laser scan and refine -> calibrate (or the given model) -> plan
-> compile -> check -> interpret -> deposit -> re-scan -> validate. Every step is a stage
function; this module only passes results along, times them and keeps what the report shows.
A stage's error is prefixed with the stage's name (``laser: scan pose of stroke 2 point 14:
...``); the stages themselves name the stroke and point.

A method is data (:class:`Method`): the stage functions it runs for the route, the laser and
the plan. Two run the same way on the same station, seed, sensors and calibration
(:data:`METHODS`): ``"crackfill"`` (the default: graph route, laser line across the local
tangent, the crack followed to its tips, adaptive plan with blends and flow leads) and
``"paper"`` (:mod:`crackfill.baseline`).

:func:`run_workflow` is :func:`prepare_run` (capture to calibrate: nothing there depends on
the speed) then :func:`finish_run` (plan onwards, at one speed). The bench finishes one
prepared run at each of the paper's speeds, each on a copy (:meth:`Prepared.copy`): the same
rows as a run from the start at each speed, for one capture, detection and laser stage.
"""

from __future__ import annotations

import copy
import time
import warnings
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from crackfill import baseline, touchup, validate
from crackfill.errors import CrackfillError, CrackfillWarning
from crackfill.pipeline import capture_pose, find_cracks, route_from_refined, scan_and_refine
from crackfill.plan import plan as crackfill_plan
from crackfill.refine import junction_points, route_scan_poses, scan_poses
from crackfill.rescan import coverage, rescan_past_ends
from crackfill.route import route as make_route
from crackfill.sim.calibration import calibrated_model
from crackfill.sim.station import SimStation
from crackfill.station import Station
from crackfill.urscript.compiler import make_program
from crackfill.urscript.interpret import interpret

__all__ = ["Method", "METHODS", "RunResult", "Round", "Prepared", "run_workflow",
           "prepare_run", "finish_run"]


@dataclass(frozen=True)
class Method:
    """A method as the stage functions it runs (each ``stage(data, ..., station)``).

    Attributes
    ----------
    name : str
    route : str
        The route method (:data:`crackfill.route.METHODS`).
    scan_and_refine : callable
        ``(route, sensors, station) -> [RefinedStroke]``: the laser stage (``sensors`` has
        ``profile(T_base_flange)``).
    scan_poses : callable
        ``(stroke, station, stroke_index=, seed=) -> (poses, joints)``: where the re-scan
        after the fill looks.
    plan : callable
        ``(refined, model, station, speed=) -> FillPlan``.
    """

    name: str
    route: str
    scan_and_refine: Callable
    scan_poses: Callable
    plan: Callable


#: The methods ``crackfill run --method`` and the bench run, by name.
METHODS = {
    "crackfill": Method("crackfill", "graph", scan_and_refine, scan_poses, crackfill_plan),
    "paper": Method("paper", "axis-sort", baseline.paper_scan_and_refine,
                    baseline.paper_scan_poses, baseline.paper_plan),
}


class _TimedSim:
    """The simulator with the time spent inside it counted (the pipeline time excludes it)."""

    def __init__(self, sim):
        self.sim = sim
        self.seconds = 0.0

    def _timed(self, name, *args):
        start = time.perf_counter()
        try:
            return getattr(self.sim, name)(*args)
        finally:
            self.seconds += time.perf_counter() - start

    def capture(self, T):
        return self._timed("capture", T)

    def profile(self, T):
        return self._timed("profile", T)

    def execute(self, trajectory):
        return self._timed("execute", trajectory)


@dataclass
class Stage:
    """One finished stage: its wall time, what it did, and the part of that time spent inside
    the simulator (its sensors and its deposition; the pipeline's own time is the rest)."""

    name: str
    seconds: float
    note: str
    sim_seconds: float = 0.0


@dataclass(eq=False)
class RunResult:
    """Everything one run made, for the report and the bench."""

    station: Station
    seed: int
    method: str
    speed: str | float
    stages: list[Stage] = field(default_factory=list)
    detection: object = None
    route: object = None
    refined: list = field(default_factory=list)
    model: object = None
    pre_profiles: list = field(default_factory=list)   # (stroke, point, profile) before fill
    end_rescans: list = field(default_factory=list)    # crackfill.rescan.EndRescan
    localization: dict = field(default_factory=dict)
    timing: dict = field(default_factory=dict)
    sim: object = None
    rounds: list = field(default_factory=list)   # Round: the fill, then each touch-up

    # the fill's program and what it did: round 0's
    plan = property(lambda self: self._fill_round("plan"))
    script = property(lambda self: self._fill_round("script", ""))
    diagnostics = property(lambda self: self._fill_round("diagnostics", []))
    trajectory = property(lambda self: self._fill_round("trajectory"))
    motion = property(lambda self: self._fill_round("motion"))
    deposit = property(lambda self: self._fill_round("deposit"))
    # the specimen as the last round that ran left it (crackfill.validate.FillErrors,
    # fill.coverage, crackfill.sim.truth.FillTruth, the re-scan's profiles)
    fill = property(lambda self: self._last_round("fill"))
    coverage = property(lambda self: self._last_round("coverage", float("nan")))
    truth = property(lambda self: self._last_round("truth"))
    post_profiles = property(lambda self: self._last_round("post_profiles", []))

    def _fill_round(self, name: str, default=None):
        return getattr(self.rounds[0], name) if self.rounds else default

    def _last_round(self, name: str, default=None):
        ran = [r for r in self.rounds if r.ran and r.fill is not None]
        return getattr(ran[-1], name) if ran else default

    @property
    def check_errors(self) -> int:
        return sum(1 for d in self.diagnostics if d.severity == "error")


@dataclass(eq=False)
class Round:
    """One program run on the specimen and the re-scan after it: the fill (round 0) or a
    touch-up (:mod:`crackfill.touchup`).

    ``fill``, ``truth`` and ``coverage`` measure the specimen after this round; a touch-up
    round that found nothing to lay has ``plan`` None and says why in ``note``.
    """

    index: int
    plan: object = None
    script: str = ""
    diagnostics: list = field(default_factory=list)
    trajectory: object = None
    motion: object = None
    deposit: object = None
    post_profiles: list = field(default_factory=list)
    fill: object = None
    truth: object = None
    coverage: float = float("nan")
    selection: object = None          # crackfill.touchup.Selection (touch-ups)
    note: str = ""

    @property
    def ran(self) -> bool:
        return self.plan is not None

    def summary(self) -> dict:
        """Its entry of report.json's ``fill.rounds``."""
        out = {"round": self.index, "kind": "fill" if self.index == 0 else "touch-up",
               "ran": self.ran}
        if self.selection is not None:
            out |= {"points_open": self.selection.n_open,
                    "points_touched": self.selection.n_touched,
                    "skipped": {k: len(v) for k, v in self.selection.skipped.items()}}
        if self.note:
            out["note"] = self.note
        if not self.ran:
            return out
        fill, truth = self.fill.summary(), self.truth.summary()
        return out | {
            "strokes": len(self.plan.strokes), "cycle_s": float(self.motion.duration),
            "planned_mm3": self.plan.volume * 1e9,
            "extruded_mm3": self.deposit.deposited_volume * 1e9,
            "eps_mean": fill["eps_mean"], "eps_signed_mean": fill["eps_signed_mean"],
            "coverage": self.coverage,
            "eps_mean_dense": truth["eps_mean_dense"],
            "eps_signed_mean_dense": float(np.mean(self.truth.eps_signed)),
            "open_volume_fraction": truth["open_volume_fraction"],
            "spill_mm3": truth["spill_mm3"]}


class _Stages:
    """Runs the stages of one run: times each, reports it, names it in its errors."""

    def __init__(self, result: RunResult, progress, sim: _TimedSim):
        self.result, self.progress, self.sim = result, progress, sim

    @contextmanager
    def named(self, name: str):
        """A CrackfillError raised inside comes out the same, with ``name: `` in front."""
        try:
            yield
        except CrackfillError as exc:
            if exc.args and isinstance(exc.args[0], str):
                exc.args = (f"{name}: {exc.args[0]}",) + exc.args[1:]
            raise

    def run(self, name: str, stage: Callable[[], object], note: Callable[[object], str]):
        """``stage()``, timed, reported with ``note(its result)`` and named in its errors."""
        start, sim_start = time.perf_counter(), self.sim.seconds
        with self.named(name):
            out = stage()
        self.done(name, time.perf_counter() - start, note(out), self.sim.seconds - sim_start)
        return out

    def done(self, name: str, seconds: float, note: str, sim_seconds: float = 0.0) -> None:
        self.result.stages.append(Stage(name, seconds, note, sim_seconds))
        if self.progress:
            self.progress(f"[{len(self.result.stages):2d}] {name:<11s} {seconds:6.2f} s  {note}")


def run_workflow(station: Station, *, seed: int = 0, speed: str | float = "adaptive",
                 method: str = "crackfill", model=None, sim=None, touch_up: int = 0,
                 progress: Callable[[str], None] | None = print) -> RunResult:
    """Run the whole job on the simulated station; see the module docstring.

    Parameters
    ----------
    station : Station
    seed : int
        Seeds the simulator (sensor noise, robot repeatability, the flow of each run).
    speed : "adaptive" or float
        Adaptive speeds, or one fixed TCP speed in m/s (the paper's Table 2 runs).
    method : str
        A name of :data:`METHODS`.
    model : ExtrusionModel, optional
        Use this extrusion model instead of calibrating on the simulated station first.
    sim : SimStation, optional
        The simulator to run on (default: a new one for ``station`` seeded with ``seed``).
    touch_up : int
        Touch-up rounds after the fill, at most (:func:`_touch_up_rounds`; 0: none).
    progress : callable or None
        Called with one line per finished stage.
    """
    prepared = prepare_run(station, seed=seed, method=method, model=model, sim=sim,
                           progress=progress)
    return finish_run(prepared, speed=speed, touch_up=touch_up, progress=progress)


@dataclass(eq=False)
class Prepared:
    """A run up to the plan (:func:`prepare_run`), for :func:`finish_run`.

    Attributes
    ----------
    result : RunResult
        Its capture to calibrate stages done (``speed`` None until :func:`finish_run`);
        ``result.sim`` is the simulator, in the state those stages left it.
    sim : _TimedSim
        The same simulator, with the time spent inside it so far.
    pipeline_s : float
        The pipeline's time so far (the simulator's and the calibration's left out).
    """

    result: RunResult
    sim: _TimedSim
    pipeline_s: float

    def copy(self) -> "Prepared":
        """A deep copy to finish at another speed: its own simulator (random state, surface,
        robot's last joints) and results. The specimen and its pristine surface are shared:
        they never change (a deposition makes a new surface), and the simulator's caches
        know them."""
        sim = self.result.sim
        kept = {id(sim.specimen): sim.specimen, id(sim.pristine): sim.pristine}
        return copy.deepcopy(self, kept)


def prepare_run(station: Station, *, seed: int = 0, method: str = "crackfill", model=None,
                sim=None, progress: Callable[[str], None] | None = print) -> Prepared:
    """The stages of :func:`run_workflow` before the plan: capture, detect, route, laser and
    calibrate (the same parameters but ``speed``; none of those stages reads it)."""
    if method not in METHODS:
        raise CrackfillError(f"method {method!r}: choose one of {', '.join(METHODS)}")
    how = METHODS[method]
    sim = sim or SimStation(station, rng=np.random.default_rng(seed))
    timed = _TimedSim(sim)
    result = RunResult(station, seed, method, None, sim=sim)
    stages = _Stages(result, progress, timed)
    pipeline_start = time.perf_counter()

    frame = stages.run("capture", lambda: timed.capture(capture_pose(station)),
                       lambda f: f"RGB-D frame {f.rgb.shape[1]}x{f.rgb.shape[0]}")
    result.detection = stages.run(
        "detect", lambda: find_cracks(frame, station),
        lambda d: f"{d.graph.n_components} crack(s), {len(d.graph.branches)} branch(es), "
                  f"{sum(len(b.path) for b in d.graph.branches)} waypoints"
                  + (f"; the floor of a wide groove from depth ({len(d.recesses)})"
                     if d.recesses else ""))
    result.route = stages.run(
        "route", lambda: make_route(result.detection.graph, method=how.route),
        lambda r: f"{len(r.strokes)} stroke(s), {r.process_length * 1e3:.0f} mm, air "
                  f"{r.air_length * 1e3:.0f} mm")

    def laser_note(refined):
        n_failed = sum(int((~r.measured).sum()) for r in refined)
        dropped = len(result.route.strokes) - len(refined)
        return (f"{sum(len(r.points) for r in refined)} points refined, {n_failed} from "
                "neighbours" + (f"; {dropped} stroke(s) left out: the laser found no crack "
                                "there" if dropped else ""))

    result.refined = stages.run("laser", lambda: how.scan_and_refine(result.route, timed,
                                                                     station), laser_note)
    given = model
    result.model = stages.run(
        "calibrate",
        lambda: given if given is not None else calibrated_model(station, seed=seed),
        lambda m: f"{'given' if given is not None else 'calibrated'}: {m.describe()}")
    # calibration is a job of its own (once per batch of paste), on its own simulated plate:
    # it is not part of the pipeline time
    calibration_s = result.stages[-1].seconds
    pipeline_s = time.perf_counter() - pipeline_start - timed.seconds - calibration_s
    return Prepared(result, timed, pipeline_s)


def finish_run(prepared: Prepared, *, speed: str | float = "adaptive", touch_up: int = 0,
               progress: Callable[[str], None] | None = print) -> RunResult:
    """The stages of :func:`run_workflow` from the plan on, at ``speed``, after
    :func:`prepare_run`, then up to ``touch_up`` touch-up rounds; they change ``prepared``
    (its simulator fills the specimen): finish a :meth:`Prepared.copy` to finish it at
    another speed too."""
    result, timed = prepared.result, prepared.sim
    sim, station, how = result.sim, result.station, METHODS[result.method]
    result.speed = speed
    stages = _Stages(result, progress, timed)
    start, sim_start = time.perf_counter(), timed.seconds

    first = Round(0)              # the fill; touch-ups follow
    result.rounds = [first]
    first.plan = stages.run(
        "plan", lambda: how.plan(result.refined, result.model, station, speed=speed),
        lambda p: f"{len(p.strokes)} stroke(s), {p.n_points} points, est. "
                  f"{p.cycle_time:.1f} s, {p.volume * 1e9:.0f} mm^3")
    with stages.named("compile"):            # compile, then check on the station's rules
        program = make_program(result.plan, station)
    first.script, first.diagnostics = program.text, list(program.diagnostics)
    stages.done("compile", program.compile_seconds, f"{result.script.count(chr(10))} lines")
    stages.done("check", program.check_seconds, f"{result.check_errors} error(s), "
                f"{len(result.diagnostics) - result.check_errors} warning(s)")
    pipeline_s = (prepared.pipeline_s + time.perf_counter() - start
                  - (timed.seconds - sim_start))

    first.trajectory, first.motion = stages.run(
        "interpret", lambda: interpret(result.script, station=station, filename="fill.script"),
        lambda out: f"cycle {out[1].duration:.2f} s")

    # the re-scan looks at the refined points; a few are scanned before the fill too, for
    # the pre/post overlay of the report
    scan_poses_post = [poses for poses, _ in route_scan_poses(
        route_from_refined(result.refined), station, scan=how.scan_poses)]
    overlay = _overlay_points(scan_poses_post)
    result.pre_profiles = [(k, i, timed.profile(scan_poses_post[k][i])) for k, i in overlay]

    first.deposit = stages.run(
        "deposit", lambda: timed.execute(result.trajectory),
        lambda d: f"{d.deposited_volume * 1e9:.0f} mm^3 extruded ({d.volume_in_grooves * 1e9:.0f} "
                  "in the crack)")
    n_points = sum(len(r.points) for r in result.refined)

    def rescanned():
        first.post_profiles = [[timed.profile(T) for T in poses] for poses in scan_poses_post]
        result.end_rescans = rescan_past_ends(result.refined, timed, station,
                                              junctions=junction_points(result.route))

    stages.run("re-scan", rescanned,
               lambda _: f"{n_points} profiles at the points; past {len(result.end_rescans)} "
                         f"stroke end(s): {_open_past_ends(result) * 1e3:.1f} mm still open")

    def validated():
        first.fill = validate.fill_errors(result.refined, first.post_profiles)
        first.coverage = coverage(first.fill, result.refined, result.end_rescans)
        first.truth = sim.truth_fill()
        result.localization = _localization(result, sim)
        result.timing = {"cycle_s": float(result.motion.duration),
                         "ideal_cycle_s": _ideal_cycle(result),
                         "pipeline_s": float(pipeline_s)}
        return result.fill.summary(), result.truth.summary()

    stages.run("validate", validated,
               lambda s: f"fill error mean {s[0]['eps_mean']:.3f}, median "
                         f"{s[0]['eps_median']:.3f}, signed {s[0]['eps_signed_mean']:+.3f}, "
                         f"coverage {result.coverage:.1%}; "
                         f"truth: {s[1]['open_volume_fraction']:.1%} of the groove open, "
                         f"dense eps mean {s[1]['eps_mean_dense']:.3f}")
    _touch_up_rounds(result, touch_up, stages, scan_poses_post)
    return result


def _touch_up_rounds(result: RunResult, n: int, stages: "_Stages", poses: list) -> None:
    """Up to ``n`` touch-up rounds after the fill: from the last re-scan, the strokes of
    :func:`crackfill.touchup.select`, planned (:func:`crackfill.plan.plan`, one pass along
    each), compiled, checked, interpreted and run on the simulator, then the points
    re-scanned at ``poses`` (the fill's re-scan poses) and scored again. Stops early when
    nothing is left to lay (every point within tolerance, or skipped and said why). Each
    round is in ``result.rounds`` (its fill, truth, coverage and post profiles are then the
    last round's); ``timing`` counts the touch-ups' cycle in."""
    station, timed, model = result.station, stages.sim, result.model
    for index in range(1, n + 1):
        last = result.rounds[-1]
        name, filename = f"touch-up {index}", f"touch_up_{index}.script"
        try:
            # the fill is done and measured: a touch-up the planner or the checker refuses
            # ends the rounds, said, and the run is reported as it stands
            selection = touchup.select(result.refined, last.fill, model, station)
            plan, selection = touchup.plan_touch_up(selection, result.refined, model, station)
            program = None if plan is None else make_program(plan, station, filename=filename)
        except CrackfillError as exc:
            note = f"refused: {exc}"
            warnings.warn(f"{name}: {exc}; no touch-up", CrackfillWarning, stacklevel=3)
            result.rounds.append(Round(index, note=note))
            stages.done(name, 0.0, note)
            break
        if plan is None:
            result.rounds.append(Round(index, selection=selection,
                                       note=f"nothing to lay: {selection.describe()}"))
            stages.done(name, 0.0, result.rounds[-1].note)
            break

        def run_round():
            trajectory, motion = interpret(program.text, station=station, filename=filename)
            deposit = timed.execute(trajectory)
            post = [[timed.profile(T) for T in stroke] for stroke in poses]
            fill = validate.fill_errors(result.refined, post)
            return Round(index, plan, program.text, list(program.diagnostics), trajectory,
                         motion, deposit, post, fill, result.sim.truth_fill(),
                         coverage(fill, result.refined, result.end_rescans),
                         selection=selection)

        def note(r):
            before, after = last.truth.summary(), r.truth.summary()
            return (f"{selection.describe()}; {r.deposit.deposited_volume * 1e9:.0f} mm^3, "
                    f"cycle {r.motion.duration:.2f} s; eps {last.fill.summary()['eps_mean']:.3f}"
                    f" -> {r.fill.summary()['eps_mean']:.3f}; truth: open "
                    f"{before['open_volume_fraction']:.1%} -> {after['open_volume_fraction']:.1%}"
                    f", dense eps {before['eps_mean_dense']:.3f} -> "
                    f"{after['eps_mean_dense']:.3f}")

        result.rounds.append(stages.run(name, run_round, note))
    touch_up_s = float(sum(r.motion.duration for r in result.rounds[1:] if r.ran))
    result.timing["cycle_s"] = float(result.motion.duration) + touch_up_s
    result.timing["touch_up_s"] = touch_up_s


def _open_past_ends(result: RunResult) -> float:
    """Crack length (m) the re-scan found still open past the strokes' ends."""
    return float(sum(e.length for e in result.end_rescans))


def _localization(result: RunResult, sim) -> dict:
    # points with an RGB-D origin (the tip search finds some beyond the camera's)
    compared = [r.measured & np.isfinite(r.rgbd_points).all(axis=1) for r in result.refined]
    laser = np.concatenate([r.points[c] for r, c in zip(result.refined, compared)])
    rgbd = np.concatenate([r.rgbd_points[c] for r, c in zip(result.refined, compared)])
    u_laser = sim.truth_nearest(laser)[2]
    u_rgbd = sim.truth_nearest(rgbd)[2]
    table = validate.rgbd_vs_laser(result.refined)
    return {
        "rgbd_vs_truth_rms_mm": float(np.sqrt(np.mean(u_rgbd**2)) * 1e3),
        "laser_vs_truth_rms_mm": float(np.sqrt(np.mean(u_laser**2)) * 1e3),
        "rgbd_vs_laser_mean_abs_mm": {k: table[k]["mean"] * 1e3
                                      for k in ("x", "y", "z", "distance")},
        "rgbd_vs_laser_std_mm": {k: table[k]["std"] * 1e3 for k in ("x", "y", "z", "distance")},
    }


def _ideal_cycle(result: RunResult) -> float:
    """The whole true groove volume (the simulator's, not the routed part) over the model's
    flow, plus the time the program spends outside strokes (moves between them, approach and
    retract), from the interpreted trajectory. A stroke lasts from its first point (the
    priming dwell in it) until the TCP leaves its last (a hold there in it too): the waits
    the plan chose count against it, not in the ideal."""
    model = result.model
    q = float(model.flow(np.sqrt(model.v_min * model.v_max)))
    t, P = result.trajectory.t, result.trajectory.P_base_tcp
    inside, after = 0.0, t[0]
    for stroke in result.plan.strokes:
        start = _first_time_at(t, P, stroke.poses[0, :3, 3], after)
        end = _first_time_at(t, P, stroke.poses[-1, :3, 3], start, leaving=True)
        inside += end - start
        after = end
    return result.truth.groove_volume / q + (float(result.motion.duration) - inside)


def _first_time_at(t, P, point, after, tol=1e-5, leaving=False) -> float:
    """The first time after ``after`` that the TCP is within ``tol`` of ``point``
    (``leaving``: the last time of that first stay)."""
    at = (np.linalg.norm(P - point, axis=1) < tol) & (t >= after)
    near = np.flatnonzero(at)
    if not len(near):
        raise CrackfillError("the interpreted trajectory does not reach a stroke's point: "
                             "the program and the plan disagree")
    i = int(near[0])
    if leaving:
        gone = np.flatnonzero(~at[i:])
        i = i + int(gone[0]) - 1 if len(gone) else len(t) - 1
    return float(t[i])


def _overlay_points(poses: list[np.ndarray], n: int = 4) -> list[tuple[int, int]]:
    """``n`` (stroke, point) pairs spread evenly over the route, ends left out."""
    pairs = [(k, i) for k, p in enumerate(poses) for i in range(len(p))]
    if len(pairs) <= n:
        return pairs
    picks = np.linspace(0, len(pairs) - 1, n + 2)[1:-1].round().astype(int)
    return [pairs[j] for j in picks]
