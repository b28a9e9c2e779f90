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
from crackfill.fileio import write_atomic
from crackfill.sensors import LaserProfile, RGBDFrame

__all__ = ["save_frame", "save_profile", "encode_png"]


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
