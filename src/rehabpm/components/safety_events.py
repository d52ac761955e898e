"""The safety layer's vocabulary: modes, stop reactions, fault codes, events and the homing state.

What the :class:`~rehabpm.components.safety.SafetyMonitor` reports and what
the run's summary, the recorder and the fault campaign read. Kept apart from
the monitor so that they read it without the monitor's thresholds and cycle.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

__all__ = [
    "FLIGHT_COLUMNS",
    "LOSES_HOMING",
    "REACTIONS",
    "FaultCode",
    "Homing",
    "Reaction",
    "SafetyEvent",
    "SafetyLog",
    "SafetyMode",
    "event_header",
]


class SafetyMode(IntEnum):
    RUN = 0
    PROTECTIVE_STOP = 1
    STOPPING = 2
    STOPPED = 3


class Reaction(IntEnum):
    """Stop categories (IEC 60204-1), in order of severity."""

    NONE = 0
    PROTECTIVE = 2  # category 2: hold with power on
    CONTROLLED = 3  # category 1: controlled stop, then power off and brakes
    IMMEDIATE = 4  # category 0: power off and brakes at once

    @property
    def category(self) -> int:
        return {Reaction.PROTECTIVE: 2, Reaction.CONTROLLED: 1, Reaction.IMMEDIATE: 0}.get(self, -1)


class FaultCode(IntEnum):
    EMERGENCY_STOP = 1
    SENSOR_NOT_FINITE = 2
    REFERENCE_NOT_FINITE = 3
    ENCODER_JUMP = 4
    ENCODER_FROZEN = 5
    MOTOR_RUNAWAY = 6
    STROKE_LIMIT = 7
    REFERENCE_STROKE_LIMIT = 8
    VELOCITY_LIMIT = 9
    REFERENCE_VELOCITY_LIMIT = 10
    REFERENCE_ACCELERATION_LIMIT = 11
    WORKSPACE_LIMIT = 12
    FOLLOWING_ERROR = 13
    OVERLOAD = 14
    SATURATION = 15
    STANDSTILL_VIOLATED = 16
    ENCODER_CARD = 17
    COMPONENT_FAULT = 18
    DRIVE_POWER_LOST = 19
    REFERENCE_STALE = 20
    PATIENT_FORCE_LIMIT = 21
    SPASM = 22
    RANGE_OF_MOTION = 23
    PATIENT_STOP = 24
    FORCE_SENSOR = 25
    OPERATOR_STOP = 26
    OPERATOR_LOST = 27
    LEG_UNREACHABLE = 28
    REFERENCE_UNREACHABLE = 29
    ESTIMATE_NOT_FINITE = 30


REACTIONS = {
    FaultCode.EMERGENCY_STOP: Reaction.CONTROLLED,
    FaultCode.SENSOR_NOT_FINITE: Reaction.IMMEDIATE,
    FaultCode.REFERENCE_NOT_FINITE: Reaction.PROTECTIVE,
    FaultCode.ENCODER_JUMP: Reaction.IMMEDIATE,
    FaultCode.ENCODER_FROZEN: Reaction.IMMEDIATE,
    FaultCode.MOTOR_RUNAWAY: Reaction.IMMEDIATE,
    FaultCode.STROKE_LIMIT: Reaction.CONTROLLED,
    FaultCode.REFERENCE_STROKE_LIMIT: Reaction.PROTECTIVE,
    FaultCode.VELOCITY_LIMIT: Reaction.IMMEDIATE,
    FaultCode.REFERENCE_VELOCITY_LIMIT: Reaction.PROTECTIVE,
    FaultCode.REFERENCE_ACCELERATION_LIMIT: Reaction.PROTECTIVE,
    FaultCode.WORKSPACE_LIMIT: Reaction.PROTECTIVE,
    FaultCode.FOLLOWING_ERROR: Reaction.CONTROLLED,
    FaultCode.OVERLOAD: Reaction.CONTROLLED,
    FaultCode.SATURATION: Reaction.CONTROLLED,
    FaultCode.STANDSTILL_VIOLATED: Reaction.CONTROLLED,
    FaultCode.ENCODER_CARD: Reaction.IMMEDIATE,
    FaultCode.COMPONENT_FAULT: Reaction.IMMEDIATE,
    FaultCode.DRIVE_POWER_LOST: Reaction.IMMEDIATE,
    FaultCode.REFERENCE_STALE: Reaction.PROTECTIVE,
    # The patient's safety (components/patient_safety.py): the robot is fine.
    FaultCode.PATIENT_FORCE_LIMIT: Reaction.PROTECTIVE,
    FaultCode.SPASM: Reaction.PROTECTIVE,
    FaultCode.RANGE_OF_MOTION: Reaction.PROTECTIVE,
    FaultCode.PATIENT_STOP: Reaction.CONTROLLED,
    FaultCode.FORCE_SENSOR: Reaction.CONTROLLED,
    # The operator's console (components/operator.py): the stop button is the
    # operator's e-stop; a lost operator is a robot without supervision but in order.
    FaultCode.OPERATOR_STOP: Reaction.CONTROLLED,
    FaultCode.OPERATOR_LOST: Reaction.PROTECTIVE,
    # The loop's own estimates (issue 25: no exercise ends in a component's exception).
    # The measured pose out of the leg's reach: the leg model and the platform disagree
    # (the seat or the strap moved, or the platform was pushed through its brakes), so the
    # patient's checks are blind; the robot itself is fine: a controlled stop.
    FaultCode.LEG_UNREACHABLE: Reaction.CONTROLLED,
    # A pose reference the inverse kinematics refuses: the reference is wrong, the robot is
    # fine: hold the last safe reference with power on.
    FaultCode.REFERENCE_UNREACHABLE: Reaction.PROTECTIVE,
    # The measured pose or the knee-load estimate not a number (forward kinematics that did
    # not converge): what the interaction judges on is unknown: a controlled stop.
    FaultCode.ESTIMATE_NOT_FINITE: Reaction.CONTROLLED,
}

"""The reaction to each fault (docs/safety.md says why)."""

LOSES_HOMING = {
    FaultCode.ENCODER_JUMP,
    FaultCode.ENCODER_FROZEN,
    FaultCode.ENCODER_CARD,
    FaultCode.DRIVE_POWER_LOST,
}
"""After these the joint offsets cannot be trusted: homing is required again."""


@dataclass
class Homing:
    """Whether the joint offsets are known. Incremental encoders lose them at power-off."""

    homed: bool = False
    method: str = ""

    def confirm_park_pose(self) -> None:
        """The operator confirms the robot rests at its park (home) pose."""
        self.homed = True
        self.method = "operator-confirmed park pose"

    def invalidate(self, reason: str) -> None:
        self.homed = False
        self.method = f"lost: {reason}"


def event_header(
    monotonic_ns: int | None,
    time_s: float,
    code: FaultCode,
    reaction: Reaction,
    message: str,
    flight_recorder_rows: int,
) -> dict:
    """An event's fields as ``summary.json`` and ``safety_events.json`` write them."""
    return {
        "monotonic_ns": monotonic_ns,
        "time_s": time_s,
        "code": code.name,
        "reaction": reaction.name,
        "stop_category": reaction.category,
        "message": message,
        "flight_recorder_rows": flight_recorder_rows,
    }


@dataclass
class SafetyEvent:
    monotonic_ns: int
    time_s: float
    code: FaultCode
    reaction: Reaction
    message: str
    flight_recorder: np.ndarray = field(repr=False)
    """The last second of loop data before the event: rows of ``FLIGHT_COLUMNS``."""

    def to_dict(self, *, with_data: bool = False) -> dict:
        out = event_header(
            self.monotonic_ns, self.time_s, self.code, self.reaction, self.message,
            int(self.flight_recorder.shape[0]),
        )  # fmt: skip
        if with_data:
            out["flight_recorder_columns"] = list(FLIGHT_COLUMNS)
            out["flight_recorder"] = self.flight_recorder.tolist()
        return out


FLIGHT_COLUMNS = (
    "time_s",
    *(f"q{i}" for i in range(4)),
    *(f"v{i}" for i in range(4)),
    *(f"q_ref{i}" for i in range(4)),
    *(f"u{i}" for i in range(4)),
)


class SafetyLog:
    """Events of one run (appended only on a fault: allocation there is acceptable)."""

    def __init__(self) -> None:
        self.events: list[SafetyEvent] = []
        self.reports: dict[FaultCode, str] = {}
        """What the loop's components say when they report a fault code through a fault
        port (:meth:`report`): the monitor appends it, with its numbers, to the event."""

    def report(self, code: FaultCode, message: str) -> None:
        """A component's fault ``code`` with the ``message`` that gives its numbers (the
        first one per code is kept; called once per fault, never per cycle)."""
        self.reports.setdefault(code, message)

    def to_dict(self) -> list[dict]:
        return [e.to_dict() for e in self.events]
