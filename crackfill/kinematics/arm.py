"""UR10e kinematic model and forward kinematics (standard Denavit-Hartenberg).

The DH parameters (:class:`DH`, :data:`UR10E_DH`), the joint limits (:class:`JointLimits`,
:func:`check_joint_limits`), :func:`forward`, :func:`forward_frames` and the geometric
:func:`jacobian` of one joint vector. The inverse kinematics (all branches, :func:`solve`
with the limits) are in :mod:`crackfill.kinematics.ik`.

Convention
----------
Standard (distal) DH as on Universal Robots' DH page, not the modified (Craig) form. Joint
``i`` (1..6) contributes::

    A_i = Rz(theta_i) @ Tz(d_i) @ Tx(a_i) @ Rx(alpha_i),    theta_i = q_i + theta_offset_i

and ``T_base_flange = A_1 @ ... @ A_6``. Frame ``i`` sits at the end of ``A_i``; frame 6 is
the tool flange. SI units: m, rad. The geometric :func:`jacobian` is of the flange origin in
the base frame, linear-velocity rows first, then angular.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from crackfill.errors import CrackfillError

__all__ = [
    "DH",
    "UR10E_DH",
    "JointLimits",
    "DEFAULT_LIMITS",
    "JOINT_NAMES",
    "forward",
    "forward_frames",
    "check_joint_limits",
    "jacobian",
]

JOINT_NAMES: tuple[str, ...] = ("base", "shoulder", "elbow", "wrist 1", "wrist 2", "wrist 3")

_TWO_PI = 2.0 * math.pi
_UR_ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)

# Slack on joint limits for values that land on a limit up to rounding.
_LIMIT_SLACK = 1e-12


def _six_floats(value, name: str) -> tuple[float, ...]:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be 6 numbers, got {value!r}") from exc
    if arr.shape != (6,):
        raise ValueError(f"{name} must have 6 values (one per joint), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return tuple(float(v) for v in arr)


@dataclass(frozen=True)
class DH:
    """Standard DH parameters of a 6-joint arm, one value per joint (SI units).

    Attributes
    ----------
    a : tuple of 6 float
        Link lengths along x_i, m.
    d : tuple of 6 float
        Link offsets along z_{i-1}, m.
    alpha : tuple of 6 float
        Link twists about x_i, rad.
    theta_offset : tuple of 6 float
        Added to each joint angle: ``theta_i = q_i + theta_offset_i``, rad. Default zeros.

    Any sequence of 6 finite numbers is accepted and stored as a tuple of floats; a wrong
    length or a NaN raises ``ValueError`` naming the field.
    """

    a: tuple[float, ...]
    d: tuple[float, ...]
    alpha: tuple[float, ...]
    theta_offset: tuple[float, ...] = field(default=(0.0,) * 6)

    def __post_init__(self) -> None:
        for name in ("a", "d", "alpha", "theta_offset"):
            object.__setattr__(self, name, _six_floats(getattr(self, name), f"DH.{name}"))


UR10E_DH = DH(
    a=(0.0, -0.6127, -0.57155, 0.0, 0.0, 0.0),
    d=(0.1807, 0.0, 0.0, 0.17415, 0.11985, 0.11655),
    alpha=_UR_ALPHA,
    theta_offset=(0.0,) * 6,
)
"""Nominal UR10e DH parameters (Universal Robots' DH page)."""


@dataclass(frozen=True)
class JointLimits:
    """Joint position limits, rad, one value per joint (default +-2*pi, the UR's +-360 deg).

    Attributes
    ----------
    q_min, q_max : tuple of 6 float
        Lower and upper limit of each joint; ``q_min <= q_max`` is checked.
    """

    q_min: tuple[float, ...] = field(default=(-_TWO_PI,) * 6)
    q_max: tuple[float, ...] = field(default=(_TWO_PI,) * 6)

    def __post_init__(self) -> None:
        q_min = _six_floats(self.q_min, "JointLimits.q_min")
        q_max = _six_floats(self.q_max, "JointLimits.q_max")
        for i, (lo, hi) in enumerate(zip(q_min, q_max)):
            if lo > hi:
                raise ValueError(
                    f"JointLimits: joint {i + 1} ({JOINT_NAMES[i]}) has q_min "
                    f"{math.degrees(lo):.3f} deg above q_max {math.degrees(hi):.3f} deg"
                )
        object.__setattr__(self, "q_min", q_min)
        object.__setattr__(self, "q_max", q_max)


DEFAULT_LIMITS = JointLimits()


# --------------------------------------------------------------------------- forward


@lru_cache(maxsize=64)
def _dh_rows(dh: DH) -> tuple[tuple[float, float, float, float, float], ...]:
    """Per joint ``(a, d, cos(alpha), sin(alpha), theta_offset)`` as plain floats."""
    return tuple(
        (dh.a[i], dh.d[i], math.cos(dh.alpha[i]), math.sin(dh.alpha[i]), dh.theta_offset[i])
        for i in range(6)
    )


def _as_joints(q, name: str = "q") -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.shape != (6,):
        raise ValueError(f"{name} must be 6 joint angles in rad, got shape {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError(f"{name} must be finite, got {q.tolist()}")
    return q


def _link_transforms(q: np.ndarray, dh: DH) -> np.ndarray:
    """The six ``A_i`` as a (6, 4, 4) array."""
    out = []
    for qi, (a, d, ca, sa, offset) in zip(q.tolist(), _dh_rows(dh)):
        ct, st = math.cos(qi + offset), math.sin(qi + offset)
        out.append(
            (
                (ct, -st * ca, st * sa, a * ct),
                (st, ct * ca, -ct * sa, a * st),
                (0.0, sa, ca, d),
                (0.0, 0.0, 0.0, 1.0),
            )
        )
    return np.array(out)


def _forward(q: np.ndarray, dh: DH) -> np.ndarray:
    A = _link_transforms(q, dh)
    T = A[0]
    for i in range(1, 6):
        T = T @ A[i]
    return T


def _forward_frames(q: np.ndarray, dh: DH) -> np.ndarray:
    A = _link_transforms(q, dh)
    frames = np.empty((7, 4, 4))
    frames[0] = np.eye(4)
    for i in range(6):
        frames[i + 1] = frames[i] @ A[i]
    return frames


def forward(q, *, dh: DH = UR10E_DH) -> np.ndarray:
    """Flange pose for joint angles ``q``.

    Parameters
    ----------
    q : array_like, shape (6,)
        Joint angles, rad.
    dh : DH
        Kinematic parameters; nominal UR10e by default.

    Returns
    -------
    T_base_flange : ndarray, shape (4, 4)
    """
    return _forward(_as_joints(q), dh)


def forward_frames(q, *, dh: DH = UR10E_DH) -> np.ndarray:
    """Pose of the base frame and of every joint frame for joint angles ``q``.

    Returns
    -------
    T_base_frames : ndarray, shape (7, 4, 4)
        ``[0]`` is the identity (base), ``[i]`` is frame ``i`` = ``A_1 ... A_i``; ``[6]`` is
        the flange and equals :func:`forward`.
    """
    return _forward_frames(_as_joints(q), dh)


def _jacobian(q: np.ndarray, dh: DH) -> tuple[np.ndarray, np.ndarray]:
    frames = _forward_frames(q, dh)
    z = frames[:6, :3, 2]  # joint i turns about z of frame i-1
    o = frames[:6, :3, 3]
    p = frames[6, :3, 3]
    r = p - o
    J = np.empty((6, 6))
    J[0] = z[:, 1] * r[:, 2] - z[:, 2] * r[:, 1]
    J[1] = z[:, 2] * r[:, 0] - z[:, 0] * r[:, 2]
    J[2] = z[:, 0] * r[:, 1] - z[:, 1] * r[:, 0]
    J[3:] = z.T
    return J, frames[6]


def jacobian(q, *, dh: DH = UR10E_DH) -> np.ndarray:
    """Geometric Jacobian of the flange in the base frame.

    ``[v; w] = J @ qdot`` with ``v`` the flange-origin velocity (m/s) and ``w`` the angular
    velocity (rad/s), both in base coordinates. For a TCP at ``r`` from the flange origin
    (base coordinates, ``r = R_base_flange @ t_flange_tcp``) the TCP velocity is
    ``v + w x r``; invert that, e.g. with ``numpy.linalg.lstsq``, for joint speeds.

    Parameters
    ----------
    q : array_like, shape (6,)
        Joint angles, rad.

    Returns
    -------
    J : ndarray, shape (6, 6)
        Rows 0-2 linear, rows 3-5 angular; column ``i`` belongs to joint ``i + 1``.
    """
    return _jacobian(_as_joints(q), dh)[0]


# --------------------------------------------------------------------------- limits


def _joint_text(i: int) -> str:
    return f"joint {i + 1} ({JOINT_NAMES[i]})"


def check_joint_limits(
    q, *, limits: JointLimits = DEFAULT_LIMITS, label: str = "configuration"
) -> None:
    """Raise :class:`CrackfillError` if any joint of ``q`` (shape (6,), rad) is outside limits.

    The message names the first offending joint by number and name, its value and its limits
    in degrees.
    """
    q = _as_joints(q)
    for i in range(6):
        lo, hi = limits.q_min[i], limits.q_max[i]
        if not (lo - _LIMIT_SLACK <= q[i] <= hi + _LIMIT_SLACK):
            raise CrackfillError(
                f"{label}: {_joint_text(i)} is at {math.degrees(q[i]):.2f} deg, outside its "
                f"limits [{math.degrees(lo):.2f}, {math.degrees(hi):.2f}] deg: change the "
                "configuration or widen the joint limits"
            )
