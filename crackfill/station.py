"""Station files: the robot, tool, sensors, extruder, specimen and safety of one work cell.

A station is a TOML file (see ``stations/ur10e_bench.toml``). Values carry their unit in the
key (``standoff_min_mm``, ``tcp_speed_max_mm_s``, ``rpy_deg``); :func:`load_station` converts
them to SI, so ``station.laser.standoff_min`` is in m. Poses are tables
``{ xyz_mm = [x, y, z], rpy_deg = [roll, pitch, yaw] }`` (fixed-axis roll, pitch, yaw) and are
stored as 4x4 transforms named after the frames they relate (``tool.T_flange_camera``).

Every error names the file, the key path, the value and what was expected; unknown keys name
the nearest valid one.

Examples
--------
>>> from crackfill.station import load_station
>>> station = load_station("ur10e_bench")          # a shipped station, by name
>>> round(station.camera.fx)
1375
>>> station.laser.standoff_min                     # m, from standoff_min_mm
0.085
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from crackfill import geometry, kinematics, resources
from crackfill.errors import CrackfillError
from crackfill.schema import POSE, key, parse_section

__all__ = [
    "Station", "Robot", "DHOverride", "Tool", "Camera", "Laser", "Extruder", "Specimen", "Safety",
    "PathConfig", "PlanConfig", "CalibrationConfig", "load_station", "resolve_station_path",
]

@dataclass(frozen=True, kw_only=True)
class DHOverride:
    """Calibrated DH parameters read from the robot (replace the nominal UR10e values)."""

    a: tuple[float, ...] = key("a_mm", doc="link lengths a1..a6 in mm", length=6)
    d: tuple[float, ...] = key("d_mm", doc="link offsets d1..d6 in mm", length=6)
    alpha: tuple[float, ...] = key("alpha_deg", doc="link twists alpha1..alpha6 in deg", length=6)
    theta_offset: tuple[float, ...] = key(
        "theta_offset_deg", doc="joint zero offsets in deg", default=(0.0,) * 6, length=6
    )

    def to_dh(self) -> kinematics.DH:
        return kinematics.DH(a=self.a, d=self.d, alpha=self.alpha, theta_offset=self.theta_offset)


@dataclass(frozen=True, kw_only=True, eq=False)
class Robot:
    model: str = key("model", doc="robot model", choices=("UR10e",))
    T_world_base: np.ndarray | None = key(
        "base_pose", doc="pose of the robot base in the cell (world) frame; identity if absent",
        default=None, kind=POSE,
    )
    dh_override: DHOverride | None = key(
        "dh", doc="calibrated DH parameters; omit for the nominal UR10e", default=None
    )
    joint_min: tuple[float, ...] = key(
        "joint_min_deg", doc="lower joint limits in deg", default=(-360.0 * math.pi / 180,) * 6,
        length=6, ge=-360.0, le=360.0,
    )
    joint_max: tuple[float, ...] = key(
        "joint_max_deg", doc="upper joint limits in deg", default=(360.0 * math.pi / 180,) * 6,
        length=6, ge=-360.0, le=360.0,
    )
    joint_speed_max: tuple[float, ...] = key(
        "joint_speed_max_deg_s", doc="joint speed limits in deg/s",
        default=tuple(v * math.pi / 180 for v in (120, 120, 180, 180, 180, 180)), length=6, gt=0.0,
    )
    tcp_speed_max: float = key("tcp_speed_max_mm_s", doc="TCP speed limit in mm/s", default=1.0, gt=0.0)
    tcp_accel_max: float = key(
        "tcp_accel_max_mm_s2", doc="TCP acceleration limit in mm/s^2", default=1.2, gt=0.0
    )
    home: tuple[float, ...] = key(
        "home_joints_deg", doc="joint configuration the robot starts from (IK seed), in deg",
        default=(0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0), length=6,
    )

    def __post_init__(self):
        if self.T_world_base is None:
            object.__setattr__(self, "T_world_base", np.eye(4))

    @property
    def dh(self) -> kinematics.DH:
        """The DH model in use: the calibrated override or the nominal UR10e."""
        return self.dh_override.to_dh() if self.dh_override else kinematics.UR10E_DH

    @property
    def limits(self) -> kinematics.JointLimits:
        return kinematics.JointLimits(q_min=self.joint_min, q_max=self.joint_max)

    def validate(self):
        for i, (lo, hi) in enumerate(zip(self.joint_min, self.joint_max)):
            if lo >= hi:
                yield ("joint_min_deg", f"joint {i + 1}: lower limit {math.degrees(lo):g} deg "
                       f"is not below the upper limit {math.degrees(hi):g} deg")


@dataclass(frozen=True, kw_only=True, eq=False)
class Tool:
    T_flange_tcp: np.ndarray = key("tcp_pose", doc="nozzle tip in the flange frame", kind=POSE)
    T_flange_camera: np.ndarray = key(
        "camera_pose", doc="hand-eye: camera optical frame in the flange frame", kind=POSE
    )
    T_flange_laser: np.ndarray = key(
        "laser_pose", doc="laser scanner frame in the flange frame", kind=POSE
    )
    nozzle_diameter: float = key("nozzle_diameter_mm", doc="nozzle bore in mm", default=4e-3, gt=0.0)
    payload_mass: float = key("payload_kg", doc="tool mass in kg", gt=0.0, le=12.5)
    payload_cog: tuple[float, ...] = key(
        "payload_cog_mm", doc="tool centre of gravity in the flange frame, mm", length=3
    )


@dataclass(frozen=True, kw_only=True)
class Camera:
    """RGB-D camera: colour intrinsics (depth is aligned to colour) and the depth-noise model."""

    width: int = key("width", doc="image width in pixels", default=1920, gt=0)
    height: int = key("height", doc="image height in pixels", default=1080, gt=0)
    fx: float = key("fx", doc="horizontal focal length in pixels", gt=0.0)
    fy: float = key("fy", doc="vertical focal length in pixels", gt=0.0)
    cx: float = key("cx", doc="principal point column in pixels", ge=0.0)
    cy: float = key("cy", doc="principal point row in pixels", ge=0.0)
    depth_baseline: float = key(
        "depth_baseline_mm", doc="stereo baseline in mm", default=0.050, gt=0.0
    )
    depth_focal_px: float = key(
        "depth_focal_px", doc="focal length of the depth stream in pixels (noise law)",
        default=424.0, gt=0.0,
    )
    depth_subpixel: float = key(
        "depth_subpixel", doc="stereo subpixel accuracy in pixels", default=0.08, gt=0.0
    )
    depth_noise_factor: float = key(
        "depth_noise_factor", doc="measured noise over the z^2 formula (3-5 reported)",
        default=3.0, ge=0.0,
    )
    depth_bias: float = key(
        "depth_bias_fraction", doc="relative depth bias (0.02 = reads 2 % long)", default=0.0,
        gt=-0.2, lt=0.2,
    )
    depth_min: float = key("depth_min_mm", doc="nearest valid depth in mm", default=0.2, gt=0.0)
    depth_max: float = key("depth_max_mm", doc="farthest valid depth in mm", default=3.0, gt=0.0)

    @property
    def K(self) -> np.ndarray:
        """3x3 intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def depth_rms(self, z: float | np.ndarray) -> float | np.ndarray:
        """RMS depth error in m at range ``z`` (m): factor * z^2 * subpixel / (f * baseline)."""
        return (self.depth_noise_factor * np.square(z) * self.depth_subpixel
                / (self.depth_focal_px * self.depth_baseline))

    def validate(self):
        if self.cx > self.width:
            yield ("cx", f"= {self.cx:g}: the principal point must lie in the image (0..{self.width})")
        if self.cy > self.height:
            yield ("cy", f"= {self.cy:g}: the principal point must lie in the image (0..{self.height})")
        if self.depth_min >= self.depth_max:
            yield ("depth_min_mm", "must be below depth_max_mm")


@dataclass(frozen=True, kw_only=True)
class Laser:
    """Laser line profiler (scanCONTROL-like): x along the line, z along the beam."""

    points_per_profile: int = key(
        "points_per_profile", doc="points in one profile", default=1024, ge=16
    )
    line_width: float = key("line_width_mm", doc="length of the laser line at mid-range, mm", gt=0.0)
    standoff_min: float = key("standoff_min_mm", doc="start of the measuring range, mm", gt=0.0)
    standoff_max: float = key("standoff_max_mm", doc="end of the measuring range, mm", gt=0.0)
    z_noise: float = key("z_noise_mm", doc="1-sigma z noise in mm", default=0.005e-3, ge=0.0)
    triangulation_angle: float = key(
        "triangulation_angle_deg", doc="angle between laser plane and sensor view, deg",
        default=math.radians(25.0), gt=0.0, lt=90.0,
    )
    dropout_rate: float = key(
        "dropout_rate", doc="fraction of points lost at random", default=0.002, ge=0.0, lt=1.0
    )

    @property
    def standoff(self) -> float:
        """Middle of the measuring range, m: where scan poses put the surface."""
        return 0.5 * (self.standoff_min + self.standoff_max)

    def validate(self):
        if self.standoff_min >= self.standoff_max:
            yield ("standoff_min_mm", f"= {self.standoff_min * 1e3:g}: must be below "
                   f"standoff_max_mm = {self.standoff_max * 1e3:g}")


@dataclass(frozen=True, kw_only=True)
class Extruder:
    output: str = key(
        "output", doc="kind of digital output that enables the extruder",
        default="standard", choices=("standard", "configurable", "tool"),
    )
    digital_out: int = key("digital_out", doc="output number that enables the extruder", ge=0, le=7)
    analog_out: int | None = key(
        "analog_out", doc="standard analog output that sets the flow (0 or 1)", default=None,
        ge=0, le=1,
    )
    flow: float = key(
        "flow_mm3_s", doc="nominal volumetric flow in mm^3/s", default=919e-9, gt=0.0
    )
    flow_cv: float = key(
        "flow_cv", doc="run-to-run coefficient of variation of the flow", default=0.066,
        ge=0.0, lt=1.0,
    )
    lag: float = key("lag_s", doc="first-order time constant of the flow, s", default=0.5, ge=0.0)
    dead_time: float = key("dead_time_s", doc="delay before the flow reacts, s", default=0.2, ge=0.0)
    max_dwell: float = key(
        "max_dwell_s", doc="longest time the extruder may stay on while the TCP stands still "
        "(a sleep, a wait, a stop), s: check and compile refuse a program that dwells longer",
        default=30.0, gt=0.0,
    )

    def validate(self):
        if self.output == "tool" and self.digital_out > 1:
            yield ("digital_out", f"= {self.digital_out}: tool outputs are 0 or 1")


@dataclass(frozen=True, kw_only=True, eq=False)
class Specimen:
    """The crack block: a specimen file (stations/specimens/*.toml) or an inline table."""

    file: Path | None = key(
        "file", doc="specimen file, relative to the station file", default=None
    )
    inline: dict | None = key("inline", doc="the specimen given inline", default=None)
    T_base_specimen: np.ndarray = key(
        "pose", doc="pose of the specimen frame in the robot base frame", kind=POSE
    )

    def validate(self):
        if (self.file is None) == (self.inline is None):
            yield ("file", "give exactly one of 'file' or 'inline'")


@dataclass(frozen=True, kw_only=True)
class Safety:
    workspace_min: tuple[float, ...] = key(
        "workspace_min_mm", doc="lower corner of the allowed TCP box in the base frame, mm", length=3
    )
    workspace_max: tuple[float, ...] = key(
        "workspace_max_mm", doc="upper corner of the allowed TCP box in the base frame, mm", length=3
    )
    tcp_speed_max: float = key(
        "tcp_speed_max_mm_s", doc="safety TCP speed limit in mm/s", default=0.25, gt=0.0
    )
    joint_speed_max: tuple[float, ...] | None = key(
        "joint_speed_max_deg_s", doc="safety joint speed limits in deg/s", default=None,
        length=6, gt=0.0,
    )

    def contains(self, P_base) -> np.ndarray:
        """True for each point (3,) or (N, 3) inside the workspace box."""
        P = np.asarray(P_base, dtype=float)
        return np.all((P >= self.workspace_min) & (P <= self.workspace_max), axis=-1)

    def validate(self):
        for axis, lo, hi in zip("xyz", self.workspace_min, self.workspace_max):
            if lo >= hi:
                yield ("workspace_min_mm", f"{axis}: {lo * 1e3:g} mm is not below the maximum "
                       f"{hi * 1e3:g} mm")


@dataclass(frozen=True, kw_only=True)
class PathConfig:
    waypoint_spacing: float = key(
        "waypoint_spacing_mm", doc="distance between waypoints along the crack, mm",
        default=5e-3, gt=0.0,
    )


@dataclass(frozen=True, kw_only=True)
class PlanConfig:
    """Fill planning (crackfill.plan): material, approach and retract, travel, dwell, passes."""

    overfill: float = key(
        "overfill", doc="target bead area over the measured open crack area (1 = flush)",
        default=1.0, gt=0.0, le=5.0,
    )
    approach_height: float = key(
        "approach_height_mm", doc="approach pose above the first point, along its normal, mm",
        default=0.030, gt=0.0,
    )
    retract_height: float = key(
        "retract_height_mm", doc="retract pose above the last point, along its normal, mm",
        default=0.030, gt=0.0,
    )
    travel_speed: float = key(
        "travel_speed_mm_s", doc="TCP speed of approach and retract moves, mm/s",
        default=0.100, gt=0.0,
    )
    travel_accel: float = key(
        "travel_accel_mm_s2", doc="TCP acceleration of approach and retract moves, mm/s^2",
        default=0.500, gt=0.0,
    )
    process_accel: float = key(
        "process_accel_mm_s2", doc="TCP acceleration of the process (filling) moves, mm/s^2",
        default=0.500, gt=0.0,
    )
    joint_speed: float = key(
        "joint_speed_rad_s", doc="leading-joint speed of the movej between strokes, rad/s",
        default=1.05, gt=0.0,
    )
    joint_accel: float = key(
        "joint_accel_rad_s2", doc="leading-joint acceleration of the movej between strokes, "
        "rad/s^2", default=1.4, gt=0.0,
    )
    allow_extra_passes: bool = key(
        "allow_extra_passes", doc="fill points that need more material than one pass at the "
        "slowest calibrated speed lays with extra passes (false: refuse to plan them)",
        default=True,
    )
    max_passes: int = key(
        "max_passes", doc="most passes over one point", default=3, ge=1, le=10,
    )
    dwell: float | None = key(
        "dwell_s", doc="priming dwell at each stroke start, s (omit: the extruder's dead time "
        "plus its lag)", default=None, ge=0.0,
    )
    first_dwell_extra: float = key(
        "first_dwell_extra_s", doc="added to the first stroke's dwell, s (priming the nozzle "
        "after a rest)", default=0.2, ge=0.0,
    )
    air_ooze: float = key(
        "air_ooze", doc="adaptive plans: the most of the plan's volume the extruder model may "
        "predict to leave the nozzle after the last stroke's retract, along the move home (a "
        "fraction); the nozzle holds at that stroke's last point until the after-run is down "
        "to it (1: no hold)", default=0.005, gt=0.0, le=1.0,
    )
    hairline: str = key(
        "hairline", doc="a crack narrower than half the nozzle's bore: skip it (reported) or "
        "fill it anyway (adaptive plans)",
        default="skip", choices=("skip", "fill"),
    )
    touch_up_tolerance: float = key(
        "touch_up_tolerance", doc="touch-up (crackfill touch-up, run --touch-up): a point whose "
        "re-scan still shows more than this fraction of its pre-fill area open is touched up",
        default=0.05, gt=0.0, lt=1.0,
    )
    touch_up_floor: float = key(
        "touch_up_floor_mm2", doc="touch-up: an open area below this is left as it is, whatever "
        "the tolerance (mm^2: the least a bead of this nozzle lays on the surface's texture)",
        default=1.0e-6, ge=0.0,
    )


@dataclass(frozen=True, kw_only=True, eq=False)
class CalibrationConfig:
    """Extrusion calibration (crackfill.calibrate, paper 3.1 and 5.1): the strips and scans."""

    T_base_surface: np.ndarray | None = key(
        "surface_pose", doc="flat surface the strips are printed on: origin at the middle of "
        "the layout, z up out of the surface, x along the strips (omit: the specimen's pose)",
        default=None, kind=POSE,
    )
    plate: Path | None = key(
        "plate", doc="specimen file the simulator puts at surface_pose (omit: the shipped "
        "calibration_plate)", default=None,
    )
    speeds: tuple[float, ...] = key(
        "speeds_mm_s", doc="strip speeds, mm/s", default=(6e-3, 8e-3, 10e-3, 15e-3, 20e-3),
        gt=0.0,
    )
    strip_length: float = key("strip_length_mm", doc="length of each strip, mm",
                              default=0.150, gt=0.0)
    scan_length: float = key(
        "scan_length_mm", doc="middle part of each strip that is scanned, mm (the ends are "
        "left out: the flow is not steady there)", default=0.100, gt=0.0,
    )
    scan_spacing: float = key("scan_spacing_mm", doc="distance between laser profiles, mm",
                              default=0.010, gt=0.0)
    strip_spacing: float = key("strip_spacing_mm", doc="distance between strip centrelines, mm",
                               default=0.050, gt=0.0)
    print_height: float = key("print_height_mm", doc="nozzle tip above the surface while "
                              "printing, mm", default=0.005, ge=0.0)
    clearance: float = key("clearance_mm", doc="nozzle tip above the surface between strips, mm",
                           default=0.030, gt=0.0)
    travel_speed: float = key("travel_speed_mm_s", doc="TCP speed between strips, mm/s",
                              default=0.100, gt=0.0)
    accel: float = key("accel_mm_s2", doc="TCP acceleration of every linear move, mm/s^2",
                       default=0.500, gt=0.0)
    joint_speed: float = key("joint_speed_rad_s", doc="leading-joint speed of the movej to "
                             "each strip, rad/s (0.3 keeps the TCP under 250 mm/s there)",
                             default=0.3, gt=0.0)
    joint_accel: float = key("joint_accel_rad_s2", doc="leading-joint acceleration of that "
                             "movej, rad/s^2", default=1.4, gt=0.0)
    runs: int = key(
        "runs", doc="times the strips program is run, each on a clean plate; Table 1 pools "
        "their profiles, so one run's own flow (the paste's run-to-run scatter) weighs 1/runs "
        "in the model (the simulator runs them; recorded runs: a folder each to "
        "'crackfill calibrate --from-profiles')",
        default=1, ge=1, le=10,
    )
    settle_lags: float = key(
        "settle_lags", doc="the extruder is switched on early enough that the flow is within "
        "exp(-settle_lags) of steady where the scans start (dead time + this many lags)",
        default=6.0, gt=0.0, le=20.0,
    )

    def validate(self):
        if self.scan_length > self.strip_length:
            yield ("scan_length_mm", f"= {self.scan_length * 1e3:g}: must not exceed "
                   f"strip_length_mm = {self.strip_length * 1e3:g}")
        if self.print_height >= self.clearance:
            yield ("clearance_mm", f"= {self.clearance * 1e3:g}: must be above print_height_mm "
                   f"= {self.print_height * 1e3:g}")


@dataclass(frozen=True, kw_only=True, eq=False)
class Station:
    name: str = key("name", doc="station name")
    description: str = key("description", doc="one line for people", default="")
    robot: Robot = key("robot", doc="the robot arm")
    tool: Tool = key("tool", doc="nozzle, hand-eye and laser mounting, payload")
    camera: Camera = key("camera", doc="the RGB-D camera")
    laser: Laser = key("laser", doc="the laser line scanner")
    extruder: Extruder = key("extruder", doc="the extruder and its outputs")
    specimen: Specimen = key("specimen", doc="the crack specimen and where it lies")
    safety: Safety = key("safety", doc="workspace box and speed limits")
    path: PathConfig = key("path", doc="waypoint sampling", default=PathConfig())
    plan: PlanConfig = key("plan", doc="fill planning", default=PlanConfig())
    calibration: CalibrationConfig = key(
        "calibration", doc="extrusion calibration strips", default=CalibrationConfig()
    )
    sim: dict | None = key(
        "sim", doc="truth of the embedded simulator (read by crackfill.sim only)", default=None
    )
    source: Path | None = None

    @property
    def tcp_speed_max(self) -> float:
        """The lower of the robot's and the safety TCP speed limits, m/s."""
        return min(self.robot.tcp_speed_max, self.safety.tcp_speed_max)

    @property
    def joint_speed_max(self) -> tuple[float, ...]:
        """Per-joint lower of the robot's and the safety joint speed limits, rad/s."""
        if self.safety.joint_speed_max is None:
            return self.robot.joint_speed_max
        return tuple(map(min, self.robot.joint_speed_max, self.safety.joint_speed_max))

    def summary(self) -> str:
        """A few lines for `crackfill station check`."""
        xyz = self.specimen.T_base_specimen[:3, 3] * 1e3
        tcp = self.tool.T_flange_tcp[:3, 3] * 1e3
        spec = self.specimen.file.name if self.specimen.file else "inline"
        dh = "calibrated DH" if self.robot.dh_override else "nominal DH"
        analog = (f", analog out {self.extruder.analog_out}"
                  if self.extruder.analog_out is not None else "")
        return "\n".join([
            f"station {self.name}: {self.description}" if self.description else f"station {self.name}",
            f"  robot     {self.robot.model} ({dh}), TCP speed <= {self.tcp_speed_max * 1e3:g} mm/s",
            f"  tool      nozzle {self.tool.nozzle_diameter * 1e3:g} mm at "
            f"[{tcp[0]:.1f}, {tcp[1]:.1f}, {tcp[2]:.1f}] mm, payload {self.tool.payload_mass:g} kg",
            f"  camera    {self.camera.width}x{self.camera.height}, fx {self.camera.fx:g} px, "
            f"fy {self.camera.fy:g} px",
            f"  laser     {self.laser.points_per_profile} points over {self.laser.line_width * 1e3:g} mm,"
            f" standoff {self.laser.standoff_min * 1e3:g}-{self.laser.standoff_max * 1e3:g} mm",
            f"  extruder  {self.extruder.output} digital out {self.extruder.digital_out}{analog},"
            f" Q {self.extruder.flow * 1e9:g} mm^3/s",
            f"  specimen  {spec} at [{xyz[0]:.1f}, {xyz[1]:.1f}, {xyz[2]:.1f}] mm in the base frame",
            f"  waypoints every {self.path.waypoint_spacing * 1e3:g} mm",
        ])


def resolve_station_path(name_or_path: str | Path | None) -> Path:
    """A station file from a path, the name of a shipped station, or None for the default.

    Raises CrackfillError listing the shipped stations when nothing matches.
    """
    if name_or_path is None:
        return resources.default_station()
    return resources.find_shipped(name_or_path, resources.stations_dir(), "station")


def load_station(name_or_path: str | Path | None = None, *,
                 specimen: str | Path | None = None) -> Station:
    """Load and validate a station file (a path, a shipped station's name, or the default).

    ``specimen`` (a specimen file or a shipped specimen's name, ``"y_branch"``) replaces the
    station's specimen at the same pose: one station serves every specimen.

    Raises
    ------
    CrackfillError
        Naming the file and every key path that is unknown, missing or out of bounds.
    """
    path = resolve_station_path(name_or_path)
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise CrackfillError(f"{path}: not valid TOML: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise CrackfillError(f"{path}: cannot read the station file: {exc}") from None
    raw.setdefault("name", path.stem)
    station = dataclasses.replace(parse_section(Station, raw, source=path), source=path)
    if specimen is not None:
        chosen = resources.find_shipped(specimen, resources.specimens_dir(), "specimen")
        station = dataclasses.replace(
            station, specimen=dataclasses.replace(station.specimen, file=chosen.resolve(),
                                                  inline=None))
    return station
