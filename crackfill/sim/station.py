"""The embedded simulated station: a sensor and an executor for the pipeline.

:class:`SimStation` implements :class:`crackfill.sensors.Sensors` (capture an RGB-D frame or a
laser profile at a commanded flange pose) and executes trajectories with the extruder,
changing the specimen's surface. It owns the truth (specimen geometry, true hand-eye and laser
mounting, the flow of this run); the pipeline sees none of it, only frames and profiles.
Validation and reports may ask it for truth through the ``truth_*`` methods.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from crackfill import geometry, kinematics
from crackfill.errors import CrackfillError
from crackfill.sensors import LaserProfile, RGBDFrame
from crackfill.sim import camera as sim_camera
from crackfill.sim import deposition as sim_deposition
from crackfill.sim import laser as sim_laser
from crackfill.sim import truth as sim_truth
from crackfill.sim.config import SimConfig, sim_config
from crackfill.sim.specimen import Heightfield, Specimen, load_specimen, specimen_from_table
from crackfill.station import Station
from crackfill.trajectory import Trajectory

__all__ = ["SimStation", "station_specimen"]


def station_specimen(station: Station) -> Specimen:
    """The specimen a station names (its file, or its inline table)."""
    if station.specimen.file is not None:
        return load_specimen(station.specimen.file)
    return specimen_from_table(station.specimen.inline,
                               source=f"{station.source}: specimen.inline")


class SimStation:
    """A simulated UR10e cell with camera, laser and extruder over a crack specimen.

    Parameters
    ----------
    station : Station
        The cell as the pipeline believes it to be.
    rng : numpy.random.Generator
        Source of every random draw: the sensors' noise and the robot's repeatability draw
        from it; each run of the extruder (:meth:`execute`) from a stream spawned from it
        once (``rng.spawn``), so what a run lays does not depend on how many frames and
        profiles were taken before it: two methods at one seed fill with the same flow.
    config : SimConfig, optional
        The truth; by default the station's ``[sim]`` table.

    Examples
    --------
    >>> import numpy as np
    >>> from crackfill.station import load_station
    >>> sim = SimStation(load_station(), rng=np.random.default_rng(0))
    >>> sim.specimen.name
    'straight_horizontal'
    """

    def __init__(self, station: Station, *, rng: np.random.Generator,
                 config: SimConfig | None = None):
        self.station = station
        self.config = config or sim_config(station)
        self.rng = rng
        self.run_rng = rng.spawn(1)[0]
        self.specimen = station_specimen(station)
        self.T_base_specimen = station.specimen.T_base_specimen
        self.T_flange_camera_true = station.tool.T_flange_camera @ self.config.T_camera_believed_true
        self.T_flange_laser_true = station.tool.T_flange_laser @ self.config.T_laser_believed_true
        # the material's true mean flow; each run still varies by the station's flow_cv
        self.extruder_true = dataclasses.replace(
            station.extruder, flow=station.extruder.flow * (1.0 + self.config.flow_error))
        self.pristine = self.specimen.heightfield(cell=self.config.grid)
        self.surface: Heightfield = self.pristine
        self.deposits: list[sim_deposition.Deposit] = []
        self.executed: list[Trajectory] = []   # what ran with the extruder, as it truly ran
        self._q_seed = np.asarray(station.robot.home, dtype=float)

    # ---- robot ------------------------------------------------------------------------------

    def move(self, T_base_flange, *, label: str = "pose") -> np.ndarray:
        """Move the flange to a commanded pose; return where it truly went.

        The pose must be reachable within the joint limits (as on the real robot, which
        would stop with an error); the true pose differs by the repeatability.
        """
        T_base_flange = geometry.check_transform(T_base_flange, label)
        q = kinematics.solve(T_base_flange, seed=self._q_seed, dh=self.station.robot.dh,
                             limits=self.station.robot.limits, label=label)
        self._q_seed = q
        sigma = self.config.repeatability / 3.0
        offset = self.rng.normal(0.0, sigma, 3) if sigma > 0 else np.zeros(3)
        T_true = T_base_flange.copy()
        T_true[:3, 3] += offset
        return T_true

    # ---- sensors ----------------------------------------------------------------------------

    def capture(self, T_base_flange) -> RGBDFrame:
        """Move to the pose and take an aligned RGB-D frame of the specimen."""
        T_true = self.move(T_base_flange, label="camera pose")
        T_specimen_camera = (geometry.invert(self.T_base_specimen) @ T_true
                             @ self.T_flange_camera_true)
        rgb, depth, _ = self._render(T_specimen_camera)
        return RGBDFrame(rgb=rgb, depth=depth, K=self.station.camera.K,
                         T_base_flange=np.asarray(T_base_flange, dtype=float))

    def profile(self, T_base_flange) -> LaserProfile:
        """Move to the pose and take one laser line profile."""
        T_true = self.move(T_base_flange, label="laser pose")
        T_specimen_laser = (geometry.invert(self.T_base_specimen) @ T_true
                            @ self.T_flange_laser_true)
        x, z = sim_laser.simulate_profile(self.surface, T_specimen_laser, self.station.laser,
                                          rng=self.rng, noise=self.config.noise)
        return LaserProfile(x=x, z=z, T_base_flange=np.asarray(T_base_flange, dtype=float))

    def _render(self, T_specimen_camera):
        block = self.specimen.spec.block
        return sim_camera.render(self.surface, T_specimen_camera, self.station.camera,
                                 albedo=block.albedo, texture_seed=block.seed,
                                 rng=self.rng, noise=self.config.noise)

    # ---- executor ---------------------------------------------------------------------------

    def execute(self, trajectory: Trajectory) -> sim_deposition.Deposit:
        """Run a trajectory with the extruder: material lands and the surface changes."""
        if len(trajectory.t) < 2:
            raise CrackfillError("the trajectory has fewer than two samples: nothing to run")
        sigma = self.config.repeatability / 3.0
        offset = self.run_rng.normal(0.0, sigma, 3) if sigma > 0 else np.zeros(3)
        moved = Trajectory(t=trajectory.t, P_base_tcp=trajectory.P_base_tcp + offset,
                           extruder_t=trajectory.extruder_t, extruder_on=trajectory.extruder_on)
        result = sim_deposition.deposit(
            self.specimen, self.surface, moved, T_base_specimen=self.T_base_specimen,
            extruder=self.extruder_true, nozzle_diameter=self.station.tool.nozzle_diameter,
            ripple=self.config.flow_ripple, ripple_time=self.config.flow_ripple_time,
            rng=self.run_rng, starve=self._starve(),
        )
        self.surface = result.heightfield
        self.deposits.append(result)
        self.executed.append(moved)
        return result

    def _starve(self):
        """``[sim] starve_stroke`` and ``starve_flow`` for the first program run on this
        specimen (the fill), None for the others (a touch-up) and where none is set."""
        if self.config.starve_stroke < 0 or self.deposits:
            return None
        return self.config.starve_stroke, self.config.starve_flow

    def reset(self) -> None:
        """Back to the pristine specimen (a new print of the same block)."""
        self.surface = self.pristine
        self.deposits = []
        self.executed = []

    # ---- truth (validation and reports only) ------------------------------------------------

    def truth_centerline(self, crack: int = 0, spacing: float | None = None) -> np.ndarray:
        """True centreline points (N, 3) of a crack in the robot base frame."""
        return geometry.apply(self.T_base_specimen, self.specimen.centerline(crack, spacing))

    def truth_nearest(self, P_base) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Nearest true crack of base-frame points: ``(crack, s, u, distance)`` in m."""
        P_specimen = geometry.apply(geometry.invert(self.T_base_specimen), P_base)
        return self.specimen.nearest(P_specimen)

    def truth_area(self, P_base) -> np.ndarray:
        """True cross-section area (m^2) of the crack nearest each base-frame point."""
        crack, s, _, _ = self.truth_nearest(P_base)
        return np.array([float(self.specimen.area(c, si)) for c, si in zip(crack, s)])

    def truth_fill(self) -> sim_truth.FillTruth:
        """The surface as filled so far scored against the true grooves, over their whole
        length (:func:`crackfill.sim.truth.score_fill`)."""
        T_specimen_base = geometry.invert(self.T_base_specimen)
        extruding = [geometry.apply(T_specimen_base, tr.P_base_tcp[tr.extruder_command(tr.t)])
                     for tr in self.executed]
        spill = sum(d.volume_on_surface + d.volume_off_specimen for d in self.deposits)
        xy = np.concatenate(extruding)[:, :2] if extruding else np.zeros((0, 2))
        return sim_truth.score_fill(self.specimen, self.surface, spill_volume=spill,
                                    extruding_xy=xy)

    def truth_scan_pose(self, crack: int = 0, s: float | None = None) -> np.ndarray:
        """Flange pose (4, 4) whose laser line lies across a crack at arc length ``s`` (m;
        default mid-length), at the laser's standoff, aimed with the truth: a demonstration
        profile (``crackfill simulate``), not a measurement."""
        s = self.specimen.length(crack) / 2 if s is None else s
        P, tangent = self.specimen.point_at(crack, s)
        P_base = geometry.apply(self.T_base_specimen, P)
        t_base = self.T_base_specimen[:3, :3] @ tangent
        yaw = float(np.arctan2(t_base[1], t_base[0])) + np.pi / 2  # the line across the crack
        T_base_laser = geometry.looking_down(P_base, standoff=self.station.laser.standoff, yaw=yaw)
        return geometry.flange_pose_for_sensor(self.station.tool.T_flange_laser, T_base_laser)

    def truth_mask(self, T_base_flange) -> np.ndarray:
        """Exact crack mask (H, W) of the image a capture at this flange pose would take
        (no robot noise): for training data and detection tests."""
        T_specimen_camera = (geometry.invert(self.T_base_specimen)
                             @ np.asarray(T_base_flange, dtype=float) @ self.T_flange_camera_true)
        block = self.specimen.spec.block
        return sim_camera.render(self.surface, T_specimen_camera, self.station.camera,
                                 albedo=block.albedo, texture_seed=block.seed, rng=None,
                                 noise=False)[2]
