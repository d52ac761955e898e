"""The dynamic model of the closed chain (model layer: kinematics, robot, geometry only).

- :func:`gravity_forces`: the actuator forces that hold the platform at rest;
- :func:`inverse_dynamics`: the actuator forces for a pose, its velocity and acceleration;
- :func:`task_mass_matrix`, :func:`joint_mass_matrix`: ``M_x`` and ``M_q = J^-T M_x J^-1``.

Derivation, method and the check against the twin: ``docs/dynamics.md``.
"""

from rehabpm.dynamics.bodies import GRAVITY_M_S2, RigidBody, body_transforms, rigid_bodies
from rehabpm.dynamics.model import (
    gravity_forces,
    inverse_dynamics,
    joint_mass_matrix,
    task_mass_matrix,
)

__all__ = [
    "GRAVITY_M_S2",
    "RigidBody",
    "body_transforms",
    "gravity_forces",
    "inverse_dynamics",
    "joint_mass_matrix",
    "rigid_bodies",
    "task_mass_matrix",
]
