"""What the pipeline sees of the world: RGB-D frames, laser profiles, and who takes them.

The stages consume :class:`RGBDFrame` and :class:`LaserProfile` and never know whether the
embedded simulator (:mod:`crackfill.sim`), RoboDK or a real camera and scanner produced them.
Anything that implements :class:`Sensors` can drive the pipeline.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

__all__ = ["RGBDFrame", "LaserProfile", "Sensors"]


@dataclass(frozen=True, eq=False)
class RGBDFrame:
    """One aligned colour and depth capture.

    Attributes
    ----------
    rgb : (H, W, 3) uint8
        Colour image, rows top to bottom.
    depth : (H, W) float32
        Depth along the optical axis (camera z) in m, aligned to ``rgb``; 0 where the
        camera has no measurement (as RealSense and RoboDK report it).
    K : (3, 3)
        Colour intrinsics the frame was taken with.
    T_base_flange : (4, 4)
        Flange pose the robot reported at capture.
    """

    rgb: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    T_base_flange: np.ndarray


@dataclass(frozen=True, eq=False)
class LaserProfile:
    """One line of a laser line profiler, in the laser frame.

    Attributes
    ----------
    x : (N,) float
        Position along the laser line, m (laser frame x).
    z : (N,) float
        Range along the beam, m (laser frame z); NaN where the point has no return
        (out of range, occluded, dropped).
    T_base_flange : (4, 4)
        Flange pose the robot reported when the profile was taken.
    """

    x: np.ndarray
    z: np.ndarray
    T_base_flange: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        """True where the point has a return."""
        return np.isfinite(self.z)


class Sensors(Protocol):
    """Moves the robot to a flange pose and measures there."""

    def capture(self, T_base_flange: np.ndarray) -> RGBDFrame:
        """Move to ``T_base_flange`` and take an RGB-D frame."""
        ...

    def profile(self, T_base_flange: np.ndarray) -> LaserProfile:
        """Move to ``T_base_flange`` and take one laser profile."""
        ...
