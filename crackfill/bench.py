"""``crackfill bench``: measured speed of the parts with a speed target.

Each entry times one part on this machine and returns its figures; the command prints them.
Targets (from the issues): a 1920x1080 RGB-D frame <= 1 s, a 1024-point laser profile <= 2 ms.
"""

from __future__ import annotations

import time

import numpy as np

__all__ = ["BENCHES", "bench_kinematics"]


def bench_kinematics(n: int = 2000) -> dict:
    """Microseconds per UR10e forward and inverse (all branches) kinematics call."""
    from crackfill import kinematics

    rng = np.random.default_rng(0)
    Q = rng.uniform(-np.pi, np.pi, (n, 6))
    start = time.perf_counter()
    poses = [kinematics.forward(q) for q in Q]
    fk = (time.perf_counter() - start) / n
    start = time.perf_counter()
    solutions = sum(len(kinematics.inverse(T)) for T in poses)
    ik = (time.perf_counter() - start) / n
    return {"forward_us": fk * 1e6, "inverse_us": ik * 1e6, "solutions_per_pose": solutions / n}


def _camera(quick: bool) -> dict:
    from crackfill.sim.camera import bench_render

    return bench_render(repeats=1 if quick else 3)


def _laser(quick: bool) -> dict:
    from crackfill.sim.laser import bench_profile

    return bench_profile(n=50 if quick else 200)


def _deposit(quick: bool) -> dict:
    from crackfill.sim.deposition import bench_deposit

    return bench_deposit()


def _mesh(quick: bool) -> dict:
    from crackfill.sim.mesh import bench_specimen_mesh

    return bench_specimen_mesh(repeats=1 if quick else 3)


#: name -> (what it measures, function(quick) -> figures)
BENCHES = {
    "kinematics": ("UR10e FK / IK per call", lambda quick: bench_kinematics(200 if quick else 2000)),
    "camera": ("simulated 1920x1080 RGB-D frame (target <= 1 s)", _camera),
    "laser": ("simulated 1024-point laser profile (target <= 2 ms)", _laser),
    "deposit": ("deposition of one 160 mm pass", _deposit),
    "mesh": ("specimen STL mesh", _mesh),
}
