"""``CartesianReference``: a trajectory of :mod:`rehabpm.trajectories` sampled every cycle."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

from rehabpm.components._common import Finite4, Positive, pose_port
from rehabpm.rt import Component
from rehabpm.trajectories import (
    Hold,
    Sinusoid,
    Trajectory,
    TrajectoryError,
    paper_movement_1,
    paper_movement_2,
)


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


class PaperMovementSpec(BaseModel):
    """``kind = "paper_movement_1"`` or ``"paper_movement_2"``; ``parameters`` as in
    :class:`rehabpm.trajectories.PaperMovement1` / ``PaperMovement2`` (defaults there)."""

    model_config = ConfigDict(extra="forbid")
    kind: Literal["paper_movement_1", "paper_movement_2"]
    parameters: dict = {}


class CartesianReferenceProperties(BaseModel):
    model_config = ConfigDict(extra="forbid")
    trajectory: Annotated[SinusoidSpec | HoldSpec | PaperMovementSpec, Field(discriminator="kind")]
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
        geometry = self.resources["robot"].geometry
        if spec.kind in ("paper_movement_1", "paper_movement_2"):
            factory = paper_movement_1 if spec.kind == "paper_movement_1" else paper_movement_2
            try:
                self.trajectory = factory(geometry, **spec.parameters)
            except (TrajectoryError, TypeError, ValueError) as exc:
                # Refused before motion: the component stays PreOperational.
                self.error_reason = f"{spec.kind}: {exc}"
                return False
        elif spec.kind == "hold":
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
