"""Commands from ROS 2: what the messages ask for, and their hand-over to the loop.

A ``/pose_command`` (geometry_msgs/PoseStamped) asks for a target
``(x, z, pitch, yaw)`` (:func:`pose_of`; a y or a roll is refused), a
``/joint_trajectory`` (trajectory_msgs/JointTrajectory) for waypoints of the
actuated joints (:func:`joint_waypoints`). The bridge's sidecar plans each
into a :class:`~rehabpm.commands.SampledTrajectory` and writes it as a
command block (:func:`command_block`) to shared memory, where
:class:`SharedReferenceInbox` hands it to the loop's ``ExternalReference``.
"""

from __future__ import annotations

import math

import numpy as np

from rehabpm.commands import SampledTrajectory
from rehabpm.kinematics import JOINT_NAMES, pitch_yaw_from_quaternion
from rehabpm.ros2 import msgs as msg
from rehabpm.rt.shm import SharedBlock

__all__ = [
    "COMMAND_BYTES",
    "COMMAND_TOPICS",
    "FRAME_ID",
    "SharedReferenceInbox",
    "command_block",
    "joint_waypoints",
    "pose_of",
]

COMMAND_TOPICS = {"/pose_command": msg.PoseStamped, "/joint_trajectory": msg.JointTrajectory}
FRAME_ID = "base"
"""The frame of the poses published and commanded (the fixed frame ``{f}``)."""
COMMAND_BYTES = 8 * (8 + 4 * 130_000)
"""Room for a planned command: 130 s of poses at 1 kHz."""
TABLES = 5
"""Command tables the loop side keeps in rotation (see :class:`SharedReferenceInbox`)."""


def command_block(planned: SampledTrajectory, seq: int, based_on: int) -> np.ndarray:
    """A planned command as its block: ``seq, based_on, start_s, period_s, n, 0, 0, 0``
    then the ``n`` poses (float64), what :class:`SharedReferenceInbox` reads."""
    header = np.array([seq, based_on, planned.start_s, planned.period_s,
                       planned.poses.shape[0], 0, 0, 0], dtype=np.float64)  # fmt: skip
    return np.concatenate([header, planned.poses.ravel()])


class _Acknowledged:
    """An attribute of :class:`SharedReferenceInbox` the sidecar sees: setting it
    writes the acknowledgements again."""

    def __set_name__(self, owner: type, name: str) -> None:
        self.slot = f"_{name}"

    def __get__(self, inbox, owner=None):
        return self if inbox is None else getattr(inbox, self.slot)

    def __set__(self, inbox, value) -> None:
        setattr(inbox, self.slot, value)
        inbox._write_acks()


class SharedReferenceInbox:
    """The :class:`~rehabpm.components.reference.ReferenceInbox` contract over shared memory.

    ``pending`` turns a new command block (header ``seq, based_on, start_s,
    period_s, n`` then ``n`` poses) into a
    :class:`~rehabpm.commands.SampledTrajectory`; that allocation happens only
    when a command arrives. A command planned from another reference than the
    one the loop follows is never adopted (counted ``late``). What the loop
    follows and its counts are acknowledged in ``acks``: ``seq`` of ``active``,
    ``adopted``, ``late`` (int64).
    """

    active = _Acknowledged()
    """What the loop follows (set by the loop; the sidecar plans from it)."""
    adopted = _Acknowledged()
    late = _Acknowledged()

    def __init__(self, commands: SharedBlock, acks: SharedBlock, hold) -> None:
        self._commands = commands
        self._acks = acks
        self._active, self._adopted, self._late = hold, 0, 0
        self._pending = None
        # Tables read in place (no allocation in the loop), in rotation: a table is reused
        # five commands later, when it is neither followed nor anyone's "previous" (a
        # command takes over command_lead_s after it arrives; commands come at most at
        # command_rate_hz, so lead x rate + 2 = 4 tables would do).
        self._tables = [np.zeros(COMMAND_BYTES, dtype=np.uint8) for _ in range(TABLES)]
        self._next = 0
        self._write_acks()

    def _write_acks(self) -> None:
        seq = getattr(self._active, "seq", 0)
        self._acks.write(np.array([seq, self._adopted, self._late], dtype=np.int64))

    @property
    def pending(self):
        buffer = self._tables[self._next]
        if self._commands.read_new_into(buffer) is not None:
            self._next = (self._next + 1) % TABLES
            values = buffer.view(np.float64)
            seq, based_on, start_s, period_s, n = values[:5]
            table = SampledTrajectory.adopt(
                start_s, period_s, values[8 : 8 + 4 * int(n)].reshape(int(n), 4), self._active
            )
            table.seq, table.based_on = int(seq), int(based_on)
            if table.based_on != getattr(self._active, "seq", 0):
                table.start_s = -math.inf  # planned from another reference: never adopted
            self._pending = table
        return self._pending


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
    actuated = list(JOINT_NAMES)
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
