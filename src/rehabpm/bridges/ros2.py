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

Nothing here runs on the real-time thread. A ``Tap`` component offers one row
per cycle to a bounded :class:`~rehabpm.rt.handoff.SnapshotRing`; this
bridge's thread drains it ``rate_hz`` times per second and publishes the
newest row (drops of a full ring are counted). Stamps are wall-clock time (as
ROS 2 tools expect): the executor's time plus the offset measured at start.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rehabpm.bridges import ros2_msgs as msg
from rehabpm.bridges.dds import NetworkOptions, latest_only_qos, participant, ros2_qos
from rehabpm.rt.handoff import SnapshotRing

__all__ = ["COMMAND_TOPICS", "PUBLISHED_TOPICS", "Ros2Bridge", "Ros2Options"]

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
    command_lead_s: float = 0.05
    """How far ahead of the loop's clock a command takes over (it must arrive before)."""
    network: NetworkOptions = field(default_factory=NetworkOptions)

    def __post_init__(self) -> None:
        for name in ("rate_hz", "diagnostics_rate_hz", "command_rate_hz", "command_lead_s"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"ros2 options: {name} must be a positive number, got {value!r}")
        if self.rate_hz > 1000.0:
            raise ValueError(f"ros2 options: rate_hz {self.rate_hz} above 1000 Hz")


class Ros2Bridge:
    """Attach to a run (:func:`rehabpm.experiments.runner.run_deployment` ``attachments``)."""

    name = "ros2"

    def __init__(self, deployment, robot, options: Ros2Options | None = None) -> None:
        from rehabpm.components.recorder import SIGNALS, WIDTH, Tap
        from rehabpm.components.reference import ReferenceInbox
        from rehabpm.rt import ConnectionSpec, DeploymentError

        self.options = options or Ros2Options()
        self.robot = robot
        self.geometry = robot.geometry
        wiring = deployment.extra.get("recording")
        if not isinstance(wiring, dict) or set(wiring) != set(SIGNALS):
            raise DeploymentError(
                f"{deployment.source}: --ros2 publishes the signals of [recording], which must "
                f"map each of {list(SIGNALS)} to an output 'component.port' (got {wiring!r})"
            )
        self.ring = SnapshotRing(1024, WIDTH)
        self.tap = Tap("ros2_tap")
        self.connections = [ConnectionSpec(src, f"ros2_tap.{sig}") for sig, src in wiring.items()]
        self.inbox = ReferenceInbox()
        self.counts = {topic: 0 for topic in PUBLISHED_TOPICS}
        self.commands = {"received": 0, "accepted": 0, "refused": 0, "last_refusal": None}
        self.forward_failures = 0
        self.publish_late = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error_text: str | None = None

    # -- the run's attachment protocol ------------------------------------------------------

    def extras(self):
        return [self.tap], self.connections

    def resources(self) -> dict:
        return {"bridge_ring": self.ring, "reference_inbox": self.inbox}

    def start(self, executor) -> None:
        from cyclonedds.core import Policy, Qos
        from cyclonedds.pub import DataWriter
        from cyclonedds.sub import DataReader
        from cyclonedds.topic import Topic

        from rehabpm.bridges.urdf import build_urdf
        from rehabpm.components.reference import ExternalReference
        from rehabpm.components.safety import SafetyMonitor

        self.executor = executor
        self.clock = executor.clock
        self.period_s = executor.period_s
        graph = executor.graph
        self.accepts_commands = any(isinstance(c, ExternalReference) for c in graph.order)
        self.safety = next((c for c in graph.order if isinstance(c, SafetyMonitor)), None)
        self.safety_log = executor.resources.get("safety_log")
        dp = participant(self.options.network)
        qos = ros2_qos()
        self.writers = {}
        for topic, cls in PUBLISHED_TOPICS.items():
            topic_qos = qos
            if topic == "/robot_description":
                topic_qos = Qos(
                    Policy.Reliability.Reliable(0), Policy.Durability.TransientLocal,
                    Policy.History.KeepLast(1),
                    Policy.DataRepresentation(use_cdrv0_representation=True),
                )  # fmt: skip
            if topic == "/tf":
                topic_qos = ros2_qos(100)  # tf2's listener profile
            t = Topic(dp, msg.dds_topic(topic), cls, qos=topic_qos)
            self.writers[topic] = DataWriter(dp, t, qos=topic_qos)
        self.readers = {
            topic: DataReader(
                dp,
                Topic(dp, msg.dds_topic(topic), cls, qos=latest_only_qos()),
                qos=latest_only_qos(),
            )
            for topic, cls in COMMAND_TOPICS.items()
        }
        self.urdf = build_urdf(self.robot)
        self.writers["/robot_description"].write(msg.String(data=self.urdf))
        self.counts["/robot_description"] += 1
        self._wall_offset_ns = time.time_ns() - round(self.clock.now_s * 1e9)
        self._started_wall = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="rehabpm-ros2", daemon=True)
        self._thread.start()

    def stop(self) -> dict:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        wall = max(time.monotonic() - self._started_wall, 1e-9) if self._thread else 0.0
        return {
            "error": self.error_text,
            "network": self.options.network.describe(),
            "rate_hz": self.options.rate_hz,
            "published": dict(self.counts),
            "joint_states_rate_hz": self.counts["/joint_states"] / wall if wall else 0.0,
            "publish_late": self.publish_late,
            "rows_offered": self.ring.offered,
            "rows_dropped": self.ring.dropped,
            "forward_failures": self.forward_failures,
            "commands": {**self.commands, "adopted": self.inbox.adopted, "late": self.inbox.late,
                         "accepted_by_deployment": self.accepts_commands},
        }  # fmt: skip

    # -- the bridge's thread ----------------------------------------------------------------

    def _run(self) -> None:
        period = 1.0 / self.options.rate_hz
        diag_every = max(round(self.options.rate_hz / self.options.diagnostics_rate_hz), 1)
        command_every = 1.0 / self.options.command_rate_hz
        next_t = time.monotonic()
        next_command = next_t
        k = 0
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                if now < next_t:
                    self._stop.wait(next_t - now)
                    continue
                rows = self.ring.drain()
                if rows.shape[0]:
                    self._publish_state(rows[-1])
                if k % diag_every == 0:
                    self._publish_diagnostics()
                if now >= next_command:
                    self._take_commands()
                    next_command = now + command_every
                k += 1
                next_t += period
                if time.monotonic() > next_t + period:
                    # More than a period behind: count it, and keep the rate from now on.
                    self.publish_late += 1
                    next_t = time.monotonic()
        except BaseException as exc:  # reported by stop(); the loop is not affected
            self.error_text = f"{type(exc).__name__}: {exc}"

    def _stamp(self, t_s: float) -> msg.Time:
        return msg.time_from_ns(self._wall_offset_ns + round(t_s * 1e9))

    def _publish_state(self, row: np.ndarray) -> None:
        from rehabpm.bridges.recording import pose_quaternion
        from rehabpm.bridges.urdf import JOINT_NAMES, joint_positions, tf_transforms
        from rehabpm.components.recorder import column
        from rehabpm.kinematics import forward, pose_velocity

        q = row[column("q")]
        v = row[column("v")]
        guess = row[column("pose_ref")]
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(guess))):
            return
        result = forward(self.geometry, q, guess=guess)
        if not result.converged:
            self.forward_failures += 1
            return
        pose = np.asarray(result.pose, dtype=float)
        header = msg.Header(stamp=self._stamp(float(row[0])), frame_id=FRAME_ID)
        _, positions = joint_positions(self.geometry, pose)
        velocities = np.zeros_like(positions)
        if np.all(np.isfinite(v)):
            h = 1e-6
            pose_dot = np.asarray(pose_velocity(self.geometry, pose, v), dtype=float)
            _, ahead = joint_positions(self.geometry, pose + h * pose_dot)
            velocities = (ahead - positions) / h
        actuated = [JOINT_NAMES.index(n) for n in ("q13", "q23", "q33", "q42")]
        positions[actuated] = q
        velocities[actuated] = v
        self.writers["/joint_states"].write(msg.JointState(
            header=header, name=list(JOINT_NAMES), position=positions.tolist(),
            velocity=velocities.tolist(),
        ))  # fmt: skip
        self.counts["/joint_states"] += 1
        qx, qy, qz, qw = pose_quaternion(float(pose[2]), float(pose[3]))
        self.writers["/platform_pose"].write(msg.PoseStamped(header=header, pose=msg.Pose(
            position=msg.Point(x=float(pose[0]), y=0.0, z=float(pose[1])),
            orientation=msg.Quaternion(x=qx, y=qy, z=qz, w=qw),
        )))  # fmt: skip
        self.counts["/platform_pose"] += 1
        transforms = []
        for parent, child, p, quat in tf_transforms(self.geometry, pose):
            transforms.append(msg.TransformStamped(
                header=msg.Header(stamp=header.stamp, frame_id=parent), child_frame_id=child,
                transform=msg.Transform(
                    translation=msg.Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                    rotation=msg.Quaternion(x=float(quat[0]), y=float(quat[1]),
                                            z=float(quat[2]), w=float(quat[3])),
                ),
            ))  # fmt: skip
        self.writers["/tf"].write(msg.TFMessage(transforms=transforms))
        self.counts["/tf"] += 1

    def diagnostics(self) -> list[msg.DiagnosticStatus]:
        """The statuses published on ``/diagnostics`` (also used by the tests)."""
        kv = msg.KeyValue
        statuses = []
        stats = self.executor.statistics
        hardware = f"rehabpm_{self.robot.name}"
        if stats is not None:
            n = stats.cycles
            recent = stats.compute_ns[
                max(0, min(n, stats.capacity) - 1000) : min(n, stats.capacity)
            ]
            p99 = float(np.percentile(recent, 99)) / 1e3 if recent.size else float("nan")
            level = msg.DIAGNOSTIC_OK if stats.overruns == 0 else msg.DIAGNOSTIC_WARN
            statuses.append(msg.DiagnosticStatus(
                level=level, name="rehabpm: control loop", hardware_id=hardware,
                message=f"{n} cycles, {stats.overruns} overruns",
                values=[kv("cycles", str(n)), kv("period_s", repr(self.period_s)),
                        kv("overruns", str(stats.overruns)),
                        kv("max_consecutive_overruns", str(stats.max_consecutive_overruns)),
                        kv("compute_p99_last_1000_us", f"{p99:.1f}"),
                        kv("compute_max_us", f"{stats.max_compute_ns / 1e3:.1f}"),
                        kv("clock_s", f"{self.clock.now_s:.3f}")],
            ))  # fmt: skip
        if self.safety is not None and hasattr(self.safety, "mode"):
            from rehabpm.components.safety import SafetyMode

            mode = SafetyMode(int(self.safety.mode))
            events = self.safety_log.events if self.safety_log is not None else []
            levels = {
                SafetyMode.RUN: msg.DIAGNOSTIC_OK,
                SafetyMode.PROTECTIVE_STOP: msg.DIAGNOSTIC_WARN,
            }
            level = levels.get(mode, msg.DIAGNOSTIC_ERROR)
            last = events[-1] if events else None
            statuses.append(msg.DiagnosticStatus(
                level=level, name="rehabpm: safety", hardware_id=hardware,
                message=mode.name if last is None else f"{mode.name}: {last.code.name}: "
                                                       f"{last.message}",
                values=[kv("mode", mode.name), kv("events", str(len(events))),
                        *(kv(f"event{i}", f"{e.time_s:.3f} s {e.code.name} "
                                          f"({e.reaction.name})") for i, e in enumerate(events))],
            ))  # fmt: skip
        states = {c.name: c.state.name for c in self.executor.graph.order}
        bad = [n for n, s in states.items() if s not in ("RUNNING", "STOPPED")]
        statuses.append(msg.DiagnosticStatus(
            level=msg.DIAGNOSTIC_ERROR if bad else msg.DIAGNOSTIC_OK,
            name="rehabpm: components", hardware_id=hardware,
            message="all running" if not bad else f"not running: {', '.join(bad)}",
            values=[kv(n, s) for n, s in states.items()],
        ))  # fmt: skip
        refused = self.commands["last_refusal"]
        statuses.append(msg.DiagnosticStatus(
            level=msg.DIAGNOSTIC_WARN if self.ring.dropped else msg.DIAGNOSTIC_OK,
            name="rehabpm: ros2 bridge", hardware_id=hardware,
            message=f"{self.counts['/joint_states']} states published",
            values=[kv("rows_dropped", str(self.ring.dropped)),
                    kv("publish_late", str(self.publish_late)),
                    kv("commands_received", str(self.commands["received"])),
                    kv("commands_accepted", str(self.commands["accepted"])),
                    kv("commands_refused", str(self.commands["refused"])),
                    kv("commands_adopted", str(self.inbox.adopted)),
                    kv("commands_late", str(self.inbox.late)),
                    kv("last_refusal", refused or "")],
        ))  # fmt: skip
        return statuses

    def _publish_diagnostics(self, extra: list | None = None) -> None:
        header = msg.Header(stamp=self._stamp(self.clock.now_s), frame_id="")
        statuses = [*(extra or []), *self.diagnostics()]
        self.writers["/diagnostics"].write(msg.DiagnosticArray(header=header, status=statuses))
        self.counts["/diagnostics"] += 1

    # -- commands ---------------------------------------------------------------------------

    def _take_commands(self) -> None:
        for topic, reader in self.readers.items():
            samples = [s for s in reader.take(N=8) if isinstance(s, COMMAND_TOPICS[topic])]
            if not samples:
                continue
            self.commands["received"] += len(samples)
            self._command(topic, samples[-1])

    def _command(self, topic: str, message: Any) -> None:
        from rehabpm.trajectories import TrajectoryError, plan_joint_trajectory, plan_pose_command

        try:
            if not self.accepts_commands:
                raise ValueError(
                    "this deployment's reference is internal (no ExternalReference): "
                    "commands are not accepted"
                )
            start_s = self.clock.now_s + self.options.command_lead_s
            current = self.inbox.active
            if topic == "/pose_command":
                target = pose_of(message)
                planned = plan_pose_command(
                    self.geometry, current, start_s, target, period_s=self.period_s
                )
            else:
                times, q = joint_waypoints(message)
                planned = plan_joint_trajectory(
                    self.geometry, current, start_s, times, q, period_s=self.period_s
                )
            if self.clock.now_s > start_s:
                raise ValueError(
                    f"planning took longer than command_lead_s = {self.options.command_lead_s} s"
                )
            self.inbox.pending = planned
            self.commands["accepted"] += 1
        except (ValueError, TrajectoryError) as exc:
            self.commands["refused"] += 1
            reason = f"{topic}: refused: {exc}"
            self.commands["last_refusal"] = reason
            self._publish_diagnostics([msg.DiagnosticStatus(
                level=msg.DIAGNOSTIC_WARN, name="rehabpm: command refused",
                hardware_id=f"rehabpm_{self.robot.name}", message=reason,
            )])  # fmt: skip


def pose_of(message: msg.PoseStamped) -> np.ndarray:
    """``(x, z, pitch, yaw)`` of a PoseStamped in frame ``base``; y and roll are refused."""
    from rehabpm.trajectories import pitch_yaw_from_quaternion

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
