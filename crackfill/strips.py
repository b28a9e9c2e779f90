"""The extrusion calibration's procedure: the strips, their program, the scans, Table 1's rows.

One straight strip per speed, ``strip_length`` long, side by side on a flat surface
(``[calibration]`` of the station: ``surface_pose``, ``strip_spacing``), all printed by one
program so that one flow holds for all of them: the nozzle descends at the strip's start, the
extruder is switched on ``dead_time + settle_lags * lag`` before the scanned middle part
begins (it waits at the start when the run-in is too short for that), the strip is laid at
constant speed, the extruder is switched off at its end and the nozzle waits there until the
flow has died away before it rises and travels to the next strip. The ends are left out: the
laser line, across the strip, scans its middle ``scan_length`` every ``scan_spacing``, and
:func:`crackfill.profile.analyze` measures the area above the surface of each profile. The
mean and standard deviation per speed make Table 1. :func:`strips_script` writes the program
as URScript; a real robot runs it, and :func:`run_strips` runs it through the interpreter
(:func:`crackfill.urscript.interpret.interpret`, the one time law of the fill's programs too)
on whatever executes trajectories (the simulator).

The rows are fitted by :mod:`crackfill.calibrate`; on the simulated station the plate and
the run are :mod:`crackfill.sim.calibration`'s.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from crackfill import geometry, kinematics
from crackfill.calibrate import CalibrationFit, fit_models
from crackfill.errors import CrackfillError
from crackfill.extrusion import CalibrationRow, ExtrusionModel
from crackfill.motion_paths import time_to
from crackfill.profile import ProfileMeasurement, analyze, read_profiles_csv
from crackfill.trajectory import Trajectory

__all__ = ["Strip", "StripMeasurement", "CalibrationRun", "surface_pose",
           "check_speeds", "strip_layout", "check_layout", "strip_joints",
           "scan_poses", "MIN_ROW_PROFILES", "measure_strip", "run_strips", "pool_runs",
           "profiles_csv", "speed_file_name", "load_strip_profiles", "rows_from_profiles",
           "strips_script"]
from crackfill.urscript.compiler import compile_calibration
from crackfill.urscript.interpret import interpret


@dataclass(frozen=True, eq=False)
class Strip:
    """One calibration strip.

    Attributes
    ----------
    index : int
        Position in the layout (0 first printed).
    speed : float
        TCP speed along the strip, m/s.
    offset : float
        Its centreline's y in the surface frame, m.
    T_base_start, T_base_end : (4, 4)
        TCP poses at the strip's ends, nozzle at print height, pointing into the surface.
    lead : float
        Wait at the start between extruder on and moving off, s.
    dwell : float
        Wait at the end after extruder off, before rising, s.
    scan_x : (K,) float
        Positions along the strip (surface-frame x, m) of the laser profiles.
    """

    index: int
    speed: float
    offset: float
    T_base_start: np.ndarray
    T_base_end: np.ndarray
    lead: float
    dwell: float
    scan_x: np.ndarray

    @property
    def label(self) -> str:
        return f"strip {self.index + 1} ({self.speed * 1e3:g} mm/s)"


def surface_pose(station) -> np.ndarray:
    """``T_base_surface`` of the calibration surface (the specimen's pose when not given)."""
    T = station.calibration.T_base_surface
    return station.specimen.T_base_specimen if T is None else T


_R_SURFACE_TOOL = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def check_speeds(station, speeds: Sequence[float] | None = None, *,
                 source: str | None = None) -> tuple[float, ...]:
    """The strip speeds (m/s; None: the station's ``[calibration] speeds_mm_s``), checked:
    at least 2 (3 for the power law), each positive and within the station's TCP speed limit.

    Errors name where the speeds came from, with them in mm/s: the station file's key for its
    own speeds, else ``source`` (``"--speeds"`` on the command line; default ``"speeds"``).
    """
    given = speeds is not None
    speeds = station.calibration.speeds if speeds is None else speeds
    try:
        speeds = tuple(float(v) for v in speeds)
    except (TypeError, ValueError):
        raise CrackfillError(f"{source or 'speeds'}: speeds must be numbers (m/s), got "
                             f"{speeds!r}") from None
    listed = ", ".join(f"{v * 1e3:g}" for v in speeds)
    if not given:
        where = (f"{station.source or station.name}: [calibration] speeds_mm_s = [{listed}]")
    elif source is None:
        where = f"speeds {listed} mm/s"
    else:
        where = f"{source} {listed.replace(' ', '')}"
    if len(speeds) < 2:
        raise CrackfillError(f"{where}: {len(speeds)} speed(s): print at least 2 strips (3 for "
                             "the power law)")
    robot_limit = station.robot.tcp_speed_max <= station.safety.tcp_speed_max
    limit_key = "[robot] tcp_speed_max_mm_s" if robot_limit else "[safety] tcp_speed_max_mm_s"
    for v in speeds:
        if not (math.isfinite(v) and v > 0):
            raise CrackfillError(f"{where}: speed {v * 1e3:g} mm/s must be positive")
        if v > station.tcp_speed_max:
            raise CrackfillError(f"{where}: speed {v * 1e3:g} mm/s is above the station's TCP "
                                 f"speed limit {station.tcp_speed_max * 1e3:g} mm/s "
                                 f"({station.source or station.name}: {limit_key})")
    return speeds


def strip_layout(station, speeds: Sequence[float] | None = None) -> tuple[Strip, ...]:
    """The strips of a calibration, one per speed (m/s; default the station's), in order.

    Strip ``i`` runs along the surface's x from ``-strip_length / 2`` to ``+strip_length / 2``
    at ``y = (i - (n - 1) / 2) * strip_spacing``; its profiles are every ``scan_spacing`` over
    the middle ``scan_length``. The wait at the start makes the flow steady (within
    ``exp(-settle_lags)``) where the scans begin; the wait at the end lets the flow die away
    to the same fraction before the nozzle leaves.
    """
    cfg = station.calibration
    speeds = check_speeds(station, speeds)
    T_base_surface = surface_pose(station)
    ex = station.extruder
    settle = ex.dead_time + cfg.settle_lags * ex.lag
    run_in = 0.5 * (cfg.strip_length - cfg.scan_length)
    n_scans = int(math.floor(cfg.scan_length / cfg.scan_spacing + 1e-9)) + 1
    scan_x = cfg.scan_spacing * (np.arange(n_scans) - 0.5 * (n_scans - 1))   # centred
    strips = []
    n = len(speeds)
    for i, v in enumerate(speeds):
        y = (i - 0.5 * (n - 1)) * cfg.strip_spacing
        poses = []
        for x in (-0.5 * cfg.strip_length, 0.5 * cfg.strip_length):
            P = geometry.apply(T_base_surface, [x, y, cfg.print_height])
            poses.append(geometry.make_transform(T_base_surface[:3, :3] @ _R_SURFACE_TOOL, P))
        lead = max(0.0, settle - time_to(run_in, cfg.strip_length, v, _accel(station)))
        strips.append(Strip(i, v, y, poses[0], poses[1], lead, settle, scan_x.copy()))
    return tuple(strips)


def _accel(station) -> float:
    """TCP acceleration of the calibration's linear moves, m/s^2."""
    return min(station.calibration.accel, station.robot.tcp_accel_max)


def _flange(station, T_base_tcp):
    return T_base_tcp @ geometry.invert(station.tool.T_flange_tcp)


def strip_joints(station, strips: Sequence[Strip], *, seed=None) -> np.ndarray:
    """Joint angles (n, 6) above each strip's start (the movej target), checking on the way
    that the start and end of each strip are reachable; each solution seeds the next.

    Raises
    ------
    CrackfillError
        Naming the strip and which of its poses is out of reach.
    """
    robot = station.robot
    cfg = station.calibration
    q = np.asarray(robot.home if seed is None else seed, dtype=float)
    up = geometry.make_transform(
        None, (cfg.clearance - cfg.print_height) * surface_pose(station)[:3, 2])
    out = []
    for strip in strips:
        above = up @ strip.T_base_start
        q_above = None
        for what, T in (("start, above the surface", above), ("start", strip.T_base_start),
                        ("end", strip.T_base_end), ("end, above the surface", up @ strip.T_base_end)):
            q = kinematics.solve(_flange(station, T), seed=q, dh=robot.dh, limits=robot.limits,
                                 label=f"calibration {strip.label} {what}")
            if q_above is None:
                q_above = q
        out.append(q_above)
    return np.array(out)


def scan_poses(station, strip: Strip, *, seed=None) -> tuple[np.ndarray, np.ndarray]:
    """Flange poses (K, 4, 4) that put the laser line across the strip at each ``scan_x``,
    the surface at mid-range, and their joint angles (K, 6), each seeding the next. A pose out
    of reach is tried with the line turned by 180 deg.

    Raises
    ------
    CrackfillError
        Naming the strip and profile that neither pose reaches.
    """
    robot = station.robot
    T_base_surface = surface_pose(station)
    R = T_base_surface[:3, :3] @ _R_SURFACE_TOOL
    flip = np.diag([-1.0, -1.0, 1.0])
    T_laser_flange = geometry.invert(station.tool.T_flange_laser)
    q = np.asarray(robot.home if seed is None else seed, dtype=float)
    poses, joints = [], []
    for k, x in enumerate(strip.scan_x):
        P = geometry.apply(T_base_surface, [x, strip.offset, station.laser.standoff])
        T_base_flange, q = kinematics.solve_first(
            [geometry.make_transform(R @ turn, P) @ T_laser_flange for turn in (np.eye(3), flip)],
            seed=q, dh=robot.dh, limits=robot.limits,
            label=f"calibration {strip.label} profile {k + 1}")
        poses.append(T_base_flange)
        joints.append(q)
    return np.array(poses), np.array(joints)


def check_layout(station, speeds: Sequence[float] | None = None) -> tuple[Strip, ...]:
    """The strips of a calibration (:func:`strip_layout`), with every check that needs no
    robot motion: the speeds (:func:`check_speeds`), both ends of every strip, at print height
    and at clearance (:func:`strip_joints`), and every scan pose (:func:`scan_poses`) within
    reach and the joint limits, each seeding the next as the run does. :func:`run_strips`
    makes these checks before it prints; ``crackfill station check`` makes them too.

    Raises
    ------
    CrackfillError
        The first problem, naming the speed, strip or profile.
    """
    strips = strip_layout(station, speeds)
    strip_joints(station, strips)
    seed = None
    for strip in strips:
        _, joints = scan_poses(station, strip, seed=seed)
        seed = joints[-1]
    return strips


@dataclass(frozen=True, eq=False)
class StripMeasurement:
    """What the profiles of one strip measured.

    ``measurements`` holds one :class:`~crackfill.profile.ProfileMeasurement` per profile;
    those with a bead (``ok`` and an area above the surface) make the row.
    """

    speed: float
    measurements: tuple[ProfileMeasurement, ...]

    @property
    def beads(self) -> np.ndarray:
        """Which profiles show a bead (bool, one per profile)."""
        return np.array([m.ok and m.area_above > 0 and m.height > 0 for m in self.measurements],
                        dtype=bool)

    @property
    def areas(self) -> np.ndarray:
        """Bead areas (m^2) of the profiles that show one."""
        return np.array([m.area_above for m, b in zip(self.measurements, self.beads) if b])

    @property
    def row(self) -> CalibrationRow:
        a = self.areas
        widths = [m.width for m, b in zip(self.measurements, self.beads) if b]
        return CalibrationRow(self.speed, float(a.mean()),
                              float(a.std(ddof=1)) if len(a) > 1 else 0.0, int(len(a)),
                              float(np.mean(widths)))

    def failures(self) -> list[str]:
        """``"profile k: reason"`` for each profile without a bead."""
        out = []
        for k, (m, b) in enumerate(zip(self.measurements, self.beads)):
            if not b:
                why = m.reason if not m.ok else "the feature is not above the surface"
                out.append(f"profile {k + 1}: {why}")
        return out


#: Profiles with a bead a strip needs for its row of Table 1 (a mean and a std).
MIN_ROW_PROFILES = 3


def measure_strip(profiles, *, speed: float, label: str = "") -> StripMeasurement:
    """Analyse the laser profiles across one strip (the line aimed at its centreline).

    Parameters
    ----------
    profiles : sequence
        :class:`~crackfill.sensors.LaserProfile` or ``(x, z)`` pairs (m, laser frame).
    speed : float
        The strip's speed, m/s.
    label : str
        Names the strip in errors.

    Raises
    ------
    CrackfillError
        When fewer than :data:`MIN_ROW_PROFILES` profiles show a bead, with every failed
        profile's reason.
    """
    measurements = []
    for p in profiles:
        x, z = (p.x, p.z) if hasattr(p, "x") else p
        measurements.append(analyze(x, z, expect_x=0.0))
    result = StripMeasurement(float(speed), tuple(measurements))
    what = label or f"the strip at {speed * 1e3:g} mm/s"
    if not result.beads.any():
        reasons = "; ".join(result.failures()) or "no profiles"
        raise CrackfillError(f"{what}: no profile shows a bead ({reasons}): check that it "
                             "was printed and that the laser was aimed at it")
    n = int(result.beads.sum())
    if n < MIN_ROW_PROFILES:
        reasons = "; ".join(result.failures())
        raise CrackfillError(
            f"{what}: {'only ' if n < len(measurements) else ''}{n} of {len(measurements)} "
            f"profile(s) show a bead; a row of Table 1 needs {MIN_ROW_PROFILES} at least (the "
            f"std of {n} says nothing of the spread){' (' + reasons + ')' if reasons else ''}: "
            "was the recording cut short? scan the strip again")
    return result


@dataclass(frozen=True, eq=False)
class CalibrationRun:
    """A calibration carried out: the strips, their program and its timed trajectory, the
    profiles, Table 1 and the fit.

    ``executed`` holds what the cell's ``execute`` returned, one per run of the program
    (the simulator's :class:`~crackfill.sim.deposition.Deposit`, with the run's true flow
    ``q_run``); several runs are pooled by :func:`pool_runs`.
    """

    strips: tuple[Strip, ...]
    script: str                 # the program that printed them (:func:`strips_script`)
    trajectory: Trajectory      # its motion and extruder timeline, as the interpreter times it
    profiles: tuple[tuple, ...]
    measurements: tuple[StripMeasurement, ...]
    fit: CalibrationFit
    executed: tuple = ()

    @property
    def rows(self) -> tuple[CalibrationRow, ...]:
        return tuple(m.row for m in self.measurements)

    @property
    def model(self) -> ExtrusionModel:
        return self.fit.chosen


def run_strips(station, cell, speeds: Sequence[float] | None = None, *,
               progress: Callable[[str], None] | None = None,
               source: str = "") -> CalibrationRun:
    """Print one strip per speed, scan them and fit (paper section 5.1).

    Parameters
    ----------
    station : Station
        The cell; ``[calibration]`` places the strips.
    cell : object
        Runs the program and takes profiles: ``execute(trajectory)`` and
        ``profile(T_base_flange) -> LaserProfile`` (:class:`crackfill.sim.station.SimStation`
        does both).
    speeds : sequence of float, optional
        Strip speeds, m/s (default the station's ``speeds_mm_s``).
    progress : callable, optional
        Receives one line per step (printing, then each strip scanned).
    source : str
        Stored in the model.

    Raises
    ------
    CrackfillError
        A strip or scan pose out of reach, a strip without a bead, or rows the fit refuses.
    """
    say = progress or (lambda line: None)
    strips = check_layout(station, speeds)
    # the program a robot would get, timed by the interpreter as the fill's is: one time law
    script = strips_script(station, speeds)
    trajectory, _ = interpret(script, station=station, filename="calibration_strips.script")
    say(f"printing {len(strips)} strips in one program ({trajectory.duration:.1f} s of "
        f"robot time): " + ", ".join(f"{s.speed * 1e3:g}" for s in strips) + " mm/s")
    executed = cell.execute(trajectory)
    profiles, measurements = [], []
    seed = None
    for strip in strips:
        poses, joints = scan_poses(station, strip, seed=seed)
        seed = joints[-1]
        taken = tuple(cell.profile(T) for T in poses)
        m = measure_strip(taken, speed=strip.speed, label=f"calibration {strip.label}")
        profiles.append(taken)
        measurements.append(m)
        row = m.row
        failed = len(taken) - row.n
        say(f"  {strip.label}: {row.n} of {len(taken)} profiles, area "
            f"{row.area_mean * 1e6:.2f} +- {row.area_std * 1e6:.2f} mm^2"
            + (f" ({failed} without a bead)" if failed else ""))
    result = fit_models([m.row for m in measurements], source=source)
    return CalibrationRun(strips, script, trajectory, tuple(profiles), tuple(measurements),
                          result, (executed,))


def pool_runs(runs: Sequence[CalibrationRun], *, source: str = "") -> CalibrationRun:
    """Several runs of one strips program (``[calibration] runs``) as one calibration: per
    strip the profiles and measurements of every run, Table 1 and the fit over them all.

    Each run of a paste through an extruder has a flow of its own (run-to-run scatter); one
    run's Table 1 carries its run's draw into the model, and every fill with it. Pooling
    ``n`` runs' profiles weighs each run alike (each strip has as many profiles in every
    run) and divides that scatter's effect by about ``sqrt(n)``.
    """
    first = runs[0]
    if any(r.script != first.script for r in runs[1:]):
        raise CrackfillError("calibration runs to pool must run one program (the same "
                             "station, speeds and layout)")
    profiles = tuple(sum(group, ()) for group in zip(*(r.profiles for r in runs)))
    measurements = tuple(
        StripMeasurement(group[0].speed, sum((m.measurements for m in group), ()))
        for group in zip(*(r.measurements for r in runs)))
    result = fit_models([m.row for m in measurements], source=source)
    return CalibrationRun(first.strips, first.script, first.trajectory, profiles,
                          measurements, result, sum((r.executed for r in runs), ()))


#: File name of a strip's profiles: ``speed_<mm/s>.csv`` (``speed_6.csv``, ``speed_7.5.csv``).
_SPEED_FILE = re.compile(r"^speed_(\d+(?:\.\d+)?)$")


def speed_file_name(speed: float) -> str:
    """``speed_<mm/s>.csv`` for a speed in m/s."""
    return f"speed_{round(speed * 1e3, 6):g}.csv"


def profiles_csv(profiles) -> str:
    """Profiles (LaserProfile or ``(x, z)``, m) as CSV ``profile,x_mm,z_mm`` (4 decimals,
    ``nan`` without a return): the layout :func:`crackfill.profile.read_profiles_csv` reads."""
    lines = ["profile,x_mm,z_mm"]
    for k, p in enumerate(profiles):
        x, z = (p.x, p.z) if hasattr(p, "x") else p
        for xi, zi in zip(np.asarray(x, float) * 1e3, np.asarray(z, float) * 1e3):
            xs = f"{xi:.4f}" if math.isfinite(xi) else "nan"
            zs = f"{zi:.4f}" if math.isfinite(zi) else "nan"
            lines.append(f"{k},{xs},{zs}")
    return "\n".join(lines) + "\n"


def load_strip_profiles(folder) -> dict[float, list]:
    """Read a folder of ``speed_<mm/s>.csv`` files: ``{speed m/s: [(x, z), ...]}``, by speed.

    Each file holds the profiles across one strip, laser frame, the line aimed at the
    strip's centreline (``profile,x_mm,z_mm`` or ``x_mm,z_mm``, see
    :func:`crackfill.profile.read_profiles_csv`).

    Raises
    ------
    CrackfillError
        No such folder, no ``speed_*.csv`` file, a CSV whose name is not ``speed_<mm/s>``,
        or a file :func:`~crackfill.profile.read_profiles_csv` refuses.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise CrackfillError(f"{folder}: not a folder of strip profiles (speed_<mm/s>.csv)")
    files = sorted(p for p in folder.glob("*.csv") if p.is_file())
    out = {}
    for path in files:
        match = _SPEED_FILE.match(path.stem)
        if not match:
            raise CrackfillError(f"{path}: not a strip file: name each file speed_<mm/s>.csv "
                                 "(e.g. speed_6.csv, speed_7.5.csv) after its strip's speed")
        speed = float(match.group(1)) * 1e-3
        if speed <= 0:
            raise CrackfillError(f"{path}: speed {match.group(1)} mm/s must be positive")
        out[speed] = read_profiles_csv(path)
    if not out:
        raise CrackfillError(f"{folder}: no speed_<mm/s>.csv files (one per strip, header "
                             "profile,x_mm,z_mm)")
    return dict(sorted(out.items()))


def rows_from_profiles(*folders) -> tuple[list[StripMeasurement], tuple[CalibrationRow, ...]]:
    """Measure every strip of one or more profile folders (:func:`load_strip_profiles`; one
    folder per run of the strips program, ``[calibration] runs``): the measurements and
    Table 1's rows, by speed, each strip's profiles of every folder pooled.

    Raises
    ------
    CrackfillError
        What :func:`load_strip_profiles` refuses, or folders whose strips' speeds differ
        (naming both).
    """
    loaded = [(Path(f), load_strip_profiles(f)) for f in folders]
    if not loaded:
        raise CrackfillError("no folder of strip profiles given")
    first, speeds = loaded[0][0], sorted(loaded[0][1])
    for folder, strips in loaded[1:]:
        if sorted(strips) != speeds:
            def listed(values):
                return ", ".join(f"{v * 1e3:g}" for v in sorted(values))
            raise CrackfillError(f"{folder}: strips at {listed(strips)} mm/s, {first}: at "
                                 f"{listed(speeds)} mm/s: every run's folder needs the same "
                                 "speeds (one speed_<mm/s>.csv per strip)")
    measurements = [
        measure_strip(sum((tuple(strips[v]) for _, strips in loaded), ()), speed=v,
                      label=" + ".join(str(f / speed_file_name(v)) for f, _ in loaded))
        for v in loaded[0][1]]
    return measurements, tuple(m.row for m in measurements)


def strips_script(station, speeds: Sequence[float] | None = None, *,
                  polyscope: tuple[int, int] | None = None) -> str:
    """The URScript program that prints the calibration strips on the robot.

    ``def calibration_strips(): ... end`` (socket form: nothing after ``end``), written by
    the fill's compiler (:func:`crackfill.urscript.compiler.compile_calibration`, template
    ``urscript_templates/calibration.script.j2``) with the fill's safety calls and number
    formats: the same station and speeds give the same bytes.

    Raises
    ------
    CrackfillError
        Bad speeds or a strip out of reach (naming it).
    """
    cfg = station.calibration
    strips = strip_layout(station, speeds)
    joints = strip_joints(station, strips)
    up = geometry.make_transform(
        None, (cfg.clearance - cfg.print_height) * surface_pose(station)[:3, 2])
    return compile_calibration(
        station,
        strips=[{"number": s.index + 1, "speed": s.speed, "q_above": q,
                 "start": s.T_base_start, "end": s.T_base_end,
                 "end_above": up @ s.T_base_end, "lead": s.lead, "dwell": s.dwell}
                for s, q in zip(strips, joints)],
        accel=_accel(station),
        travel_speed=min(cfg.travel_speed, station.tcp_speed_max),
        joint_speed=min(cfg.joint_speed, min(station.joint_speed_max)),
        polyscope=polyscope)
