"""The ROS 2 bridge's process: ``python -m rehabpm.ros2.sidecar CONFIG.json``.

:class:`~rehabpm.ros2.bridge.Ros2Bridge` starts it for a run. It owns the
DDS participant: it drains the tap ring ``rate_hz`` times a second and
publishes the newest state (``/joint_states``, ``/platform_pose``, ``/tf``),
publishes ``/diagnostics`` from the status block, and plans the commands it
reads (:mod:`rehabpm.ros2.commands`) into the command block. The topics and
what they carry: :mod:`rehabpm.ros2.bridge`.
"""

from __future__ import annotations

import json
import math
import sys
import time
from typing import Any

import numpy as np
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

from rehabpm.commands import plan_joint_trajectory, plan_pose_command
from rehabpm.components.recorder import column
from rehabpm.description.urdf import URDF_JOINT_NAMES, build_urdf, joint_positions, tf_transforms
from rehabpm.kinematics import (
    JOINT_NAMES,
    forward,
    inverse,
    pose_velocity,
    quaternion_from_pitch_yaw,
)
from rehabpm.robot import Robot
from rehabpm.ros2 import msgs as msg
from rehabpm.ros2.bridge import CLOSED, PUBLISHED_TOPICS, READY, Ros2Options
from rehabpm.ros2.commands import COMMAND_TOPICS, FRAME_ID, command_block, joint_waypoints, pose_of
from rehabpm.ros2.dds import latest_only_qos, participant, ros2_qos
from rehabpm.rt.shm import SharedBlock, SharedRing
from rehabpm.rt.sidecar import SidecarProcess, sidecar_main
from rehabpm.trajectories import Hold, TrajectoryError

__all__ = ["Ros2BridgeSidecar", "main"]


class Ros2BridgeSidecar(SidecarProcess):
    """Publishes the run's state and diagnostics, plans the commands it receives."""

    def __init__(self, config: dict) -> None:
        super().__init__(config)
        self.options = Ros2Options.from_dict(config["options"])
        self.network = self.options.network
        self.robot = Robot.load(config["robot"])
        self.geometry = self.robot.geometry
        self.period_s = float(config["period_s"])
        self.accepts_commands = bool(config["accepts_commands"])
        self.ring = self.attach(SharedRing, config["ring"])
        self.status = self.attach(SharedBlock, config["status"])
        self.commands = self.attach(SharedBlock, config["commands"])
        self.acks = self.attach(SharedBlock, config["acks"])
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
        self._last_state_stamp_ns = 0

    def _writers(self) -> None:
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
        hold = self.sent[0]
        home = np.asarray(hold.pose(0.0))
        plan_pose_command(self.geometry, hold, 1.0, home, period_s=self.period_s)
        q = inverse(self.geometry, home)
        plan_joint_trajectory(self.geometry, hold, 1.0, [0.5], [q], period_s=self.period_s)

    def serve(self) -> None:
        self._writers()
        if self.accepts_commands:
            self._warm_up()
        self.ring.set_flag(READY)
        self._loop()

    def report(self) -> dict:
        return {
            "network": self.network.describe(),
            "rate_hz": self.options.rate_hz,
            "published": self.counts,
            "joint_states_rate_hz": self._rate(),
            "publish_late": self.publish_late,
            "forward_failures": self.forward_failures,
            "latency_us": _percentiles(self.latencies_ns),
            "commands": {**self.command_counts, "accepted_by_deployment": self.accepts_commands},
        }

    def _rate(self) -> float:
        span = getattr(self, "_span", None)
        if span is None or span[1] <= span[0]:
            return 0.0
        return (self.counts["/joint_states"] - 1) / (span[1] - span[0])

    def _loop(self) -> None:
        period = 1.0 / self.options.rate_hz
        diag_period = 1.0 / self.options.diagnostics_rate_hz
        command_period = 1.0 / self.options.command_rate_hz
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
            if closed or not self.parent_alive():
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
        self._last_state_stamp_ns = header.stamp.sec * 10**9 + header.stamp.nanosec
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
            # With the count, the stamp of the last state published: a subscriber can
            # check that it received every state published between two diagnostics.
            values=[kv("states_published", str(self.counts["/joint_states"])),
                    kv("last_state_stamp_ns", str(self._last_state_stamp_ns)),
                    kv("rows_dropped", str(self.ring.dropped)),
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
            lead = self.options.command_lead_s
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
            self.commands.write(command_block(planned, seq, base))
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


def main(argv: list[str]) -> None:
    """The sidecar (:class:`~rehabpm.ros2.bridge.Ros2Bridge` runs it)."""
    sidecar_main(argv, Ros2BridgeSidecar)


if __name__ == "__main__":
    main(sys.argv[1:])
