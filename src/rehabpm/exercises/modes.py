"""The interaction modes and their defaults (docs/interaction.md, "Modes").

Admittance sets are the UPV lab's (shared/design/INTERACTION.md): the
"active" set (transparent: no stiffness) and the "stiff" set. Force and
torque limits per mode are this project's assumptions, stated in the docs:
below what the brakes and the drives hold with a leg on the platform, and
below loads a knee after surgery is usually allowed in rehabilitation.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

__all__ = [
    "ACTIVE_SET",
    "DEFAULT_ROBOT",
    "LIMITS",
    "STIFF_SET",
    "AdmittanceSet",
    "Limits",
    "Mode",
]

DEFAULT_ROBOT = "upv_lab_config1"
"""The robot an exercise runs on when none is named (``rehabpm exercise run``,
:func:`~rehabpm.exercises.run_exercise`; the bundled programs name it too): the lab's
configuration 1, on which every exercise runs in every mode with every bundled patient
(``tests/test_exercises_matrix.py``). The paper's geometry refuses most exercises with a
leg on it: its brakes and its limb 4 cannot take even a weak push (docs/interaction.md)."""


class Mode(StrEnum):
    """How the robot meets the patient (``--mode``)."""

    PASSIVE = "passive"
    """Position: the robot moves the leg (continuous passive motion); reverse on load."""
    ACTIVE_ASSISTED = "active_assisted"
    """Admittance around the moving reference, with assistance as needed."""
    ACTIVE = "active"
    """Transparent admittance: the patient moves the robot."""
    RESISTIVE = "resistive"
    """Admittance with added damping or stiffness, or a constant opposing force."""
    ISOMETRIC = "isometric"
    """Hold the pose; measure the effort and the knee's moment."""


@dataclass(frozen=True)
class AdmittanceSet:
    """Per task axis ``(x, z, pitch, yaw)``: kg (kg m^2), N s/m (N m s/rad), N/m (N m/rad)."""

    mass: tuple[float, float, float, float]
    damping: tuple[float, float, float, float]
    stiffness: tuple[float, float, float, float]

    def to_dict(self) -> dict:
        return {
            "mass": list(self.mass),
            "damping": list(self.damping),
            "stiffness": list(self.stiffness),
        }


ACTIVE_SET = AdmittanceSet(
    mass=(200.0, 200.0, 5.0, 1000.0),
    damping=(894.0, 894.0, 22.35, 4470.0),
    stiffness=(0.0, 0.0, 0.0, 0.0),
)
"""The lab's set for active (transparent) exercises."""

STIFF_SET = AdmittanceSet(
    mass=(100.0, 100.0, 10.0, 10.0),
    damping=(447.0, 447.0, 44.7, 44.7),
    stiffness=(500.0, 500.0, 50.0, 50.0),
)
"""The lab's other real set, about critically damped (d = 2 sqrt(k m))."""


@dataclass(frozen=True)
class Limits:
    """The interaction's limits: the norm of the force (N) and of the moment (N m)."""

    force_n: float
    torque_nm: float

    def to_dict(self) -> dict:
        return {"force_n": self.force_n, "torque_nm": self.torque_nm}


LIMITS = {
    Mode.PASSIVE: Limits(force_n=150.0, torque_nm=15.0),
    Mode.ACTIVE_ASSISTED: Limits(force_n=150.0, torque_nm=15.0),
    Mode.ACTIVE: Limits(force_n=200.0, torque_nm=20.0),
    Mode.RESISTIVE: Limits(force_n=250.0, torque_nm=25.0),
    Mode.ISOMETRIC: Limits(force_n=250.0, torque_nm=25.0),
}
"""Interaction limits per mode (assumed; docs/interaction.md)."""
