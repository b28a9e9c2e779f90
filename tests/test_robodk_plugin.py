"""The RoboDK add-in (robodk_plugin/) end to end against the RoboDK API stand-in.

Each action runs as RoboDK runs it: its own process, ROBODK_API_PORT set, the real
``robodk.robolink`` client talking to tests/robodk_standin.py over loopback. The camera runs
at the station's resolution (the shipped segmentation model is trained at that scale) and the
laser with 128 rays per profile to keep this fast.
"""

from __future__ import annotations

import configparser
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from crackfill import geometry, kinematics
from crackfill.extrusion import ExtrusionModel
from crackfill.fillplan import FillPlan
from crackfill.refine import load_waypoints
from crackfill.sim.station import station_specimen
from crackfill.station import load_station

sys.path.insert(0, str(Path(__file__).parent))
from robodk_standin import CAMERA, OBJECT, PROGRAM, TOOL, StandIn, free_port  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
PLUGIN = REPO / "robodk_plugin"
ACTIONS = ["SetUpStation", "DetectCrack", "LaserRefine", "GenerateProgram", "Preview", "TouchUp",
           "SendToRobot", "Settings"]
SETTINGS = "CrackRepairSettings"


def run_action(name: str, port: int, *args: str, timeout: float = 120):
    env = dict(os.environ, ROBODK_API_PORT=str(port), CRACKREPAIR_NO_DIALOG="1")
    env.pop("CRACKREPAIR_DEBUG", None)
    return subprocess.run([sys.executable, str(PLUGIN / f"{name}.py"), *args], env=env,
                          capture_output=True, text=True, timeout=timeout, cwd=REPO)


def ok(result) -> str:
    assert result.returncode == 0, result.stderr
    return result.stdout


# ---- the add-in's configuration ------------------------------------------------------------

def qsettings_value(raw: str):
    """A value as RoboDK's App loader reads it: Qt's QSettings IniFormat (apploader.cpp
    reads AppConfig.ini with QSettings; PluginAppLoader/Apps/README.md: commas make a list,
    as TypeOnContextMenu's "int, int"). Quoted: the text inside; unquoted: split at commas
    into a list, cut at a ';' (a comment)."""
    raw = raw.strip()
    if len(raw) >= 2 and raw[0] == raw[-1] == '"':
        return raw[1:-1]
    raw = raw.split(";")[0].strip()
    parts = [part.strip() for part in raw.split(",")]
    return parts if len(parts) > 1 else parts[0]


def test_appconfig_names_every_action_and_reads_the_same_in_qsettings():
    text = (PLUGIN / "AppConfig.ini").read_text()
    # RoboDK's App loader writes every key back with QSettings (apploader.cpp), which keeps
    # no comments: the file has none, and every text value is quoted
    assert not [line for line in text.splitlines() if line.lstrip().startswith((";", "#"))]
    config = configparser.ConfigParser(interpolation=None)
    config.optionxform = str
    config.read_string(text)
    for section in config.sections():
        for key, raw in config[section].items():
            value = qsettings_value(raw)
            assert isinstance(value, str), f"[{section}] {key}={raw} reads as a list"
            if key in ("MenuName", "DisplayName", "Description"):
                assert raw.startswith('"') and raw.endswith('"'), f"[{section}] {key} unquoted"
    general = config["General"]
    assert qsettings_value(general["MenuName"]) == "Crack Repair"
    assert general["Enabled"] == "true" and general["ToolbarArea"] in ("1", "2", "4", "8", "-1")
    sections = [s for s in config.sections() if s != "General"]
    scripts = sorted(p.stem for p in PLUGIN.glob("*.py") if not p.name.startswith("_"))
    assert sorted(sections) == scripts == sorted(ACTIONS)
    for name in sections:
        assert qsettings_value(config[name]["DisplayName"]).strip()
        assert int(config[name]["Priority"]) > 0
        assert config[name]["Checkable"] == "false" and config[name]["Visible"] == "true"


def test_qsettings_reading_of_unquoted_commas_is_a_list():
    assert qsettings_value("Load the specimen, nozzle, camera") == ["Load the specimen",
                                                                    "nozzle", "camera"]
    assert qsettings_value('"Load the specimen, nozzle, camera"') == \
        "Load the specimen, nozzle, camera"
    assert qsettings_value("snapshot; shows the cracks") == "snapshot"


def test_install_writes_an_applink_to_this_folder(tmp_path):
    sys.path.insert(0, str(PLUGIN))
    try:
        import _install
    finally:
        sys.path.remove(str(PLUGIN))
    apps = tmp_path / "Apps"
    apps.mkdir()
    link = _install.install(apps)
    assert link == apps / "CrackRepair" / "AppLink.ini"
    config = configparser.ConfigParser(interpolation=None)
    config.optionxform = str
    config.read_string(link.read_text())
    path = config["General"]["Path"]
    assert path.startswith('"') and path.endswith('"') and "\\" not in path
    assert Path(qsettings_value(path)) == PLUGIN.resolve()
    assert sorted(p.name for p in (apps / "CrackRepair").iterdir()) == ["AppLink.ini"]
    # an AppConfig.ini in the App folder wins over the link: refused
    (apps / "CrackRepair" / "AppConfig.ini").write_text("[General]\n")
    with pytest.raises(ValueError, match="ignore AppLink.ini"):
        _install.install(apps)
    with pytest.raises(ValueError, match="is not a folder"):
        _install.install(tmp_path / "nowhere")
    done = subprocess.run([sys.executable, str(PLUGIN / "_install.py"), str(tmp_path / "x")],
                          capture_output=True, text=True)
    assert done.returncode == 1 and "is not a folder" in done.stderr


def test_depth_rows_come_bottom_up_as_robodks_examples_read_them():
    sys.path.insert(0, str(PLUGIN))
    try:
        from _sensors import decode_depth
    finally:
        sys.path.remove(str(PLUGIN))
    import struct

    rows = np.array([[1, 2, 3], [4, 5, 6]], dtype=">u4")        # the bottom row first
    data = struct.pack(">II", 3, 2) + rows.tobytes()
    depth = decode_depth(data, far=2**32 - 1)
    np.testing.assert_allclose(depth, [[4, 5, 6], [1, 2, 3]])    # top row first


def test_the_stand_ins_depth_buffer_decodes_to_its_rendered_depth():
    """The stand-in sends the rows bottom first and refuses a closed window; decoded by the
    add-in the buffer is the depth the stand-in rendered, not its mirror image."""
    import dataclasses

    from crackfill.sim import camera as sim_camera
    from robodk_standin import FRAME, CommandError

    sys.path.insert(0, str(PLUGIN))
    try:
        from _sensors import camera_params, decode_depth
    finally:
        sys.path.remove(str(PLUGIN))
    station = load_station()
    small = dataclasses.replace(station.camera, width=96, height=64, fx=80.0, fy=80.0,
                                cx=48.0, cy=32.0)
    with StandIn(station) as standin:
        specimen = standin._add(OBJECT, "specimen", standin.root.id)
        specimen.data["specimen"] = True
        # looking down from 300 mm, tilted 20 deg about x: the top rows see farther
        R = geometry.rotvec_to_matrix([np.pi + np.radians(20.0), 0.0, 0.0])
        frame = standin._add(FRAME, "cam frame", standin.root.id,
                             geometry.make_transform(R, [20.0, 10.0, 300.0]))
        cam = standin._add(CAMERA, "cam", frame.id)
        cam.data["params"] = camera_params(small)
        with pytest.raises(CommandError, match="window is not open"):
            standin.snapshot(cam, "depth")
        cam.data["open"] = True
        depth = decode_depth(standin.snapshot(cam, "depth"), small.depth_max)
        T = np.linalg.solve(standin.pose_abs(specimen), standin.pose_abs(cam))
        T[:3, 3] /= 1e3
        block = standin.specimen.spec.block
        _, rendered, _ = sim_camera.render(standin.heightfield, T, small, albedo=block.albedo,
                                           texture_seed=block.seed, rng=None, noise=False)
    seen = rendered > 0
    assert seen.mean() > 0.5
    np.testing.assert_allclose(depth[seen], rendered[seen], rtol=1e-6)
    assert np.abs(np.flipud(depth)[seen] - rendered[seen]).max() > 0.01


@pytest.mark.parametrize("action", ACTIONS)
def test_every_action_fails_readably_without_robodk(action):
    port = free_port()
    result = run_action(action, port, timeout=30)
    assert result.returncode != 0
    assert "RoboDK is not running" in result.stderr
    assert str(port) in result.stderr
    assert "Traceback" not in result.stderr


@pytest.mark.parametrize("answer", [b"", b"HELLO\n", pytest.param(None, marks=pytest.mark.slow)])
def test_non_robodk_listener_is_refused(answer):
    """Something on the port that closes, answers something else or never answers: a
    message within seconds, not a hang."""
    import socket
    import threading

    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(4)
    port = server.getsockname()[1]
    held = []

    def serve():
        while True:
            try:
                conn, _ = server.accept()
            except OSError:
                return
            if answer is None:
                held.append(conn)       # accept, read nothing, answer nothing
                continue
            conn.recv(64)
            conn.sendall(answer)
            conn.close()

    threading.Thread(target=serve, daemon=True).start()
    try:
        result = run_action("DetectCrack", port, timeout=30)
    finally:
        server.close()
        for conn in held:
            conn.close()
    assert result.returncode != 0
    assert "does not answer as RoboDK's API" in result.stderr
    assert "Traceback" not in result.stderr


# ---- end to end ----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    """A stand-in station with the default crackfill station's specimen, and a work folder."""
    tmp = tmp_path_factory.mktemp("robodk")
    station = load_station()
    model = ExtrusionModel("flow", {"Q": 955e-9}, {"Q": 0.0}, 0.006, 0.030,
                           source="test model").save(tmp / "model.json")
    with StandIn(station) as standin:
        out = ok(run_action("Settings", standin.port, f"work_dir={tmp / 'work'}",
                            "camera_scale=1", "laser_points=128", "passes=1",
                            f"model={model}"))
        assert "saved" in out
        yield {"standin": standin, "station": station, "work": tmp / "work"}


def abs_m(standin, item):
    T = standin.pose_abs(item)
    T[:3, 3] /= 1e3
    return T


def base_m(standin):
    return abs_m(standin, standin.base)


@pytest.mark.slow
def test_settings_are_json_in_the_station(cell):
    settings = json.loads(cell["standin"].params[SETTINGS])
    assert settings["camera_scale"] == 1.0
    assert settings["laser_points"] == 128
    assert settings["passes"] == 1
    shown = ok(run_action("Settings", cell["standin"].port, "--show"))
    assert json.loads(shown)["work_dir"] == str(cell["work"])
    bad = run_action("Settings", cell["standin"].port, "laser_points=many")
    assert bad.returncode != 0 and "laser_points" in bad.stderr
    unknown = run_action("Settings", cell["standin"].port, "colour=red")
    assert unknown.returncode != 0 and "unknown setting 'colour'" in unknown.stderr
    assert json.loads(cell["standin"].params[SETTINGS]) == settings  # refused: unchanged


@pytest.mark.slow
def test_set_up_station(cell):
    standin, station = cell["standin"], cell["station"]
    out = ok(run_action("SetUpStation", standin.port))
    assert "straight_horizontal" in out
    ok(run_action("SetUpStation", standin.port))            # re-running replaces the items
    specimen = standin.named("Crack Repair specimen", OBJECT)
    assert len(specimen) == 1
    T = np.linalg.solve(base_m(standin), abs_m(standin, specimen[0]))
    np.testing.assert_allclose(T, station.specimen.T_base_specimen, atol=1e-9)
    assert specimen[0].data["triangles"] > 1000
    for name, T_flange in [("Crack Repair nozzle", station.tool.T_flange_tcp),
                           ("Crack Repair camera", station.tool.T_flange_camera),
                           ("Crack Repair laser", station.tool.T_flange_laser)]:
        (tool,) = standin.named(name, TOOL)
        np.testing.assert_allclose(tool.pose[:3, :3], T_flange[:3, :3], atol=1e-12)
        np.testing.assert_allclose(tool.pose[:3, 3], T_flange[:3, 3] * 1e3, atol=1e-9)
    (nozzle,) = standin.named("Crack Repair nozzle", TOOL)
    assert standin.robot.data["tool"] == nozzle.id
    (camera,) = standin.named("Crack Repair RGB-D", CAMERA)
    params = camera.data["params"]
    # RoboDK's RGB-D example adds its camera without DEPTH to take both images
    assert "DEPTH" not in params.split() and "SNAPSHOT=1920x1080" in params
    assert "warning" not in out            # the stand-in's robot model is crackfill's
    fov = float(params.split("FOV=")[1].split()[0])
    np.testing.assert_allclose(540 / 2 / np.tan(np.radians(fov) / 2), station.camera.fy / 2,
                               rtol=1e-6)
    assert standin.errors == []


@pytest.mark.slow
def test_detect_crack(cell):
    standin, station = cell["standin"], cell["station"]
    out = ok(run_action("DetectCrack", standin.port))
    assert "1 crack(s)" in out and "warning" not in out
    assert {"Cam2D_PtrSnapshot", "S_Thetas", "AddPoints", "ICMD", "G_FK"} <= set(standin.log)
    # the window opened before the first snapshot (RoboDK's camera examples)
    assert standin.log.index("ICMD") < standin.log.index("Cam2D_PtrSnapshot")
    graph = json.loads((cell["work"] / "cracks.json").read_text())
    assert graph["frame"] == "base"
    P = np.concatenate([np.asarray(b["path"]) for b in graph["branches"]])
    # the detections shown in RoboDK are these points, in the station frame
    (points,) = standin.named("Crack Repair cracks 0", OBJECT)
    shown = geometry.apply(geometry.invert(base_m(standin)), points.data["points_mm"] / 1e3)
    np.testing.assert_allclose(shown, P, atol=1e-6)
    # RoboDK's camera is exact (no hand-eye error, no depth bias): within a few mm of truth
    specimen = station_specimen(station)
    P_specimen = geometry.apply(geometry.invert(station.specimen.T_base_specimen), P)
    _, s, u, _ = specimen.nearest(P_specimen)
    assert np.max(np.abs(u)) < 3e-3
    assert np.ptp(s) > 0.12           # most of the 160 mm crack
    assert np.all(np.abs(P_specimen[:, 2]) < 0.01)
    assert standin.errors == []


@pytest.mark.slow
def test_laser_refine(cell):
    standin, station = cell["standin"], cell["station"]
    out = ok(run_action("LaserRefine", standin.port))
    assert "refined" in out
    # a ray through the block crosses its top and its bottom; the stand-in answers the
    # farther crossing, so every ray that hits is cast again: the nearest is kept
    assert standin.log.count("CollisionLine") >= 2 * 128 * 20
    strokes, made_on = load_waypoints(cell["work"] / "waypoints.json")
    assert made_on == station.name
    points = np.concatenate([r.points for r in strokes])
    area = np.concatenate([r.area for r in strokes])
    measured = np.concatenate([r.measured for r in strokes])
    assert measured.mean() > 0.8
    specimen = station_specimen(station)
    P_specimen = geometry.apply(geometry.invert(station.specimen.T_base_specimen), points)
    _, s, u, _ = specimen.nearest(P_specimen)
    assert np.median(np.abs(u[measured])) < 0.5e-3   # the laser puts the line on the crack
    true_area = 0.5 * 12e-3 * 9e-3                     # V groove 12 mm wide, 9 mm deep
    assert abs(np.median(area[measured]) / true_area - 1) < 0.15
    (shown,) = standin.named("Crack Repair refined", OBJECT)
    assert len(shown.data["points_mm"]) == len(points)
    assert standin.errors == []


@pytest.mark.slow
def test_generate_program(cell):
    standin, station = cell["standin"], cell["station"]
    out = ok(run_action("GenerateProgram", standin.port))
    assert "wrote" in out
    script = (cell["work"] / "fill.script").read_text()
    assert script.startswith("def ") or "\ndef " in script
    plan = FillPlan.load(cell["work"] / "plan.json")
    (prog,) = standin.named("Crack Repair fill", PROGRAM)
    ins = prog.data["instructions"]
    moves = [i for i in ins if i[0] in ("movej", "movel")]
    # the compiled script's lowering (plan_items): home, per stroke approach, where the flow
    # goes on during the descent (an adaptive plan's lead), points and retract, home
    assert all(s.lead > 0 for s in plan.strokes)
    assert len(moves) == sum(len(s.poses) + 3 for s in plan.strokes) + 2
    assert standin.items[moves[2][1]].name == "CR s1 flow on"
    joint_moves = [standin.items[i[1]] for i in moves if i[0] == "movej"]
    assert [t.name for t in joint_moves] == ["CR home start"] + [
        f"CR s{k} approach" for k in range(1, len(plan.strokes) + 1)] + ["CR home end"]
    assert all(t.data.get("joint_target") for t in joint_moves)
    np.testing.assert_allclose(joint_moves[1].data["joints_deg"],
                               np.degrees(plan.strokes[0].q_approach), atol=1e-9)
    np.testing.assert_allclose(joint_moves[0].data["joints_deg"], np.degrees(plan.q_home),
                               atol=1e-9)
    # the priming dwell of each stroke (less its lead) and a hold as pauses (ms)
    np.testing.assert_allclose(
        [i[1] for i in ins if i[0] == "pause"],
        [ms for s in plan.strokes for ms in [(s.dwell - s.lead) * 1e3]
         + ([s.hold * 1e3] if s.hold > 0 else [])], atol=1e-3)
    # per-point speeds in mm/s: the speed set before each process move is the plan's
    expected = [v * 1e3 for s in plan.strokes for v in s.speed[1:]]
    got, speed = [], None
    process = {id_ for id_, item in standin.items.items()
               if item.name.startswith("CR s") and " p" in item.name
               and not item.name.endswith(" p0")}
    for i in ins:
        if i[0] == "speed":
            speed = i[1]
        elif i[0] == "movel" and i[1] in process:
            got.append(speed)
    np.testing.assert_allclose(got, expected, rtol=1e-12)
    # off at the start, on and off per stroke, off at the finish: as the script
    assert [i[2] for i in ins if i[0] == "do"] == ["0"] + ["1", "0"] * len(plan.strokes) + ["0"]
    assert {i[1] for i in ins if i[0] == "do"} == {str(station.extruder.digital_out)}
    # each Cartesian target is its plan pose, in the robot base frame
    first = standin.items[moves[3][1]]
    assert first.name == "CR s1 p0"
    T = np.linalg.solve(base_m(standin), abs_m(standin, first))
    np.testing.assert_allclose(T, plan.strokes[0].poses[0], atol=1e-9)
    assert standin.errors == []


@pytest.mark.slow
def test_touch_up_asks_for_the_rescan_then_plans_what_it_found_open(cell):
    from crackfill.refine import load_waypoints

    standin, work = cell["standin"], cell["work"]
    out = ok(run_action("TouchUp", standin.port))
    assert "no re-scan yet" in out and (work / "rescan_poses.csv").exists()
    refined, _ = load_waypoints(work / "waypoints.json")
    # the re-scan the real laser would record: level everywhere but points 2-6 of the first
    # stroke, where a 12 x 6 mm V (36 mm^2) is still open
    x = np.linspace(-50.0, 50.0, 512)
    (work / "post_scans").mkdir()
    for k, stroke in enumerate(refined):
        rows = ["profile,x_mm,z_mm"]
        for i in range(len(stroke.points)):
            dip = 6.0 * np.clip(1 - np.abs(x) / 6.0, 0, None) if k == 0 and 2 <= i <= 6 else 0 * x
            rows += [f"{i},{a:.4f},{150 + b:.4f}" for a, b in zip(x, dip)]
        (work / "post_scans" / f"stroke_{k}.csv").write_text("\n".join(rows) + "\n")
    out = ok(run_action("TouchUp", standin.port))
    assert "5 touched up in 1 stroke(s)" in out, out
    plan = FillPlan.load(work / "touch_up.plan.json")
    assert len(plan.strokes) == 1
    assert "def " in (work / "touch_up.script").read_text()
    (prog,) = standin.named("Crack Repair fill touch-up", PROGRAM)
    moves = [i for i in prog.data["instructions"] if i[0] in ("movej", "movel")]
    assert len(moves) == sum(len(s.poses) + 3 for s in plan.strokes) + 2
    # the touch-up's points lie on the open stretch of the first stroke
    P = plan.strokes[0].points
    near = np.linalg.norm(P[:, None] - refined[0].points[None, 1:8], axis=2).min(axis=1)
    assert near.max() < 3e-3
    assert standin.errors == []

@pytest.mark.slow
def test_preview_runs_the_program(cell):
    standin, station = cell["standin"], cell["station"]
    before = len(standin.runs)
    ok(run_action("Preview", standin.port))
    assert len(standin.runs) == before + 1
    plan = FillPlan.load(cell["work"] / "plan.json")
    # the program ends as the script does: retract, then movej home
    np.testing.assert_allclose(standin.robot.data["joints_deg"], np.degrees(plan.q_home),
                               atol=1e-9)
    retract = standin.runs[-1]["tcp_mm"][-2]
    np.testing.assert_allclose(retract[:3, 3] / 1e3, plan.strokes[-1].retract[:3, 3], atol=1e-6)
    q = np.radians(standin.robot.data["joints_deg"])
    T_base_tcp = kinematics.forward(q, dh=station.robot.dh) @ station.tool.T_flange_tcp
    np.testing.assert_allclose(standin.runs[-1]["tcp_mm"][-1][:3, 3] / 1e3, T_base_tcp[:3, 3],
                               atol=1e-6)
    assert standin.errors == []


@pytest.mark.slow
def test_generate_program_resumes_from_a_stroke(cell):
    import dataclasses

    standin, work = cell["standin"], cell["work"]
    made = (work / "plan.json").read_text()
    whole = FillPlan.load(work / "plan.json")
    # a plan of two strokes (the specimen's one stroke twice), as if it had run and stopped
    plan = dataclasses.replace(whole, strokes=whole.strokes * 2)
    plan.save(work / "plan.json")
    bad = run_action("Settings", standin.port, "from_stroke=0")
    assert bad.returncode != 0 and "numbered from 1" in bad.stderr
    try:
        ok(run_action("Settings", standin.port, "from_stroke=3"))
        refused = run_action("GenerateProgram", standin.port)
        assert refused.returncode != 0 and "strokes 1..2" in refused.stderr
        ok(run_action("Settings", standin.port, "from_stroke=2"))
        out = ok(run_action("GenerateProgram", standin.port))
        assert "resumed at stroke 2 of 2" in out
        text = (work / "resume.script").read_text()
        assert "# resumed at stroke 2 of 2" in text and 'textmsg("crackfill: stroke 1/2")' \
            not in text and 'textmsg("crackfill: stroke 2/2")' in text
        assert FillPlan.load(work / "plan.json").digest() == plan.digest()   # kept as it ran
        (prog,) = standin.named("Crack Repair fill", PROGRAM)
        moves = [i for i in prog.data["instructions"] if i[0] in ("movej", "movel")]
        assert len(moves) == len(plan.strokes[1].poses) + 5         # its lead's point too
        assert standin.items[moves[1][1]].name == "CR s2 approach"
        if _has_upload():
            result = run_action("SendToRobot", standin.port)   # no robot_host: refused
            assert result.returncode != 0 and "no robot address" in result.stderr
    finally:
        (work / "plan.json").write_text(made)
        ok(run_action("Settings", standin.port, "from_stroke=1"))
    assert [e for e in standin.errors if "from_stroke" not in e] == []


def _has_upload() -> bool:
    done = subprocess.run([sys.executable, "-m", "crackfill", "upload", "--help"],
                          capture_output=True, text=True, cwd=REPO)
    return done.returncode == 0


@pytest.mark.slow
def test_send_to_robot_goes_through_crackfill_upload(cell):
    standin = cell["standin"]
    result = run_action("SendToRobot", standin.port)
    assert result.returncode != 0
    if not _has_upload():
        assert "has no 'upload' command" in result.stderr
        return
    assert "no robot address" in result.stderr
    # a dry run against an address where no robot answers: upload's own refusal comes back
    ok(run_action("Settings", standin.port, "robot_host=127.0.0.1", "upload_dry_run=1"))
    try:
        result = run_action("SendToRobot", standin.port)
    finally:
        ok(run_action("Settings", standin.port, "robot_host=", "upload_dry_run=0"))
    assert result.returncode != 0
    assert "crackfill upload failed" in result.stderr
    assert "127.0.0.1" in result.stderr


def test_a_robodk_robot_that_disagrees_with_crackfills_kinematics_is_named(tmp_path):
    """RoboDK's robot model (here the stand-in's, 3 mm longer upper arm) puts the flange
    elsewhere than crackfill's DH: Set Up Station says by how much."""
    import dataclasses

    station = load_station()
    dh = station.robot.dh
    longer = dataclasses.replace(dh, a=(dh.a[0], dh.a[1] - 0.003, *dh.a[2:]))
    with StandIn(station, robodk_dh=longer) as standin:
        ok(run_action("Settings", standin.port, f"work_dir={tmp_path}"))
        result = run_action("SetUpStation", standin.port)
        out = ok(result)
    assert "warning: at the home pose RoboDK's robot flange is" in out
    assert "Crack Repair: warning: at the home pose, RoboDK's robot flange is" in result.stderr
    d = float(out.split("robot flange is ")[1].split(" mm")[0])
    assert 1.0 < d < 6.0
    assert standin.errors == []


def test_missing_items_are_named():
    """Actions on a station without the add-in's items (or without a robot) say what to do."""
    station = load_station()
    with StandIn(station) as standin:
        result = run_action("DetectCrack", standin.port)
        assert result.returncode != 0
        assert "run Set Up Station first" in result.stderr
    with StandIn(station, with_robot=False) as standin:
        result = run_action("SetUpStation", standin.port)
        assert result.returncode != 0
        assert "has no robot" in result.stderr


def test_robodk_conversion_uses_mm_and_round_trips():
    """The add-in converts (crackfill's library does not import RoboDK)."""
    from crackfill import geometry as g

    sys.path.insert(0, str(PLUGIN))
    try:
        import _crackrepair as cr
    finally:
        sys.path.remove(str(PLUGIN))
    T = g.from_xyz_rpy([0.1, -0.2, 0.3], [0.2, 0.1, -0.5])
    mat = cr.to_mat(T)
    from robodk import robomath

    assert isinstance(mat, robomath.Mat)
    np.testing.assert_allclose(np.array(mat.rows)[:3, 3], [100.0, -200.0, 300.0], atol=1e-9)
    np.testing.assert_allclose(cr.from_mat(mat), T, atol=1e-12)
    # robomath's own UR conversion returns mm: the same pose as ours after scaling
    ur_mm = np.array(robomath.Pose_2_UR(mat))
    np.testing.assert_allclose(ur_mm[:3] / 1000.0, g.to_ur_pose(T)[:3], atol=1e-9)
