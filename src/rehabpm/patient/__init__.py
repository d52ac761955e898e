"""A patient's leg: the person's file, the leg's model and its kinematics (docs/patient.md).

The names below are shared by the twin, the components and the recording.
The classes and functions are loaded when first used (PEP 562), so importing
the package for its two constants loads nothing else.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from rehabpm.lazy import lazy_names

if TYPE_CHECKING:  # what type checkers see; at run time, __getattr__ below
    from rehabpm.patient.leg import (
        FootPlacement,
        LegUnreachableError,
        Seat,
        knee_load,
        knee_load_one,
        leg_angles,
        leg_angles_one,
        leg_effort_plate_wrench,
        leg_static_plate_wrench,
        pose_for,
        reachable_knee_range,
    )
    from rehabpm.patient.model import (
        JointModel,
        Patient,
        PatientFileError,
        RangeOfMotion,
        Segment,
        Spasticity,
        VoluntaryTorque,
    )

LEG_JOINT_NAMES = ("hip_flexion", "knee_flexion", "knee_rotation", "ankle_dorsiflexion")
"""The leg's joints, in this order wherever leg angles are a vector (rad)."""

KNEE_LOAD_FRAME = "shank"
"""Frame of a knee load: origin at the knee joint centre, fixed to the shank
(x anterior, y the knee's flexion axis, z along the shank towards the thigh)."""

_MODEL = "rehabpm.patient.model"
_LEG = "rehabpm.patient.leg"
_HOMES = {
    "FootPlacement": _LEG,
    "JointModel": _MODEL,
    "LegUnreachableError": _LEG,
    "Patient": _MODEL,
    "PatientFileError": _MODEL,
    "RangeOfMotion": _MODEL,
    "Seat": _LEG,
    "Segment": _MODEL,
    "Spasticity": _MODEL,
    "VoluntaryTorque": _MODEL,
    "knee_load": _LEG,
    "knee_load_one": _LEG,
    "leg_angles": _LEG,
    "leg_angles_one": _LEG,
    "leg_effort_plate_wrench": _LEG,
    "leg_static_plate_wrench": _LEG,
    "pose_for": _LEG,
    "reachable_knee_range": _LEG,
}

__all__ = [
    "KNEE_LOAD_FRAME",
    "LEG_JOINT_NAMES",
    "FootPlacement",
    "JointModel",
    "LegUnreachableError",
    "Patient",
    "PatientFileError",
    "RangeOfMotion",
    "Seat",
    "Segment",
    "Spasticity",
    "VoluntaryTorque",
    "knee_load",
    "knee_load_one",
    "leg_angles",
    "leg_angles_one",
    "leg_effort_plate_wrench",
    "leg_static_plate_wrench",
    "pose_for",
    "reachable_knee_range",
]

__getattr__, __dir__ = lazy_names(__name__, globals(), _HOMES)
