"""``InverseKinematics``: pose reference -> joint reference (closed form, scalar fast path)."""

from __future__ import annotations

import numpy as np

from rehabpm.components._common import NO_DATA, FaultOutput, fault_port, joints_port, pose_port
from rehabpm.components.safety_events import FaultCode
from rehabpm.kinematics import InvalidInputError, KinematicsError, inverse, inverse_one
from rehabpm.rt import Component, Freshness


class InverseKinematics(Component):
    """``q_ref = inverse(pose_ref)``. An unreachable or invalid pose: hold the last ``q_ref``
    (no new sample), report ``REFERENCE_UNREACHABLE`` (``REFERENCE_NOT_FINITE`` for a value
    that is not a number) on ``fault`` for the safety monitor's ``ik_fault`` input (a
    protective stop), and go to RunTimeError with the reason."""

    inputs = (pose_port("pose_ref"),)
    outputs = (
        joints_port("q_ref", "m", "joint reference (q13, q23, q33, q42)"),
        fault_port(),
    )
    requires = ("robot",)

    def configure_hook(self) -> bool:
        self._geometry = self.resources["robot"].geometry
        self._in = self.input("pose_ref")
        self._read = self._in.reader()
        self._out = self.output("q_ref")
        self._fault = FaultOutput(self.output("fault"), self.resources.get("safety_log"))
        return True

    def start_hook(self) -> bool:
        self._fault.start()
        return True

    def update_hook(self) -> None:
        fresh, pose = self._read()
        if fresh is NO_DATA:
            return
        x, z, pitch, yaw = pose.tolist()
        try:
            q = inverse_one(self._geometry, x, z, pitch, yaw)
        except KinematicsError as exc:
            code = (
                FaultCode.REFERENCE_NOT_FINITE
                if isinstance(exc, InvalidInputError)
                else FaultCode.REFERENCE_UNREACHABLE
            )
            self._fault.report(code, str(exc))
            self.error(str(exc))
            return
        self._out.write(q)

    def error_hook(self) -> None:
        # Leave RunTimeError by itself once the reference is reachable again (the fault
        # stays reported: the monitor's stop is latched).
        fresh, pose = self._in.read()
        if fresh is Freshness.NEW and np.all(np.isfinite(pose)):
            try:
                q = inverse(self._geometry, pose)
            except KinematicsError:
                return
            self._out.write(q)
            self.recover()
