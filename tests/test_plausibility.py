"""Issue 22, items 6 and 7: implausible input is refused (or warned about where the user may
know better) before any work or output, and messages name the file and the flag in the
user's units.

Every case asserts the exit status, the one ``crackfill: error:`` (or ``crackfill:
warning:``) line and that nothing was written. Frames are small synthetic ones (320x240, as
``crackfill.recorded`` writes them): each check fails before segmentation would start.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from crackfill import geometry
from crackfill.cli import main
from crackfill.recorded import save_frame
from crackfill.sensors import RGBDFrame

REPO = Path(__file__).resolve().parents[1]
K = np.array([[500.0, 0.0, 160.0], [0.0, 500.0, 120.0], [0.0, 0.0, 1.0]])


def one_line(err: str, kind: str = "error") -> str:
    """The one ``crackfill: KIND:`` line of ``err`` (and nothing else, no traceback)."""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"crackfill: {kind}: "), err
    return lines[0]


@pytest.fixture(scope="module")
def frame_files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("frame")
    rng = np.random.default_rng(0)
    frame = RGBDFrame(rgb=rng.integers(0, 255, (240, 320, 3), dtype=np.uint8),
                      depth=rng.uniform(0.40, 0.50, (240, 320)).astype(np.float32), K=K,
                      T_base_flange=geometry.from_xyz_rpy([0.1, -0.5, 0.5], [np.pi, 0.0, 0.3]))
    paths = save_frame(frame, folder, stem="f")
    np.save(folder / "depth_mm.npy", frame.depth * 1000.0)
    cv2.imwrite(str(folder / "depth_m.png"), np.round(frame.depth * 2.0).astype(np.uint16))
    np.save(folder / "depth_nan.npy", np.full((240, 320), np.nan, np.float32))
    (folder / "far_pose.txt").write_text("p[0.1, -5.0, 0.5, 3.1416, 0, 0]\n")
    data = bytearray(paths["rgb"].read_bytes())
    data[len(data) // 2] ^= 0xFF
    (folder / "corrupt.png").write_bytes(bytes(data))
    return paths | {k: folder / n for k, n in (
        ("depth_mm", "depth_mm.npy"), ("depth_m", "depth_m.png"), ("depth_nan", "depth_nan.npy"),
        ("far_pose", "far_pose.txt"), ("corrupt", "corrupt.png"))}


def detect_args(files, out, **replace):
    f = {"rgb": files["rgb"], "depth": files["depth"], "intrinsics": files["intrinsics"],
         "pose": files["pose"]} | replace
    return ["detect", str(f["rgb"]), "--depth", str(f["depth"]), "--intrinsics",
            str(f["intrinsics"]), "--pose", str(f["pose"]), "--out", str(out)]


# ---- item 6: plausibility ---------------------------------------------------------------------


@pytest.mark.parametrize("replace, message", [
    ({"depth": "depth_mm"}, r"depth_mm.npy: the median depth is 4\d\d(\.\d)? m, outside the "
     r"camera's range 0.3-3 m \(station ur10e_bench: \[camera\] depth_min_mm = 300, "
     r"depth_max_mm = 3000\): its values look like mm; a .npy depth is in m: divide it by 1000"),
    ({"depth": "depth_m"}, r"depth_m.png: the median depth is 1 mm, outside the camera's range "
     r"300-3000 mm .*its values look like m; a 16-bit PNG depth is in mm"),
    ({"depth": "depth_nan"}, r"depth_nan.npy: the depth image has no valid pixel \(all NaN\)"),
    ({"pose": "far_pose"}, r"far_pose.txt: the flange pose at capture p\[0.100000, -5.000000, "
     r".* out of reach of the UR10e: give the pose the robot reported at capture"),
])
def test_detect_refuses_implausible_input_before_any_work(frame_files, tmp_path, capsys,
                                                          replace, message):
    out = tmp_path / "det"
    replace = {k: frame_files[v] for k, v in replace.items()}
    assert main(detect_args(frame_files, out, **replace)) == 1
    captured = capsys.readouterr()
    assert re.search(message, one_line(captured.err)), captured.err
    assert captured.out == "" and not out.exists()


def test_detect_warns_of_a_pose_outside_the_joint_limits(frame_files, tmp_path, capsys):
    text = (REPO / "stations" / "ur10e_bench.toml").read_text()
    text = text.replace('file = "specimens/', f'file = "{REPO}/stations/specimens/')
    text = text.replace("joint_min_deg = [-360,", "joint_min_deg = [-10,")
    text = text.replace("joint_max_deg = [360,", "joint_max_deg = [10,")
    station = tmp_path / "tight.toml"
    station.write_text(text)
    out = tmp_path / "det"
    # the warning, and the work goes on: the random image then holds no crack
    assert main(detect_args(frame_files, out) + ["--station", str(station), "--backend",
                                                 "classical"]) == 1
    warning, error = capsys.readouterr().err.strip().splitlines()
    assert warning.startswith(f"crackfill: warning: {frame_files['pose']}: the flange pose at "
                              "capture p[0.100000, -0.500000, 0.500000, ")
    assert warning.endswith("is reachable only outside station ur10e_bench's joint limits "
                            "([robot] joint_min_deg, joint_max_deg): check the pose, or the "
                            "limits")
    assert error.startswith("crackfill: error: no crack found") and not out.exists()


def _station(tmp_path, *changes, name="edited.toml"):
    text = (REPO / "stations" / "ur10e_bench.toml").read_text()
    text = text.replace('file = "specimens/', f'file = "{REPO}/stations/specimens/')
    for old, new in changes:
        assert old in text, old
        text = text.replace(old, new)
    path = tmp_path / name
    path.write_text(text)
    return path


SPECIMEN_POSE = "\npose = { xyz_mm = [0, -700, 40], rpy_deg = [0, 0, 0] }"   # not surface_pose
FAR_SPECIMEN = (SPECIMEN_POSE, "\npose = { xyz_mm = [0, -3000, 40], rpy_deg = [0, 0, 0] }")
ONE_SPEED = ("speeds_mm_s = [6, 8, 10, 15, 20, 30, 45]", "speeds_mm_s = [10]")
FAR_PLATE = ("surface_pose = { xyz_mm = [0, -700, 40], rpy_deg = [0, 0, 0] }",
             "surface_pose = { xyz_mm = [0, -3000, 40], rpy_deg = [0, 0, 0] }")


def test_station_check_refuses_a_specimen_out_of_reach(tmp_path, capsys):
    path = _station(tmp_path, FAR_SPECIMEN)
    assert main(["station", "check", str(path)]) == 1
    captured = capsys.readouterr()
    line = one_line(captured.err)
    assert line.startswith(f"crackfill: error: {path}: [specimen] pose: the camera pose above "
                           "the specimen p[-0.085000, -3.000000, ")
    assert "out of reach of the UR10e" in line and "(simulate and run capture from there)" in line
    assert captured.out == ""
    # what simulate would have said
    assert main(["simulate", str(path), "--out", str(tmp_path / "sim")]) == 1
    assert "out of reach of the UR10e" in capsys.readouterr().err


def test_station_check_refuses_a_calibration_later_commands_refuse(tmp_path, capsys):
    one = _station(tmp_path, ONE_SPEED, name="one.toml")
    assert main(["station", "check", str(one)]) == 1
    line = one_line(capsys.readouterr().err)
    assert line == (f"crackfill: error: {one}: [calibration] speeds_mm_s = [10]: 1 speed(s): "
                    "print at least 2 strips (3 for the power law)")
    assert main(["calibrate", str(one), "--out", str(tmp_path / "cal")]) == 1
    assert "[calibration] speeds_mm_s = [10]: 1 speed(s)" in capsys.readouterr().err
    assert not (tmp_path / "cal").exists()

    plate = _station(tmp_path, FAR_PLATE, name="plate.toml")
    assert main(["station", "check", str(plate)]) == 1
    line = one_line(capsys.readouterr().err)
    assert line.startswith(f"crackfill: error: {plate}: [calibration] surface_pose: calibration "
                           "strip 1 (6 mm/s) start")
    assert "out of reach of the UR10e" in line

    both = _station(tmp_path, FAR_SPECIMEN, ONE_SPEED, name="both.toml")
    assert main(["station", "check", str(both)]) == 1
    err = capsys.readouterr().err.splitlines()
    assert err[0] == f"crackfill: error: {both}: 2 problems:"
    assert err[1].startswith("  [specimen] pose: ") and err[2].startswith(
        "  [calibration] speeds_mm_s = [10]: ")


def test_calibrate_refuses_a_truncated_profile_file(tmp_path, capsys):
    from test_calibrate import _bead_profiles

    from crackfill import strips as calstrips

    scans = tmp_path / "scans"
    scans.mkdir()
    for v in (6, 10, 20):
        (scans / f"speed_{v}.csv").write_text(calstrips.profiles_csv(_bead_profiles(11, seed=v)))
    lines = (scans / "speed_6.csv").read_text().splitlines()
    (scans / "speed_6.csv").write_text("\n".join(lines[:1500]) + "\n")   # cut in profile 2
    out = tmp_path / "cal"
    assert main(["calibrate", "--from-profiles", str(scans), "--out", str(out)]) == 1
    line = one_line(capsys.readouterr().err)
    assert line.startswith(f"crackfill: error: {scans / 'speed_6.csv'}: only 1 of 2 profile(s) "
                           "show a bead; a row of Table 1 needs 3 at least")
    assert "cut short" in line and not out.exists()


# ---- item 7: the file, the flag and the user's units ------------------------------------------


def test_model_errors_name_the_file_in_mm(tmp_path, capsys):
    model = {"kind": "flow", "params": {"flow_mm3_s": -5}, "speed_range_mm_s": [6, 30],
             "source": "crackfill calibrate: simulated ur10e_bench, seed 0"}
    path = tmp_path / "model.json"
    path.write_text(json.dumps(model))
    out = tmp_path / "run"
    assert main(["run", "--model", str(path), "--out", str(out)]) == 1
    line = one_line(capsys.readouterr().err)
    assert line == (f"crackfill: error: {path}: params.flow_mm3_s = -5 mm^3/s: must be a "
                    "positive number")
    assert not out.exists()


@pytest.mark.parametrize("argv, expected", [
    (["calibrate", "--speeds", "10", "--out", "{tmp}/cal"],
     "--speeds 10: 1 speed(s): print at least 2 strips (3 for the power law)"),
    (["calibrate", "--speeds", "10,400", "--emit-script", "{tmp}/strips.script"],
     "--speeds 10,400: speed 400 mm/s is above the station's TCP speed limit 250 mm/s ("),
    (["specimen", "y_branch", "--stl", "{tmp}/y.stl", "--resolution-mm", "0"],
     "--resolution-mm 0: give a vertex spacing from 0.02 to 5 mm (default 0.25)"),
    (["extruder", "set-flow", "-5", "--port", "{tmp}/no_such_port"],
     "extruder set-flow -5: the flow is in mm^3/s, 0 or more (e.g. 919)"),
    (["extruder", "prime", "3", "--flow-mm3-s", "-1", "--port", "{tmp}/no_such_port"],
     "--flow-mm3-s -1: the flow is in mm^3/s, 0 or more (e.g. 919)"),
    (["simulate", "--standoff-mm", "-5", "--out", "{tmp}/sim"],
     "--standoff-mm -5: the camera's height above the specimen must lie in its range "
     "300-3000 mm (station ur10e_bench: [camera] depth_min_mm, depth_max_mm)"),
    (["eval-segmentation", "{tmp}", "{tmp}", "--backend", "classical", "--model", "net.onnx"],
     "--model net.onnx: only --backend onnx runs a model file (the backend is classical); add "
     "--backend onnx"),
])
def test_messages_name_the_flag_in_the_users_units(tmp_path, capsys, argv, expected):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    before = sorted(tmp_path.iterdir())
    assert main(argv) == 1
    captured = capsys.readouterr()
    line = one_line(captured.err)
    assert line.startswith(f"crackfill: error: {expected}"), line
    assert "e-0" not in line and " m^3/s" not in line and " m:" not in line
    assert captured.out == "" and sorted(tmp_path.iterdir()) == before


def test_detect_model_flags_are_named(frame_files, tmp_path, capsys):
    out = tmp_path / "det"
    assert main(detect_args(frame_files, out) + ["--model", "net.onnx"]) == 1
    assert one_line(capsys.readouterr().err) == (
        "crackfill: error: --model net.onnx: only --backend onnx runs a model file (the "
        "backend is model); add --backend onnx")
    assert main(detect_args(frame_files, out) + ["--backend", "onnx"]) == 1
    assert one_line(capsys.readouterr().err).startswith(
        "crackfill: error: --backend onnx needs --model NET.onnx")
    assert not out.exists()


def test_opencv_and_libpng_write_nothing_of_their_own(frame_files, tmp_path):
    """In a child process: OpenCV's log and libpng write to the process's stderr directly."""
    for image, why in ((frame_files["corrupt"], "(libpng error: IDAT: CRC error; expected a PNG "
                        "or JPG)"), (tmp_path / "missing.png", "(no such file; expected a PNG "
                                                             "or JPG)")):
        out = tmp_path / "det"
        result = subprocess.run(
            [sys.executable, "-m", "crackfill", *detect_args(frame_files, out, rgb=image)],
            capture_output=True, text=True, timeout=120, cwd=tmp_path)
        assert result.returncode == 1
        assert one_line(result.stderr) == (f"crackfill: error: {image}: cannot read the colour "
                                           f"image {why}")
        assert result.stdout == "" and not out.exists()


@pytest.mark.parametrize("speed", ["-5", "0", "nan"])
def test_plan_speed_is_refused_in_mm_s(tmp_path, capsys, speed):
    from test_plan import MODEL, STATION, line, refined

    from crackfill.refine import save_waypoints

    waypoints = tmp_path / "waypoints.json"
    save_waypoints(waypoints, [refined(line(), 80e-6)], station=STATION.name)
    MODEL.save(tmp_path / "model.json")
    out = tmp_path / "plan.json"
    assert main(["plan", str(waypoints), "--model", str(tmp_path / "model.json"), "--speed",
                 speed, "-o", str(out)]) == 1
    captured = capsys.readouterr()
    assert one_line(captured.err) == (f"crackfill: error: --speed {speed}: a speed must be a "
                                      "number above 0, in mm/s (e.g. --speed 10)")
    assert captured.out == "" and not out.exists()
