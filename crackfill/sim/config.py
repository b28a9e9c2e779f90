"""The simulator's truth: what the real cell does that the pipeline does not know.

Read from the station's optional ``[sim]`` table; every key has a default, so a station
without one simulates a perfectly calibrated cell with the camera's and laser's own noise.

Defaults of the bench station are chosen to reproduce the paper's RGB-D-only error
(Table 3: ~16 mm, mostly in x and z): a hand-eye error of about 1 deg and a few mm, which
FACTS.md puts at ~8.7 mm at 0.5 m, plus the D435's depth bias.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from crackfill.schema import POSE, key, parse_section
from crackfill.station import Station

__all__ = ["SimConfig", "sim_config"]


@dataclass(frozen=True, kw_only=True, eq=False)
class SimConfig:
    T_camera_believed_true: np.ndarray | None = key(
        "hand_eye_error", kind=POSE, default=None,
        doc="true camera frame in the believed one: T_flange_camera_true = "
            "T_flange_camera @ this",
    )
    T_laser_believed_true: np.ndarray | None = key(
        "laser_mount_error", kind=POSE, default=None,
        doc="true laser frame in the believed one (laser calibration error)",
    )
    repeatability: float = key(
        "repeatability_mm", doc="robot pose repeatability (3 sigma per axis), mm",
        default=5e-5, ge=0.0,
    )
    grid: float = key("grid_mm", doc="heightfield cell of the simulated surface, mm",
                      default=1e-4, gt=0.0, le=1.0)
    noise: bool = key("noise", doc="false: sensors without noise (for tests)", default=True)
    flow_ripple: float = key(
        "flow_ripple", doc="coefficient of variation of the flow's slow wander within a run "
        "(pump pulsation, air in the paste)", default=0.0, ge=0.0, lt=1.0,
    )
    flow_ripple_time: float = key(
        "flow_ripple_time_s", doc="correlation time of that wander, s", default=2.0, gt=0.0,
    )
    flow_error: float = key(
        "flow_error", doc="true mean flow of the material relative to the station's nominal "
        "flow_mm3_s, minus 1 (what calibration has to find)", default=0.0, gt=-0.9, lt=10.0,
    )

    starve_stroke: int = key(
        "starve_stroke", doc="the stroke (0 first; -1 none) of the first program the simulator "
        "runs during which the extruder gives only starve_flow of its flow: a partial clog, "
        "to test the touch-up", default=-1, ge=-1,
    )
    starve_flow: float = key(
        "starve_flow", doc="the fraction of the flow the starved stroke gets", default=1.0,
        ge=0.0, le=1.0,
    )

    def __post_init__(self):
        for name in ("T_camera_believed_true", "T_laser_believed_true"):
            if getattr(self, name) is None:
                object.__setattr__(self, name, np.eye(4))


def sim_config(station: Station) -> SimConfig:
    """The station's ``[sim]`` table, validated (defaults when the station has none)."""
    return parse_section(SimConfig, station.sim or {}, source=station.source or "station",
                         prefix="sim")
