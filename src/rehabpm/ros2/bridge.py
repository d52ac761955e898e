"""The robot as a ROS 2 citizen, over DDS, with no ROS installation (``rehabpm run --ros2``).

Published (ROS 2 names and types, byte-compatible with Jazzy, :mod:`rehabpm.ros2.msgs`):

- ``/joint_states`` (sensor_msgs/JointState): all 22 joints ``q11 .. q44`` (the DH
  names); the actuated ones measured, the passive ones from the kinematics.
- ``/platform_pose`` (geometry_msgs/PoseStamped): ``forward`` of the measured
  joints, frame ``base``.
- ``/tf`` (tf2_msgs/TFMessage): every link of ``robots/<robot>.urdf`` in its URDF parent.
- ``/robot_description`` (std_msgs/String): the URDF, transient local (late
  joiners such as rviz2 get it).
- ``/diagnostics`` (diagnostic_msgs/DiagnosticArray): cycle statistics, safety
  state and events, component states, this bridge's counters.

Subscribed, when the deployment's reference is an ``ExternalReference``:

- ``/pose_command`` (geometry_msgs/PoseStamped): a target ``(x, z, pitch, yaw)``;
  a y or a roll is refused.
- ``/joint_trajectory`` (trajectory_msgs/JointTrajectory): waypoints of
  ``q13, q23, q33, q42``.

Both (:mod:`rehabpm.ros2.commands`) become a
:class:`~rehabpm.commands.SampledTrajectory` planned from
what the loop follows, ``command_lead_s`` ahead, and checked with
:func:`~rehabpm.trajectories.check_trajectory` like every internal
reference; a refused command is reported on ``/diagnostics`` (level WARN,
with the reason). Commands are read at most ``command_rate_hz`` (the newest
wins: the readers keep one sample), so a flood of commands costs the loop
nothing more than a slow stream.

Nothing here runs on the real-time thread, nor in its process: the bridge is
a sidecar process (``python -m rehabpm.ros2.sidecar``, :mod:`rehabpm.ros2.sidecar`)
that the run starts and stops; this module is the run's side. In the same
process its Python work (kinematics of every state, serialization, DDS calls)
held the GIL for milliseconds at a time and the loop's wake-up p99 went from
about 0.2 ms to 3-4 ms (docs/ros2.md). The loop
and the sidecar meet in shared memory (:mod:`rehabpm.rt.shm`):

- a ``Tap`` component offers one row per cycle to a bounded
  :class:`~rehabpm.rt.shm.SharedRing`; the sidecar drains it ``rate_hz`` times
  per second and publishes the newest row (drops of a full ring are counted);
- a status thread of the run writes the diagnostics' numbers (cycle
  statistics, safety mode and events, component states) to a
  :class:`~rehabpm.rt.shm.SharedBlock` ``diagnostics_rate_hz`` times a second;
- planned commands go the other way in a block that
  :class:`~rehabpm.ros2.commands.SharedReferenceInbox` reads for the
  ``ExternalReference`` component,
  which acknowledges what it adopted in another block.

Stamps are wall-clock time (as ROS 2 tools expect): the executor's time plus
an offset the sidecar measures.
"""

from __future__ import annotations

import json
import math
import threading
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from rehabpm.components.recorder import WIDTH, Tap, wiring
from rehabpm.components.reference import ExternalReference
from rehabpm.components.safety import safety_mode_of
from rehabpm.ros2 import msgs as msg
from rehabpm.ros2.commands import COMMAND_BYTES, SharedReferenceInbox
from rehabpm.ros2.dds import NetworkOptions
from rehabpm.rt.realtime import helper_setup
from rehabpm.rt.shm import SharedBlock, SharedRing, new_name
from rehabpm.rt.sidecar import Sidecar, SidecarError
from rehabpm.trajectories import Hold

__all__ = ["CLOSED", "PUBLISHED_TOPICS", "READY", "Ros2Bridge", "Ros2Options"]

PUBLISHED_TOPICS = {
    "/joint_states": msg.JointState,
    "/platform_pose": msg.PoseStamped,
    "/tf": msg.TFMessage,
    "/robot_description": msg.String,
    "/diagnostics": msg.DiagnosticArray,
}
READY, CLOSED = 1, 0
"""Flag bits of the tap ring: the sidecar is ready (set by it); the run is over (set by the run)."""


@dataclass(frozen=True)
class Ros2Options:
    """How the bridge publishes (docs/ros2.md)."""

    rate_hz: float = 50.0
    diagnostics_rate_hz: float = 1.0
    command_rate_hz: float = 20.0
    command_lead_s: float = 0.1
    """How far ahead of the loop's clock a command takes over (it must arrive before)."""
    startup_timeout_s: float = 30.0
    """How long the run waits for the sidecar's DDS entities before it refuses to start."""
    network: NetworkOptions = field(default_factory=NetworkOptions)

    def __post_init__(self) -> None:
        for name in ("rate_hz", "diagnostics_rate_hz", "command_rate_hz", "command_lead_s",
                     "startup_timeout_s"):  # fmt: skip
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"ros2 options: {name} must be a positive number, got {value!r}")
        if self.rate_hz > 1000.0:
            raise ValueError(f"ros2 options: rate_hz {self.rate_hz} above 1000 Hz")

    def to_dict(self) -> dict:
        """The options as JSON data (the network's domain resolved), for the sidecar;
        :meth:`from_dict` reads them back."""
        return {**asdict(self), "network": self.network.to_dict()}

    @classmethod
    def from_dict(cls, data: dict) -> Ros2Options:
        return cls(**{**data, "network": NetworkOptions.from_dict(data["network"])})


class Ros2Bridge:
    """Attach to a run (:func:`rehabpm.run.run_deployment` ``attachments``)."""

    name = "ros2"

    def __init__(self, deployment, robot, options: Ros2Options | None = None) -> None:
        self.options = options or Ros2Options()
        self.options.network.resolved_domain()  # a bad ROS_DOMAIN_ID is refused before the run
        self.robot = robot
        self.width = WIDTH
        self.tap = Tap("ros2_tap")
        self.connections = wiring(deployment, "ros2_tap", "--ros2 publishes its signals")
        self.hold_pose = [float(v) for v in robot.geometry.home_pose]
        for c in deployment.spec.component:
            if c.type == "ExternalReference" and c.properties.get("start_pose") is not None:
                self.hold_pose = [float(v) for v in c.properties["start_pose"]]
        self.ring = SharedRing(new_name("tap"), 1024, WIDTH, create=True)
        self.status = SharedBlock(new_name("status"), 1 << 16, create=True)
        self.commands = SharedBlock(new_name("cmd"), COMMAND_BYTES, create=True)
        self.acks = SharedBlock(new_name("ack"), 64, create=True)
        self.inbox = SharedReferenceInbox(self.commands, self.acks, Hold(self.hold_pose))
        self._sidecar = Sidecar("rehabpm.ros2.sidecar", "the ROS 2 bridge")
        self._stop = threading.Event()
        self._status_thread: threading.Thread | None = None

    # -- the run's attachment protocol ------------------------------------------------------

    def extras(self):
        return [self.tap], self.connections

    def resources(self) -> dict:
        return {"bridge_ring": self.ring, "reference_inbox": self.inbox}

    def start(self, executor) -> None:
        self.executor = executor
        graph = executor.graph
        accepts = any(isinstance(c, ExternalReference) for c in graph.order)
        self._write_status()
        self._sidecar.start({
            "robot": str(self.robot.source),
            "options": self.options.to_dict(),
            "ring": self.ring.spec(), "status": self.status.spec(),
            "commands": self.commands.spec(), "acks": self.acks.spec(),
            "period_s": executor.period_s, "accepts_commands": accepts,
            "hold_pose": self.hold_pose, "report": str(self._sidecar.report_path),
            "loop_cpu": getattr(executor, "cpu", None),
        })  # fmt: skip
        try:
            self._sidecar.wait_for(
                lambda: self.ring.flag(READY),
                time.monotonic() + self.options.startup_timeout_s,
                "its DDS entities",
            )
        except SidecarError:
            self.close()
            raise
        self._status_thread = threading.Thread(
            target=self._status_loop, name="rehabpm-ros2-status", daemon=True
        )
        self._status_thread.start()

    def close(self) -> None:
        """Release the shared memory (closing twice does nothing)."""
        for block in (self.ring, self.status, self.commands, self.acks):
            block.close()
        self._sidecar.close()

    def stop(self) -> dict:
        self._stop.set()
        if self._status_thread is not None:
            self._status_thread.join()
        self._write_status(final=True)
        self.ring.set_flag(CLOSED)
        report = self._sidecar.collect_report(15.0)
        report["rows_offered"] = self.ring.offered
        report["rows_dropped"] = self.ring.dropped
        report.setdefault("commands", {}).update(
            {"adopted": self.inbox.adopted, "late": self.inbox.late}
        )
        self.close()
        return report

    def _status_loop(self) -> None:
        # A helper of the loop (rt.realtime.helper_setup: it takes the GIL).
        helper_setup(
            getattr(self.executor, "priority", None), getattr(self.executor, "cpu", None)
        ).apply_scheduling()
        # First the clock's epoch, as soon as the loop has started (the sidecar stamps with it).
        while self.executor.clock.monotonic_epoch_ns is None and not self._stop.wait(0.005):
            pass
        self._write_status()
        period = 1.0 / self.options.diagnostics_rate_hz
        while not self._stop.wait(period):
            self._write_status()

    def _write_status(self, *, final: bool = False) -> None:
        """The numbers of ``/diagnostics`` (off the loop: at most a few times a second)."""
        executor = getattr(self, "executor", None)
        status: dict[str, Any] = {"final": final}
        if executor is not None:
            status["monotonic_epoch_ns"] = executor.clock.monotonic_epoch_ns
            stats = executor.statistics
            if stats is not None:
                n = min(stats.cycles, stats.capacity)
                recent = stats.compute_ns[max(0, n - 1000) : n]
                status["loop"] = {
                    "cycles": stats.cycles, "overruns": stats.overruns,
                    "max_consecutive_overruns": stats.max_consecutive_overruns,
                    "compute_p99_last_1000_us": float(np.percentile(recent, 99)) / 1e3
                    if recent.size else None,
                    "compute_max_us": stats.max_compute_ns / 1e3,
                    "period_s": executor.period_s, "clock_s": executor.clock.now_s,
                }  # fmt: skip
            mode = safety_mode_of(executor.graph.order)
            if mode is not None:
                status["safety_mode"] = mode.name
            log = executor.resources.get("safety_log")
            if log is not None:
                status["events"] = [
                    f"{e.time_s:.3f} s {e.code.name} ({e.reaction.name}): {e.message}"
                    for e in list(log.events)[-20:]
                ]
            status["components"] = {c.name: c.state.name for c in executor.graph.order}
        self.status.write(json.dumps(status).encode())
