"""ROS 2 messages for a bag: the ``rosbags`` typestore of ROS 2 Jazzy and two builders.

:func:`typestore` has every ROS 2 Jazzy message class, its CDR serialization
and its definition text (what a bag's schemas hold); :func:`joint_state` and
:func:`pose_stamped` build the two messages the recorder writes most.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import numpy as np
from rosbags.typesys import Stores, get_typestore

__all__ = ["joint_state", "pose_stamped", "typestore"]


@functools.cache
def typestore():
    """The ``rosbags`` typestore of ROS 2 Jazzy (message classes, CDR, definitions)."""
    return get_typestore(Stores.ROS2_JAZZY)


def _header(stamp_ns: int, frame_id: str):
    types = typestore().types
    stamp_ns = int(stamp_ns)
    sec, nanosec = divmod(stamp_ns, 1_000_000_000)
    time = types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)
    return types["std_msgs/msg/Header"](stamp=time, frame_id=str(frame_id))


def _float_array(values, n: int, what: str) -> np.ndarray:
    if values is None:
        return np.empty(0, dtype=np.float64)
    out = np.array(values, dtype=np.float64).reshape(-1)  # a copy: the message owns it
    if out.size not in (0, n):
        raise ValueError(f"joint_state: {what} has {out.size} values for {n} names")
    return out


def joint_state(
    stamp_ns: int,
    names: Sequence[str],
    position=None,
    velocity=None,
    effort=None,
    frame_id: str = "",
):
    """A ``sensor_msgs/msg/JointState``; absent fields are empty arrays (the ROS convention).

    Each given array must have one value per name.
    """
    names = [str(x) for x in names]
    n = len(names)
    return typestore().types["sensor_msgs/msg/JointState"](
        header=_header(stamp_ns, frame_id),
        name=names,
        position=_float_array(position, n, "position"),
        velocity=_float_array(velocity, n, "velocity"),
        effort=_float_array(effort, n, "effort"),
    )


def pose_stamped(
    stamp_ns: int,
    x: float,
    y: float,
    z: float,
    qx: float,
    qy: float,
    qz: float,
    qw: float,
    frame_id: str,
):
    """A ``geometry_msgs/msg/PoseStamped``: position in metres, orientation quaternion."""
    types = typestore().types
    pose = types["geometry_msgs/msg/Pose"](
        position=types["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=float(z)),
        orientation=types["geometry_msgs/msg/Quaternion"](
            x=float(qx), y=float(qy), z=float(qz), w=float(qw)
        ),
    )
    return types["geometry_msgs/msg/PoseStamped"](header=_header(stamp_ns, frame_id), pose=pose)
