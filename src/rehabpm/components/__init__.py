"""The robot's modules (the paper's Fig. 7), built on :mod:`rehabpm.rt`.

``REGISTRY`` maps the type names deployment files use to the classes.

Names are loaded when first used (PEP 562): the recorder's process, which
needs the row layout of :mod:`.recorder` and the vocabulary of
:mod:`.safety_events`, does not load every component.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from rehabpm.lazy import lazy_names

if TYPE_CHECKING:  # what type checkers see; at run time, __getattr__ below
    from rehabpm.components.actuators import ActuatorCard
    from rehabpm.components.admittance import Admittance, InteractionMode
    from rehabpm.components.encoders import EncoderCard
    from rehabpm.components.exercise_reference import ExerciseReference
    from rehabpm.components.force_sensing import ForceSensing
    from rehabpm.components.inverse_kinematics import InverseKinematics
    from rehabpm.components.knee_load import KneeLoad
    from rehabpm.components.model_based import (
        ComputedTorque,
        IterativeLearning,
        LinearAlgebraController,
        PDGravity,
    )
    from rehabpm.components.operator import OperatorLink
    from rehabpm.components.patient_safety import PatientSafety
    from rehabpm.components.pid import PassivityPID
    from rehabpm.components.pose_estimation import PoseEstimation
    from rehabpm.components.recorder import Recorder
    from rehabpm.components.reference import (
        CartesianReference,
        ExternalReference,
        ReferenceInbox,
    )
    from rehabpm.components.safety import SafetyMonitor
    from rehabpm.components.velocity import VelocityEstimation

    REGISTRY: dict[str, type]

_HOMES = {
    "ActuatorCard": "rehabpm.components.actuators",
    "Admittance": "rehabpm.components.admittance",
    "CartesianReference": "rehabpm.components.reference",
    "ComputedTorque": "rehabpm.components.model_based",
    "EncoderCard": "rehabpm.components.encoders",
    "ExerciseReference": "rehabpm.components.exercise_reference",
    "ExternalReference": "rehabpm.components.reference",
    "ForceSensing": "rehabpm.components.force_sensing",
    "InteractionMode": "rehabpm.components.admittance",
    "InverseKinematics": "rehabpm.components.inverse_kinematics",
    "IterativeLearning": "rehabpm.components.model_based",
    "KneeLoad": "rehabpm.components.knee_load",
    "LinearAlgebraController": "rehabpm.components.model_based",
    "OperatorLink": "rehabpm.components.operator",
    "PassivityPID": "rehabpm.components.pid",
    "PDGravity": "rehabpm.components.model_based",
    "PatientSafety": "rehabpm.components.patient_safety",
    "PoseEstimation": "rehabpm.components.pose_estimation",
    "Recorder": "rehabpm.components.recorder",
    "ReferenceInbox": "rehabpm.components.reference",
    "SafetyMonitor": "rehabpm.components.safety",
    "VelocityEstimation": "rehabpm.components.velocity",
}
_REGISTERED = (
    "CartesianReference",
    "ExternalReference",
    "InverseKinematics",
    "EncoderCard",
    "VelocityEstimation",
    "SafetyMonitor",
    "PassivityPID",
    "ActuatorCard",
    "Recorder",
    "ForceSensing",
    "Admittance",
    "ExerciseReference",
    "PatientSafety",
    "PoseEstimation",
    "KneeLoad",
    "OperatorLink",
    "PDGravity",
    "ComputedTorque",
    "LinearAlgebraController",
    "IterativeLearning",
)

__all__ = [
    "REGISTRY",
    "ActuatorCard",
    "Admittance",
    "CartesianReference",
    "ComputedTorque",
    "EncoderCard",
    "ExerciseReference",
    "ExternalReference",
    "ForceSensing",
    "InteractionMode",
    "InverseKinematics",
    "IterativeLearning",
    "KneeLoad",
    "LinearAlgebraController",
    "OperatorLink",
    "PDGravity",
    "PassivityPID",
    "PatientSafety",
    "PoseEstimation",
    "Recorder",
    "ReferenceInbox",
    "SafetyMonitor",
    "VelocityEstimation",
]


def _registry() -> dict[str, type]:
    return {cls.__name__: cls for cls in (__getattr__(n) for n in _REGISTERED)}


__getattr__, __dir__ = lazy_names(__name__, globals(), _HOMES, {"REGISTRY": _registry})
