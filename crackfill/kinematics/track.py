"""Inverse kinematics along a path: the joints of many poses in a row, each continuing
from the one before, with a configuration change (a wrist flip) in the middle refused."""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from crackfill.errors import CrackfillError
from crackfill.kinematics.arm import JOINT_NAMES
from crackfill.kinematics.batch import jacobian_many
from crackfill.kinematics.ik import solve

__all__ = ["JOINT_STEP_MAX", "track_path"]


#: Largest joint change between neighbouring poses of one stroke, rad: more means the arm
#: would change configuration (a wrist flip) in the middle of a bead.
JOINT_STEP_MAX = 0.5


def _pose_errors(T_target: np.ndarray, T: np.ndarray) -> np.ndarray:
    e = np.empty((len(T), 6))
    e[:, :3] = T_target[:, :3, 3] - T[:, :3, 3]
    e[:, 3:] = Rotation.from_matrix(T_target[:, :3, :3] @ np.transpose(T[:, :3, :3], (0, 2, 1))
                                    ).as_rotvec()
    return e


def _newton_many(T_target: np.ndarray, Q: np.ndarray, dh, iters: int = 25):
    """Newton's method on the inverse kinematics of many poses at once, each from its own
    start (rows of ``Q``); steps are clipped to 0.5 rad.

    Returns the joints and whether each converged (1e-10 m and rad)."""
    Q = Q.copy()
    done = np.zeros(len(Q), dtype=bool)
    active = np.arange(len(Q))
    for _ in range(iters):
        if not len(active):
            break
        J, T = jacobian_many(Q[active], dh=dh)
        e = _pose_errors(T_target[active], T)
        ok = (np.linalg.norm(e[:, :3], axis=1) < 1e-10) & (np.linalg.norm(e[:, 3:], axis=1)
                                                            < 1e-10)
        done[active[ok]] = True
        active, J, e = active[~ok], J[~ok], e[~ok]
        if not len(active):
            break
        well = np.abs(np.linalg.det(J)) > 1e-12
        dq = np.zeros((len(active), 6))
        if well.any():
            dq[well] = np.linalg.solve(J[well], e[well][:, :, None])[:, :, 0]
        active, dq = active[well], dq[well]             # a singular start is given up
        big = np.abs(dq).max(axis=1, initial=0.0)
        dq *= np.minimum(1.0, 0.5 / np.maximum(big, 1e-300))[:, None]
        Q[active] += dq
    return Q, done


def track_path(T_base_flange: np.ndarray, q_seed: np.ndarray, robot, label) -> np.ndarray:
    """Joints (n, 6) for poses along a path, each continuing from the one before.

    Newton from the previous accepted joints, for all remaining poses at once; the prefix
    that converged, stays in the joint limits and moves each joint by at most
    JOINT_STEP_MAX per point is kept, the rest starts again from its end. A pose Newton
    cannot continue to is solved over all IK branches; a jump there is a configuration
    change in the middle of the path, an error naming the point.
    """
    dh, limits = robot.dh, robot.limits
    lo, hi = np.array(limits.q_min) - 1e-9, np.array(limits.q_max) + 1e-9
    n = len(T_base_flange)
    Q = np.empty((n, 6))
    q_last = np.asarray(q_seed, dtype=float)
    done = 0
    while done < n:
        rest, ok = _newton_many(T_base_flange[done:], np.tile(q_last, (n - done, 1)), dh)
        steps = np.abs(np.diff(np.vstack([q_last, rest]), axis=0)).max(axis=1)
        good = ok & (steps <= JOINT_STEP_MAX) & np.all((rest >= lo) & (rest <= hi), axis=1)
        k = int(np.argmin(good)) if not good.all() else len(good)
        if k == 0:
            q = solve(T_base_flange[done], seed=q_last, dh=dh, limits=limits,
                                 label=label(done))
            jump = np.abs(q - q_last)
            if jump.max() > JOINT_STEP_MAX:
                j = int(np.argmax(jump))
                joint = JOINT_NAMES[j]
                raise CrackfillError(
                    f"{label(done)}: the arm would change configuration here ({joint} jumps "
                    f"{math.degrees(jump[j]):.0f} deg from the point before: a wrist flip, a "
                    "singularity or a joint limit): move the specimen or change the tool "
                    "orientation")
            rest, k = q[None], 1
        Q[done:done + k] = rest[:k]
        q_last = Q[done + k - 1]
        done += k
    return Q
