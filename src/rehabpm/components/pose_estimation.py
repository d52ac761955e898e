"""``PoseEstimation``: the platform's measured pose, from the measured joints.

``pose = forward(q)`` by Newton from the previous cycle's pose (one or two
iterations in a loop that moves by micrometres per cycle), starting from the
robot's home pose (where the counters were zeroed). The interaction
components (force sensing, the patient's safety, the knee-load estimate) use
it: they need where the footplate *is*, not where it was asked to be.

A sample that does not converge holds the last pose, reports
``ESTIMATE_NOT_FINITE`` on ``fault`` (the safety monitor's ``pose_fault``: a
controlled stop, since what the interaction judges on is unknown) and goes to
RunTimeError; non-finite joints hold it too, with no report of its own (the
safety monitor judges the joints themselves: ``SENSOR_NOT_FINITE``).
"""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict

from rehabpm.components._common import NO_DATA, FaultOutput, fault_port, joints_port, pose_port
from rehabpm.components.safety_events import FaultCode
from rehabpm.kinematics import forward_one
from rehabpm.rt import Component
from rehabpm.schema import Finite4

TOLERANCE_M = 1e-10
"""Leg-length residual at which a cycle's solve stops, m (the encoders resolve 20 um)."""


class PoseEstimationProperties(BaseModel):
    model_config = ConfigDict(extra="forbid")
    start_pose: Finite4 | None = None
    """The first guess; default: the robot's home pose."""


class PoseEstimation(Component):
    inputs = (joints_port("q", "m"),)
    outputs = (pose_port("pose", "measured platform pose (x, z, pitch, yaw)"), fault_port())
    Properties = PoseEstimationProperties
    requires = ("robot",)

    def configure_hook(self) -> bool:
        geometry = self.resources["robot"].geometry
        self._geometry = geometry
        start = self.properties.start_pose
        self._start = list(geometry.home_pose if start is None else start)
        self._read = self.input("q").reader()
        self._out = self.output("pose")
        self._fault = FaultOutput(self.output("fault"), self.resources.get("safety_log"))
        return True

    def start_hook(self) -> bool:
        self._pose = list(self._start)
        self._q_last = None
        self._fault.start()
        return True

    def _solve(self, q: list[float]) -> str | None:
        """The pose of ``q`` into ``self._pose`` and the port; the reason if not."""
        if q == self._q_last:
            self._out.write(self._pose)  # the same counts: the same pose (no solve at rest)
            return None
        if not math.isfinite(sum(q)):
            return f"non-finite joints {q}; pose held"
        pose = forward_one(self._geometry, q, self._pose, TOLERANCE_M)
        if pose is None or not math.isfinite(sum(pose)):
            reason = f"forward kinematics did not converge at q = {q}; pose held"
            self._fault.report(FaultCode.ESTIMATE_NOT_FINITE, f"{self.name}: {reason}")
            return reason
        self._pose = list(pose)
        self._q_last = q
        self._out.write(self._pose)
        return None

    def update_hook(self) -> None:
        fresh, q = self._read()
        if fresh is NO_DATA:
            return
        reason = self._solve(q.tolist())
        if reason is not None:
            self.error(reason)

    def error_hook(self) -> None:
        # Leave RunTimeError by itself once the joints give a pose again.
        fresh, q = self._read()
        if fresh is not NO_DATA and self._solve(q.tolist()) is None:
            self.recover()
