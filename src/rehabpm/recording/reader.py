"""Read a bag back with ``rosbags`` (what ``ros2 bag`` and other tools would read)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader

from rehabpm.recording.messages import typestore

__all__ = ["bag_topics", "read_bag"]


def read_bag(directory: str | Path) -> Iterator[tuple[str, int, Any]]:
    """Every message of the bag as ``(topic, stamp_ns, message)``, in stamp order.

    Read with ``rosbags``' ``AnyReader`` (types from the bag's own definitions,
    the ROS 2 Jazzy typestore as fallback); only the segments ``metadata.yaml`` lists.
    """
    with AnyReader([Path(directory)], default_typestore=typestore()) as reader:
        for connection, stamp, raw in reader.messages():
            yield connection.topic, stamp, reader.deserialize(raw, connection.msgtype)


def bag_topics(directory: str | Path) -> dict[str, tuple[str, int]]:
    """``{topic: (type, message count)}`` of the bag, as ``rosbags`` reads it."""
    with Reader(Path(directory)) as reader:
        return {name: (info.msgtype, info.msgcount) for name, info in reader.topics.items()}
