"""The dynamic model of the closed chain (model layer: kinematics, robot, geometry only).

- :func:`gravity_forces`: the actuator forces that hold the platform at rest;
- :func:`inverse_dynamics`: the actuator forces for a pose, its velocity and acceleration;
- :func:`task_mass_matrix`, :func:`joint_mass_matrix`: ``M_x`` and ``M_q = J^-T M_x J^-1``;
- :class:`DynamicsModel`: the same for one sample per call, cheap enough for the 1 kHz loop.

Derivation, method and the check against the twin: ``docs/dynamics.md``.

Names are loaded when first used (PEP 562, :mod:`rehabpm.lazy`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from rehabpm.lazy import lazy_names

if TYPE_CHECKING:  # what type checkers see; at run time, __getattr__ below
    from rehabpm.dynamics.bodies import (
        GRAVITY_M_S2,
        RigidBody,
        body_transforms,
        rigid_bodies,
    )
    from rehabpm.dynamics.fast import DynamicsModel
    from rehabpm.dynamics.model import (
        gravity_forces,
        inverse_dynamics,
        joint_mass_matrix,
        task_mass_matrix,
    )

_HOMES = {
    "DynamicsModel": "rehabpm.dynamics.fast",
    "GRAVITY_M_S2": "rehabpm.dynamics.bodies",
    "RigidBody": "rehabpm.dynamics.bodies",
    "body_transforms": "rehabpm.dynamics.bodies",
    "gravity_forces": "rehabpm.dynamics.model",
    "inverse_dynamics": "rehabpm.dynamics.model",
    "joint_mass_matrix": "rehabpm.dynamics.model",
    "rigid_bodies": "rehabpm.dynamics.bodies",
    "task_mass_matrix": "rehabpm.dynamics.model",
}

__all__ = [
    "GRAVITY_M_S2",
    "DynamicsModel",
    "RigidBody",
    "body_transforms",
    "gravity_forces",
    "inverse_dynamics",
    "joint_mass_matrix",
    "rigid_bodies",
    "task_mass_matrix",
]

__getattr__, __dir__ = lazy_names(__name__, globals(), _HOMES)
