"""UR10e inverse kinematics: every branch in closed form, refined on the true model.

:func:`inverse` (all branches), :func:`solve` (the solution nearest a seed inside the joint
limits), :func:`solve_first` (the first of several poses that :func:`solve` reaches) and
:func:`is_reachable`. The model, its convention and forward kinematics are in
:mod:`crackfill.kinematics.arm`.

Inverse kinematics and branch order
-----------------------------------
For the UR wrist structure (``a1 = a4 = a5 = a6 = 0``,
``alpha = [pi/2, 0, 0, pi/2, -pi/2, 0]``) :func:`inverse` solves in closed form; ``d2``,
``d3`` (they add to ``d4``: axes 2, 3, 4 are parallel) and ``theta_offset`` may be nonzero.
Each row is then refined by damped Gauss-Newton (Levenberg-Marquardt) on :func:`forward`
until the position error is below 1e-12 m and the rotation error below 1e-12 rad. A
calibrated DH that departs slightly from the structure (mm, tenths of a degree) is seeded by
the closed form of its nearest UR structure, corrected by a few fixed-point steps that keep
each branch, and refined on the true model; a branch that does not converge is dropped.

Rows come in branch order, ``index = 4 * shoulder + 2 * elbow + wrist``; unreachable
branches are left out and the rest keep their order. With ``p5`` the wrist-2 centre (flange
origin moved back ``d6`` along the tool z axis), ``r``, ``phi`` its polar coordinates in the
base xy plane, ``d4' = d2 + d3 + d4`` and ``x1``, ``z1`` the axes of frame 1 (``z1`` is the
horizontal shoulder axis):

* shoulder bit (value 4): 0 = ``theta1 = phi + asin(d4'/r)``, so ``p5 . x1 >= 0``;
  1 = ``theta1 = phi + pi - asin(d4'/r)``, so ``p5 . x1 <= 0``. Seen from above, the
  shoulder offset ``d4' z1`` is on the right of the line from the base axis to ``p5`` for 0
  ("shoulder right") and on the left for 1 ("shoulder left").
* elbow bit (value 2): 0 = ``theta3 in [0, pi]``, 1 = ``theta3 in [-pi, 0]``. The elbow is
  up (above the line from the shoulder to the wrist-1 axis) when ``sin(theta3)`` and the
  wrist-1 axis's offset along ``x1`` have opposite signs: in the usual case, wrist 1 on the
  ``+x1`` side for shoulder 0 and on the ``-x1`` side for shoulder 1, elbow 1 is "up" for
  shoulder 0 and elbow 0 is "up" for shoulder 1 (with the UR10e's negative ``a2``, ``a3``).
* wrist bit (value 1): 0 = ``theta5 in [0, pi]``, 1 = ``theta5 in [-pi, 0]`` ("wrist
  flipped"; theta6 turns by pi, and as the wrist is not spherical, q2..q4 change too).

Solutions that coincide (within 1e-6 rad on every joint, as at a singularity) are returned
once. For a calibrated DH with mm-level deviations in a1, a4, a5, a6 or tenths of a degree in
alpha, a solution within about 0.01 of a singularity (in ``sin(theta3)``, ``sin(theta5)`` or
``p5 . x1`` in m) may be missed or listed under its neighbouring branch's index.

Angles are wrapped to (-pi, pi]; :func:`solve` picks, per joint, the 2*pi-equivalent
nearest its seed that lies within the joint limits.

Singularities
-------------
* Wrist (``sin(theta5) = 0``): axis 6 is parallel to axes 2, 3, 4, so the arm has a
  one-parameter self-motion. ``q6`` is set to ``q6_seed`` (default 0; :func:`solve` uses the
  seed's q6) and q2..q4 solve the rest; the two wrist branches then coincide.
* Elbow (``sin(theta3) = 0``, arm stretched or folded): the two elbow branches coincide.
* Shoulder (``r = |d4'|``, wrist-2 centre on the cylinder about the base axis): the two
  shoulder branches coincide; inside that cylinder there is no solution.

Unreachable poses give an empty ``(0, 6)`` array, never NaN. :func:`solve` turns that, and
solutions outside the joint limits, into a :class:`~crackfill.errors.CrackfillError`.
"""

from __future__ import annotations

import math

import numpy as np

from crackfill.errors import CrackfillError
from crackfill.geometry import check_transform, format_ur_pose
from crackfill.kinematics.arm import (_LIMIT_SLACK, _TWO_PI, _UR_ALPHA, DEFAULT_LIMITS, DH,
                                      UR10E_DH, JointLimits, _as_joints, _forward, _jacobian,
                                      _joint_text)

__all__ = ["solve_first", "inverse", "solve", "is_reachable"]

# Refinement (Levenberg-Marquardt) settings.
_POS_TOL = 1e-12  # m
_ROT_TOL = 1e-12  # rad
_MAX_ITER = 60
_COMPENSATE_ITER = 8
_MAX_STALL = 12
# A compensated seed further from the pose than this (m and rad together), and than
# _HOPELESS_FACTOR times the nominal-to-calibrated model difference, is not refined.
_HOPELESS_MIN = 0.01
_HOPELESS_FACTOR = 10.0
# Offsets (rad) along the weakest joint direction tried when a calibrated branch is lost.
_SPLIT_STEPS = (0.003, 0.01, 0.03, 0.1, 0.3)
# How far a DH may depart from the UR wrist structure and still be solved from its seed.
_MAX_ALPHA_DEVIATION = 0.1  # rad
_MAX_A_DEVIATION = 0.05  # m
# Slack on the closed form's cosines/sines (nominal DH) before a branch counts as unreachable.
_SLACK_EXACT = 1e-9
# |sin(theta5)| below which the wrist counts as singular and q6 = q6_seed.
_WRIST_SINGULAR = 1e-10
# Two solutions closer than this (rad, every joint) count as one.
_SAME_SOLUTION = 1e-6


# --------------------------------------------------------------------------- inverse


def _wrap(q: np.ndarray) -> np.ndarray:
    """Wrap angles to (-pi, pi]."""
    w = math.pi - np.remainder(math.pi - np.asarray(q, dtype=float), _TWO_PI)
    # np.remainder may round a tiny negative argument up to exactly 2*pi.
    return np.where(w <= -math.pi, w + _TWO_PI, w)


def _rotation_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector of a rotation matrix, accurate for small angles (and near pi)."""
    v = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    s = float(np.linalg.norm(v))
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    angle = math.atan2(s, c)
    if angle < 1e-6:
        return v * (1.0 + angle * angle / 6.0)
    if angle < math.pi - 1e-6:
        return v * (angle / s)
    # Near pi: axis from the symmetric part.
    B = 0.5 * (R + R.T) - c * np.eye(3)
    k = int(np.argmax(np.diag(B)))
    axis = B[:, k] / np.linalg.norm(B[:, k])  # B = (1 - cos) * axis axis^T
    if float(axis @ v) < 0.0:
        axis = -axis
    return axis * angle


def _pose_error(T_target: np.ndarray, T: np.ndarray) -> np.ndarray:
    """[position error (m); rotation vector of R_target R^T (rad)], base frame."""
    e = np.empty(6)
    e[:3] = T_target[:3, 3] - T[:3, 3]
    e[3:] = _rotation_log(T_target[:3, :3] @ T[:3, :3].T)
    return e


def _converged(e: np.ndarray) -> bool:
    return (
        math.sqrt(e[0] ** 2 + e[1] ** 2 + e[2] ** 2) < _POS_TOL
        and math.sqrt(e[3] ** 2 + e[4] ** 2 + e[5] ** 2) < _ROT_TOL
    )


def _refine(q0: np.ndarray, T_target: np.ndarray, dh: DH) -> np.ndarray | None:
    """Levenberg-Marquardt on the true model; the converged q, or None."""
    q = q0.copy()
    e = _pose_error(T_target, _forward(q, dh))
    if _converged(e):
        return q
    J = _jacobian(q, dh)[0]
    cost = float(e @ e)
    lam = 1e-9
    eye = np.eye(6)
    best_cost, stalled = cost, 0
    for _ in range(_MAX_ITER):
        # Converging runs at least halve the cost every few steps; a stall means no solution.
        if cost < 0.5 * best_cost:
            best_cost, stalled = cost, 0
        else:
            stalled += 1
            if stalled > _MAX_STALL:
                return None
        H = J.T @ J
        g = J.T @ e
        try:
            dq = np.linalg.solve(H + lam * (eye + np.diag(np.diag(H))), g)
        except np.linalg.LinAlgError:
            lam *= 100.0
            continue
        q_new = q + dq
        J_new, T_new = _jacobian(q_new, dh)
        e_new = _pose_error(T_target, T_new)
        if _converged(e_new):
            return q_new
        cost_new = float(e_new @ e_new)
        if cost_new < cost:
            q, J, e, cost = q_new, J_new, e_new, cost_new
            lam = max(lam * 0.1, 1e-12)
        else:
            lam *= 10.0
            if lam > 1e8:
                return None
    return None


def _transform(theta: float, d: float, a: float, ca: float, sa: float) -> np.ndarray:
    ct, st = math.cos(theta), math.sin(theta)
    return np.array(
        [
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def _inv(T: np.ndarray) -> np.ndarray:
    out = np.zeros((4, 4))
    Rt = T[:3, :3].T
    out[:3, :3] = Rt
    out[:3, 3] = -(Rt @ T[:3, 3])
    out[3, 3] = 1.0
    return out


def _nominal_structure(dh: DH) -> bool:
    """Whether ``dh`` has the UR wrist structure exactly; ValueError if far from it."""
    da = max(abs(dh.a[i]) for i in (0, 3, 4, 5))
    dalpha = max(abs(x - y) for x, y in zip(dh.alpha, _UR_ALPHA))
    if da > _MAX_A_DEVIATION or dalpha > _MAX_ALPHA_DEVIATION:
        raise ValueError(
            "dh is too far from the UR structure (a1 = a4 = a5 = a6 = 0, alpha = "
            f"[pi/2, 0, 0, pi/2, -pi/2, 0]): largest |a1|, |a4|, |a5|, |a6| is {da:.4f} m, "
            f"largest alpha deviation {dalpha:.4f} rad; inverse() supports UR-type arms only"
        )
    return da == 0.0 and dalpha < 1e-15


def _closed_form(
    T: np.ndarray, dh: DH, q6_seed: float, slack: float, only: int | None = None
) -> list[tuple[int, np.ndarray]]:
    """Closed-form IK on the UR structure of ``dh``: ``[(branch index, q)]`` in branch order.

    ``dh`` must have the UR structure (``a1 = a4 = a5 = a6 = 0``, UR twists). A cosine or
    sine up to ``slack`` beyond +-1 is clipped (the branch then lies on its singularity);
    further out the branch is left out. ``only`` restricts the result to one branch.
    """
    d1, d5, d6 = dh.d[0], dh.d[4], dh.d[5]
    d4 = dh.d[1] + dh.d[2] + dh.d[3]
    a2, a3 = dh.a[1], dh.a[2]
    off = np.array(dh.theta_offset)
    n, o, z, p = T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3]

    p5 = p - d6 * z
    r = math.hypot(p5[0], p5[1])
    if r == 0.0 or abs(d4) > r * (1.0 + slack):
        return []
    phi = math.atan2(p5[1], p5[0])
    beta = math.asin(max(-1.0, min(1.0, d4 / r)))
    out = []
    for shoulder, th1 in enumerate((phi + beta, phi + math.pi - beta)):
        if only is not None and only >> 2 != shoulder:
            continue
        s1, c1 = math.sin(th1), math.cos(th1)
        # z1 = (s1, -c1, 0); in flange coordinates it is (s5 c6, -s5 s6, c5).
        nz = n[0] * s1 - n[1] * c1
        oz = o[0] * s1 - o[1] * c1
        c5 = z[0] * s1 - z[1] * c1
        s5_abs = math.hypot(nz, oz)
        T01_inv = _inv(_transform(th1, d1, 0.0, 0.0, 1.0))
        for wrist in (0, 1):
            if only is not None and only & 1 != wrist:
                continue
            s5 = s5_abs if wrist == 0 else -s5_abs
            th5 = math.atan2(s5, c5)
            if s5_abs < _WRIST_SINGULAR:
                th6 = q6_seed + off[5]
            else:
                th6 = math.atan2(-oz / s5, nz / s5)
            T45 = _transform(th5, d5, 0.0, 0.0, -1.0)
            T56 = _transform(th6, d6, 0.0, 1.0, 0.0)
            T14 = T01_inv @ T @ _inv(T45 @ T56)
            th234 = math.atan2(T14[1, 0], T14[0, 0])
            x, y = T14[0, 3], T14[1, 3]
            c3 = (x * x + y * y - a2 * a2 - a3 * a3) / (2.0 * a2 * a3)
            if abs(c3) > 1.0 + slack:
                continue
            c3 = max(-1.0, min(1.0, c3))
            s3_abs = math.sqrt(max(0.0, 1.0 - c3 * c3))
            for elbow in (0, 1):
                if only is not None and (only >> 1) & 1 != elbow:
                    continue
                s3 = s3_abs if elbow == 0 else -s3_abs
                th3 = math.atan2(s3, c3)
                th2 = math.atan2(y, x) - math.atan2(a3 * s3, a2 + a3 * c3)
                th4 = th234 - th2 - th3
                theta = np.array([th1, th2, th3, th4, th5, th6])
                out.append((4 * shoulder + 2 * elbow + wrist, theta - off))
    out.sort(key=lambda item: item[0])
    return out


def _seed_dh(dh: DH) -> DH:
    """Nearest DH with the UR wrist structure (same d, a2, a3 and offsets)."""
    return DH(
        a=(0.0, dh.a[1], dh.a[2], 0.0, 0.0, 0.0),
        d=dh.d,
        alpha=_UR_ALPHA,
        theta_offset=dh.theta_offset,
    )


def _compensate(
    q: np.ndarray, branch: int, T: np.ndarray, dh: DH, seed_dh: DH, q6_seed: float
) -> np.ndarray:
    """Move a closed-form seed of ``seed_dh`` towards the solution of ``dh`` on one branch.

    With ``D(q) = forward(q, seed_dh)^-1 forward(q, dh)`` (the model difference, which
    changes slowly with q), a solution of ``dh`` solves ``forward(q, seed_dh) = T D(q)^-1``.
    Iterating the closed form of that branch on the corrected target keeps the branch near
    singularities, where a Newton step from the uncorrected seed may jump to another branch.
    """
    previous = math.inf
    for _ in range(_COMPENSATE_ITER):
        D = _inv(_forward(q, seed_dh)) @ _forward(q, dh)
        found = _closed_form(T @ _inv(D), seed_dh, q6_seed, math.inf, only=branch)
        if not found:
            break
        step = _wrap(found[0][1] - q)
        size = float(np.max(np.abs(step)))
        if size > previous:
            break  # diverging (no such branch, or at its singularity): leave it to _refine
        q = q + step
        if size < 1e-6:
            break  # close enough for Newton in _refine to finish quadratically
        previous = size
    return q


def _hopeless(q: np.ndarray, T: np.ndarray, dh: DH, seed_dh: DH) -> bool:
    """Whether a compensated seed is too far from ``T`` for its branch to exist on ``dh``.

    The compensation is exact up to how much the two models differ at ``q``, so a residual
    many times that difference means the branch cannot reach the pose.
    """
    T_dh = _forward(q, dh)
    residual = float(np.linalg.norm(_pose_error(T, T_dh)))
    difference = float(np.linalg.norm(_pose_error(_forward(q, seed_dh), T_dh)))
    return residual > max(_HOPELESS_MIN, _HOPELESS_FACTOR * difference)


def _split_seeds(q: np.ndarray, dh: DH) -> list[np.ndarray]:
    """Seeds around ``q`` along the Jacobian's two weakest directions (right singular vectors
    of its two smallest singular values; two near singularities may meet)."""
    Vt = np.linalg.svd(_jacobian(q, dh)[0])[2]
    return [q + t * v for step in _SPLIT_STEPS for v in (Vt[-1], Vt[-2]) for t in (step, -step)]


def _inverse_branches(
    T: np.ndarray, dh: DH, q6_seed: float
) -> tuple[np.ndarray, np.ndarray]:
    """All IK solutions and their branch indices (see the module docstring)."""
    exact = _nominal_structure(dh)
    seed_dh = dh if exact else _seed_dh(dh)
    # A calibrated model may reach what its nominal structure cannot: seed every branch.
    slack = _SLACK_EXACT if exact else math.inf
    rows: list[np.ndarray] = []
    branches: list[int] = []

    def keep(q: np.ndarray | None, branch: int) -> bool:
        if q is None:
            return False
        q = _wrap(q)
        if any(np.max(np.abs(_wrap(q - other))) < _SAME_SOLUTION for other in rows):
            return False  # a singularity merged two branches, or a seed fell onto another
        rows.append(q)
        branches.append(branch)
        return True

    for branch, q in _closed_form(T, seed_dh, q6_seed, slack):
        if exact:
            keep(_refine(q, T, dh), branch)
            continue
        q = _compensate(q, branch, T, dh, seed_dh, q6_seed)
        if _hopeless(q, T, dh, seed_dh):
            continue
        found = _refine(q, T, dh)
        if found is None or keep(found, branch):
            continue
        # The seed fell onto a solution already found. Near a singularity of the calibrated
        # model the two solutions of a pair lie close together along the Jacobian's weakest
        # direction: look there for the one not found yet.
        for seed in _split_seeds(found, dh):
            if keep(_refine(seed, T, dh), branch):
                break
    if not rows:
        return np.empty((0, 6)), np.empty((0,), dtype=int)
    return np.array(rows), np.array(branches, dtype=int)


def inverse(T_base_flange, *, dh: DH = UR10E_DH, q6_seed: float = 0.0) -> np.ndarray:
    """Every joint solution that puts the flange at ``T_base_flange``.

    Parameters
    ----------
    T_base_flange : array_like, shape (4, 4)
        Wanted flange pose in the base frame.
    dh : DH
        Kinematic parameters; a calibrated DH close to the UR structure is solved by
        refining the closed form of the nearest nominal structure.
    q6_seed : float
        Wrist-3 angle (rad) used at the wrist singularity, where only q4 + q6 is fixed.

    Returns
    -------
    Q : ndarray, shape (k, 6), k <= 8
        One solution per row in branch order ``4 * shoulder + 2 * elbow + wrist`` (module
        docstring), unreachable branches left out; angles wrapped to (-pi, pi]. Each row
        reproduces the pose within 1e-12 m and 1e-12 rad on ``dh``. Empty ``(0, 6)`` when
        the pose is out of reach.

    Raises
    ------
    ValueError
        If ``T_base_flange`` is not a rigid transform, or ``dh`` is far from a UR arm.
    """
    T = check_transform(T_base_flange, "T_base_flange")
    if not math.isfinite(q6_seed):
        raise ValueError(f"q6_seed must be finite, got {q6_seed!r}")
    return _inverse_branches(T, dh, float(q6_seed))[0]


# --------------------------------------------------------------------------- solve


def _nearest_in_limits(
    q: np.ndarray, seed: np.ndarray, limits: JointLimits
) -> tuple[np.ndarray | None, int]:
    """Per joint, the 2*pi-equivalent of ``q`` within limits nearest ``seed``.

    Returns ``(q_best, -1)``, or ``(None, i)`` with ``i`` the first joint with no
    equivalent inside its limits.
    """
    out = np.empty(6)
    for i in range(6):
        lo, hi = limits.q_min[i] - _LIMIT_SLACK, limits.q_max[i] + _LIMIT_SLACK
        k_lo = math.ceil((lo - q[i]) / _TWO_PI)
        k_hi = math.floor((hi - q[i]) / _TWO_PI)
        if k_lo > k_hi:
            return None, i
        k_best = round((seed[i] - q[i]) / _TWO_PI)
        k = min(max(k_best, k_lo), k_hi)
        out[i] = min(max(q[i] + _TWO_PI * k, limits.q_min[i]), limits.q_max[i])
    return out, -1


def _nearest_equivalent(value: float, lo: float, hi: float) -> float:
    """The 2*pi-equivalent of ``value`` closest to the interval [lo, hi]."""
    mid = 0.5 * (lo + hi)
    return value + _TWO_PI * round((mid - value) / _TWO_PI)


def _reach(dh: DH) -> float:
    return abs(dh.a[1]) + abs(dh.a[2]) + abs(dh.d[4])


def solve(
    T_base_flange,
    *,
    seed,
    dh: DH = UR10E_DH,
    limits: JointLimits = DEFAULT_LIMITS,
    label: str = "pose",
) -> np.ndarray:
    """The IK solution within joint limits nearest (Euclidean in joint space) to ``seed``.

    Every solution of :func:`inverse` is considered with, for each joint, every equivalent
    angle ``q + 2*pi*k`` inside the limits (a +-360 deg UR joint reaches ``q`` and
    ``q - 2*pi``). At the wrist singularity q6 is taken from the seed.

    Parameters
    ----------
    T_base_flange : array_like, shape (4, 4)
        Wanted flange pose in the base frame.
    seed : array_like, shape (6,)
        Current or previous joint angles, rad.
    dh, limits
        Kinematic parameters and joint limits.
    label : str
        What the pose is, for error messages (e.g. ``"waypoint 12"``).

    Returns
    -------
    q : ndarray, shape (6,)

    Raises
    ------
    CrackfillError
        If the pose is out of reach, or every solution violates a joint limit.
    """
    T = check_transform(T_base_flange, "T_base_flange")
    seed = _as_joints(seed, "seed")
    Q = _inverse_branches(T, dh, float(_wrap(seed[5])))[0]
    if len(Q) == 0:
        shoulder = np.array([0.0, 0.0, dh.d[0]])
        dist = float(np.linalg.norm(T[:3, 3] - shoulder))
        reach = _reach(dh)
        why = (
            ""
            if dist > reach
            else "; the position is within reach but not with this tool orientation, "
            "or it is too close to the base axis"
        )
        raise CrackfillError(
            f"{label} {format_ur_pose(T)} is out of reach of the UR10e (distance from the "
            f"shoulder {dist:.3f} m, reach about {reach:.1f} m{why}): move the specimen "
            "closer or change the pose"
        )
    best, best_dist = None, math.inf
    for q in Q:
        cand, _ = _nearest_in_limits(q, seed, limits)
        if cand is None:
            continue
        dist = float(np.linalg.norm(cand - seed))
        if dist < best_dist:
            best, best_dist = cand, dist
    if best is not None:
        return best
    # Every solution violates a limit: report the solution nearest the seed.
    nearest = min(Q, key=lambda q: float(np.linalg.norm(_wrap(q - seed))))
    _, i = _nearest_in_limits(nearest, seed, limits)
    lo, hi = limits.q_min[i], limits.q_max[i]
    value = _nearest_equivalent(float(nearest[i]), lo, hi)
    raise CrackfillError(
        f"{label} {format_ur_pose(T)} is reachable only outside the joint limits: in the IK "
        f"solution nearest the seed {_joint_text(i)} is at {math.degrees(value):.2f} deg, "
        f"outside its limits [{math.degrees(lo):.2f}, {math.degrees(hi):.2f}] deg, and all "
        f"{len(Q)} solutions break a limit: change the pose or widen the joint limits"
    )


def is_reachable(
    T_base_flange, *, dh: DH = UR10E_DH, limits: JointLimits = DEFAULT_LIMITS
) -> bool:
    """Whether some IK solution of ``T_base_flange`` (4, 4) lies within ``limits``."""
    T = check_transform(T_base_flange, "T_base_flange")
    Q = _inverse_branches(T, dh, 0.0)[0]
    zero = np.zeros(6)
    return any(_nearest_in_limits(q, zero, limits)[0] is not None for q in Q)


def solve_first(candidates, *, seed, dh: DH = UR10E_DH, limits: JointLimits = DEFAULT_LIMITS,
                label: str = "pose") -> tuple[np.ndarray, np.ndarray]:
    """The first of several flange poses that :func:`solve` reaches, and its joints.

    For a tool that can do its job from more than one pose (a laser line turned by 180 deg
    measures the same line), try them in order of preference.

    Returns
    -------
    (T_base_flange, q) : (4, 4) and (6,) arrays

    Raises
    ------
    CrackfillError
        The error of the last candidate when none is reachable within the joint limits.
    """
    error = None
    for T in candidates:
        try:
            return np.asarray(T, dtype=float), solve(T, seed=seed, dh=dh, limits=limits,
                                                     label=label)
        except CrackfillError as exc:
            error = exc
    if error is None:
        raise ValueError("solve_first needs at least one candidate pose")
    raise error
