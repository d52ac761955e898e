"""Velocity Jacobians and singularity indices.

Differentiating the closure equations ``q_i^2 = ||L_i(p)||^2`` (eqs. 10-13,
re-derived for ``R_f_m = Ry(pitch) Rz(yaw)``) gives

    2 q_i dq_i = 2 L_i . dL_i/dp dp    =>    q_dot = J(p) p_dot,
    J[i, :] = (L_i / q_i) . dL_i/dp,   J[3, :] = ((x - x4), z, 0, 0) / q42.

The matrix multiplying ``q_dot`` (``diag(q_i)``) never vanishes, so the only
singularities are those of ``J`` itself: Type II (forward, "parallel")
singularities, where ``det J = 0`` and the platform gains a motion the locked
actuators cannot resist. ``J`` is therefore the *forward* Jacobian whose
determinant and condition number are the singularity indices.

Units: rows are m per (m, m, rad, rad); the condition number mixes metres
and radians (it is an index, not a physical quantity).
"""

from __future__ import annotations

import numpy as np

from rehabpm.geometry import Geometry
from rehabpm.kinematics._core import (
    POSE_NAMES,
    InvalidInputError,
    KinematicsError,
    Status,
    as_samples,
    leg_vectors_and_derivatives,
)

__all__ = [
    "jacobian",
    "joint_velocity",
    "pose_velocity",
    "singularity_indices",
]


def _finite_samples(values: object, what: str) -> np.ndarray:
    array = as_samples(values, what, POSE_NAMES)
    bad = ~np.all(np.isfinite(array), axis=-1)
    if np.any(bad):
        first = tuple(int(i) for i in np.argwhere(bad)[0])
        raise InvalidInputError(
            f"{what}: NaN or infinite values in {int(bad.sum())} sample(s), first at index {first}",
            Status.NOT_FINITE,
        )
    return array


def jacobian(geometry: Geometry, pose: object) -> np.ndarray:
    """``J = dq/dpose`` with ``q_dot = J @ pose_dot``, shape ``(..., 4, 4)``.

    Args:
        pose: ``(..., 4)`` poses ``(x, z, pitch, yaw)``, m and rad.
    """
    pose = _finite_samples(pose, "jacobian: pose")
    L, dL = leg_vectors_and_derivatives(geometry, pose)
    lengths = np.sqrt(np.einsum("...ij,...ij->...i", L, L))
    J = np.zeros((*pose.shape[:-1], 4, 4))
    J[..., :3, :] = np.einsum("...ij,...ijk->...ik", L / lengths[..., None], dL)
    dx = pose[..., 0] - geometry.x4_m
    q4 = np.hypot(dx, pose[..., 1])
    J[..., 3, 0] = dx / q4
    J[..., 3, 1] = pose[..., 1] / q4
    return J


def joint_velocity(geometry: Geometry, pose: object, pose_dot: object) -> np.ndarray:
    """``q_dot = J(pose) @ pose_dot``; shapes ``(..., 4)``, m/s from (m/s, m/s, rad/s, rad/s)."""
    J = jacobian(geometry, pose)
    pose_dot = _finite_samples(pose_dot, "joint_velocity: pose_dot")
    return np.einsum("...ij,...j->...i", J, pose_dot)


def pose_velocity(geometry: Geometry, pose: object, q_dot: object) -> np.ndarray:
    """``pose_dot = J(pose)^-1 @ q_dot`` (forward velocity problem), shapes ``(..., 4)``.

    Raises:
        KinematicsError: ``J`` is singular (to working precision) at a pose:
            the forward velocity problem has no unique answer there.
    """
    J = jacobian(geometry, pose)
    q_dot = _finite_samples(q_dot, "pose_velocity: q_dot")
    _, cond = singularity_indices(geometry, pose)
    singular = ~(cond < 1.0 / np.finfo(float).eps)
    if np.any(singular):
        first = tuple(int(i) for i in np.argwhere(np.atleast_1d(singular))[0])
        raise KinematicsError(
            f"pose_velocity: J is singular (Type II singularity) at sample {first}", Status.SINGULAR
        )
    return np.linalg.solve(J, q_dot[..., None])[..., 0]


def singularity_indices(geometry: Geometry, pose: object) -> tuple[np.ndarray, np.ndarray]:
    """Determinant and 2-norm condition number of ``J`` at poses ``(..., 4)``.

    ``det`` changes sign across a Type II singular surface; ``cond`` grows
    without bound towards it (``inf`` on it).
    """
    J = jacobian(geometry, pose)
    det = np.linalg.det(J)
    singular_values = np.linalg.svd(J, compute_uv=False)
    with np.errstate(divide="ignore"):
        cond = singular_values[..., 0] / singular_values[..., -1]
    return det, cond
