"""The bag's names where the project's code first found them: writer, recover, reader.

A rosbag2 (MCAP) recording is written by :mod:`rehabpm.recording.bag`
(:class:`Ros2BagWriter`, whose module doc says what is written and what a
crash leaves), completed after a crash by :mod:`rehabpm.recording.recovery`,
read back by :mod:`rehabpm.recording.reader`, from messages built with
:mod:`rehabpm.recording.messages`. This module gathers their public names for
the code that imports them from here (``rehabpm recover``, the fault
campaign); new code imports them from where they are defined.
"""

from __future__ import annotations

from rehabpm.recording.bag import Ros2BagWriter
from rehabpm.recording.messages import joint_state, pose_stamped, typestore
from rehabpm.recording.reader import bag_topics, read_bag
from rehabpm.recording.recovery import recover
from rehabpm.recording.segments import DEFAULT_QOS, METADATA_VERSION, ROS_DISTRO

__all__ = [
    "DEFAULT_QOS",
    "METADATA_VERSION",
    "ROS_DISTRO",
    "Ros2BagWriter",
    "bag_topics",
    "joint_state",
    "pose_stamped",
    "read_bag",
    "recover",
    "typestore",
]
