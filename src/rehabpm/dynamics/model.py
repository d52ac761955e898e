"""Inverse dynamics of the closed chain, by virtual power (Lagrange-d'Alembert).

For every virtual pose velocity ``delta`` the actuator forces ``f`` ``(4,)``
(N, positive extending) do the virtual power of the bodies' inertial and
gravity forces::

    f . (J delta) = sum_b [ (m_b a_b - m_b g) . (J_b delta)
                          + (I_b alpha_b + w_b x I_b w_b) . (J_wb delta) ]
    =>  f = J^-T sum_b ( J_b^T (m_b a_b - m_b g) + J_wb^T (I_b alpha_b + w_b x I_b w_b) )

with ``J = dq/dpose`` (:func:`rehabpm.kinematics.jacobian`), ``J_b`` the
Jacobian of body ``b``'s centre of mass and ``J_wb`` of its angular velocity
(both ``{f}``, per pose coordinate), ``I_b = R_f_b I_b R_f_b^T`` about the
centre of mass. The bodies are :mod:`rehabpm.dynamics.bodies` (the twin's).
The passive joints are ideal (no friction), so they do no virtual work.

Body motion from the closed-form body poses ``T_f_b(pose)`` (inverse_full,
limb_frames), by finite differences that are exact to rounding for this use:

- along the curve ``c(s) = pose + s pose_dot + s^2/2 pose_ddot``, ``d/ds`` of
  ``T_f_b(c(s))`` at 0 is the body's velocity and ``d^2/ds^2`` its
  acceleration (the chain rule gives ``J_b pose_ddot + pose_dot^T H_b
  pose_dot`` either way); five-point stencils, truncation ``O(h^4)``, with
  ``h`` = :data:`CURVE_STEP_S` shortened at high speed so the neighbours stay
  within about 1 mm and 1 mrad; ``w^ = R' R^T``, ``alpha^ = skew(R'' R^T)``;
- ``J_b``, ``J_wb``: central differences of step :data:`JACOBIAN_STEP` per pose
  coordinate (as :mod:`rehabpm.statics` differentiates ``V``).

Against MuJoCo's inverse dynamics of the same bodies the forces agree to about
1e-9 of the force and 1e-7 of its inertial part (``tests/test_dynamics.py``,
``docs/dynamics.md``). One call evaluates the body poses at ``13 n`` poses in
one vectorised batch.
"""

from __future__ import annotations

import numpy as np

from rehabpm.dynamics.bodies import GRAVITY_M_S2, body_transforms, rigid_bodies
from rehabpm.kinematics import Status, inverse_full, jacobian
from rehabpm.robot import Robot

__all__ = [
    "CURVE_STEP_S",
    "JACOBIAN_STEP",
    "gravity_forces",
    "inverse_dynamics",
    "joint_mass_matrix",
    "task_mass_matrix",
]

CURVE_STEP_S = 1e-3
"""Step of the five-point stencils along the motion, s (shortened at high speed)."""

JACOBIAN_STEP = 1e-6
"""Central-difference step of the body Jacobians, m and rad."""

_G_F = np.array([0.0, 0.0, -GRAVITY_M_S2])
_STENCIL = np.array([-2.0, -1.0, 0.0, 1.0, 2.0])
_D1 = np.array([1.0, -8.0, 0.0, 8.0, -1.0]) / 12.0
_D2 = np.array([-1.0, 16.0, -30.0, 16.0, -1.0]) / 12.0


def _samples(values: object, what: str, n: int | None = None) -> tuple[np.ndarray, bool]:
    """``(n, 4)`` finite floats and whether one sample ``(4,)`` was given."""
    try:
        array = np.asarray(values, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what}: expected numbers of shape (4,) or (n, 4)") from exc
    if array.ndim not in (1, 2) or array.shape[-1] != 4:
        raise ValueError(f"{what}: expected shape (4,) or (n, 4), got {array.shape}")
    single = array.ndim == 1
    array = np.atleast_2d(array)
    if n is not None and array.shape[0] != n:
        raise ValueError(f"{what}: expected {n} sample(s) like pose, got {array.shape[0]}")
    bad = ~np.all(np.isfinite(array), axis=-1)
    if np.any(bad):
        raise ValueError(
            f"{what}: NaN or infinite values in {int(bad.sum())} sample(s), "
            f"first at index {int(np.argmax(bad))}"
        )
    return array, single


def _checked_poses(robot: Robot, pose: object, what: str) -> tuple[np.ndarray, bool, np.ndarray]:
    """Poses ``(n, 4)``, ``single``, and ``J`` ``(n, 4, 4)``; reachable and not singular."""
    poses, single = _samples(pose, f"{what}: pose")
    status = inverse_full(robot.geometry, poses).status
    if np.any(status != Status.OK):
        first = int(np.argmax(status != Status.OK))
        raise ValueError(
            f"{what}: pose sample {first} is unreachable ({Status(int(status[first])).name}): "
            f"{poses[first].tolist()}"
        )
    J = jacobian(robot.geometry, poses)
    singular_values = np.linalg.svd(J, compute_uv=False)
    singular = ~(singular_values[:, -1] > singular_values[:, 0] * np.finfo(float).eps)
    if np.any(singular):
        raise ValueError(f"{what}: pose sample {int(np.argmax(singular))} is singular (det J = 0)")
    return poses, single, J


def _vee(A: np.ndarray) -> np.ndarray:
    """The vector of the skew part of ``A`` ``(..., 3, 3)``."""
    return 0.5 * np.stack(
        [A[..., 2, 1] - A[..., 1, 2], A[..., 0, 2] - A[..., 2, 0], A[..., 1, 0] - A[..., 0, 1]],
        axis=-1,
    )


def _com_and_rotation(robot: Robot, poses: np.ndarray, coms: np.ndarray, footplate: bool):
    T = body_transforms(robot, poses, footplate=footplate)
    R = T[..., :3, :3]
    p = np.einsum("...ij,...j->...i", R, coms) + T[..., :3, 3]
    return p, R


def _body_kinematics(
    robot: Robot, poses: np.ndarray, coms: np.ndarray, footplate: bool,
    pose_dot: np.ndarray | None = None, pose_ddot: np.ndarray | None = None,
):  # fmt: skip
    """``J_b``, ``J_wb`` ``(n, nb, 3, 4)`` and ``R_f_b`` ``(n, nb, 3, 3)`` at the poses; with
    ``pose_dot`` and ``pose_ddot`` also ``a_b``, ``w_b``, ``alpha_b`` ``(n, nb, 3)`` in ``{f}``.

    Every neighbour pose (8 for the Jacobians, 4 more along the motion) goes
    through the body transforms in one batch.
    """
    n = poses.shape[0]
    steps = JACOBIAN_STEP * np.eye(4)
    stacks = [poses[None] + steps[:, None], poses[None] - steps[:, None], poses[None]]
    moving = pose_dot is not None and pose_ddot is not None
    if moving:
        speed = np.maximum(
            np.max(np.abs(pose_dot), axis=1), np.sqrt(np.max(np.abs(pose_ddot), axis=1))
        )
        h = CURVE_STEP_S / np.maximum(1.0, speed)  # (n,)
        s = _STENCIL[[0, 1, 3, 4], None] * h[None]  # (4, n): the stencil without its centre
        stacks.append(
            poses[None] + s[..., None] * pose_dot[None] + 0.5 * (s**2)[..., None] * pose_ddot[None]
        )
    around = np.concatenate(stacks)
    p, R = _com_and_rotation(robot, around.reshape(-1, 4), coms, footplate)
    p = p.reshape(around.shape[0], n, *p.shape[1:])
    R = R.reshape(around.shape[0], n, *R.shape[1:])
    R0 = R[8]
    Rt = np.swapaxes(R0, -1, -2)
    dp = (p[:4] - p[4:8]) / (2.0 * JACOBIAN_STEP)  # (4, n, nb, 3)
    dR = (R[:4] - R[4:8]) / (2.0 * JACOBIAN_STEP)
    J_b = np.moveaxis(dp, 0, -1)
    J_wb = np.moveaxis(_vee(dR @ Rt[None]), 0, -1)
    if not moving:
        return J_b, J_wb, R0
    order = [9, 10, 8, 11, 12]  # -2h, -h, 0, h, 2h
    p5, R5 = p[order], R[order]
    h1 = h[:, None, None]
    a = np.einsum("k,k...->...", _D2, p5) / h1**2
    R_dot = np.einsum("k,k...->...", _D1, R5) / h1[..., None]
    R_ddot = np.einsum("k,k...->...", _D2, R5) / h1[..., None] ** 2
    return J_b, J_wb, R0, a, _vee(R_dot @ Rt), _vee(R_ddot @ Rt)


def _generalised(J_b: np.ndarray, force: np.ndarray) -> np.ndarray:
    """``sum_b J_b^T force_b`` ``(n, 4)`` from ``(n, nb, 3, 4)`` and ``(n, nb, 3)``."""
    return np.einsum("nbik,nbi->nk", J_b, force)


def _solve_transpose(J: np.ndarray, Q: np.ndarray) -> np.ndarray:
    return np.linalg.solve(np.swapaxes(J, -1, -2), Q[..., None])[..., 0]


def _mass_data(robot: Robot, footplate: bool):
    bodies = rigid_bodies(robot, footplate=footplate)
    masses = np.array([b.mass_kg for b in bodies])
    coms = np.stack([b.com_b_m for b in bodies])
    inertias = np.stack([b.inertia_b_kg_m2 for b in bodies])
    return masses, coms, inertias


def gravity_forces(robot: Robot, pose: object, *, footplate: bool = False) -> np.ndarray:
    """Actuator forces ``(4,)`` or ``(n, 4)`` (N) that hold the platform at rest against gravity.

    ``f = J^-T sum_b J_b^T (-m_b g)``; equals :func:`rehabpm.statics.holding_forces`
    (which differentiates the potential energy instead).

    Args:
        pose: ``(4,)`` or ``(n, 4)`` poses ``(x, z, pitch, yaw)``, m and rad.
        footplate: count the boot of ``[force_sensor]`` as a body on the platform.

    Raises:
        ValueError: ``pose`` of the wrong shape, not finite, unreachable or singular.
    """
    poses, single, J = _checked_poses(robot, pose, "gravity_forces")
    masses, coms, _ = _mass_data(robot, footplate)
    J_b, _, _ = _body_kinematics(robot, poses, coms, footplate)
    Q = _generalised(J_b, -masses[None, :, None] * _G_F)
    forces = _solve_transpose(J, Q)
    return forces[0] if single else forces


def inverse_dynamics(
    robot: Robot, pose: object, pose_dot: object, pose_ddot: object, *, footplate: bool = False
) -> np.ndarray:
    """Actuator forces ``(4,)`` or ``(n, 4)`` (N) for poses, their velocities and accelerations.

    Args:
        pose: ``(4,)`` or ``(n, 4)`` ``(x, z, pitch, yaw)``, m and rad.
        pose_dot: the same shape, m/s and rad/s (``pitch_dot``, ``yaw_dot``: rates of the angles).
        pose_ddot: the same shape, m/s^2 and rad/s^2.
        footplate: count the boot of ``[force_sensor]`` as a body on the platform.

    Raises:
        ValueError: an argument of the wrong shape or not finite (its name in the
            message), or a pose unreachable or singular.
    """
    poses, single, J = _checked_poses(robot, pose, "inverse_dynamics")
    n = poses.shape[0]
    velocities, _ = _samples(pose_dot, "inverse_dynamics: pose_dot", n)
    accelerations, _ = _samples(pose_ddot, "inverse_dynamics: pose_ddot", n)
    masses, coms, inertias = _mass_data(robot, footplate)
    J_b, J_wb, R, a, w, alpha = _body_kinematics(
        robot, poses, coms, footplate, velocities, accelerations
    )
    I_f = R @ inertias[None] @ np.swapaxes(R, -1, -2)  # (n, nb, 3, 3)
    linear = masses[None, :, None] * (a - _G_F)
    Iw = np.einsum("nbij,nbj->nbi", I_f, w)
    angular = np.einsum("nbij,nbj->nbi", I_f, alpha) + np.cross(w, Iw)
    Q = _generalised(J_b, linear) + _generalised(J_wb, angular)
    forces = _solve_transpose(J, Q)
    return forces[0] if single else forces


def task_mass_matrix(robot: Robot, pose: object, *, footplate: bool = False) -> np.ndarray:
    """``M_x`` ``(4, 4)`` or ``(n, 4, 4)``: kinetic energy ``1/2 pose_dot^T M_x pose_dot``.

    ``M_x = sum_b m_b J_b^T J_b + J_wb^T I_b J_wb`` (kg, kg m, kg m^2 by block).

    Raises:
        ValueError: ``pose`` of the wrong shape, not finite, unreachable or singular.
    """
    poses, single, _ = _checked_poses(robot, pose, "task_mass_matrix")
    masses, coms, inertias = _mass_data(robot, footplate)
    J_b, J_wb, R = _body_kinematics(robot, poses, coms, footplate)
    I_f = R @ inertias[None] @ np.swapaxes(R, -1, -2)
    M = np.einsum("b,nbik,nbil->nkl", masses, J_b, J_b) + np.einsum(
        "nbik,nbij,nbjl->nkl", J_wb, I_f, J_wb
    )
    M = 0.5 * (M + np.swapaxes(M, -1, -2))
    return M[0] if single else M


def joint_mass_matrix(robot: Robot, pose: object, *, footplate: bool = False) -> np.ndarray:
    """``M_q = J^-T M_x J^-1`` ``(4, 4)`` or ``(n, 4, 4)``, kg: the mass the drives see.

    Raises:
        ValueError: ``pose`` of the wrong shape, not finite, unreachable or singular.
    """
    poses, single, J = _checked_poses(robot, pose, "joint_mass_matrix")
    M_x = task_mass_matrix(robot, poses, footplate=footplate)
    J_inv = np.linalg.inv(J)
    M = np.swapaxes(J_inv, -1, -2) @ M_x @ J_inv
    M = 0.5 * (M + np.swapaxes(M, -1, -2))
    return M[0] if single else M
