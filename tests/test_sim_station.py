"""The embedded station as the pipeline sees it: sensors at robot poses, truth kept apart."""

import dataclasses

import numpy as np
import pytest

from crackfill import geometry
from crackfill.errors import CrackfillError
from crackfill.sensors import LaserProfile, RGBDFrame
from crackfill.sim.config import sim_config
from crackfill.sim.station import SimStation
from crackfill.station import load_station
from crackfill.trajectory import Trajectory


def small_camera_station(station):
    camera = dataclasses.replace(station.camera, width=480, height=270, fx=343.75, fy=343.75,
                                 cx=240.0, cy=135.0)
    return dataclasses.replace(station, camera=camera)


def laser_flange_pose(station, P_base, yaw=0.0):
    T_base_laser = geometry.looking_down(P_base, standoff=station.laser.standoff, yaw=yaw)
    return geometry.flange_pose_for_sensor(station.tool.T_flange_laser, T_base_laser)


@pytest.fixture
def exact_station(write_station, with_sim):
    """The bench station with a perfectly known cell and noise-free sensors."""
    return load_station(write_station(with_sim("noise = false\nrepeatability_mm = 0\n")))


def test_sim_section_is_validated_with_its_key_path(write_station, with_sim):
    station = load_station(write_station(with_sim("repeatability_mm = -1\ngrid = 1\n")))
    with pytest.raises(CrackfillError) as err:
        sim_config(station)
    message = str(err.value)
    assert "sim.repeatability_mm: = -1: expected a number >= 0" in message
    assert "sim.grid: unknown key; did you mean 'sim.grid_mm'?" in message


def test_a_laser_profile_over_the_crack_measures_the_true_groove(exact_station):
    sim = SimStation(exact_station, rng=np.random.default_rng(0))
    P_base = sim.truth_centerline(0)[len(sim.truth_centerline(0)) // 2]
    # laser line along base y: across the horizontal crack
    profile = sim.profile(laser_flange_pose(exact_station, P_base, yaw=np.pi / 2))
    assert isinstance(profile, LaserProfile) and profile.x.shape == (1024,)
    z = profile.z
    surface = np.nanmedian(z[np.abs(profile.x) > 0.01])
    assert surface == pytest.approx(exact_station.laser.standoff, abs=1e-4)
    depth = np.nanmax(z) - surface
    assert depth == pytest.approx(0.009, abs=3e-4)  # the V groove is 9 mm deep


def test_capture_returns_an_aligned_frame_with_the_pose_reported(exact_station):
    station = small_camera_station(exact_station)
    sim = SimStation(station, rng=np.random.default_rng(1))
    T_base_camera = geometry.looking_down(station.specimen.T_base_specimen[:3, 3], standoff=0.45)
    T_base_flange = geometry.flange_pose_for_sensor(station.tool.T_flange_camera, T_base_camera)
    frame = sim.capture(T_base_flange)
    assert isinstance(frame, RGBDFrame)
    assert frame.rgb.shape == (270, 480, 3) and frame.depth.shape == (270, 480)
    np.testing.assert_allclose(frame.T_base_flange, T_base_flange)
    np.testing.assert_allclose(frame.K, station.camera.K)
    # the centre pixel looks into the groove (top face 0.45 m away, floor 9 mm deeper)
    assert 0.449 < frame.depth[135, 240] < 0.4595
    # the table around the 40 mm block is seen 0.49 m away
    assert np.max(frame.depth) == pytest.approx(0.49, abs=2e-3)
    assert sim.truth_mask(T_base_flange)[135, 240]  # the centre of the specimen is on the crack


@pytest.mark.slow
def test_hand_eye_error_moves_the_image_not_the_reported_pose(exact_station, write_station,
                                                              with_sim):
    station = small_camera_station(exact_station)
    T_base_camera = geometry.looking_down(station.specimen.T_base_specimen[:3, 3] + [0.03, 0, 0],
                                          standoff=0.45)
    T_base_flange = geometry.flange_pose_for_sensor(station.tool.T_flange_camera, T_base_camera)
    exact = SimStation(station, rng=np.random.default_rng(0)).truth_mask(T_base_flange)
    off_station = small_camera_station(load_station(write_station(
        with_sim("noise = false\nhand_eye_error = { rpy_deg = [0, 1.0, 0] }\n"))))
    off = SimStation(off_station, rng=np.random.default_rng(0)).truth_mask(T_base_flange)
    cols_exact = np.nonzero(exact.any(axis=0))[0]
    cols_off = np.nonzero(off.any(axis=0))[0]
    # 1 deg about the camera's y axis at 0.45 m moves the image by ~7.9 mm, ~6 px here
    assert abs(cols_off.mean() - cols_exact.mean()) > 3


def test_unreachable_pose_is_refused_like_the_robot_would(exact_station):
    sim = SimStation(exact_station, rng=np.random.default_rng(0))
    far = geometry.looking_down([3.0, 0.0, 0.0], standoff=0.3)
    with pytest.raises(CrackfillError, match="out of reach"):
        sim.profile(far)


def test_execute_fills_the_groove_and_the_laser_sees_it(exact_station):
    sim = SimStation(exact_station, rng=np.random.default_rng(3))
    line = sim.truth_centerline(0, spacing=0.005)
    speed = 0.010  # m/s: Q/v = 92 mm^2 > the groove's 54 mm^2: fills it with a bead on top
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))])
    P = line + [0.0, 0.0, 0.002]
    trajectory = Trajectory(t=s / speed, P_base_tcp=P, extruder_t=[0.0, s[-1] / speed],
                            extruder_on=[True, False])
    deposit = sim.execute(trajectory)
    assert deposit.volume_in_grooves > 0
    middle = line[len(line) // 2]
    profile = sim.profile(laser_flange_pose(exact_station, middle, yaw=np.pi / 2))
    surface = np.nanmedian(profile.z[np.abs(profile.x) > 0.02])
    # filled: nothing is deeper than the surface any more, and a bead stands above it
    assert np.nanmax(profile.z) - surface < 5e-4
    assert np.nanmin(profile.z) < surface - 1e-3
    sim.reset()
    assert sim.surface is sim.pristine


@pytest.mark.slow
def test_same_seed_same_measurements():
    station = small_camera_station(load_station())
    T_base_camera = geometry.looking_down(station.specimen.T_base_specimen[:3, 3], standoff=0.45)
    T_base_flange = geometry.flange_pose_for_sensor(station.tool.T_flange_camera, T_base_camera)
    a = SimStation(station, rng=np.random.default_rng(7))
    b = SimStation(station, rng=np.random.default_rng(7))
    fa, fb = a.capture(T_base_flange), b.capture(T_base_flange)
    assert np.array_equal(fa.rgb, fb.rgb) and np.array_equal(fa.depth, fb.depth)
    P = a.truth_centerline(0)[100]
    pa = a.profile(laser_flange_pose(station, P, np.pi / 2))
    pb = b.profile(laser_flange_pose(station, P, np.pi / 2))
    assert np.array_equal(pa.z, pb.z, equal_nan=True)


def test_the_material_flows_by_its_true_flow_each_run_scattered_by_flow_cv(write_station,
                                                                           with_sim):
    station = load_station(write_station(with_sim("flow_error = 0.1\nnoise = false\n")))
    sim = SimStation(station, rng=np.random.default_rng(4))
    P = sim.truth_centerline(0, spacing=0.005)[:3] + [0.0, 0.0, 0.002]
    trajectory = Trajectory(t=[0.0, 0.5, 1.0], P_base_tcp=P, extruder_t=[0.0, 0.5],
                            extruder_on=[True, False])
    runs = np.array([sim.execute(trajectory).q_run for _ in range(20)])
    true_flow = station.extruder.flow * 1.1
    cv = station.extruder.flow_cv
    assert abs(runs.mean() / true_flow - 1) < 3 * cv / np.sqrt(20)
    assert 0.5 * cv < runs.std() / true_flow < 1.5 * cv


def test_what_a_run_lays_does_not_depend_on_the_profiles_taken_before_it():
    # the run's flow, its ripple and the robot's offset come from the executor's own stream:
    # two methods at one seed that scan differently still fill with the same flow (the
    # default station: noisy sensors, repeatability, flow scatter and ripple)
    station = load_station()
    line = SimStation(station, rng=np.random.default_rng(0)).truth_centerline(
        0, spacing=0.005)
    P = line[:10] + [0.0, 0.0, 0.002]
    trajectory = Trajectory(t=np.linspace(0.0, 4.0, len(P)), P_base_tcp=P,
                            extruder_t=[0.0, 3.5], extruder_on=[True, False])
    runs = []
    for scans in (0, 5):
        sim = SimStation(station, rng=np.random.default_rng(11))
        for _ in range(scans):
            sim.profile(laser_flange_pose(station, line[20], yaw=np.pi / 2))
        runs.append(sim.execute(trajectory))
    assert runs[0].q_run == runs[1].q_run
    assert np.array_equal(runs[0].q, runs[1].q)
    assert np.array_equal(runs[0].heightfield.fill, runs[1].heightfield.fill)
    # and a second run of the same simulator draws a flow of its own
    sim = SimStation(station, rng=np.random.default_rng(11))
    assert sim.execute(trajectory).q_run != sim.execute(trajectory).q_run
