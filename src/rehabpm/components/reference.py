"""``CartesianReference``: a trajectory of :mod:`rehabpm.trajectories` sampled every cycle."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

from rehabpm.components._common import Finite4, Positive, pose_port
from rehabpm.rt import Component
from rehabpm.trajectories import Hold, Sinusoid, Trajectory


class SinusoidSpec(BaseModel):
    model_config = ConfigDict(extra="forbid")
    kind: Literal["sinusoid"]
    center: Finite4
    amplitude: Finite4
    frequency_hz: Finite4
    phase_rad: Finite4 = [0.0, 0.0, 0.0, 0.0]
    ramp_s: Positive = 1.0


class HoldSpec(BaseModel):
    model_config = ConfigDict(extra="forbid")
    kind: Literal["hold"]


class CartesianReferenceProperties(BaseModel):
    model_config = ConfigDict(extra="forbid")
    trajectory: Annotated[SinusoidSpec | HoldSpec, Field(discriminator="kind")]
    start_pose: Finite4 | None = None
    """Where the trajectory starts; default: the robot's home pose."""


class CartesianReference(Component):
    """Outputs ``pose_ref(t)``, ``t`` the executor's clock since start."""

    outputs = (pose_port("pose_ref", "reference pose (x, z, pitch, yaw)"),)
    Properties = CartesianReferenceProperties
    requires = ("clock", "robot")

    def configure_hook(self) -> bool:
        p = self.properties
        start = (
            p.start_pose if p.start_pose is not None else self.resources["robot"].geometry.home_pose
        )
        spec = p.trajectory
        self.trajectory: Trajectory
        if spec.kind == "hold":
            self.trajectory = Hold(start)
        else:
            self.trajectory = Sinusoid(
                start=start, center=spec.center, amplitude=spec.amplitude,
                frequency_hz=spec.frequency_hz, phase_rad=spec.phase_rad, ramp_s=spec.ramp_s,
            )  # fmt: skip
        self._clock = self.resources["clock"]
        self._out = self.output("pose_ref")
        return True

    def start_hook(self) -> bool:
        self._t0 = self._clock.now_s
        return True

    def update_hook(self) -> None:
        self._out.write(self.trajectory.pose(self._clock.now_s - self._t0))
