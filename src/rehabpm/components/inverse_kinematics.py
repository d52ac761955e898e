"""``InverseKinematics``: pose reference -> joint reference (closed form, scalar fast path)."""

from __future__ import annotations

import numpy as np

from rehabpm.components._common import NO_DATA, joints_port, pose_port
from rehabpm.kinematics import KinematicsError, inverse, inverse_one
from rehabpm.rt import Component, Freshness


class InverseKinematics(Component):
    """``q_ref = inverse(pose_ref)``. An unreachable or invalid pose: hold the last ``q_ref``
    (no new sample) and go to RunTimeError with the reason."""

    inputs = (pose_port("pose_ref"),)
    outputs = (joints_port("q_ref", "m", "joint reference (q13, q23, q33, q42)"),)
    requires = ("robot",)

    def configure_hook(self) -> bool:
        self._geometry = self.resources["robot"].geometry
        self._in = self.input("pose_ref")
        self._read = self._in.reader()
        self._out = self.output("q_ref")
        return True

    def update_hook(self) -> None:
        fresh, pose = self._read()
        if fresh is NO_DATA:
            return
        x, z, pitch, yaw = pose.tolist()
        try:
            q = inverse_one(self._geometry, x, z, pitch, yaw)
        except KinematicsError as exc:
            self.error(str(exc))
            return
        self._out.write(q)

    def error_hook(self) -> None:
        # Leave RunTimeError by itself once the reference is reachable again.
        fresh, pose = self._in.read()
        if fresh is Freshness.NEW and np.all(np.isfinite(pose)):
            try:
                q = inverse(self._geometry, pose)
            except KinematicsError:
                return
            self._out.write(q)
            self.recover()
