"""Static actuator forces: what the drives (or the brakes) must hold at a pose.

At rest the actuator forces ``f`` ``(4,)`` (N, positive extending) balance
gravity and any load on the platform. By virtual work, for every virtual
displacement ``d pose``::

    f . dq  =  dV - Q_ext . d pose,    dq = J d pose
    =>  J^T f = grad V(pose) - Q_ext

with ``V`` the potential energy of every moving body (the robot file's
inertia; the footplate of ``[force_sensor]`` when asked) and ``Q_ext`` the
generalised force of a wrench on the platform. ``grad V`` is a central
difference of ``V`` (the bodies and their frames are
:mod:`rehabpm.dynamics.bodies`, the DH frames the twin's bodies use), ``J`` is
:func:`rehabpm.kinematics.jacobian`. :func:`rehabpm.dynamics.gravity_forces`
gets the same forces from the bodies' Jacobians instead.

The brakes hold :attr:`rehabpm.robot.Drives.brake_holding_force_n` per
joint: :func:`brake_margin` says whether a stop that engages them keeps the
platform where it is.
"""

from __future__ import annotations

import numpy as np

from rehabpm.dynamics.bodies import GRAVITY_M_S2, body_transforms, rigid_bodies
from rehabpm.kinematics import jacobian
from rehabpm.robot import Robot

__all__ = ["GRAVITY_M_S2", "brake_margin", "generalised_force", "holding_forces"]

_STEP = 1e-6
"""Central-difference step of ``grad V``, m and rad."""


def _potential(robot: Robot, poses: np.ndarray, footplate: bool) -> np.ndarray:
    """``V`` (J) of every moving body at poses ``(n, 4)`` (limits not checked)."""
    bodies = rigid_bodies(robot, footplate=footplate)
    T = body_transforms(robot, poses, footplate=footplate)
    V = np.zeros(poses.shape[0])
    for b, body in enumerate(bodies):
        V += body.mass_kg * (T[:, b, 2, :3] @ body.com_b_m + T[:, b, 2, 3])
    return GRAVITY_M_S2 * V


def generalised_force(
    pose: np.ndarray, force_f_n: np.ndarray, moment_f_nm: np.ndarray, point_f_m: np.ndarray
) -> np.ndarray:
    """``Q`` ``(..., 4)``: the generalised force on ``(x, z, pitch, yaw)`` of a wrench on the
    platform (force, and moment about ``point_f_m``, all in ``{f}``).

    ``pitch`` turns the platform about ``Y_f`` and ``yaw`` about ``R_f_m(pitch) e_z``
    (``R_f_m = Ry(pitch) Rz(yaw)``), both through ``O_m``.
    """
    pose = np.asarray(pose, dtype=float)
    F = np.asarray(force_f_n, dtype=float)
    r = np.asarray(point_f_m, dtype=float) - np.stack(
        [pose[..., 0], np.zeros_like(pose[..., 0]), pose[..., 1]], axis=-1
    )
    moment_at_origin = np.cross(r, F) + np.asarray(moment_f_nm, dtype=float)
    yaw_axis = np.stack(
        [np.sin(pose[..., 2]), np.zeros_like(pose[..., 2]), np.cos(pose[..., 2])], axis=-1
    )
    return np.stack(
        [
            F[..., 0],
            F[..., 2],
            moment_at_origin[..., 1],
            np.sum(yaw_axis * moment_at_origin, axis=-1),
        ],
        axis=-1,
    )


def holding_forces(
    robot: Robot,
    pose: object,
    *,
    footplate: bool = True,
    load_f: np.ndarray | None = None,
) -> np.ndarray:
    """Actuator forces ``(..., 4)`` (N, positive extending) that hold the robot at rest.

    Args:
        pose: ``(4,)`` or ``(n, 4)`` poses.
        footplate: count the footplate of ``[force_sensor]`` (if the robot has one).
        load_f: ``(..., 9)`` a wrench on the platform per pose: force ``(3,)``,
            moment ``(3,)`` about a point, the point ``(3,)``, all in ``{f}``
            (e.g. the patient's leg resting on the footplate).

    Raises:
        ValueError: poses not finite, or ``load_f`` of the wrong shape.
        rehabpm.kinematics.KinematicsError: a pose is singular (``J`` not invertible).
    """
    poses = np.atleast_2d(np.asarray(pose, dtype=float))
    single = np.ndim(pose) == 1
    if poses.shape[-1] != 4 or poses.ndim != 2 or not np.all(np.isfinite(poses)):
        raise ValueError(f"holding_forces: pose must be finite (4,) or (n, 4), got {poses.shape}")
    grad = np.empty_like(poses)
    for k in range(4):
        step = np.zeros(4)
        step[k] = _STEP
        grad[:, k] = (
            _potential(robot, poses + step, footplate) - _potential(robot, poses - step, footplate)
        ) / (2.0 * _STEP)
    if load_f is not None:
        load = np.atleast_2d(np.asarray(load_f, dtype=float))
        if load.shape != (poses.shape[0], 9) or not np.all(np.isfinite(load)):
            raise ValueError(
                f"holding_forces: load_f must be finite ({poses.shape[0]}, 9), got {load.shape}"
            )
        grad -= generalised_force(poses, load[:, :3], load[:, 3:6], load[:, 6:9])
    J = jacobian(robot.geometry, poses)
    forces = np.linalg.solve(np.swapaxes(J, -1, -2), grad[..., None])[..., 0]
    return forces[0] if single else forces


def brake_margin(robot: Robot, forces_n: np.ndarray) -> np.ndarray:
    """``holding force - |f|`` per joint (N, ``(..., 4)``): negative where the brakes slip."""
    return robot.drives.brake_holding_force_n - np.abs(np.asarray(forces_n, dtype=float))
