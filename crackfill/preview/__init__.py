"""A 3D preview of a URScript program that opens in any browser, offline: ``preview.html``.

:func:`write_preview` interprets the program as ``crackfill simulate`` does
(:func:`crackfill.urscript.interpret.run`, timed by :mod:`crackfill.motion`), poses the arm
along it with crackfill's kinematics and writes one self-contained HTML file: the UR10e drawn
from the station's DH parameters, the tool with its nozzle, camera and laser frames, the
specimen block with its grooves, the workspace box, and the program's TCP path (coloured by
speed; extruder-on samples marked; approach/retract and air moves drawn apart from process
moves) with play, pause, x1/x4 and a time slider. With a run (:class:`~crackfill.workflow.
RunResult`), the true centrelines, the RGB-D and the laser-refined waypoints and the filler
surface coloured by its height against the top face are drawn too.

The scene is drawn with three.js (``vendor/three``, MIT, kept with its LICENSE): the library
and the data are inlined in the page, so it fetches nothing. The page poses the arm itself:
it interpolates joint keyframes linearly in time and runs the DH chain in JavaScript, so what
it draws is checked against the interpreter by ``tests/test_preview.py`` in a real browser.

Keyframes: the joints are solved at both ends of every rest and every :data:`KEY_STEP_S` of
motion, each continuing from the one before (:func:`crackfill.kinematics.track_path`, all at
once: 0.02 s instead of 0.5 s for the 450 keys of the default run; a path it refuses, a jump
of the arm between two keys, is solved key by key with :func:`crackfill.kinematics.solve`),
then at the middle of any interval where the linearly interpolated joints put the TCP more
than :data:`KEY_TOL_M` from the interpreter's sample (each from the key before it), until
none does. A run keeps no joint trajectory to reuse: the interpreter times linear moves in
Cartesian space and keeps only the joints at the end.

Frames: the scene is the robot base frame (z up), in m, as ``crackfill simulate`` writes its
trajectory; see docs/preview.md for what each drawn element is.
"""

from __future__ import annotations

import base64
import json
from dataclasses import dataclass
from pathlib import Path

import jinja2
import numpy as np
from matplotlib import colormaps

from crackfill import __version__, geometry, kinematics, motion
from crackfill.errors import CrackfillError
from crackfill.fileio import write_atomic
from crackfill.kinematics import forward_many
from crackfill.sim.station import station_specimen
from crackfill.urscript.interpret import EXTRUDER_EVENTS, TooLong, start_of, time_execution
from crackfill.urscript.interpret import run as run_program

__all__ = ["Scene", "build_scene", "render_page", "write_preview", "KEY_STEP_S", "KEY_TOL_M",
           "PATH_KINDS"]

#: Longest time between two joint keyframes before refinement, s.
KEY_STEP_S = 0.05

#: Largest TCP distance between the page's interpolated pose and the interpreter's sample, m.
KEY_TOL_M = 1e-4

#: What each move of the program is drawn as (code in the page's data: the index).
PATH_KINDS = ("process", "approach/retract", "air")

_VENDOR = Path(__file__).with_name("vendor") / "three"
_LIBRARIES = (("three-core", "three.core.js"), ("three", "three.module.js"),
              ("three-orbit", "OrbitControls.js"))
# Heightfield cells drawn: the block's top face and the filler surface (m).
_TOP_CELL = 1e-3
_FILL_CELL = 5e-4
# Filler surface colour scale: height against the top face, m (blue below, red above).
_FILL_RANGE = 1e-3


@dataclass(frozen=True, eq=False)
class Scene:
    """What the page draws, before it is written.
    ``data`` is the JSON-able dict the page reads (arrays as base64 of little-endian
    float32/float64/uint8, see :func:`_b64`); ``t``, ``P_base_tcp`` are the interpreter's
    samples (s, m) and ``q_keys`` (K, 6) the joint keyframes at ``t_keys`` (K,) that the page
    interpolates; ``key_error_m`` the largest TCP distance that interpolation makes from the
    samples.
    """
    data: dict
    t: np.ndarray
    P_base_tcp: np.ndarray
    t_keys: np.ndarray
    q_keys: np.ndarray
    key_error_m: float


def _b64(array, dtype) -> str:
    return base64.b64encode(np.ascontiguousarray(array, dtype=np.dtype(dtype).newbyteorder("<"))
                            .tobytes()).decode("ascii")


def _matrix(T) -> list[float]:
    """A 4x4 transform as 16 numbers, row by row (three.js ``Matrix4.set`` order)."""
    return [float(v) for v in np.asarray(T, dtype=float).reshape(16)]


def _timed(execution, *, station):
    """The execution timed with TCP orientations, from where :func:`interpret` starts it:
    ``(motion, q_start, T_flange_tcp)``."""
    result = time_execution(execution, station=station, orientation=True)
    q_start, T_flange_tcp = start_of(execution, station=station)
    return result, q_start, T_flange_tcp


def _keyframes(result, *, q_start, T_flange_tcp, station) -> tuple:
    """Joint keyframes ``(t_keys, q_keys, max_error_m)`` (module doc, *Keyframes*)."""
    t, P = result.t, result.P_base_tcp
    n = len(t)
    T_tcp_flange = geometry.invert(T_flange_tcp)
    gap = np.diff(t) > 0.0021                         # a rest between these two samples
    keys = {0, n - 1}
    keys.update(np.flatnonzero(gap).tolist())
    keys.update((np.flatnonzero(gap) + 1).tolist())
    step = max(int(round(KEY_STEP_S / 0.002)), 1)
    keys.update(range(0, n, step))
    solved: dict[int, np.ndarray] = {}
    dh, limits = station.robot.dh, station.robot.limits

    def label(i):
        return f"the TCP at t = {t[i]:.3f} s"

    def flange(indices):
        T = np.zeros((len(indices), 4, 4))
        T[:, :3, :3], T[:, :3, 3], T[:, 3, 3] = result.R_base_tcp[indices], P[indices], 1.0
        return T @ T_tcp_flange

    def solve(indices):
        for i in sorted(indices):
            before = [k for k in solved if k < i]
            seed = solved[max(before)] if before else q_start
            solved[i] = kinematics.solve(flange([i])[0], seed=seed, dh=dh, limits=limits,
                                         label=label(i))

    first = np.array(sorted(keys))
    try:
        solved.update(zip(first.tolist(), kinematics.track_path(
            flange(first), q_start, station.robot, lambda k: label(first[k]))))
    except CrackfillError:                    # a jump between two keys: key by key
        solved.clear()
        solve(keys)
    for _ in range(20):
        idx = np.array(sorted(solved))
        Q = np.array([solved[i] for i in idx])
        Q_all = np.column_stack([np.interp(t, t[idx], Q[:, j]) for j in range(6)])
        T_all = forward_many(Q_all, dh=dh)
        P_drawn = T_all[:, :3, :3] @ T_flange_tcp[:3, 3] + T_all[:, :3, 3]
        error = np.linalg.norm(P_drawn - P, axis=1)
        bad = np.flatnonzero(error > KEY_TOL_M)
        if not len(bad):
            break
        interval = np.searchsorted(idx, bad) - 1
        new = {int((idx[k] + idx[k + 1]) // 2) for k in np.unique(interval)
               if idx[k + 1] - idx[k] > 1} - set(solved)
        if not new:
            break
        solve(new)
    return t[idx], Q, float(error.max())


def _path_kinds(execution, result, extruder_on) -> tuple[np.ndarray, list]:
    """Per sample, the index in :data:`PATH_KINDS` of the move it belongs to, and the moves
    as ``[t_start, t_end, line, statement, kind]`` for the page's status line."""
    t = result.t
    kind = np.full(len(t), 1, dtype=np.uint8)
    moves = []
    for item, (t0, t1) in zip(execution.items, result.spans):
        if not isinstance(item, motion.Move):
            continue
        inside = (t >= t0 - 1e-9) & (t <= t1 + 1e-9)
        if item.kind == "movej":
            k = 2
        elif item.kind == "movep" or bool(np.any(extruder_on[inside])):
            k = 0
        else:
            k = 1
        kind[inside] = k
        moves.append([float(t0), float(t1), int(item.line), item.kind, k])
    return kind, moves


def _colours(values, cmap: str, lo: float, hi: float) -> np.ndarray:
    """(N, 3) uint8 RGB of ``values`` on a matplotlib colour map between ``lo`` and ``hi``."""
    span = hi - lo if hi - lo > 1e-12 else 1.0
    rgba = colormaps[cmap](np.clip((np.asarray(values, dtype=float) - lo) / span, 0.0, 1.0))
    return (rgba[:, :3] * 255).round().astype(np.uint8)


def _grid(hf_z: np.ndarray, x: np.ndarray, y: np.ndarray, T_base_specimen, *, mask=None,
          colours=None) -> dict:
    """A heightfield patch for the page: nodes ``(ny, nx)`` at ``x`` (nx,), ``y`` (ny,) in the
    specimen frame, drawn where ``mask`` (ny - 1, nx - 1) is true (all quads without)."""
    grid = {"nx": len(x), "ny": len(y), "x0": float(x[0]), "y0": float(y[0]),
            "dx": float(x[1] - x[0]) if len(x) > 1 else 0.0,
            "dy": float(y[1] - y[0]) if len(y) > 1 else 0.0,
            "z": _b64(hf_z, "f4"), "T_base_specimen": _matrix(T_base_specimen)}
    if mask is not None:
        grid["mask"] = _b64(mask.astype(np.uint8), "u1")
    if colours is not None:
        grid["rgb"] = _b64(colours, "u1")
    return grid


def _specimen_data(station) -> dict:
    specimen = station_specimen(station)
    hf = specimen.heightfield(cell=_TOP_CELL, margin=0.0)
    x, y = hf.coords()
    z = np.where(hf.z <= hf.table_z + 1e-9, 0.0, hf.z)   # nodes on the rim: the top face
    return {"name": specimen.name, "size": [float(v) for v in specimen.size],
            "top": _grid(z, x, y, station.specimen.T_base_specimen)}


def _run_data(run, T_base_specimen) -> dict:
    """The run's truth, waypoints and filler surface (base frame, m)."""
    sim = run.sim
    lines = [sim.truth_centerline(i).tolist() for i in range(sim.specimen.n_cracks)]
    rgbd = np.concatenate([r.rgbd_points for r in run.refined]) if run.refined else np.zeros((0, 3))
    refined = np.concatenate([r.points for r in run.refined]) if run.refined else np.zeros((0, 3))
    rgbd = rgbd[np.all(np.isfinite(rgbd), axis=1)]
    data = {"truth_lines": _b64(np.concatenate(lines) if lines else np.zeros((0, 3)), "f4"),
            "truth_counts": [len(line) for line in lines],
            "rgbd_points": _b64(rgbd, "f4"), "refined_points": _b64(refined, "f4"),
            "fill_range_m": _FILL_RANGE}
    hf = sim.surface
    if hf.fill is not None:
        step = max(int(round(_FILL_CELL / hf.cell)), 1)
        z = hf.z[::step, ::step]
        fill = hf.fill[::step, ::step]
        groove = hf.crack[::step, ::step] >= 0
        x, y = hf.coords()
        x, y = x[::step], y[::step]
        on_block = z - fill > hf.table_z + 1e-6       # paste on the table is not drawn
        node = ((fill > 1e-6) | groove) & on_block
        rows, cols = np.flatnonzero(node.any(axis=1)), np.flatnonzero(node.any(axis=0))
        if len(rows) > 1 and len(cols) > 1:
            r0, r1, c0, c1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
            z, node, x, y = z[r0:r1, c0:c1], node[r0:r1, c0:c1], x[c0:c1], y[r0:r1]
            quad = node[:-1, :-1] | node[1:, :-1] | node[:-1, 1:] | node[1:, 1:]
            colours = _colours(z.ravel(), "RdBu_r", -_FILL_RANGE, _FILL_RANGE)
            data["fill"] = _grid(z, x, y, T_base_specimen, mask=quad, colours=colours)
    return data


def _plan_data(plan) -> dict:
    points = [np.asarray(s.points, dtype=float) for s in plan.strokes]
    return {"points": _b64(np.concatenate(points) if points else np.zeros((0, 3)), "f4"),
            "n_strokes": len(points)}


def build_scene(text: str, *, station, filename: str = "<script>", plan=None,
                run=None) -> Scene:
    """Interpret ``text`` on ``station`` and gather what the page draws.

    Parameters
    ----------
    text : str
        The URScript program (any program ``crackfill simulate`` accepts).
    station : crackfill.station.Station
    filename : str
        Named in errors (``FILE:LINE:COL:``) and on the page.
    plan : crackfill.plan.FillPlan, optional
        Its planned waypoints are drawn beside the path.
    run : crackfill.workflow.RunResult, optional
        A run on the simulated station: its true centrelines, RGB-D and refined waypoints
        and filled surface are drawn (``run.sim``, ``run.refined``).

    Raises
    ------
    CrackfillError
        As ``crackfill simulate``: a construct outside the interpreted subset
        (:class:`~crackfill.urscript.interpret.Unsupported`, naming it and its line), an
        error in the program, an unreachable pose, a program with no move.
    """
    execution = run_program(text, station=station, filename=filename)
    if not any(isinstance(i, motion.Move) for i in execution.items):
        raise CrackfillError(f"{filename}: the program makes no move: nothing to preview")
    try:
        result, q_start, T_flange_tcp = _timed(execution, station=station)
    except motion.MotionTooLong as exc:
        raise TooLong(filename, exc.line or execution.exit.line, 1, exc.reason) from None
    event = EXTRUDER_EVENTS[station.extruder.output]
    switches = [(float(t), bool(e.value[1])) for t, e in result.events
                if e.name == event and e.value[0] == station.extruder.digital_out]
    idx = np.searchsorted([t for t, _ in switches], result.t, side="right") - 1
    on = np.array([switches[i][1] if i >= 0 else False for i in idx], dtype=bool)
    kinds, moves = _path_kinds(execution, result, on)
    t_keys, q_keys, key_error = _keyframes(result, q_start=q_start, T_flange_tcp=T_flange_tcp,
                                           station=station)
    speed = result.speed
    process = kinds == 0
    vmax = float(speed[process].max()) if process.any() else float(speed.max())
    dh = station.robot.dh
    safety = station.safety
    tool = station.tool
    data = {
        "version": __version__, "program": filename, "station": station.name,
        "duration_s": float(result.t[-1]), "n_samples": int(len(result.t)),
        "robot": {"model": station.robot.model,
                  "dh": {"a": list(dh.a), "d": list(dh.d), "alpha": list(dh.alpha),
                         "theta_offset": list(dh.theta_offset)},
                  "joint_names": list(kinematics.JOINT_NAMES)},
        "tool": {"T_flange_tcp": _matrix(T_flange_tcp),
                 "T_flange_camera": _matrix(tool.T_flange_camera),
                 "T_flange_laser": _matrix(tool.T_flange_laser),
                 "nozzle_diameter_m": float(tool.nozzle_diameter)},
        "workspace": {"min": list(safety.workspace_min), "max": list(safety.workspace_max)},
        "path": {"t": _b64(result.t, "f8"), "P": _b64(result.P_base_tcp, "f4"),
                 "speed": _b64(speed, "f4"), "extruder": _b64(on, "u1"),
                 "kind": _b64(kinds, "u1"),
                 "rgb": _b64(_colours(speed, "viridis", 0.0, vmax), "u1"),
                 "speed_max_mm_s": vmax * 1e3, "kinds": list(PATH_KINDS), "moves": moves},
        "keys": {"t": _b64(t_keys, "f8"), "q": _b64(q_keys, "f8"), "n": int(len(t_keys))},
        "specimen": _specimen_data(station),
    }
    if plan is not None:
        data["plan"] = _plan_data(plan)
    if run is not None:
        data["run"] = _run_data(run, station.specimen.T_base_specimen)
    return Scene(data=data, t=result.t, P_base_tcp=result.P_base_tcp, t_keys=t_keys,
                 q_keys=q_keys, key_error_m=key_error)


def _inline_json(value) -> str:
    """JSON for a ``<script type="application/json">`` element (no ``</`` inside it)."""
    return json.dumps(value, separators=(",", ":")).replace("</", "<\\/")


def render_page(scene: Scene) -> str:
    """The self-contained HTML page of a :class:`Scene` (library, code and data inlined)."""
    try:
        libraries = [(name, (_VENDOR / file).read_text(encoding="utf-8"))
                     for name, file in _LIBRARIES]
    except OSError as exc:
        raise CrackfillError(f"{_VENDOR}: the vendored three.js is missing ({exc}): reinstall "
                             "crackfill") from None
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(Path(__file__).parent),
                             autoescape=True, undefined=jinja2.StrictUndefined)
    app = Path(__file__).with_name("app.js").read_text(encoding="utf-8")
    return env.get_template("page.html.j2").render(
        title=f"{scene.data['program']} on {scene.data['station']}",
        libraries=[(name, _inline_json(code)) for name, code in libraries],
        app=_inline_json(app), data=_inline_json(scene.data))


def write_preview(text: str, out_path, *, station, filename: str = "<script>", plan=None,
                  run=None) -> Scene:
    """Write the preview page of the program ``text`` to ``out_path`` (atomically: the whole
    file or nothing) and return its :class:`Scene`; the arguments are :func:`build_scene`'s.
    """
    scene = build_scene(text, station=station, filename=filename, plan=plan, run=run)
    write_atomic(Path(out_path), render_page(scene))
    return scene
