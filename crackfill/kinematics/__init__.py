"""The UR arm's kinematics, in one room.

- :mod:`.arm`: the DH model, the joint limits and their check, forward kinematics and the
  geometric Jacobian of one joint vector; its module doc gives the conventions (standard
  DH).
- :mod:`.ik`: closed-form inverse kinematics over all branches, :func:`solve` (the branch
  nearest a seed, inside the joint limits), :func:`solve_first`, :func:`is_reachable`.
- :mod:`.batch`: forward kinematics and Jacobians of many joint vectors at once.
- :mod:`.track`: inverse kinematics along a path (each pose continuing from the one before,
  a wrist flip in the middle refused).

Everything is importable from ``crackfill.kinematics``; SI units (m, rad).
"""

from crackfill.kinematics.arm import (DEFAULT_LIMITS, DH, JOINT_NAMES, UR10E_DH, JointLimits,
                                      check_joint_limits, forward, forward_frames, jacobian)
from crackfill.kinematics.batch import forward_many, jacobian_many
from crackfill.kinematics.ik import inverse, is_reachable, solve, solve_first
from crackfill.kinematics.track import JOINT_STEP_MAX, track_path

__all__ = ["DEFAULT_LIMITS", "DH", "JOINT_NAMES", "UR10E_DH", "JointLimits",
           "check_joint_limits", "forward", "forward_frames", "inverse", "is_reachable",
           "jacobian", "solve", "solve_first", "forward_many", "jacobian_many",
           "JOINT_STEP_MAX", "track_path"]
