"""Shared code of the Crack Repair add-in: connecting, settings, station items, conversions.

Every action script of the add-in is run by RoboDK as its own process with ROBODK_API_PORT
set. They all go through :func:`run_action`, which probes the API port with a plain socket
first (``Robolink()`` can block or try to start RoboDK otherwise), turns every problem into a
one-line message on stderr and a non-zero exit status, and hands the action a
:class:`Session` (the link, the settings, the crackfill station).

Units: crackfill works in m and rad; RoboDK in mm and degrees. The conversions live here
(:func:`to_mat`, :func:`from_mat`): crackfill's library does not import RoboDK.

Settings are a JSON object stored in the RoboDK station as the parameter
:data:`SETTINGS_PARAM` (``setParam``/``getParam`` with a string): never pickle, so a station
file from elsewhere cannot run code when the add-in reads it.
"""

from __future__ import annotations

import dataclasses
import json
import os
import socket
import struct
import sys
import traceback
from pathlib import Path

import numpy as np

SETTINGS_PARAM = "CrackRepairSettings"
DEFAULT_PORT = 20500
PROBE_TIMEOUT_S = 0.5      # s to accept the connection
ANSWER_TIMEOUT_S = 3.0     # s to answer the greeting

# names of the items the add-in creates in the RoboDK station
SPECIMEN = "Crack Repair specimen"
NOZZLE = "Crack Repair nozzle"
CAMERA_TOOL = "Crack Repair camera"
LASER_TOOL = "Crack Repair laser"
CAMERA = "Crack Repair RGB-D"
CRACK_POINTS = "Crack Repair cracks"
REFINED_POINTS = "Crack Repair refined"
TARGET_PREFIX = "CR "

#: Every setting with its default. Lengths carry their unit in the name.
DEFAULTS = {
    "station": "ur10e_bench",            # crackfill station name or .toml path
    "work_dir": str(Path.home() / "crackfill_robodk"),  # where files are written
    "model": "",                         # extrusion model JSON (crackfill calibrate)
    "speed": "adaptive",                 # "adaptive" or a fixed speed in mm/s
    "camera_scale": 1.0,                 # simulated camera resolution / station's
    "laser_points": 256,                 # rays per simulated laser profile
    "passes": 2,                         # laser passes (crackfill.pipeline.scan_and_refine)
    "program": "Crack Repair fill",      # RoboDK program made by Generate Program
    "robot_host": "",                    # the robot's address for crackfill upload --host
    "upload_dry_run": False,             # crackfill upload --dry-run: ask the robot, send nothing
    "from_stroke": 1,                    # resume a stopped fill at this stroke (1: the whole plan)
}

#: Settings of earlier versions, dropped when read: ``depth_rows_bottom_up`` (the depth
#: buffer's rows now always come as RoboDK's examples read them, bottom row first).
OBSOLETE = frozenset({"depth_rows_bottom_up"})


class AddinError(Exception):
    """A problem the user can fix; the message says what to do."""


# ---- connection ----------------------------------------------------------------------------

def api_port() -> int:
    """The port RoboDK's API listens on: ROBODK_API_PORT, else RoboDK's default 20500."""
    text = os.environ.get("ROBODK_API_PORT", "").strip()
    if not text:
        return DEFAULT_PORT
    try:
        port = int(text)
    except ValueError:
        raise AddinError(f"ROBODK_API_PORT={text!r} is not a port number") from None
    if not 0 < port < 65536:
        raise AddinError(f"ROBODK_API_PORT={port} is not a port number (1-65535)")
    return port


def probe(port: int, host: str = "127.0.0.1", timeout: float = PROBE_TIMEOUT_S) -> bool:
    """True when something accepts TCP connections on ``host:port``."""
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return True
    except OSError:
        return False


def probe_api(port: int, host: str = "127.0.0.1", timeout: float = ANSWER_TIMEOUT_S) -> None:
    """Check with a plain socket that RoboDK's API answers its greeting on ``host:port``.

    The greeting is the one every API client starts with: the line ``RDK_API`` and an array
    of three doubles; RoboDK answers ``RDK_API``, its API version, its build and a status.
    ``Robolink`` itself would wait without a limit (or try to start RoboDK) instead.
    """
    if not probe(port, host):
        raise AddinError(f"RoboDK is not running (nothing listens on {host}:{port}): start "
                         "RoboDK and run the action from its Crack Repair menu")
    hello = b"RDK_API\n" + struct.pack(">i3d", 3, 1.0, 0.0, 0.0)
    try:
        with socket.create_connection((host, port), timeout=timeout) as conn:
            conn.sendall(hello)
            reply = conn.makefile("rb").readline(64)
    except OSError as exc:
        reply = f"({exc})".encode()
    if reply != b"RDK_API\n":
        raise AddinError(f"something listens on {host}:{port} but does not answer as "
                         f"RoboDK's API (got {reply[:40]!r}): check ROBODK_API_PORT and the "
                         "API port in RoboDK (Tools > Options > Other)")


def connect():
    """A ``Robolink`` to the running RoboDK, or :class:`AddinError` saying it is not running."""
    port = api_port()
    probe_api(port)
    from robodk import robolink

    try:
        # robodk_path='' keeps the client from starting a RoboDK of its own
        rdk = robolink.Robolink(robodk_ip="127.0.0.1", port=port, robodk_path="",
                                close_std_out=True)
    except Exception as exc:  # robolink raises plain Exception
        raise AddinError(f"could not talk to RoboDK on port {port}: {exc}") from None
    if not rdk.COM:  # the connection failed: any further call would deadlock in robolink
        raise AddinError(f"RoboDK on port {port} closed the connection: try again")
    # the client sends each command in several small writes: without TCP_NODELAY every call
    # can wait for a delayed ACK (~40 ms), as RoboDK's own -API_NODELAY option avoids
    rdk.COM.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return rdk


# ---- settings ------------------------------------------------------------------------------

def load_settings(rdk) -> dict:
    """The station's settings merged over :data:`DEFAULTS`."""
    text = rdk.getParam(SETTINGS_PARAM)
    settings = dict(DEFAULTS)
    if text in (None, ""):
        return settings
    try:
        stored = json.loads(str(text))
    except json.JSONDecodeError as exc:
        raise AddinError(f"station parameter {SETTINGS_PARAM}: not JSON ({exc.msg}); fix it "
                         "with the Settings action (Settings reset=1 starts over)") from None
    if not isinstance(stored, dict):
        raise AddinError(f"station parameter {SETTINGS_PARAM}: expected a JSON object")
    for key in OBSOLETE & set(stored):
        del stored[key]
    unknown = sorted(set(stored) - set(DEFAULTS))
    if unknown:
        raise AddinError(f"station parameter {SETTINGS_PARAM}: unknown setting(s) "
                         f"{', '.join(unknown)}; known: {', '.join(DEFAULTS)}")
    settings.update(stored)
    return settings


def save_settings(rdk, settings: dict) -> None:
    rdk.setParam(SETTINGS_PARAM, json.dumps(settings, sort_keys=True, separators=(",", ":")))


def parse_setting(key: str, text: str):
    """A ``key=value`` argument of the Settings action, typed like its default."""
    if key not in DEFAULTS:
        raise AddinError(f"unknown setting {key!r}; known: {', '.join(DEFAULTS)}")
    default = DEFAULTS[key]
    try:
        if isinstance(default, bool):
            if text.lower() not in ("0", "1", "true", "false", "yes", "no"):
                raise ValueError(text)
            return text.lower() in ("1", "true", "yes")
        if isinstance(default, int):
            return int(text)
        if isinstance(default, float):
            return float(text)
    except ValueError:
        raise AddinError(f"setting {key}={text!r}: expected a {type(default).__name__}"
                         ) from None
    return text


# ---- the session an action works in --------------------------------------------------------

@dataclasses.dataclass
class Session:
    rdk: object
    settings: dict
    station: object          # crackfill.station.Station, camera scaled by camera_scale

    @property
    def work_dir(self) -> Path:
        path = Path(self.settings["work_dir"]).expanduser()
        path.mkdir(parents=True, exist_ok=True)
        return path

    def path(self, name: str) -> Path:
        return self.work_dir / name

    def item(self, name: str, itemtype: int, what: str):
        """The station item of that exact name and type, or :class:`AddinError`."""
        item = self.rdk.Item(name, itemtype)
        if not item.Valid() or item.Name() != name:
            raise AddinError(f"the RoboDK station has no {what} ({name!r}): {hint(name)}")
        return item

    def find(self, name: str, itemtype: int):
        """The item of that exact name and type, or None."""
        item = self.rdk.Item(name, itemtype)
        if item.Valid() and item.Name() == name:
            return item
        return None

    def waypoints(self) -> list:
        """The refined strokes of the work folder's waypoints.json, measured on the settings'
        station, or :class:`AddinError` saying to run Laser Refine."""
        from crackfill.refine import load_waypoints

        path = self.path("waypoints.json")
        if not path.exists():
            raise AddinError(f"{path} does not exist: run Laser Refine first")
        strokes, made_on = load_waypoints(path)
        if made_on != self.station.name:
            raise AddinError(f"{path} was measured on station {made_on!r}, the settings "
                             f"name {self.station.name!r}: run Laser Refine again")
        return strokes

    def model(self):
        """The extrusion model of the setting ``model``, or :class:`AddinError`."""
        from crackfill.extrusion import ExtrusionModel

        if not self.settings["model"]:
            raise AddinError("no extrusion model: run 'crackfill calibrate' and give its JSON "
                             "with the Settings action (model=PATH)")
        return ExtrusionModel.load(self.settings["model"])

    def robot(self):
        from robodk import robolink

        robot = self.rdk.Item("", robolink.ITEM_TYPE_ROBOT)
        if not robot.Valid():
            raise AddinError("the RoboDK station has no robot: add a UR10e from RoboDK's "
                             "library (File > Open online library), then run Set Up Station")
        return robot


def hint(name: str) -> str:
    if name in (SPECIMEN, NOZZLE, CAMERA_TOOL, LASER_TOOL, CAMERA):
        return "run Set Up Station first"
    return "run the earlier actions first (Set Up Station, Detect Crack, Laser Refine, Generate Program)"


def scaled_station(station, scale: float):
    """The station with its camera resolution scaled (the simulated camera renders that)."""
    if not 0.05 <= scale <= 1.0:
        raise AddinError(f"setting camera_scale={scale}: give a value in [0.05, 1]")
    if scale == 1.0:
        return station
    cam = station.camera
    camera = dataclasses.replace(
        cam, width=int(round(cam.width * scale)), height=int(round(cam.height * scale)),
        fx=cam.fx * scale, fy=cam.fy * scale, cx=cam.cx * scale, cy=cam.cy * scale)
    return dataclasses.replace(station, camera=camera)


def open_session(rdk, *, load_station: bool = True) -> Session:
    """The settings and (unless ``load_station`` is False) the crackfill station they name."""
    from crackfill.station import load_station as load

    settings = load_settings(rdk)
    if not load_station:
        return Session(rdk, settings, None)
    station = load(settings["station"])
    return Session(rdk, settings, scaled_station(station, float(settings["camera_scale"])))


def run_action(name: str, body, *, load_station: bool = True) -> None:
    """Run ``body(session)`` and exit: 0 on success, 1 with a readable message otherwise."""
    from crackfill.errors import CrackfillError

    try:
        rdk = connect()
        session = open_session(rdk, load_station=load_station)
        message = body(session)
    except (AddinError, CrackfillError) as exc:
        print(f"Crack Repair: {name}: {exc}", file=sys.stderr)
        sys.exit(1)
    except Exception as exc:  # a RoboDK API error or a bug: still a readable line
        if os.environ.get("CRACKREPAIR_DEBUG"):
            traceback.print_exc()
        print(f"Crack Repair: {name}: failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        sys.exit(1)
    if message:
        print(f"Crack Repair: {name}: {message}")
        try:
            rdk.ShowMessage(f"Crack Repair: {name}: {message}", False)
        except Exception:
            pass
    sys.exit(0)


# ---- poses ---------------------------------------------------------------------------------

def to_mat(T):
    """4x4 transform in m -> RoboDK ``robomath.Mat`` in mm (rows, as robomath.Mat takes
    them)."""
    from robodk import robomath

    from crackfill.geometry import check_transform

    rows = check_transform(np.asarray(T, dtype=float)).copy()
    rows[:3, 3] *= 1000.0
    return robomath.Mat(rows.tolist())


def from_mat(mat) -> np.ndarray:
    """RoboDK ``robomath.Mat`` (or nested rows) in mm -> 4x4 transform in m."""
    from crackfill.geometry import check_transform

    T = np.array(mat.rows if hasattr(mat, "rows") else mat, dtype=float)
    T[:3, 3] /= 1000.0
    return check_transform(T, "RoboDK pose")


def replace_item(session: Session, name: str, itemtype: int) -> None:
    """Delete the item of that name and type if the station has one (actions re-run)."""
    while True:
        item = session.find(name, itemtype)
        if item is None:
            return
        item.Delete()


def show_points(session: Session, name: str, P_base: np.ndarray):
    """Show base-frame points (m) in RoboDK as a point object named ``name``."""
    from robodk import robolink, robomath

    replace_item(session, name, robolink.ITEM_TYPE_OBJECT)
    robot = session.robot()
    T_station_base = from_mat(robot.Parent().PoseAbs())
    P = np.asarray(P_base, dtype=float).reshape(-1, 3)
    P_station = (P @ T_station_base[:3, :3].T + T_station_base[:3, 3]) * 1e3
    mat = robomath.Mat(P_station.tolist()).tr()      # 3 x N, absolute mm
    item = session.rdk.AddPoints(mat, 0, False, robolink.PROJECTION_NONE)
    if not item.Valid():
        raise AddinError(f"RoboDK did not add the points {name!r}")
    item.setName(name)
    return item
