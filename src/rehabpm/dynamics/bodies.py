"""The moving rigid bodies of the robot file, and where they are at a pose.

One list of bodies (mass, centre of mass and inertia in the body frame) and one
function for their frames ``T_f_body``: the statics (potential energy) and the
dynamics (inertial forces) both read them, so both use exactly the bodies the
twin builds (:mod:`rehabpm.description.mjcf`):

- UPS limb ``i``: the lower body (motor and screw housing) in DH frame ``{2}``,
  the rod in ``{3}`` (table 1);
- the RPU limb: the lower body in ``{1}``, the rod in ``{2}`` with its data
  given with z along the leg (``z_1``, i.e. axes ``R2^T`` in ``{2}``, as the
  MJCF's ``inertial quat``);
- the platform in ``{m}``; with ``footplate``, the boot of ``[force_sensor]``
  rigidly on the platform (its data in ``{s}``).

The MJCF's universal-joint crosses (1 g, :data:`rehabpm.description.mjcf.CROSS_MASS_KG`)
are not in the robot file and not here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rehabpm.kinematics import inverse_full, limb_frames, rotation_f_m
from rehabpm.kinematics.limbs import RPU_DH, dh_row_at_zero
from rehabpm.robot import BodyInertia, Robot

__all__ = ["GRAVITY_M_S2", "RigidBody", "body_transforms", "rigid_bodies"]

GRAVITY_M_S2 = 9.81
"""Gravity along ``-Z_f``, m/s^2: the one value the twin (``description/mjcf.py``), the
statics, the dynamics and the leg use."""


@dataclass(frozen=True)
class RigidBody:
    """One moving body.

    Attributes:
        name: the MJCF body's name.
        mass_kg: its mass.
        com_b_m: ``(3,)`` centre of mass in the body frame.
        inertia_b_kg_m2: ``(3, 3)`` inertia tensor about the centre of mass, body-frame axes.
    """

    name: str
    mass_kg: float
    com_b_m: np.ndarray
    inertia_b_kg_m2: np.ndarray


def _body(name: str, data: BodyInertia, R_b_data: np.ndarray | None = None) -> RigidBody:
    """A body whose data are given in axes ``R_b_data`` of the body frame (identity if None)."""
    R = np.eye(3) if R_b_data is None else R_b_data
    return RigidBody(
        name=name,
        mass_kg=float(data.mass_kg),
        com_b_m=R @ np.asarray(data.com_m, dtype=float),
        inertia_b_kg_m2=R @ np.diag(np.asarray(data.inertia_kg_m2, dtype=float)) @ R.T,
    )


def rigid_bodies(robot: Robot, *, footplate: bool = False) -> tuple[RigidBody, ...]:
    """The moving bodies, in the order of :func:`body_transforms`' second axis.

    ``footplate`` adds the boot of ``[force_sensor]`` (ignored when the robot has none).
    """
    inertia = robot.inertia
    bodies = [_body(f"ups{i + 1}_body", inertia.ups_body[i]) for i in range(3)]
    bodies += [_body(f"ups{i + 1}_rod", inertia.ups_rod) for i in range(3)]
    bodies.append(_body("rpu_body", inertia.rpu_body))
    R2, _ = dh_row_at_zero(RPU_DH[1])
    bodies.append(_body("rpu_rod", inertia.rpu_rod, R2.T))
    bodies.append(_body("platform", inertia.platform))
    sensor = robot.force_sensor
    if footplate and sensor is not None:
        R_m_s = np.asarray(sensor.mount_rotation, dtype=float)
        bodies.append(
            RigidBody(
                name="footplate",
                mass_kg=float(sensor.footplate_mass_kg),
                com_b_m=np.asarray(sensor.mount_position_m, dtype=float)
                + R_m_s @ np.asarray(sensor.footplate_com_m, dtype=float),
                inertia_b_kg_m2=R_m_s @ np.diag(sensor.footplate_inertia_kg_m2) @ R_m_s.T,
            )
        )
    return tuple(bodies)


def body_transforms(robot: Robot, poses: np.ndarray, *, footplate: bool = False) -> np.ndarray:
    """``T_f_body`` ``(n, n_bodies, 4, 4)`` of :func:`rigid_bodies` at poses ``(n, 4)``.

    Limits are not checked (callers check the poses they are given; this is also
    evaluated at finite-difference neighbours). The footplate's frame is ``{m}``.
    """
    joints = inverse_full(robot.geometry, poses, check_limits=False)
    frames = limb_frames(robot.geometry, joints)
    n = poses.shape[0]
    with_plate = footplate and robot.force_sensor is not None
    T = np.empty((n, 10 if with_plate else 9, 4, 4))
    T[:, 0:3] = frames.ups[:, :, 2]
    T[:, 3:6] = frames.ups[:, :, 3]
    T[:, 6] = frames.rpu[:, 1]
    T[:, 7] = frames.rpu[:, 2]
    T_f_m = np.zeros((n, 4, 4))
    T_f_m[:, :3, :3] = rotation_f_m(poses[:, 2], poses[:, 3])
    T_f_m[:, 0, 3] = poses[:, 0]
    T_f_m[:, 2, 3] = poses[:, 1]
    T_f_m[:, 3, 3] = 1.0
    T[:, 8] = T_f_m
    if with_plate:
        T[:, 9] = T_f_m
    return T
