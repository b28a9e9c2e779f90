"""Measurements of how good a run was: localisation differences, later the fill error.

Pure functions of results (and, for the simulator, of its truth); reports only print them.
"""

from __future__ import annotations

import numpy as np

__all__ = ["rgbd_vs_laser"]


def rgbd_vs_laser(strokes) -> dict:
    """RGB-D-only minus laser-refined waypoints, like the paper's Table 3.

    ``strokes`` are :class:`crackfill.refine.RefinedStroke`; only measured points count.
    Returns mean and std (m) of ``|dx|``, ``|dy|``, ``|dz|`` and the distance, and ``n``.
    """
    rgbd = np.concatenate([s.rgbd_points[s.measured] for s in strokes])
    laser = np.concatenate([s.points[s.measured] for s in strokes])
    d = rgbd - laser
    out = {"n": int(len(d))}
    for name, values in (("x", np.abs(d[:, 0])), ("y", np.abs(d[:, 1])), ("z", np.abs(d[:, 2])),
                         ("distance", np.linalg.norm(d, axis=1))):
        out[name] = {"mean": float(values.mean()), "std": float(values.std())}
    return out
