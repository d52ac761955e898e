"""``CartesianReference``: a trajectory of :mod:`rehabpm.trajectories` sampled every cycle."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

from rehabpm.components._common import pose_port
from rehabpm.rt import Component
from rehabpm.schema import Finite4, NonNegative, Positive
from rehabpm.trajectories import (
    Hold,
    Sinusoid,
    Trajectory,
    TrajectoryError,
    paper_movement_1,
    paper_movement_2,
    rows_trajectory,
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


class RowsSpec(BaseModel):
    """``kind = "rows"``: poses from a file of rows ``x z pitch yaw`` (a path, or the name of
    a bundled one in ``trajectories/``), one every ``period_s``, smoothed over ``smoothing_s``
    (:class:`rehabpm.trajectories.SampledRows`)."""

    model_config = ConfigDict(extra="forbid")
    kind: Literal["rows"]
    file: str
    period_s: Positive = 0.01
    smoothing_s: NonNegative = 0.2


class CartesianReferenceProperties(BaseModel):
    model_config = ConfigDict(extra="forbid")
    trajectory: Annotated[
        SinusoidSpec | HoldSpec | PaperMovementSpec | RowsSpec, Field(discriminator="kind")
    ]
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
        elif spec.kind == "rows":
            try:
                self.trajectory = rows_trajectory(
                    geometry, spec.file, period_s=spec.period_s, smoothing_s=spec.smoothing_s
                )
            except (TrajectoryError, OSError, ValueError) as exc:
                self.error_reason = f"rows: {exc}"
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


class ReferenceInbox:
    """Hand-over of references planned off the loop to :class:`ExternalReference`.

    The planner (e.g. the ROS 2 bridge's thread) builds a
    :class:`~rehabpm.commands.SampledTrajectory` that starts from what the
    loop follows (``active``) at a time a little ahead, checks it, and stores it
    in ``pending`` (one attribute store: atomic under the GIL). The loop adopts
    it if it is still ahead of the clock, else counts it ``late``. Nothing waits.
    """

    def __init__(self) -> None:
        self.pending = None
        self.active = None
        """What the loop follows (set by the loop; the planner starts from it)."""
        self.adopted = 0
        self.late = 0


class ExternalReferenceProperties(BaseModel):
    model_config = ConfigDict(extra="forbid")
    start_pose: Finite4 | None = None
    """Where the reference holds until a command arrives; default: the robot's home pose."""


class ExternalReference(Component):
    """Outputs ``pose_ref(t)``: holds ``start_pose`` until references arrive in the inbox.

    Every reference it adopts was planned from its own output and checked
    (limits, singularities, joint speed and acceleration) before it reached the
    inbox, and equals the previous one up to its start time: adopting it never
    makes a step.
    """

    outputs = (pose_port("pose_ref", "reference pose (x, z, pitch, yaw)"),)
    Properties = ExternalReferenceProperties
    requires = ("clock", "robot", "reference_inbox")

    def configure_hook(self) -> bool:
        p = self.properties
        geometry = self.resources["robot"].geometry
        self.trajectory = Hold(p.start_pose if p.start_pose is not None else geometry.home_pose)
        self._inbox: ReferenceInbox = self.resources["reference_inbox"]
        self._inbox.active = self.trajectory
        self._seen = None
        self._attached = False
        self._clock = self.resources["clock"]
        self._out = self.output("pose_ref")
        return True

    def update_hook(self) -> None:
        now = self._clock.now_s
        inbox = self._inbox
        pending = inbox.pending
        if pending is not None and pending is not self._seen:
            self._seen = pending
            if now <= pending.start_s:
                self.trajectory = pending
                inbox.active = pending
                inbox.adopted += 1
                self._attached = True
            else:
                inbox.late += 1
        if self._attached and now >= self.trajectory.start_s:
            self.trajectory.detach(now)  # what came before is past: let it go
            self._attached = False
        self._out.write(self.trajectory.pose(now))
