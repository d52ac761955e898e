"""The robot as a ROS 2 citizen, over DDS, with no ROS installation (``rehabpm run --ros2``).

Published (ROS 2 names and types, byte-compatible with Jazzy, :mod:`.ros2_msgs`):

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

Both become a :class:`~rehabpm.trajectories.SampledTrajectory` planned from
what the loop follows, ``command_lead_s`` ahead, and checked with
:func:`~rehabpm.trajectories.check_trajectory` like every internal
reference; a refused command is reported on ``/diagnostics`` (level WARN,
with the reason). Commands are read at most ``command_rate_hz`` (the newest
wins: the readers keep one sample), so a flood of commands costs the loop
nothing more than a slow stream.

Nothing here runs on the real-time thread, nor in its process: the bridge is
a sidecar process (``python -m rehabpm.ros2.bridge``) that the run starts
and stops. In the same process its Python work (kinematics of every state,
serialization, DDS calls) held the GIL for milliseconds at a time and the
loop's wake-up p99 went from about 0.2 ms to 3-4 ms (docs/ros2.md). The loop
and the sidecar meet in shared memory (:mod:`rehabpm.rt.shm`):

- a ``Tap`` component offers one row per cycle to a bounded
  :class:`~rehabpm.rt.shm.SharedRing`; the sidecar drains it ``rate_hz`` times
  per second and publishes the newest row (drops of a full ring are counted);
- a status thread of the run writes the diagnostics' numbers (cycle
  statistics, safety mode and events, component states) to a
  :class:`~rehabpm.rt.shm.SharedBlock` ``diagnostics_rate_hz`` times a second;
- planned commands go the other way in a block that
  :class:`SharedReferenceInbox` reads for the ``ExternalReference`` component,
  which acknowledges what it adopted in another block.

Stamps are wall-clock time (as ROS 2 tools expect): the executor's time plus
an offset the sidecar measures.
"""

from __future__ import annotations

import json
import math
import sys
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rehabpm.kinematics import JOINT_NAMES, pitch_yaw_from_quaternion, quaternion_from_pitch_yaw
from rehabpm.ros2 import msgs as msg
from rehabpm.ros2.dds import NetworkOptions, latest_only_qos, participant, ros2_qos
from rehabpm.rt.realtime import helper_setup
from rehabpm.rt.shm import SharedBlock, SharedRing, new_name
from rehabpm.rt.sidecar import Sidecar, SidecarError, sidecar_main

__all__ = [
    "COMMAND_TOPICS",
    "PUBLISHED_TOPICS",
    "Ros2Bridge",
    "Ros2Options",
    "SharedReferenceInbox",
    "joint_waypoints",
    "pose_of",
]

PUBLISHED_TOPICS = {
    "/joint_states": msg.JointState,
    "/platform_pose": msg.PoseStamped,
    "/tf": msg.TFMessage,
    "/robot_description": msg.String,
    "/diagnostics": msg.DiagnosticArray,
}
COMMAND_TOPICS = {"/pose_command": msg.PoseStamped, "/joint_trajectory": msg.JointTrajectory}
FRAME_ID = "base"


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


READY, CLOSED = 1, 0
"""Flag bits of the tap ring: the sidecar is ready (set by it); the run is over (set by the run)."""
COMMAND_BYTES = 8 * (8 + 4 * 130_000)
"""Room for a planned command: 130 s of poses at 1 kHz."""
TABLES = 5
"""Command tables the loop side keeps in rotation (see :class:`SharedReferenceInbox`)."""


class SharedReferenceInbox:
    """The :class:`~rehabpm.components.reference.ReferenceInbox` contract over shared memory.

    ``pending`` turns a new command block (header ``seq, based_on, start_s,
    period_s, n`` then ``n`` poses) into a
    :class:`~rehabpm.trajectories.SampledTrajectory`; that allocation happens only
    when a command arrives. A command planned from another reference than the
    one the loop follows is never adopted (counted ``late``).
    """

    def __init__(self, commands: SharedBlock, acks: SharedBlock, hold) -> None:
        self._commands = commands
        self._acks = acks
        self._active = hold
        self._active_seq = 0
        self._pending = None
        self._adopted = 0
        self._late = 0
        # Tables read in place (no allocation in the loop), in rotation: a table is reused
        # five commands later, when it is neither followed nor anyone's "previous" (a
        # command takes over command_lead_s after it arrives; commands come at most at
        # command_rate_hz, so lead x rate + 2 = 4 tables would do).
        self._tables = [np.zeros(COMMAND_BYTES, dtype=np.uint8) for _ in range(TABLES)]
        self._next = 0
        self._write_acks()

    def _write_acks(self) -> None:
        self._acks.write(np.array([self._active_seq, self._adopted, self._late], dtype=np.int64))

    @property
    def pending(self):
        buffer = self._tables[self._next]
        if self._commands.read_new_into(buffer) is not None:
            from rehabpm.trajectories import SampledTrajectory

            self._next = (self._next + 1) % TABLES
            values = buffer.view(np.float64)
            seq, based_on, start_s, period_s, n = values[:5]
            table = SampledTrajectory.adopt(
                start_s, period_s, values[8 : 8 + 4 * int(n)].reshape(int(n), 4), self._active
            )
            table.seq, table.based_on = int(seq), int(based_on)
            if table.based_on != self._active_seq:
                table.start_s = -math.inf  # planned from another reference: never adopted
            self._pending = table
        return self._pending

    @property
    def active(self):
        return self._active

    @active.setter
    def active(self, trajectory) -> None:
        self._active = trajectory
        self._active_seq = getattr(trajectory, "seq", 0)
        self._write_acks()

    @property
    def adopted(self) -> int:
        return self._adopted

    @adopted.setter
    def adopted(self, value: int) -> None:
        self._adopted = value
        self._write_acks()

    @property
    def late(self) -> int:
        return self._late

    @late.setter
    def late(self, value: int) -> None:
        self._late = value
        self._write_acks()


class Ros2Bridge:
    """Attach to a run (:func:`rehabpm.run.run_deployment` ``attachments``)."""

    name = "ros2"

    def __init__(self, deployment, robot, options: Ros2Options | None = None) -> None:
        from rehabpm.components.recorder import WIDTH, Tap, wiring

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
        from rehabpm.trajectories import Hold

        self.inbox = SharedReferenceInbox(self.commands, self.acks, Hold(self.hold_pose))
        self._sidecar = Sidecar("rehabpm.ros2.bridge", "the ROS 2 bridge")
        self._stop = threading.Event()
        self._status_thread: threading.Thread | None = None

    # -- the run's attachment protocol ------------------------------------------------------

    def extras(self):
        return [self.tap], self.connections

    def resources(self) -> dict:
        return {"bridge_ring": self.ring, "reference_inbox": self.inbox}

    def start(self, executor) -> None:
        from rehabpm.components.reference import ExternalReference

        self.executor = executor
        graph = executor.graph
        accepts = any(isinstance(c, ExternalReference) for c in graph.order)
        self._write_status()
        self._sidecar.start({
            "robot": str(self.robot.source),
            "options": {**asdict(self.options), "network": self.options.network.describe()},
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
        killed = self._sidecar.finish(15.0)
        report = self._sidecar.read_report()
        if report is None:
            report = {"error": killed or f"the ROS 2 bridge ended without a report: "
                                         f"{self._sidecar.stderr_tail()}"}  # fmt: skip
        report["error"] = report.get("error") or killed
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
            from rehabpm.components.safety import SafetyMode, SafetyMonitor

            for c in executor.graph.order:
                if isinstance(c, SafetyMonitor) and hasattr(c, "mode"):
                    status["safety_mode"] = SafetyMode(int(c.mode)).name
            log = executor.resources.get("safety_log")
            if log is not None:
                status["events"] = [
                    f"{e.time_s:.3f} s {e.code.name} ({e.reaction.name}): {e.message}"
                    for e in list(log.events)[-20:]
                ]
            status["components"] = {c.name: c.state.name for c in executor.graph.order}
        self.status.write(json.dumps(status).encode())


# --------------------------------------------------------------------------- #
# The sidecar process
# --------------------------------------------------------------------------- #


class _Sidecar:
    def __init__(self, config: dict) -> None:
        from rehabpm.description.urdf import build_urdf
        from rehabpm.robot import Robot
        from rehabpm.trajectories import Hold

        self.config = config
        options = dict(config["options"])
        network = options.pop("network")
        self.network = NetworkOptions(
            domain_id=network["domain_id"], interface=network["interface"],
            multicast=network["multicast"], peers=tuple(network["peers"]),
        )  # fmt: skip
        self.options = options
        self.robot = Robot.load(config["robot"])
        self.geometry = self.robot.geometry
        self.period_s = float(config["period_s"])
        self.accepts_commands = bool(config["accepts_commands"])
        self.ring = SharedRing.attach(config["ring"])
        self.status = SharedBlock.attach(config["status"])
        self.commands = SharedBlock.attach(config["commands"])
        self.acks = SharedBlock.attach(config["acks"])
        self.urdf = build_urdf(self.robot)
        self.counts = {topic: 0 for topic in PUBLISHED_TOPICS}
        self.command_counts = {"received": 0, "accepted": 0, "refused": 0, "last_refusal": None}
        self.forward_failures = 0
        self.publish_late = 0
        self.latencies_ns: list[int] = []
        self.sent = {0: Hold(config["hold_pose"])}
        self.last_sent = 0
        self.acked = np.zeros(3, dtype=np.int64)  # active seq, adopted, late
        self.late_seen = 0
        self.epoch_ns: int | None = None  # CLOCK_MONOTONIC at the executor's time 0
        self.wall_minus_monotonic_ns = time.time_ns() - time.monotonic_ns()
        self.last_status: dict = {}
        self._last_row_s = -math.inf

    def _writers(self) -> None:
        from cyclonedds.pub import DataWriter
        from cyclonedds.sub import DataReader
        from cyclonedds.topic import Topic

        dp = participant(self.network)
        self.writers = {}
        for topic, cls in PUBLISHED_TOPICS.items():
            qos = ros2_qos(100) if topic == "/tf" else ros2_qos()
            if topic == "/robot_description":
                qos = ros2_qos(1, transient_local=True)
            self.writers[topic] = DataWriter(
                dp, Topic(dp, msg.dds_topic(topic), cls, qos=qos), qos=qos
            )
        self.readers = {}
        for topic, cls in COMMAND_TOPICS.items():
            qos = latest_only_qos()
            self.readers[topic] = DataReader(
                dp, Topic(dp, msg.dds_topic(topic), cls, qos=qos), qos=qos
            )
        self.writers["/robot_description"].write(msg.String(data=self.urdf))
        self.counts["/robot_description"] += 1

    def _warm_up(self) -> None:
        """Plan one command of each kind before the run: the first call imports and
        compiles (about 0.4 s), which would otherwise stall publishing mid-run."""
        from rehabpm.kinematics import inverse
        from rehabpm.trajectories import plan_joint_trajectory, plan_pose_command

        hold = self.sent[0]
        home = np.asarray(hold.pose(0.0))
        plan_pose_command(self.geometry, hold, 1.0, home, period_s=self.period_s)
        q = inverse(self.geometry, home)
        plan_joint_trajectory(self.geometry, hold, 1.0, [0.5], [q], period_s=self.period_s)

    def run(self) -> None:
        error = None
        try:
            self._writers()
            if self.accepts_commands:
                self._warm_up()
            self.ring.set_flag(READY)
            self._loop()
        except BaseException as exc:  # reported to the run
            error = f"{type(exc).__name__}: {exc}"
        report = {
            "error": error,
            "network": self.network.describe(),
            "rate_hz": self.options["rate_hz"],
            "published": self.counts,
            "joint_states_rate_hz": self._rate(),
            "publish_late": self.publish_late,
            "forward_failures": self.forward_failures,
            "latency_us": _percentiles(self.latencies_ns),
            "sidecar_affinity": getattr(self, "affinity", None),
            "commands": {**self.command_counts, "accepted_by_deployment": self.accepts_commands},
        }
        Path(self.config["report"]).write_text(json.dumps(report))
        for block in (self.ring, self.status, self.commands, self.acks):
            block.close()

    def _rate(self) -> float:
        span = getattr(self, "_span", None)
        if span is None or span[1] <= span[0]:
            return 0.0
        return (self.counts["/joint_states"] - 1) / (span[1] - span[0])

    def _loop(self) -> None:
        period = 1.0 / self.options["rate_hz"]
        diag_period = 1.0 / self.options["diagnostics_rate_hz"]
        command_period = 1.0 / self.options["command_rate_hz"]
        next_t = next_diag = next_command = time.monotonic()
        while True:
            closed = self.ring.flag(CLOSED)
            now = time.monotonic()
            if now >= next_t or closed:
                rows = self.ring.drain()
                if rows.shape[0]:
                    self._publish_state(rows[-1], time.monotonic())
                next_t += period
                if time.monotonic() > next_t + 5 * period:
                    # Far behind (the machine stalled us): give up those slots, count them.
                    self.publish_late += 1
                    next_t = time.monotonic()
            raw = self.status.read_new()
            if raw is not None:
                self.last_status = json.loads(raw)
                if self.last_status.get("monotonic_epoch_ns") is not None:
                    self.epoch_ns = int(self.last_status["monotonic_epoch_ns"])
            if now >= next_diag or closed:
                self._publish_diagnostics()
                next_diag += diag_period
            if now >= next_command and not closed:
                self._take_commands()
                next_command = now + command_period
            if closed or not self.parent.alive():
                return
            time.sleep(max(min(next_t, next_diag, next_command) - time.monotonic(), 0.0005))

    def _exec_now(self) -> float:
        """The loop's executor time now (its clock is CLOCK_MONOTONIC from an epoch)."""
        return (time.monotonic_ns() - (self.epoch_ns or 0)) / 1e9

    def _stamp(self, t_s: float) -> msg.Time:
        return msg.time_from_ns(
            self.wall_minus_monotonic_ns + (self.epoch_ns or 0) + round(t_s * 1e9)
        )

    def _publish_state(self, row: np.ndarray, received: float) -> None:
        from rehabpm.components.recorder import column
        from rehabpm.description.urdf import URDF_JOINT_NAMES, joint_positions, tf_transforms
        from rehabpm.kinematics import forward, pose_velocity

        t_row = float(row[0])
        if t_row <= self._last_row_s or self.epoch_ns is None:
            return  # nothing new (catching up), or the loop's clock is not known yet
        self._last_row_s = t_row
        q, v, guess = row[column("q")], row[column("v")], row[column("pose_ref")]
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(guess))):
            return
        result = forward(self.geometry, q, guess=guess)
        if not result.converged:
            self.forward_failures += 1
            return
        pose = np.asarray(result.pose, dtype=float)
        header = msg.Header(stamp=self._stamp(t_row), frame_id=FRAME_ID)
        _, positions = joint_positions(self.geometry, pose)
        velocities = np.zeros_like(positions)
        if np.all(np.isfinite(v)):
            h = 1e-6
            pose_dot = np.asarray(pose_velocity(self.geometry, pose, v), dtype=float)
            _, ahead = joint_positions(self.geometry, pose + h * pose_dot)
            velocities = (ahead - positions) / h
        actuated = [URDF_JOINT_NAMES.index(n) for n in JOINT_NAMES]
        positions[actuated] = q
        velocities[actuated] = v
        self.writers["/joint_states"].write(msg.JointState(
            header=header, name=list(URDF_JOINT_NAMES), position=positions.tolist(),
            velocity=velocities.tolist(),
        ))  # fmt: skip
        qx, qy, qz, qw = quaternion_from_pitch_yaw(float(pose[2]), float(pose[3]))
        self.writers["/platform_pose"].write(msg.PoseStamped(header=header, pose=msg.Pose(
            position=msg.Point(x=float(pose[0]), y=0.0, z=float(pose[1])),
            orientation=msg.Quaternion(x=qx, y=qy, z=qz, w=qw),
        )))  # fmt: skip
        transforms = [
            msg.TransformStamped(
                header=msg.Header(stamp=header.stamp, frame_id=parent), child_frame_id=child,
                transform=msg.Transform(
                    translation=msg.Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                    rotation=msg.Quaternion(x=float(r[0]), y=float(r[1]), z=float(r[2]),
                                            w=float(r[3])),
                ),
            )
            for parent, child, p, r in tf_transforms(self.geometry, pose)
        ]  # fmt: skip
        self.writers["/tf"].write(msg.TFMessage(transforms=transforms))
        for topic in ("/joint_states", "/platform_pose", "/tf"):
            self.counts[topic] += 1
        done = time.monotonic()
        # Latency of the bridge: from the loop's cycle to the last write of this state.
        self.latencies_ns.append(round((self._exec_now() - t_row) * 1e9))
        span = getattr(self, "_span", None)
        self._span = (done, done) if span is None else (span[0], done)

    def diagnostics(self) -> list[msg.DiagnosticStatus]:
        kv = msg.KeyValue
        status = self.last_status
        hardware = f"rehabpm_{self.robot.name}"
        out = []
        loop = status.get("loop")
        if loop:
            out.append(msg.DiagnosticStatus(
                level=msg.DIAGNOSTIC_OK if loop["overruns"] == 0 else msg.DIAGNOSTIC_WARN,
                name="rehabpm: control loop", hardware_id=hardware,
                message=f"{loop['cycles']} cycles, {loop['overruns']} overruns",
                values=[kv(k, json.dumps(v)) for k, v in loop.items()],
            ))  # fmt: skip
        mode = status.get("safety_mode")
        if mode is not None:
            events = status.get("events", [])
            level = {"RUN": msg.DIAGNOSTIC_OK, "PROTECTIVE_STOP": msg.DIAGNOSTIC_WARN}.get(
                mode, msg.DIAGNOSTIC_ERROR
            )
            out.append(msg.DiagnosticStatus(
                level=level, name="rehabpm: safety", hardware_id=hardware,
                message=mode if not events else f"{mode}: {events[-1]}",
                values=[kv("mode", mode), kv("events", str(len(events))),
                        *(kv(f"event{i}", e) for i, e in enumerate(events))],
            ))  # fmt: skip
        components = status.get("components")
        if components:
            bad = [n for n, s in components.items() if s not in ("RUNNING", "STOPPED")]
            out.append(msg.DiagnosticStatus(
                level=msg.DIAGNOSTIC_ERROR if bad else msg.DIAGNOSTIC_OK,
                name="rehabpm: components", hardware_id=hardware,
                message="all running" if not bad else f"not running: {', '.join(bad)}",
                values=[kv(n, s) for n, s in components.items()],
            ))  # fmt: skip
        c = self.command_counts
        out.append(msg.DiagnosticStatus(
            level=msg.DIAGNOSTIC_WARN if self.ring.dropped else msg.DIAGNOSTIC_OK,
            name="rehabpm: ros2 bridge", hardware_id=hardware,
            message=f"{self.counts['/joint_states']} states published",
            values=[kv("rows_dropped", str(self.ring.dropped)),
                    kv("publish_late", str(self.publish_late)),
                    *(kv(f"commands_{k}", str(c[k])) for k in ("received", "accepted", "refused")),
                    kv("commands_adopted", str(int(self.acked[1]))),
                    kv("commands_late", str(int(self.acked[2]))),
                    kv("last_refusal", c["last_refusal"] or "")],
        ))  # fmt: skip
        return out

    def _publish_diagnostics(self, extra: list | None = None) -> None:
        header = msg.Header(stamp=self._stamp(self._exec_now()), frame_id="")
        statuses = [*(extra or []), *self.diagnostics()]
        self.writers["/diagnostics"].write(msg.DiagnosticArray(header=header, status=statuses))
        self.counts["/diagnostics"] += 1

    # -- commands ---------------------------------------------------------------------------

    def _read_acks(self) -> None:
        raw = self.acks.read_new()
        if raw is not None:
            self.acked = np.frombuffer(raw, dtype=np.int64).copy()

    def _take_commands(self) -> None:
        self._read_acks()
        for topic, reader in self.readers.items():
            samples = [s for s in reader.take(N=8) if isinstance(s, COMMAND_TOPICS[topic])]
            if not samples:
                continue
            self.command_counts["received"] += len(samples)
            self._command(topic, samples[-1])

    def _command(self, topic: str, message: Any) -> None:
        from rehabpm.trajectories import TrajectoryError, plan_joint_trajectory, plan_pose_command

        try:
            if not self.accepts_commands:
                raise ValueError(
                    "this deployment's reference is internal (no ExternalReference): "
                    "commands are not accepted"
                )
            if self.epoch_ns is None:
                raise ValueError("the loop's clock is not known yet (it has not started)")
            # Plan from what the loop follows: the last command if it was adopted (or is
            # still in flight), else the one before.
            active = int(self.acked[0])
            if int(self.acked[2]) > self.late_seen:
                self.late_seen = int(self.acked[2])
                self.last_sent = active
            base = self.last_sent
            current = self.sent[base]
            lead = self.options["command_lead_s"]
            start_s = self._exec_now() + lead
            if topic == "/pose_command":
                planned = plan_pose_command(
                    self.geometry, current, start_s, pose_of(message), period_s=self.period_s
                )
            else:
                times, q = joint_waypoints(message)
                planned = plan_joint_trajectory(
                    self.geometry, current, start_s, times, q, period_s=self.period_s
                )
            if self._exec_now() > start_s - 0.25 * lead:
                raise ValueError(f"planning took longer than command_lead_s = {lead} s")
            seq = max(self.sent) + 1
            header = np.array([seq, base, planned.start_s, planned.period_s,
                               planned.poses.shape[0], 0, 0, 0], dtype=np.float64)  # fmt: skip
            self.commands.write(np.concatenate([header, planned.poses.ravel()]))
            planned.seq, planned.based_on = seq, base
            self.sent = {k: t for k, t in self.sent.items() if k in (active, base)}
            self.sent[seq] = planned
            self.last_sent = seq
            self.command_counts["accepted"] += 1
        except (ValueError, TrajectoryError) as exc:
            self.command_counts["refused"] += 1
            reason = f"{topic}: refused: {exc}"
            self.command_counts["last_refusal"] = reason
            self._publish_diagnostics([msg.DiagnosticStatus(
                level=msg.DIAGNOSTIC_WARN, name="rehabpm: command refused",
                hardware_id=f"rehabpm_{self.robot.name}", message=reason,
            )])  # fmt: skip


def _percentiles(samples_ns: list[int]) -> dict | None:
    if not samples_ns:
        return None
    us = np.asarray(samples_ns, dtype=float) / 1e3
    return {"median": float(np.median(us)), "p99": float(np.percentile(us, 99)),
            "max": float(us.max()), "samples": int(us.size)}  # fmt: skip


def pose_of(message: msg.PoseStamped) -> np.ndarray:
    """``(x, z, pitch, yaw)`` of a PoseStamped in frame ``base``; y and roll are refused."""

    if message.header.frame_id not in ("", FRAME_ID):
        raise ValueError(
            f"pose command in frame {message.header.frame_id!r}: only {FRAME_ID!r} is accepted"
        )
    p, o = message.pose.position, message.pose.orientation
    values = (p.x, p.y, p.z, o.x, o.y, o.z, o.w)
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"pose command has non-finite values: {values}")
    if abs(p.y) > 1e-6:
        raise ValueError(f"pose command has y = {p.y} m: the platform cannot move along Y_f")
    pitch, yaw = pitch_yaw_from_quaternion(o.x, o.y, o.z, o.w)
    return np.array([p.x, p.z, pitch, yaw])


def joint_waypoints(message: msg.JointTrajectory) -> tuple[np.ndarray, np.ndarray]:
    """``(times_s (n,), q (n, 4))`` of a JointTrajectory of the actuated joints."""
    names = list(message.joint_names)
    actuated = ["q13", "q23", "q33", "q42"]
    if sorted(names) != sorted(actuated):
        raise ValueError(f"joint trajectory names {names}: expected the actuated {actuated}")
    if not message.points:
        raise ValueError("joint trajectory has no points")
    order = [names.index(n) for n in actuated]
    times, q = [], []
    for k, point in enumerate(message.points):
        if len(point.positions) != 4:
            raise ValueError(f"joint trajectory point {k}: {len(point.positions)} positions, not 4")
        d = point.time_from_start
        times.append(d.sec + d.nanosec * 1e-9)
        q.append([point.positions[i] for i in order])
    return np.array(times), np.array(q)


def main(argv: list[str]) -> None:
    """The sidecar: ``python -m rehabpm.ros2.bridge CONFIG.json`` (:class:`Ros2Bridge` runs it)."""
    sidecar_main(argv, _Sidecar)


if __name__ == "__main__":
    main(sys.argv[1:])
