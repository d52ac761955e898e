"""The dynamic model for one sample per call: :class:`DynamicsModel`, the control loop's form.

Constructed once per robot; every method takes one pose (and its rates) as
four numbers each and returns plain Python lists. First version: it wraps the
vectorised functions of :mod:`rehabpm.dynamics.model` (correct, slow).
"""

from __future__ import annotations

import numpy as np

from rehabpm.dynamics.model import gravity_forces, inverse_dynamics, joint_mass_matrix
from rehabpm.kinematics import jacobian
from rehabpm.robot import Robot

__all__ = ["DynamicsModel"]

_VELOCITY_STEP_S = 1e-6


class DynamicsModel:
    """Inverse dynamics of one robot, one sample per call.

    Args:
        robot: the robot (geometry and bodies).
        footplate: count the boot of ``[force_sensor]`` as a body on the platform.

    Inputs are trusted (finite numbers, 4 of each); an unreachable or singular
    pose raises :class:`ValueError`. Forces are N, positive extending, in the
    order ``(q13, q23, q33, q42)``.
    """

    def __init__(self, robot: Robot, *, footplate: bool = False) -> None:
        self.robot = robot
        self.footplate = footplate

    def gravity(self, pose) -> list[float]:
        """Actuator forces (N) that hold the platform at rest at ``pose`` (m, rad)."""
        return gravity_forces(self.robot, pose, footplate=self.footplate).tolist()

    def inverse(self, pose, pose_dot, pose_ddot) -> list[float]:
        """Actuator forces (N) for a pose, its rates (m/s, rad/s) and accelerations."""
        return inverse_dynamics(
            self.robot, pose, pose_dot, pose_ddot, footplate=self.footplate
        ).tolist()

    def joint_forces(self, pose, q_dot, q_ddot) -> list[float]:
        """Actuator forces (N) for a pose and the JOINT rates ``q_dot`` (m/s), ``q_ddot`` (m/s^2).

        ``pose_dot = J^-1 q_dot``, ``pose_ddot = J^-1 (q_ddot - J_dot pose_dot)``,
        ``J = dq/dpose``.
        """
        g = self.robot.geometry
        pose = np.asarray(pose, dtype=float)
        J = jacobian(g, pose)
        pose_dot = np.linalg.solve(J, np.asarray(q_dot, dtype=float))
        h = _VELOCITY_STEP_S
        J_dot = (jacobian(g, pose + h * pose_dot) - jacobian(g, pose - h * pose_dot)) / (2 * h)
        pose_ddot = np.linalg.solve(J, np.asarray(q_ddot, dtype=float) - J_dot @ pose_dot)
        return self.inverse(pose, pose_dot, pose_ddot)

    def joint_mass_matrix(self, pose) -> list[list[float]]:
        """``M_q = J^-T M_x J^-1`` (kg), 4 rows of 4."""
        return joint_mass_matrix(self.robot, pose, footplate=self.footplate).tolist()
