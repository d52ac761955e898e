"""The recorder's writer: drains the loop's hand-off on its own thread into a ROS 2 bag.

The :class:`~rehabpm.components.recorder.Recorder` component offers one row
per cycle to a :class:`~rehabpm.rt.handoff.SnapshotRing`; :class:`RecordingWriter`
drains it every ``poll_s`` on a background thread and writes ROS 2 messages
(:mod:`rehabpm.bridges.mcap`), stamped with the executor's clock:

| topic | type | content |
|---|---|---|
| ``/joint_states`` | sensor_msgs/msg/JointState | position: measured; velocity: estimated |
| ``/joint_reference`` | sensor_msgs/msg/JointState | position: q_d |
| ``/joint_command`` | sensor_msgs/msg/JointState | effort: control action (V) |
| ``/twin/joint_states`` | sensor_msgs/msg/JointState | the twin's truth; effort: current (A) |
| ``/pose_reference`` | geometry_msgs/msg/PoseStamped | the reference pose |
| ``/pose_measured`` | geometry_msgs/msg/PoseStamped | ``forward`` of the measured joints |
| ``/safety/events`` | std_msgs/msg/String | each safety event as JSON, with its flight recorder |

A safety event is written just before the row of the cycle it happened in,
so the bag stays in time order.

Poses are in frame ``base`` (the fixed frame ``{f}``); the orientation is the
quaternion of ``R_f_m = Ry(pitch) Rz(yaw)``. ``forward`` runs here, off the
loop, batched over each drained block with the reference poses as guesses.
"""

from __future__ import annotations

import json
import math
import threading
from pathlib import Path

import numpy as np

from rehabpm.bridges.mcap import Ros2BagWriter, joint_state, pose_stamped, typestore
from rehabpm.components.recorder import WIDTH, column
from rehabpm.kinematics import forward

__all__ = ["FRAME_ID", "JOINT_NAMES", "TOPICS", "RecordingWriter", "pose_quaternion"]

JOINT_NAMES = ("q13", "q23", "q33", "q42")
FRAME_ID = "base"
TOPICS = {
    "/joint_states": "sensor_msgs/msg/JointState",
    "/joint_reference": "sensor_msgs/msg/JointState",
    "/joint_command": "sensor_msgs/msg/JointState",
    "/twin/joint_states": "sensor_msgs/msg/JointState",
    "/pose_reference": "geometry_msgs/msg/PoseStamped",
    "/pose_measured": "geometry_msgs/msg/PoseStamped",
    "/safety/events": "std_msgs/msg/String",
}


def pose_quaternion(pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """``(x, y, z, w)`` of ``Ry(pitch) Rz(yaw)``."""
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (sp * sy, sp * cy, cp * sy, cp * cy)


class RecordingWriter:
    """Background writer of the recorder's rows into a rosbag2 (MCAP) directory."""

    def __init__(
        self,
        directory: str | Path,
        ring,
        geometry,
        *,
        poll_s: float = 0.02,
        segment_duration_s: float = 1.0,
        events=None,
    ) -> None:
        if ring.width != WIDTH:
            raise ValueError(f"recording: the ring is {ring.width} wide, rows are {WIDTH}")
        self.directory = Path(directory)
        self.ring = ring
        self.geometry = geometry
        self.poll_s = poll_s
        self.segment_duration_s = segment_duration_s
        self.rows_written = 0
        self.events = events
        """Anything with a growing ``events`` list of safety events (``SafetyLog``), or None."""
        self.events_written = 0
        self.forward_failures = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self.error_text: str | None = None
        """Set (once) if writing failed; the loop's recorder then stops the run."""
        self._bag: Ros2BagWriter | None = None

    def start(self) -> None:
        self._bag = Ros2BagWriter(
            self.directory, TOPICS, segment_duration_s=self.segment_duration_s
        )
        self._thread = threading.Thread(target=self._run, name="rehabpm-recorder", daemon=True)
        self._thread.start()

    def stop(self) -> dict:
        """Write what is left, close the bag; returns the counts."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        return {
            "error": self.error_text,
            "rows_written": self.rows_written,
            "safety_events_written": self.events_written,
            "rows_dropped": self.ring.dropped,
            "forward_failures": self.forward_failures,
            "directory": str(self.directory),
        }

    def _run(self) -> None:
        try:
            while not self._stop.wait(self.poll_s):
                self._write(self.ring.drain())
            self._write(self.ring.drain())
        except BaseException as exc:  # reported by stop() and error_text
            self._error = exc
            self.error_text = f"{type(exc).__name__}: {exc}"
        finally:
            if self._bag is not None:
                try:
                    self._bag.close()
                except OSError as exc:  # e.g. still no space: keep the first error
                    self.error_text = self.error_text or f"{type(exc).__name__}: {exc}"

    def _write_events(self, *, up_to_s: float) -> None:
        if self.events is None:
            return
        log = self.events.events
        while self.events_written < len(log) and log[self.events_written].time_s <= up_to_s:
            event = log[self.events_written]
            message = typestore().types["std_msgs/msg/String"](
                data=json.dumps(event.to_dict(with_data=True))
            )
            self._bag.write("/safety/events", round(event.time_s * 1e9), message)
            self.events_written += 1

    def _write(self, rows: np.ndarray) -> None:
        if rows.shape[0] == 0:
            return
        bag = self._bag
        q = rows[:, column("q")]
        pose_ref = rows[:, column("pose_ref")]
        result = forward(self.geometry, q, guess=pose_ref)
        self.forward_failures += int(np.count_nonzero(~result.converged))
        names = JOINT_NAMES
        for k in range(rows.shape[0]):
            row = rows[k]
            stamp = round(float(row[0]) * 1e9)
            self._write_events(up_to_s=float(row[0]))
            bag.write(
                "/joint_states",
                stamp,
                joint_state(stamp, names, position=row[column("q")], velocity=row[column("v")]),
            )
            bag.write(
                "/joint_reference", stamp, joint_state(stamp, names, position=row[column("q_ref")])
            )
            bag.write("/joint_command", stamp, joint_state(stamp, names, effort=row[column("u")]))
            if not np.isnan(row[column("q_true")][0]):
                truth = joint_state(
                    stamp,
                    names,
                    position=row[column("q_true")],
                    velocity=row[column("q_dot_true")],
                    effort=row[column("current_true")],
                )
                bag.write("/twin/joint_states", stamp, truth)
            poses = (
                ("/pose_reference", row[column("pose_ref")]),
                ("/pose_measured", result.pose[k]),
            )
            for topic, pose in poses:
                if not np.all(np.isfinite(pose)):
                    continue
                qx, qy, qz, qw = pose_quaternion(float(pose[2]), float(pose[3]))
                message = pose_stamped(
                    stamp, float(pose[0]), 0.0, float(pose[1]), qx, qy, qz, qw, FRAME_ID
                )
                bag.write(topic, stamp, message)
            self.rows_written += 1
