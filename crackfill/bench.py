"""``crackfill bench``: measured speed of the parts with a speed target.

Each entry times one part on this machine and returns its figures; the command prints them.
Targets (from the issues): a 1920x1080 RGB-D frame <= 1 s, a 1024-point laser profile <= 2 ms,
the pipeline (capture to checked script, the simulator's own time left out) <= 1 s on the
default station and <= 2 s on the largest specimen.
"""

from __future__ import annotations

import contextlib
import math
import os
import tempfile
import time
import warnings

import numpy as np

from crackfill import detect, geometry, kinematics, resources
from crackfill.detect import _onnx
from crackfill.extrusion import ExtrusionModel
from crackfill.fillplan import FillPlan, PlanStroke, plan_items
from crackfill.geometry import apply, looking_down
from crackfill.motion import run_motion
from crackfill.pipeline import capture_pose
from crackfill.plan import PlanWarning, plan
from crackfill.refine import RefinedStroke
from crackfill.sim.calibration import calibrated_model
from crackfill.sim.camera import render
from crackfill.sim.deposition import deposit
from crackfill.sim.laser import simulate_profile
from crackfill.sim.mesh import specimen_mesh
from crackfill.sim.specimen import load_specimen, specimen_from_table
from crackfill.sim.station import SimStation
from crackfill.station import load_station
from crackfill.trajectory import Trajectory
from crackfill.urscript.check import check
from crackfill.urscript.compiler import compile_plan, program_stats
from crackfill.urscript.parser import parse
from crackfill.workflow import run_workflow

__all__ = ["BENCHES", "bench_kinematics", "bench_compile", "bench_plan", "bench_pipeline",
           "PIPELINE_STAGES", "largest_specimen", "bench_render", "bench_profile",
           "bench_deposit", "bench_specimen_mesh", "bench_program", "bench_check"]


def bench_kinematics(n: int = 2000) -> dict:
    """Microseconds per UR10e forward and inverse (all branches) kinematics call."""
    rng = np.random.default_rng(0)
    Q = rng.uniform(-np.pi, np.pi, (n, 6))
    start = time.perf_counter()
    poses = [kinematics.forward(q) for q in Q]
    fk = (time.perf_counter() - start) / n
    start = time.perf_counter()
    solutions = sum(len(kinematics.inverse(T)) for T in poses)
    ik = (time.perf_counter() - start) / n
    return {"forward_us": fk * 1e6, "inverse_us": ik * 1e6, "solutions_per_pose": solutions / n}


def bench_plan(n: int = 5000) -> dict:
    """Seconds to plan one ``n``-point stroke and to time its program.

    The stroke is a Lissajous curve over the default station's specimen (about 140 x 90 mm,
    points ~0.5 mm apart for 5,000) with areas of 45-140 mm^2, planned adaptively with the
    paper's flow (919 mm^3/s, 6-20 mm/s). ``plan_s`` is :func:`crackfill.plan.plan` (IK,
    limits, speeds, blends, and the cycle-time estimate), ``motion_s`` one
    :func:`crackfill.motion.run_motion` of the same program (target: well under 1 s).
    """
    station = load_station()
    centre = station.specimen.T_base_specimen[:3, 3]
    t = np.linspace(0.0, 2.0 * np.pi, n)
    P = centre + np.column_stack([0.07 * np.sin(t), 0.045 * np.sin(1.7 * t + 0.3),
                                  np.zeros(n)])
    area = 95e-6 + 45e-6 * np.sin(9.0 * t)
    stroke = RefinedStroke(P, P.copy(), np.tile([0.0, 0.0, 1.0], (n, 1)), area,
                           np.full(n, 0.01), np.full(n, 0.005), np.ones(n, bool), ("",) * n, 0)
    model = ExtrusionModel("flow", {"Q": 919e-9}, {"Q": 0.0}, 0.006, 0.020, source="bench")
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PlanWarning)  # overfill notes are not what is timed
        result = plan([stroke], model, station)
    plan_s = time.perf_counter() - start
    items = plan_items(result)
    start = time.perf_counter()
    motion = run_motion(items, q_start=result.q_home, dh=station.robot.dh,
                        T_flange_tcp=result.T_flange_tcp)
    motion_s = time.perf_counter() - start
    return {"points": result.n_points, "plan_s": plan_s, "motion_s": motion_s,
            "samples": len(motion.t), "cycle_time_s": result.cycle_time}


def bench_program(n: int = 5000) -> str:
    """A socket program of ``n`` process waypoints written one ``movep`` per waypoint, each
    after a comment line (about ``2 n`` lines), on the default station's specimen."""
    s = np.linspace(0.0, 1.0, n)
    x = -0.2 + 0.4 * s
    y = -0.7 + 0.03 * np.sin(2 * np.pi * 2 * s)
    lines = ["def crackfill_bench():",
             "  set_tcp(p[0.000000, 0.000000, 0.190000, 0.000000, 0.000000, 0.000000])",
             "  set_target_payload(2.400000, [0.000000, 0.000000, 0.070000])",
             "  movej([1.570796, -1.570796, 1.570796, -1.570796, -1.570796, 0.000000], "
             "a=1.200000, v=0.500000)",
             f"  movel(p[{x[0]:.6f}, {y[0]:.6f}, 0.091000, 0.000000, 3.141593, 0.000000], "
             "a=0.500000, v=0.100000)",
             f"  movel(p[{x[0]:.6f}, {y[0]:.6f}, 0.041000, 0.000000, 3.141593, 0.000000], "
             "a=0.500000, v=0.100000)",
             "  set_standard_digital_out(0, True)",
             "  sleep(0.350)"]
    for i in range(1, n):
        r = 0.0 if i == n - 1 else 0.3 * 0.4 / n  # 30 % of the (shortest) spacing
        lines.append(f"  # point {i}: bead area {90 + 50 * np.sin(6 * np.pi * s[i]):.1f} mm^2")
        lines.append(f"  movep(p[{x[i]:.6f}, {y[i]:.6f}, 0.041000, 0.000000, 3.141593, "
                     f"0.000000], a=0.200000, v={0.006 + 0.014 * s[i]:.6f}, r={r:.6f})")
    lines += ["  set_standard_digital_out(0, False)",
              f"  movel(p[{x[-1]:.6f}, {y[-1]:.6f}, 0.091000, 0.000000, 3.141593, 0.000000], "
              "a=0.500000, v=0.100000)",
              "end"]
    return "\n".join(lines) + "\n"


def bench_check(n: int = 5000, repeats: int = 3) -> dict:
    """Seconds to parse, to check without a station, and to check with the default station
    (interpretation, value rules, timing) a program of :func:`bench_program` (best of
    ``repeats``)."""
    text = bench_program(n)
    station = load_station()
    best = {"parse_s": math.inf, "check_s": math.inf, "check_station_s": math.inf}
    for _ in range(repeats):
        start = time.perf_counter()
        parse(text, filename="bench.script")
        best["parse_s"] = min(best["parse_s"], time.perf_counter() - start)
        start = time.perf_counter()
        check(text, filename="bench.script")
        best["check_s"] = min(best["check_s"], time.perf_counter() - start)
        start = time.perf_counter()
        found = check(text, filename="bench.script", station=station)
        best["check_station_s"] = min(best["check_station_s"], time.perf_counter() - start)
    errors = [d for d in found if d.severity == "error"]
    if errors:  # the bench program is meant to be clean
        raise AssertionError(f"bench program has errors: {errors[0].format('bench.script')}")
    return {"lines": text.count("\n"), "waypoints": n, **best,
            "diagnostics": len(found)}


def bench_specimen_mesh(name: str = "straight_horizontal", *, resolution: float = 2.5e-4,
                        repeats: int = 3) -> dict:
    """Time :func:`specimen_mesh` on a shipped specimen: best of ``repeats`` runs.

    Returns ``{"specimen", "triangles", "vertices", "seconds"}``.
    """

    specimen = load_specimen(name)
    best = math.inf
    for _ in range(max(int(repeats), 1)):
        start = time.perf_counter()
        V, F = specimen_mesh(specimen, resolution=resolution)
        best = min(best, time.perf_counter() - start)
    return {"specimen": name, "triangles": len(F), "vertices": len(V), "seconds": best}


@contextlib.contextmanager
def _empty_disk_cache():
    """The simulator's disk cache (:mod:`crackfill.sim.cache`) in an empty temporary folder:
    a build is timed as a build, not as a read of what an earlier run kept."""
    before = os.environ.get("XDG_CACHE_HOME")
    with tempfile.TemporaryDirectory(prefix="crackfill-bench-") as folder:
        os.environ["XDG_CACHE_HOME"] = folder
        try:
            yield
        finally:
            if before is None:
                del os.environ["XDG_CACHE_HOME"]
            else:
                os.environ["XDG_CACHE_HOME"] = before


def bench_deposit() -> dict:
    """Seconds for a 160 mm straight pass at 10 mm/s over the default specimen.

    Returns ``heightfield_s`` (building the 0.1 mm grid, once per specimen, the disk cache
    empty), ``deposit_s``
    (one :func:`deposit` with a warm cache), ``first_deposit_s`` (with the groove cache cold),
    ``steps`` (time steps simulated) and ``slump_deposit_s`` (the same pass 30 mm beside the
    groove, where all of it slumps on the surface).
    """
    st = load_station()
    sp = load_specimen("straight_horizontal")
    T = st.specimen.T_base_specimen
    with _empty_disk_cache():
        t0 = time.perf_counter()
        hf = sp.heightfield()
        t1 = time.perf_counter()
    speed = 0.010
    t = np.linspace(0.0, 0.160 / speed, 1601)
    P = np.column_stack([-0.080 + speed * t, np.zeros_like(t), np.full_like(t, 0.005)])
    traj = Trajectory(t=t, P_base_tcp=apply(T, P), extruder_t=np.array([0.0, t[-1]]),
                      extruder_on=np.array([True, False]))
    kw = dict(T_base_specimen=T, extruder=st.extruder, nozzle_diameter=st.tool.nozzle_diameter)
    t2 = time.perf_counter()
    dep = deposit(sp, hf, traj, rng=np.random.default_rng(0), **kw)
    t3 = time.perf_counter()
    deposit(sp, hf, traj, rng=np.random.default_rng(0), **kw)
    t4 = time.perf_counter()
    beside = Trajectory(t=t, P_base_tcp=apply(T, P + [0.0, 0.030, 0.0]),
                        extruder_t=traj.extruder_t, extruder_on=traj.extruder_on)
    deposit(sp, hf, beside, rng=np.random.default_rng(0), **kw)
    t5 = time.perf_counter()
    return {"heightfield_s": t1 - t0, "first_deposit_s": t3 - t2, "deposit_s": t4 - t3,
            "steps": len(dep.t) - 1, "slump_deposit_s": t5 - t4}


def bench_profile(n: int = 200) -> dict:
    """Time :func:`simulate_profile` on the default station's specimen.

    The laser looks straight down at the crack from mid standoff with its line across the
    crack, at ``n`` positions along it, noise on. Returns ``{"n", "points", "mean_ms",
    "p95_ms"}`` (milliseconds per profile); prints nothing.
    """
    station = load_station()
    if station.specimen.inline is not None:
        specimen = specimen_from_table(station.specimen.inline, source=str(station.source))
    else:
        path = station.specimen.file
        if not path.is_absolute() and station.source is not None:
            path = station.source.parent / path
        specimen = load_specimen(path)
    hf = specimen.heightfield()
    laser = station.laser
    length = specimen.length(0)
    rng = np.random.default_rng(0)
    poses = []
    for s in np.linspace(0.05, 0.95, n) * length:
        P, tangent = specimen.point_at(0, s)
        yaw = math.atan2(tangent[1], tangent[0]) + math.pi / 2    # line across the crack
        poses.append(geometry.looking_down(P, standoff=laser.standoff, yaw=yaw))
    simulate_profile(hf, poses[0], laser, rng=rng)            # build the cached tiles
    times = np.empty(n)
    for i, T in enumerate(poses):
        start = time.perf_counter()
        simulate_profile(hf, T, laser, rng=rng)
        times[i] = time.perf_counter() - start
    return {"n": n, "points": laser.points_per_profile,
            "mean_ms": float(times.mean() * 1e3), "p95_ms": float(np.percentile(times, 95) * 1e3)}


def bench_render(repeats: int = 3) -> dict:
    """Time full-size frames of the default station's camera 0.45 m above the default specimen.

    The camera looks straight down at the centre of the top face. Returns a dict with
    ``mean_s`` and ``max_s`` (seconds per 1920x1080 frame: rgb + depth + mask, noise on, after
    a first frame), ``first_frame_s`` (the first frame of the heightfield, which also builds
    its helper rasters and textures: with an empty disk cache, unless this process holds
    them already), ``width``, ``height`` and ``repeats``. Prints nothing.
    """
    station = load_station()
    if station.specimen.file is not None:
        specimen = load_specimen(station.specimen.file)
    else:
        specimen = specimen_from_table(station.specimen.inline, source=str(station.source))
    cam = station.camera
    T = looking_down(np.zeros(3), standoff=0.45)
    rng = np.random.default_rng(0)
    with _empty_disk_cache():
        hf = specimen.heightfield()
        start = time.perf_counter()
        render(hf, T, cam, rng=rng)
        first = time.perf_counter() - start
    times = []
    for _ in range(max(int(repeats), 1)):
        start = time.perf_counter()
        render(hf, T, cam, rng=rng)
        times.append(time.perf_counter() - start)
    return {"mean_s": float(np.mean(times)), "max_s": float(np.max(times)),
            "first_frame_s": first, "width": int(cam.width), "height": int(cam.height),
            "repeats": len(times)}


def _camera(quick: bool) -> dict:
    return bench_render(repeats=1 if quick else 3)


def _laser(quick: bool) -> dict:
    return bench_profile(n=50 if quick else 200)


def _deposit(quick: bool) -> dict:
    return bench_deposit()


def _mesh(quick: bool) -> dict:
    return bench_specimen_mesh(repeats=1 if quick else 3)


def bench_segment(repeats: int = 5) -> dict:
    """Seconds to segment one 1920x1080 frame with the shipped model, by each ONNX runtime.

    The frame is the default station's simulated capture. ``opencv_s`` is
    :func:`crackfill.detect.segment` as shipped (OpenCV's dnn); ``onnxruntime_s`` runs the
    same file, input and post-processing with onnxruntime when it is installed (it is not a
    dependency: this measurement is why). Best and mean of ``repeats`` runs after one warm-up.
    """
    station = load_station()
    rgb = SimStation(station, rng=np.random.default_rng(0)).capture(capture_pose(station)).rgb
    path = detect.shipped_model_path()

    def timed(run) -> tuple[float, float]:
        run()
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            run()
            times.append(time.perf_counter() - start)
        return min(times), sum(times) / len(times)

    best, mean = timed(lambda: detect.segment(rgb, backend="model"))
    figures = {"frame": f"{rgb.shape[1]}x{rgb.shape[0]}", "opencv_s": best, "opencv_mean_s": mean}
    try:
        import onnxruntime
    except ImportError:
        figures["onnxruntime_s"] = "not installed"
        return figures
    options = onnxruntime.SessionOptions()
    session = onnxruntime.InferenceSession(str(path), options,
                                           providers=["CPUExecutionProvider"])
    settings = _onnx.load_sidecar(path)
    name = session.get_inputs()[0].name

    def run_ort():
        blob, (ih, iw) = _onnx.prepare(rgb, settings)
        out = session.run(None, {name: blob})[0]
        return _onnx.crack_prob(out, settings, path)[:ih, :iw] > settings["threshold"]

    best, mean = timed(run_ort)
    figures |= {"onnxruntime_s": best, "onnxruntime_mean_s": mean,
                "onnxruntime_version": onnxruntime.__version__}
    return figures


def bench_compile(n_points: int = 5000, repeats: int = 3) -> dict:
    """Seconds to compile a one-stroke plan of ``n_points`` waypoints into URScript.

    The plan is a 0.4 m wavy crack above the default station's specimen (the size of the
    long_5000 golden file); the best of ``repeats`` runs is reported, with the share of
    the plan digest (SHA-256 of its JSON, written in the header).
    """
    station = load_station()
    s = np.linspace(0.0, 1.0, n_points)
    poses = np.tile(np.diag([1.0, -1.0, -1.0, 1.0]), (n_points, 1, 1))
    poses[:, :3, 3] = np.c_[-0.2 + 0.4 * s, -0.7 + 0.03 * np.sin(4 * np.pi * s),
                            np.full(n_points, 0.041)]
    speed = 0.006 + 0.014 * (0.5 + 0.5 * np.sin(6 * np.pi * s))
    speed[0] = 0.0
    blend = np.full(n_points, 2e-5)
    blend[[0, -1]] = 0.0
    approach, retract = poses[0].copy(), poses[-1].copy()
    approach[2, 3] += 0.05
    retract[2, 3] += 0.05
    q = kinematics.solve(approach @ geometry.invert(station.tool.T_flange_tcp),
                         seed=[np.pi / 2, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0],
                         dh=station.robot.dh, limits=station.robot.limits)
    stroke = PlanStroke(poses=poses, speed=speed, blend=blend, target_area=np.full(n_points, 9e-5),
                        bead_area=np.full(n_points, 9e-5), flow_off=n_points - 40, dwell=0.35,
                        approach=approach, retract=retract, q_approach=q)
    plan = FillPlan(station=station.name, strokes=(stroke,), mode="adaptive", fixed_speed=None,
                    T_flange_tcp=station.tool.T_flange_tcp, payload_mass=station.tool.payload_mass,
                    payload_cog=station.tool.payload_cog, digital_out=0, analog_out=None,
                    travel_speed=0.1, travel_accel=0.5, joint_speed=0.8, joint_accel=1.2,
                    process_accel=0.2, q_home=np.array(station.robot.home))
    best = best_digest = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        text = compile_plan(plan)
        best = min(best, time.perf_counter() - start)
        start = time.perf_counter()
        plan.digest()
        best_digest = min(best_digest, time.perf_counter() - start)
    stats = program_stats(text)
    return {"points": n_points, "compile_s": best, "of_which_digest_s": best_digest,
            "program_kB": stats.bytes / 1e3, "lines": stats.lines,
            "motion_statements": stats.motion_statements}


def _compile(quick: bool) -> dict:
    return bench_compile(repeats=1 if quick else 3)


def _urscript_check(quick: bool) -> dict:
    return bench_check(1000 if quick else 5000, repeats=1 if quick else 3)


#: The stages of ``crackfill run`` from capture to checked script (``timing.pipeline_s``).
PIPELINE_STAGES = ("capture", "detect", "route", "laser", "plan", "compile", "check")


def _pipeline_run(station, model, seed: int) -> dict:
    """One ``crackfill run`` (the workflow, with the given model): seconds per pipeline
    stage without the simulator's time, and the workflow's own ``timing.pipeline_s``."""
    result = run_workflow(station, seed=seed, model=model, progress=None)
    stages = {s.name: s.seconds - s.sim_seconds for s in result.stages}
    return {"stages": {name: stages[name] for name in PIPELINE_STAGES},
            "pipeline_s": result.timing["pipeline_s"]}


def largest_specimen() -> str:
    """The shipped specimen with the longest cracks (their true centrelines summed)."""
    files = sorted(p for p in resources.specimens_dir().glob("*.toml")
                   if p.stem != "calibration_plate")

    def length(path):
        specimen = load_specimen(path)
        return sum(specimen.length(c) for c in range(specimen.n_cracks))

    return max(files, key=length).stem


def bench_pipeline(repeats: int = 5, *, specimen: str | None = None, seed: int = 0) -> dict:
    """Seconds of ``crackfill run``'s pipeline (capture to checked script, the simulator's own
    time left out, as ``timing.pipeline_s``), per stage, best and median of ``repeats`` runs.

    Each run is the whole workflow on a fresh simulator of the default station (with
    ``specimen``, if given) and ``seed``, so every run is the same job; the extrusion model
    is calibrated once before, or read from the cache (a job of its own, not timed). The
    first run of the process also loads the segmentation network and the modules each stage
    imports: it is reported apart (``first_pipeline_s``), not counted in best and median.
    ``load_average`` is the machine's 1-minute load when the runs ended: other work on a
    shared machine slows them.
    """
    station = load_station(None, specimen=specimen)
    model = calibrated_model(station, seed=seed)
    first = _pipeline_run(station, model, seed)
    runs = [_pipeline_run(station, model, seed) for _ in range(max(int(repeats), 1))]
    figures = {"specimen": station.specimen.file.stem if station.specimen.file else "inline",
               "runs": len(runs)}

    def add(name, values):
        values = sorted(values)
        figures[f"{name}_best_s"] = values[0]
        figures[f"{name}_median_s"] = float(np.median(values))

    add("pipeline", [r["pipeline_s"] for r in runs])
    for stage in PIPELINE_STAGES:
        add(stage, [r["stages"][stage] for r in runs])
    figures["first_pipeline_s"] = first["pipeline_s"]
    figures["load_average"] = f"{os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs"
    return figures


#: name -> (what it measures, function(quick) -> figures)
BENCHES = {
    "kinematics": ("UR10e FK / IK per call", lambda quick: bench_kinematics(200 if quick else 2000)),
    "camera": ("simulated 1920x1080 RGB-D frame (target <= 1 s)", _camera),
    "segment": ("shipped segmentation model on a 1920x1080 frame (target <= 0.5 s)",
                lambda quick: bench_segment(2 if quick else 5)),
    "laser": ("simulated 1024-point laser profile (target <= 2 ms)", _laser),
    "deposit": ("deposition of one 160 mm pass", _deposit),
    "mesh": ("specimen STL mesh", _mesh),
    "plan": ("fill plan and its timing, one 5,000-point stroke (motion target: well under 1 s)",
             lambda quick: bench_plan(1000 if quick else 5000)),
    "compile": ("URScript program of a 5,000-point plan", _compile),
    "urscript": ("parse and check a 5,000-waypoint, 10,000-line program (target well under 1 s)",
                 lambda quick: _urscript_check(quick)),
    "pipeline": ("crackfill run, capture to checked script without the simulator, per stage "
                 "(target <= 1 s)", lambda quick: bench_pipeline(2 if quick else 5)),
    "pipeline-largest": ("the same on the shipped specimen with the longest cracks "
                         "(target <= 2 s)",
                         lambda quick: bench_pipeline(2 if quick else 5,
                                                      specimen=largest_specimen())),
}
