"""Inverse dynamics of the closed chain, by virtual power (Lagrange-d'Alembert), vectorised.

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

The arithmetic is :func:`rehabpm.dynamics.fast.chain_forces`, every body's
velocity and acceleration in closed form, here on numpy arrays of samples
(the same code :class:`rehabpm.dynamics.DynamicsModel` runs on floats): one
derivation. These functions add the checks at the boundary (shapes, finite
values, reachable and non-singular poses). Against MuJoCo's inverse dynamics
of the same bodies the forces agree to about 1e-9 of the force
(``tests/test_dynamics.py``); against numerical differentiation of the body
poses ``T_f_b(pose)`` (:func:`rehabpm.dynamics.body_transforms`) to about
1e-11 (``tests/test_dynamics_fast.py``).
"""

from __future__ import annotations

import weakref

import numpy as np

from rehabpm.dynamics.bodies import GRAVITY_M_S2
from rehabpm.dynamics.fast import NUMPY_FUNCTIONS, ChainConstants, chain_forces
from rehabpm.kinematics import Status, inverse, jacobian
from rehabpm.robot import Robot

__all__ = [
    "gravity_forces",
    "inverse_dynamics",
    "joint_mass_matrix",
    "task_mass_matrix",
]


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
    status = inverse(robot.geometry, poses).status  # the batch path: poses is (n, 4)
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


_CONSTANTS: weakref.WeakKeyDictionary[Robot, dict[bool, ChainConstants]] = (
    weakref.WeakKeyDictionary()
)
"""A cache, not state: a :class:`Robot` is immutable (frozen, compared by identity) and the
constants are a function of it; building them costs about 0.6 ms, more than a small batch."""


def _chain_constants(robot: Robot, footplate: bool) -> ChainConstants:
    per_robot = _CONSTANTS.setdefault(robot, {})
    if footplate not in per_robot:
        per_robot[footplate] = ChainConstants.of(robot, footplate=footplate)
    return per_robot[footplate]


def _chain(
    robot: Robot, poses: np.ndarray, rates, accelerations, *, footplate: bool, g: float
) -> tuple[np.ndarray, np.ndarray]:
    """``f`` and ``Q`` ``(n, 4)`` of :func:`chain_forces` at checked poses ``(n, 4)``.

    ``rates`` and ``accelerations``: ``(n, 4)`` arrays or 4-sequences of floats (or ``None``).
    """
    chain = _chain_constants(robot, footplate)
    columns = (lambda a: a) if not isinstance(rates, np.ndarray) else (lambda a: tuple(a.T))
    f, Q, _, _ = chain_forces(
        chain, *poses.T,
        None if rates is None else columns(rates),
        None if accelerations is None else columns(accelerations),
        joint_rates=False, g=g, functions=NUMPY_FUNCTIONS,
    )  # fmt: skip
    n = poses.shape[0]
    return (
        np.stack([np.broadcast_to(v, (n,)) for v in f], axis=-1),
        np.stack([np.broadcast_to(v, (n,)) for v in Q], axis=-1),
    )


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
    poses, single, _ = _checked_poses(robot, pose, "gravity_forces")
    forces, _ = _chain(robot, poses, None, None, footplate=footplate, g=GRAVITY_M_S2)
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
    poses, single, _ = _checked_poses(robot, pose, "inverse_dynamics")
    n = poses.shape[0]
    velocities, _ = _samples(pose_dot, "inverse_dynamics: pose_dot", n)
    accelerations, _ = _samples(pose_ddot, "inverse_dynamics: pose_ddot", n)
    forces, _ = _chain(robot, poses, velocities, accelerations, footplate=footplate, g=GRAVITY_M_S2)
    return forces[0] if single else forces


def task_mass_matrix(robot: Robot, pose: object, *, footplate: bool = False) -> np.ndarray:
    """``M_x`` ``(4, 4)`` or ``(n, 4, 4)``: kinetic energy ``1/2 pose_dot^T M_x pose_dot``.

    ``M_x = sum_b m_b J_b^T J_b + J_wb^T I_b J_wb`` (kg, kg m, kg m^2 by block): its
    column ``k`` is the generalised force ``Q`` of the unit acceleration ``e_k`` at rest
    without gravity (symmetrised: the columns agree to rounding).

    Raises:
        ValueError: ``pose`` of the wrong shape, not finite, unreachable or singular.
    """
    poses, single, _ = _checked_poses(robot, pose, "task_mass_matrix")
    zero = (0.0, 0.0, 0.0, 0.0)
    M = np.stack(
        [
            _chain(robot, poses, zero, unit, footplate=footplate, g=0.0)[1]
            for unit in np.eye(4).tolist()
        ],
        axis=-1,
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
