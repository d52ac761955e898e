"""The robot's modules (the paper's Fig. 7), built on :mod:`rehabpm.rt`.

``REGISTRY`` maps the type names deployment files use to the classes.
"""

from rehabpm.components.actuators import ActuatorCard
from rehabpm.components.encoders import EncoderCard
from rehabpm.components.inverse_kinematics import InverseKinematics
from rehabpm.components.pid import PassivityPID
from rehabpm.components.recorder import Recorder
from rehabpm.components.reference import CartesianReference, ExternalReference, ReferenceInbox
from rehabpm.components.safety import SafetyMonitor
from rehabpm.components.velocity import VelocityEstimation

REGISTRY = {
    cls.__name__: cls
    for cls in (
        CartesianReference,
        ExternalReference,
        InverseKinematics,
        EncoderCard,
        VelocityEstimation,
        SafetyMonitor,
        PassivityPID,
        ActuatorCard,
        Recorder,
    )
}

__all__ = [
    "REGISTRY",
    "ActuatorCard",
    "CartesianReference",
    "EncoderCard",
    "ExternalReference",
    "InverseKinematics",
    "PassivityPID",
    "Recorder",
    "ReferenceInbox",
    "SafetyMonitor",
    "VelocityEstimation",
]
