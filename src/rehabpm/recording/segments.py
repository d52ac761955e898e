"""The files of a rosbag2 (MCAP) directory: one segment file, the metadata that lists them.

:class:`SegmentFile` writes one complete MCAP file, profile ``ros2``: per
topic one channel (message encoding ``cdr``; channel metadata
``offered_qos_profiles`` and ``topic_type_hash`` like rosbag2's MCAP plugin),
per type one schema (encoding ``ros2msg``, the message definition text),
zstd-compressed chunks with message indexes, a summary, a ``rosbag2``
metadata record (``serialized_metadata``) and the footer; it is closed with a
flush and an fsync. :func:`metadata_text` is ``metadata.yaml`` (rosbag2
metadata version 9, ROS 2 Jazzy) for the segments given, and
:func:`atomic_write` replaces a file so that it is always the old or the new
one. The writer (:mod:`rehabpm.recording.bag`) and :func:`~rehabpm.recording.recovery.recover`
share them.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

from mcap.writer import LIBRARY_IDENTIFIER, CompressionType
from mcap.writer import Writer as McapWriter
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2.metadata import dump_qos_v9, parse_qos

from rehabpm.version import __version__

__all__ = [
    "CHUNK_SIZE",
    "DEFAULT_QOS",
    "MESSAGE_ENCODING",
    "METADATA_VERSION",
    "PROFILE",
    "ROS_DISTRO",
    "SCHEMA_ENCODING",
    "STORAGE_ID",
    "FileInfo",
    "SegmentFile",
    "TopicInfo",
    "atomic_write",
    "fsync_directory",
    "metadata_text",
    "offered_qos_yaml",
    "yaml_dump",
]

METADATA_VERSION = 9  # rosbag2 metadata version of ROS 2 Jazzy
ROS_DISTRO = "jazzy"
STORAGE_ID = "mcap"
PROFILE = "ros2"
MESSAGE_ENCODING = "cdr"
SCHEMA_ENCODING = "ros2msg"
CHUNK_SIZE = 1 << 20  # bytes; chunks are normally finished earlier, every flush_interval_s
_LIBRARY = f"rehabpm-{__version__}; {LIBRARY_IDENTIFIER}"

# What rosbag2 (Jazzy) records for a default rclcpp publisher: reliable, volatile;
# DDS discovery does not carry history and depth, hence "unknown" and 0.
_INFINITE = QosTime(9223372036, 854775807)
DEFAULT_QOS = Qos(
    QosHistory.UNKNOWN,
    0,
    QosReliability.RELIABLE,
    QosDurability.VOLATILE,
    _INFINITE,
    _INFINITE,
    QosLiveliness.AUTOMATIC,
    _INFINITE,
    False,
)


# ------------------------------------------------------------------------------------------
# YAML (the small subset metadata.yaml needs; emitted here so that the files are
# byte-stable and no YAML library is needed to write them)
# ------------------------------------------------------------------------------------------

_PLAIN_RE = re.compile(r"^[A-Za-z_/][A-Za-z0-9_./-]*$")
_YAML_WORDS = {"true", "false", "yes", "no", "on", "off", "null", "y", "n"}


def _yaml_scalar(value: Any) -> str:
    if value is None:
        return "~"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        if _PLAIN_RE.match(value) and value.lower() not in _YAML_WORDS:
            return value
        return json.dumps(value)  # a JSON string is a YAML double-quoted scalar
    raise TypeError(f"yaml: cannot write {type(value).__name__}")


def _yaml_lines(value: Any, indent: int, out: list[str]) -> None:
    pad = " " * indent
    if isinstance(value, dict):
        for key, item in value.items():
            if isinstance(item, dict | list) and item:
                out.append(f"{pad}{key}:")
                _yaml_lines(item, indent + 2, out)
            else:
                out.append(f"{pad}{key}: {_yaml_inline(item)}")
    else:
        for item in value:
            if isinstance(item, dict | list) and item:
                sub: list[str] = []
                _yaml_lines(item, indent + 2, sub)
                out.append(f"{pad}- {sub[0][indent + 2 :]}")
                out.extend(sub[1:])
            else:
                out.append(f"{pad}- {_yaml_inline(item)}")


def _yaml_inline(value: Any) -> str:
    if isinstance(value, dict):
        return "{}"
    if isinstance(value, list):
        return "[]"
    return _yaml_scalar(value)


def yaml_dump(value: dict | list) -> str:
    """``value`` (dicts, lists, strings, integers, booleans, None) as block-style YAML."""
    out: list[str] = []
    _yaml_lines(value, 0, out)
    return "\n".join(out) + "\n"


# ------------------------------------------------------------------------------------------
# Metadata
# ------------------------------------------------------------------------------------------


@dataclass
class TopicInfo:
    """A topic as the metadata lists it."""

    name: str
    msgtype: str
    qos_yaml: str  # channel metadata "offered_qos_profiles"
    type_hash: str  # RIHS01
    count: int = 0

    def channel_metadata(self) -> dict[str, str]:
        """The metadata of its MCAP channel, as rosbag2's MCAP plugin writes it."""
        return {"offered_qos_profiles": self.qos_yaml, "topic_type_hash": self.type_hash}


@dataclass
class FileInfo:
    """A closed segment: its name, time range and message count per topic."""

    path: str
    start_ns: int
    end_ns: int
    counts: dict[str, int] = field(default_factory=dict)

    @property
    def message_count(self) -> int:
        return sum(self.counts.values())


def _qos_dicts(qos_yaml: str) -> list[dict]:
    return [dict(x) for x in dump_qos_v9(parse_qos(qos_yaml))]


def _bag_info(topics: Sequence[TopicInfo], files: Sequence[FileInfo]) -> dict:
    """The ``rosbag2_bagfile_information`` mapping, in rosbag2's key order."""
    counts = {t.name: 0 for t in topics}
    for f in files:
        for name, n in f.counts.items():
            counts[name] = counts.get(name, 0) + n
    nonempty = [f for f in files if f.message_count]
    start = min((f.start_ns for f in nonempty), default=0)
    end = max((f.end_ns for f in nonempty), default=0)
    return {
        "version": METADATA_VERSION,
        "storage_identifier": STORAGE_ID,
        "duration": {"nanoseconds": end - start},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": sum(f.message_count for f in files),
        "topics_with_message_count": [
            {
                "topic_metadata": {
                    "name": t.name,
                    "type": t.msgtype,
                    "serialization_format": MESSAGE_ENCODING,
                    "offered_qos_profiles": _qos_dicts(t.qos_yaml),
                    "type_description_hash": t.type_hash,
                },
                "message_count": counts[t.name],
            }
            for t in topics
        ],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [f.path for f in files],
        "files": [
            {
                "path": f.path,
                "starting_time": {"nanoseconds_since_epoch": f.start_ns if f.message_count else 0},
                "duration": {"nanoseconds": f.end_ns - f.start_ns if f.message_count else 0},
                "message_count": f.message_count,
            }
            for f in files
        ],
        "custom_data": None,
        "ros_distro": ROS_DISTRO,
    }


def offered_qos_yaml(qos: Qos) -> str:
    """``offered_qos_profiles`` of a channel offered with ``qos`` (YAML, as rosbag2 writes it)."""
    return yaml_dump([dict(x) for x in dump_qos_v9([qos])]).rstrip("\n")


def metadata_text(topics: Sequence[TopicInfo], files: Sequence[FileInfo]) -> str:
    """``metadata.yaml`` of a bag of ``topics`` whose segment files are ``files``."""
    return yaml_dump({"rosbag2_bagfile_information": _bag_info(topics, files)})


def fsync_directory(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so that ``path`` is always either the old or the new file."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    fsync_directory(path.parent)


# ------------------------------------------------------------------------------------------
# One MCAP file
# ------------------------------------------------------------------------------------------


class SegmentFile:
    """One MCAP file being written: schemas, channels, messages; closed with footer + fsync."""

    def __init__(self, path: Path, stream: BinaryIO, start_ns: int) -> None:
        self.path = path
        self.stream = stream
        self.writer = McapWriter(stream, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
        self.writer.start(profile=PROFILE, library=_LIBRARY)
        self.schema_ids: dict[str, int] = {}
        self.channel_ids: dict[str, int] = {}
        self.sequence: dict[str, int] = {}
        self.info = FileInfo(path.name, start_ns, start_ns)
        self.first_ns = start_ns  # no message of this file is older (Ros2BagWriter.write)
        self.last_flush_ns = start_ns

    def add_schema(self, name: str, encoding: str, data: bytes) -> None:
        if name not in self.schema_ids:
            self.schema_ids[name] = self.writer.register_schema(name, encoding, data)

    def add_channel(self, topic: str, schema_name: str, encoding: str, metadata: dict) -> None:
        if topic not in self.channel_ids:
            self.channel_ids[topic] = self.writer.register_channel(
                topic, encoding, self.schema_ids[schema_name], dict(metadata)
            )
            self.info.counts[topic] = 0
            self.sequence[topic] = 0

    def add(self, topic: str, stamp_ns: int, data: bytes, publish_ns: int | None = None) -> None:
        self.writer.add_message(
            self.channel_ids[topic],
            log_time=stamp_ns,
            data=data,
            publish_time=stamp_ns if publish_ns is None else publish_ns,
            sequence=self.sequence[topic],
        )
        self.sequence[topic] += 1
        self.info.counts[topic] += 1
        if self.info.message_count == 1:
            self.info.start_ns = self.info.end_ns = stamp_ns
        else:
            self.info.start_ns = min(self.info.start_ns, stamp_ns)
            self.info.end_ns = max(self.info.end_ns, stamp_ns)

    def flush(self) -> None:
        """Finish the chunk in progress and hand everything to the OS (no fsync)."""
        self.writer.flush()

    def close(self, topics: Sequence[TopicInfo]) -> FileInfo:
        """Summary, ``rosbag2`` metadata record, footer; flush, fsync and close the file."""
        self.writer.flush()
        own = [
            TopicInfo(t.name, t.msgtype, t.qos_yaml, t.type_hash)
            for t in topics
            if t.name in self.channel_ids
        ]
        serialized = yaml_dump(_bag_info(own, [self.info]))
        self.writer.add_metadata("rosbag2", {"serialized_metadata": serialized})
        self.writer.finish()
        self.stream.flush()
        os.fsync(self.stream.fileno())
        self.stream.close()
        return self.info


# ------------------------------------------------------------------------------------------
