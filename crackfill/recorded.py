"""Recorded sensor data on disk, in the forms a RealSense or scanCONTROL user has them.

RGB-D frame: colour PNG/JPG, depth as a 16-bit PNG in mm (RealSense's z16 with a 1 mm unit)
or a ``.npy`` array in m, intrinsics JSON ``{"width", "height", "fx", "fy", "ppx", "ppy"}``
(the field names of ``rs2_intrinsics``) and the flange pose at capture as UR pose text
``p[x, y, z, rx, ry, rz]``. Laser profile: CSV with a header ``x_mm,z_mm``, NaN for no return.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import cv2
import numpy as np

from crackfill import geometry
from crackfill.errors import CrackfillError
from crackfill.fileio import write_atomic
from crackfill.sensors import LaserProfile, RGBDFrame

__all__ = ["save_frame", "save_profile", "encode_png", "load_frame", "read_pose"]


def encode_png(image: np.ndarray, *, what: str = "image") -> bytes:
    """PNG bytes of an 8-bit RGB, 8-bit grey or 16-bit grey image (RGB order in, as we keep it)."""
    array = np.asarray(image)
    if array.ndim == 3:
        array = cv2.cvtColor(array, cv2.COLOR_RGB2BGR)
    ok, buffer = cv2.imencode(".png", array)
    if not ok:
        raise ValueError(f"could not encode the {what} as PNG")
    return buffer.tobytes()


def save_frame(frame: RGBDFrame, folder: Path, *, stem: str = "frame") -> dict[str, Path]:
    """Write a frame as ``{stem}_rgb.png``, ``{stem}_depth.png`` (uint16 mm),
    ``{stem}_intrinsics.json`` and ``{stem}_pose.txt``; return the paths by role."""
    folder = Path(folder)
    h, w = frame.depth.shape
    depth_mm = np.clip(np.round(frame.depth * 1000.0), 0, 65535).astype(np.uint16)
    K = frame.K
    intrinsics = {"width": w, "height": h, "fx": float(K[0, 0]), "fy": float(K[1, 1]),
                  "ppx": float(K[0, 2]), "ppy": float(K[1, 2])}
    paths = {
        "rgb": write_atomic(folder / f"{stem}_rgb.png", encode_png(frame.rgb, what="colour image")),
        "depth": write_atomic(folder / f"{stem}_depth.png", encode_png(depth_mm, what="depth")),
        "intrinsics": write_atomic(folder / f"{stem}_intrinsics.json",
                                   json.dumps(intrinsics, indent=2) + "\n"),
        "pose": write_atomic(folder / f"{stem}_pose.txt",
                             geometry.format_ur_pose(frame.T_base_flange) + "\n"),
    }
    return paths


def save_profile(profile: LaserProfile, path: Path) -> Path:
    """Write one profile as CSV ``x_mm,z_mm`` (NaN where no return)."""
    buffer = io.StringIO()
    buffer.write("x_mm,z_mm\n")
    for x, z in zip(profile.x * 1e3, profile.z * 1e3):
        buffer.write(f"{x:.4f},{z:.4f}\n" if np.isfinite(z) else "nan,nan\n")
    return write_atomic(path, buffer.getvalue())


_INTRINSICS_KEYS = ("width", "height", "fx", "fy", "ppx", "ppy")


def _read_intrinsics(path: Path) -> np.ndarray:
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise CrackfillError(f"{path}: cannot read the intrinsics: {exc.strerror}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CrackfillError(f"{path}: not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise CrackfillError(f"{path}: expected a JSON object with {', '.join(_INTRINSICS_KEYS)}")
    missing = [k for k in _INTRINSICS_KEYS if k not in data]
    if missing:
        raise CrackfillError(f"{path}: missing {', '.join(missing)} (expected the fields of "
                             f"rs2_intrinsics: {', '.join(_INTRINSICS_KEYS)})")
    for k in _INTRINSICS_KEYS:
        value = data[k]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
            raise CrackfillError(f"{path}: {k} = {value!r}: expected a positive number")
    return data


def read_pose(text_or_path: str) -> np.ndarray:
    """A flange pose from UR pose text ``p[...]`` or a file holding it; returns T_base_flange."""
    text = str(text_or_path)
    if not text.lstrip().startswith("p[") and Path(text).is_file():
        text = Path(text).read_text(encoding="utf-8").strip()
    return geometry.from_ur_pose(geometry.parse_ur_pose(text))


def load_frame(image: str | Path, depth: str | Path, intrinsics: str | Path,
               pose: str) -> RGBDFrame:
    """Read a recorded RGB-D frame; every problem names the file and what was expected.

    ``depth`` is a 16-bit PNG in mm (0 = no measurement) or a ``.npy`` float array in m;
    ``pose`` is UR pose text of the flange at capture, or a file holding it.
    """
    bgr = cv2.imread(str(image), cv2.IMREAD_COLOR)
    if bgr is None:
        raise CrackfillError(f"{image}: cannot read the colour image (missing, not a PNG/JPG, "
                             "or damaged)")
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    depth = Path(depth)
    if depth.suffix.lower() == ".npy":
        try:
            depth_m = np.load(depth, allow_pickle=False).astype(np.float32)
        except (OSError, ValueError) as exc:
            raise CrackfillError(f"{depth}: cannot read the depth array: {exc}") from None
    else:
        raw = cv2.imread(str(depth), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise CrackfillError(f"{depth}: cannot read the depth image (missing or damaged)")
        if raw.dtype != np.uint16 or raw.ndim != 2:
            raise CrackfillError(f"{depth}: depth PNG must be single-channel 16-bit in mm "
                                 f"(got {raw.dtype}, {raw.ndim} dimensions); or give a .npy in m")
        depth_m = raw.astype(np.float32) / 1000.0
    if depth_m.ndim != 2:
        raise CrackfillError(f"{depth}: depth must be a 2-D array, got shape {depth_m.shape}")
    depth_m[~np.isfinite(depth_m)] = 0.0
    intr = _read_intrinsics(Path(intrinsics))
    h, w = rgb.shape[:2]
    if (intr["width"], intr["height"]) != (w, h):
        raise CrackfillError(f"{image} is {w}x{h} but {intrinsics} says "
                             f"{intr['width']}x{intr['height']}: use the intrinsics of the "
                             "colour stream the image was taken with")
    if depth_m.shape != (h, w):
        raise CrackfillError(f"{depth} is {depth_m.shape[1]}x{depth_m.shape[0]} but {image} is "
                             f"{w}x{h}: align depth to colour before recording")
    K = np.array([[intr["fx"], 0.0, intr["ppx"]], [0.0, intr["fy"], intr["ppy"]],
                  [0.0, 0.0, 1.0]])
    return RGBDFrame(rgb=rgb, depth=depth_m, K=K, T_base_flange=read_pose(pose))
