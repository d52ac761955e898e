"""ROS 2 bags (rosbag2 directories, MCAP storage), written segment by segment, crash-safe.

What is written
---------------
A **rosbag2 directory** as ``ros2 bag record -s mcap`` (ROS 2 Jazzy) writes it,
readable by ``ros2 bag``, Foxglove and ``rosbags``::

    run/
      metadata.yaml      rosbag2 metadata, version 9, lists the closed segments
      run_0.mcap         segment 0: [t0, t0 + segment_duration_s)
      run_1.mcap         segment 1, ...

Each segment is one complete MCAP file, profile ``ros2``: per topic one channel
(message encoding ``cdr``; channel metadata ``offered_qos_profiles`` and
``topic_type_hash`` like rosbag2's MCAP plugin), per type one schema (encoding
``ros2msg``, the full message definition text of the ROS 2 Jazzy type from the
``rosbags`` typestore, the text rosbag2 stores), zstd-compressed chunks with
message indexes, a summary (schemas, channels, statistics, chunk indexes), a
``rosbag2`` metadata record (``serialized_metadata``) and the footer. Messages
are CDR (little endian), byte for byte what ``rclpy`` would publish, because
they are serialized by the typestore's ``serialize_cdr``. Log time and publish
time are both the message stamp (nanoseconds, the caller's clock).

Segments
--------
Like rosbag2's ``--max-bag-duration``: a segment starts with its first message,
stamp ``t0``; the first message with stamp ``>= t0 + segment_duration_s`` closes
it (remaining chunk, summary, footer written, file flushed and fsynced) and
starts the next segment ``<dirname>_<index+1>.mcap``. After each close,
``metadata.yaml`` is rewritten atomically (temporary file, fsync, ``os.replace``,
fsync of the directory) to list all **closed** segments, with each topic's
message count, the bag's and each file's starting time, duration and message
count. A bag with no closed segment yet has a valid ``metadata.yaml`` listing
its topics and no file. :meth:`Ros2BagWriter.close` closes the last segment and
writes the final metadata.

Stamps: a message may be older than the one before it (MCAP indexes messages
by time; readers return them sorted) as long as it is not older than the
**open segment's first stamp**: such a stamp belongs to a segment that is
already closed and fsynced, and :meth:`Ros2BagWriter.write` rejects it with
``ValueError``. So every file covers its own time range and the files in
``metadata.yaml`` are in time order. Stamps must be ``>= 0`` (MCAP times are
unsigned).

Crash behaviour
---------------
If the process dies (even SIGKILL), every message of the closed segments, i.e.
all but at most the last ``segment_duration_s`` of messages, is in complete,
fsynced files that ``metadata.yaml`` lists: ``rosbags``/``ros2 bag`` read them
directly. The open segment is a truncated MCAP file (no summary, no footer)
that ``metadata.yaml`` does not list; to bound what is lost with it, the
writer finishes the current chunk and writes it to the file every
``flush_interval_s`` of stamps (a ``write`` system call, no fsync: it survives
the death of the process, not a power cut). :func:`recover` turns it back into
a complete file.

Recover
-------
:func:`recover` rebuilds a complete bag from what was flushed: every ``.mcap``
file of the directory without a readable summary and footer is read with
mcap's stream reader up to the first truncated or corrupt record, and the
schemas, channels and messages read are written again as a complete MCAP file
(same name, temporary file, fsync, ``os.replace``); then ``metadata.yaml`` is
rebuilt from all segment files (only if it changes). On a complete bag it
changes nothing. It is meant for bags written by :class:`Ros2BagWriter`:
``custom_data`` of foreign bags is not kept.

Threads
-------
A :class:`Ros2BagWriter` is **not** thread-safe: write, flush and close it from
one thread (the recorder's writer, which drains the recorder's ring and calls
:meth:`Ros2BagWriter.write`, in its own thread or its own process). Closing a
segment (fsync) takes milliseconds there, never on the real-time loop.
"""

from __future__ import annotations

import functools
import json
import os
import re
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO

import numpy as np
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType
from mcap.writer import Writer as McapWriter
from rosbags.highlevel import AnyReader
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import Reader
from rosbags.rosbag2.metadata import dump_qos_v9, parse_qos
from rosbags.typesys import Stores, get_typestore

from rehabpm import __version__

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

METADATA_VERSION = 9  # rosbag2 metadata version of ROS 2 Jazzy
ROS_DISTRO = "jazzy"
STORAGE_ID = "mcap"
PROFILE = "ros2"
MESSAGE_ENCODING = "cdr"
SCHEMA_ENCODING = "ros2msg"
CHUNK_SIZE = 1 << 20  # bytes; chunks are normally finished earlier, every flush_interval_s
_LIBRARY = f"rehabpm-{__version__}; {LIBRARY_IDENTIFIER}"
_SEGMENT_RE = re.compile(r"_(\d+)\.mcap$")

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


@functools.cache
def typestore():
    """The ``rosbags`` typestore of ROS 2 Jazzy (message classes, CDR, definitions)."""
    return get_typestore(Stores.ROS2_JAZZY)


# ------------------------------------------------------------------------------------------
# Message helpers
# ------------------------------------------------------------------------------------------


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


def _yaml_dump(value: dict | list) -> str:
    out: list[str] = []
    _yaml_lines(value, 0, out)
    return "\n".join(out) + "\n"


# ------------------------------------------------------------------------------------------
# Metadata
# ------------------------------------------------------------------------------------------


@dataclass
class _TopicInfo:
    """A topic as the metadata lists it."""

    name: str
    msgtype: str
    qos_yaml: str  # channel metadata "offered_qos_profiles"
    type_hash: str  # RIHS01
    count: int = 0


@dataclass
class _FileInfo:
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


def _bag_info(topics: Sequence[_TopicInfo], files: Sequence[_FileInfo]) -> dict:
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


def _metadata_text(topics: Sequence[_TopicInfo], files: Sequence[_FileInfo]) -> str:
    return _yaml_dump({"rosbag2_bagfile_information": _bag_info(topics, files)})


def _fsync_directory(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _atomic_write(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so that ``path`` is always either the old or the new file."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    _fsync_directory(path.parent)


# ------------------------------------------------------------------------------------------
# One MCAP file
# ------------------------------------------------------------------------------------------


class _SegmentFile:
    """One MCAP file being written: schemas, channels, messages; closed with footer + fsync."""

    def __init__(self, path: Path, stream: BinaryIO, start_ns: int) -> None:
        self.path = path
        self.stream = stream
        self.writer = McapWriter(stream, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
        self.writer.start(profile=PROFILE, library=_LIBRARY)
        self.schema_ids: dict[str, int] = {}
        self.channel_ids: dict[str, int] = {}
        self.sequence: dict[str, int] = {}
        self.info = _FileInfo(path.name, start_ns, start_ns)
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

    def close(self, topics: Sequence[_TopicInfo]) -> _FileInfo:
        """Summary, ``rosbag2`` metadata record, footer; flush, fsync and close the file."""
        self.writer.flush()
        own = [
            _TopicInfo(t.name, t.msgtype, t.qos_yaml, t.type_hash)
            for t in topics
            if t.name in self.channel_ids
        ]
        serialized = _yaml_dump(_bag_info(own, [self.info]))
        self.writer.add_metadata("rosbag2", {"serialized_metadata": serialized})
        self.writer.finish()
        self.stream.flush()
        os.fsync(self.stream.fileno())
        self.stream.close()
        return self.info


# ------------------------------------------------------------------------------------------
# The writer
# ------------------------------------------------------------------------------------------


class Ros2BagWriter:
    """Writes ROS 2 messages into a segmented rosbag2 (MCAP) directory; see the module doc.

    ``topics`` maps each topic name to its ROS 2 type (``"sensor_msgs/msg/JointState"``),
    which must be a type of the ROS 2 Jazzy typestore. ``directory`` is created; it must
    not already hold a bag. ``flush_interval_s`` (of stamps) bounds what a crash loses
    from the open segment. Not thread-safe: use it from one thread.

    :attr:`messages_written` counts the messages written, :attr:`segments` names the
    closed segment files.
    """

    def __init__(
        self,
        directory: str | Path,
        topics: Mapping[str, str],
        *,
        segment_duration_s: float = 1.0,
        flush_interval_s: float = 0.1,
    ) -> None:
        if not segment_duration_s > 0.0:
            raise ValueError(f"segment_duration_s must be > 0, got {segment_duration_s}")
        if not flush_interval_s > 0.0:
            raise ValueError(f"flush_interval_s must be > 0, got {flush_interval_s}")
        if not topics:
            raise ValueError("Ros2BagWriter: no topics given")
        store = typestore()
        self._topics: dict[str, _TopicInfo] = {}
        self._schemas: dict[str, bytes] = {}
        qos_yaml = _yaml_dump([dict(x) for x in dump_qos_v9([DEFAULT_QOS])]).rstrip("\n")
        for name, msgtype in topics.items():
            if not isinstance(name, str) or not name:
                raise ValueError(f"Ros2BagWriter: bad topic name {name!r}")
            if msgtype not in store.types:
                raise ValueError(
                    f"Ros2BagWriter: topic {name!r}: unknown ROS 2 type {msgtype!r} "
                    f"(not in the ROS 2 Jazzy typestore)"
                )
            if msgtype not in self._schemas:
                msgdef, _ = store.generate_msgdef(msgtype, ros_version=2)
                self._schemas[msgtype] = msgdef.encode()
            self._topics[name] = _TopicInfo(name, msgtype, qos_yaml, store.hash_rihs01(msgtype))

        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        existing = sorted(p.name for p in self.directory.glob("*.mcap"))
        if (self.directory / "metadata.yaml").exists() or existing:
            raise FileExistsError(f"{self.directory} already holds a bag; not overwriting it")
        self.segment_duration_ns = round(segment_duration_s * 1e9)
        self.flush_interval_ns = round(flush_interval_s * 1e9)
        self._store = store
        self._segment: _SegmentFile | None = None
        self._closed_files: list[_FileInfo] = []
        self._closed = False
        self.messages_written = 0
        self._write_metadata()

    # -- public ------------------------------------------------------------------------------

    @property
    def segments(self) -> list[str]:
        """Names of the closed segment files (the ones ``metadata.yaml`` lists)."""
        return [f.path for f in self._closed_files]

    def write(self, topic: str, stamp_ns: int, message) -> None:
        """Serialize ``message`` (a ``rosbags`` message of the topic's type) and write it.

        Log time = publish time = ``stamp_ns``. Closes the open segment first when the
        stamp is past its end. Raises ``ValueError`` for an unknown topic, a message of
        another type, a negative stamp or a stamp before the open segment's start.
        """
        if self._closed:
            raise RuntimeError(f"Ros2BagWriter({self.directory}): already closed")
        info = self._topics.get(topic)
        if info is None:
            raise ValueError(
                f"Ros2BagWriter: unknown topic {topic!r}; the bag has {sorted(self._topics)}"
            )
        msgtype = getattr(message, "__msgtype__", None)
        if msgtype != info.msgtype:
            raise ValueError(
                f"Ros2BagWriter: topic {topic!r} carries {info.msgtype}, got a message of "
                f"type {msgtype or type(message).__name__}"
            )
        stamp_ns = int(stamp_ns)
        if stamp_ns < 0:
            raise ValueError(f"Ros2BagWriter: topic {topic!r}: negative stamp {stamp_ns} ns")
        segment = self._segment
        rollover = False
        if segment is not None:
            first = segment.first_ns
            if stamp_ns >= first + self.segment_duration_ns:
                rollover = True
            elif stamp_ns < first:
                raise ValueError(
                    f"Ros2BagWriter: topic {topic!r}: stamp {stamp_ns} ns is before the open "
                    f"segment's start {first} ns (stamps may only go back within a segment)"
                )
        data = bytes(self._store.serialize_cdr(message, info.msgtype))
        if rollover:
            self._close_segment()
            segment = None
        if segment is None:
            segment = self._open_segment(stamp_ns)
        segment.add(topic, stamp_ns, data)
        self.messages_written += 1
        if stamp_ns - segment.last_flush_ns >= self.flush_interval_ns:
            segment.flush()
            segment.last_flush_ns = stamp_ns

    def flush(self) -> None:
        """Write the open segment's pending chunk to the file (what :func:`recover` salvages)."""
        if self._segment is not None:
            self._segment.flush()

    def close(self) -> None:
        """Close the open segment and write the final ``metadata.yaml``. Idempotent."""
        if self._closed:
            return
        self._closed = True
        if self._segment is not None:
            self._close_segment()

    def __enter__(self) -> Ros2BagWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()  # also on an exception: what was written stays a complete bag

    # -- internals ---------------------------------------------------------------------------

    def _open_segment(self, start_ns: int) -> _SegmentFile:
        index = len(self._closed_files)
        path = self.directory / f"{self.directory.name}_{index}.mcap"
        segment = _SegmentFile(path, open(path, "xb"), start_ns)
        for msgtype, msgdef in self._schemas.items():
            segment.add_schema(msgtype, SCHEMA_ENCODING, msgdef)
        for t in self._topics.values():
            segment.add_channel(t.name, t.msgtype, MESSAGE_ENCODING, _channel_metadata(t))
        self._segment = segment
        return segment

    def _close_segment(self) -> None:
        segment, self._segment = self._segment, None
        assert segment is not None
        self._closed_files.append(segment.close(list(self._topics.values())))
        self._write_metadata()

    def _write_metadata(self) -> None:
        text = _metadata_text(list(self._topics.values()), self._closed_files)
        _atomic_write(self.directory / "metadata.yaml", text.encode())


def _channel_metadata(t: _TopicInfo) -> dict[str, str]:
    return {"offered_qos_profiles": t.qos_yaml, "topic_type_hash": t.type_hash}


# ------------------------------------------------------------------------------------------
# Recover
# ------------------------------------------------------------------------------------------


def _segment_key(path: Path) -> tuple:
    m = _SEGMENT_RE.search(path.name)
    return (0, int(m.group(1)), path.name) if m else (1, 0, path.name)


def _read_complete(path: Path) -> tuple[list[Schema], list[Channel], _FileInfo] | None:
    """Schemas, channels and counts of a complete MCAP file; ``None`` if it is not complete."""
    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
    except Exception:  # any parse failure means: no valid footer/summary
        return None
    if summary is None or summary.statistics is None:
        return None
    stats = summary.statistics
    channels = [summary.channels[k] for k in sorted(summary.channels)]
    counts = {c.topic: int(stats.channel_message_counts.get(c.id, 0)) for c in channels}
    info = _FileInfo(path.name, int(stats.message_start_time), int(stats.message_end_time), counts)
    return [summary.schemas[k] for k in sorted(summary.schemas)], channels, info


def _salvage(path: Path) -> tuple[list[Schema], list[Channel], list[Message]]:
    """Every schema, channel and message of ``path`` up to its first unreadable record."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: list[Message] = []
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, validate_crcs=True).records:
                if isinstance(record, Schema):
                    schemas.setdefault(record.id, record)
                elif isinstance(record, Channel):
                    channels.setdefault(record.id, record)
                elif isinstance(record, Message) and record.channel_id in channels:
                    messages.append(record)
        except Exception:  # truncated or corrupt from here on: keep what was read
            pass
    return list(schemas.values()), list(channels.values()), messages


def _rewrite(path: Path, schemas, channels, messages) -> _FileInfo:
    """Write the salvaged records as a complete MCAP file in place of ``path``."""
    tmp = path.with_name(path.name + ".recover.tmp")
    schema_names = {s.id: s.name for s in schemas}
    segment = _SegmentFile(path, open(tmp, "wb"), 0)
    for s in schemas:
        segment.add_schema(s.name, s.encoding, s.data)
    topic_of: dict[int, str] = {}
    for c in channels:
        if c.schema_id not in schema_names:
            continue
        segment.add_channel(c.topic, schema_names[c.schema_id], c.message_encoding, c.metadata)
        topic_of[c.id] = c.topic
    for m in messages:
        if m.channel_id in topic_of:
            segment.add(topic_of[m.channel_id], m.log_time, m.data, m.publish_time)
    topics = _topics_of(schemas, [c for c in channels if c.id in topic_of])
    info = segment.close(topics)
    info.path = path.name
    os.replace(tmp, path)
    _fsync_directory(path.parent)
    return info


def _topics_of(schemas: Sequence[Schema], channels: Sequence[Channel]) -> list[_TopicInfo]:
    names = {s.id: s.name for s in schemas}
    return [
        _TopicInfo(
            c.topic,
            names.get(c.schema_id, ""),
            c.metadata.get("offered_qos_profiles", ""),
            c.metadata.get("topic_type_hash", ""),
        )
        for c in channels
    ]


def recover(directory: str | Path) -> dict:
    """Complete the bag in ``directory`` after a crash; see the module doc.

    Returns ``{"segments": [file names now listed], "recovered": [files rewritten],
    "salvaged": {topic: messages kept in the rewritten files}, "message_count": total,
    "metadata_rewritten": bool}``. A complete bag is left as it is.
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise FileNotFoundError(f"recover: {directory} is not a directory")
    topics: dict[str, _TopicInfo] = {}
    files: list[_FileInfo] = []
    recovered: list[str] = []
    salvaged: dict[str, int] = {}
    for path in sorted(directory.glob("*.mcap"), key=_segment_key):
        complete = _read_complete(path)
        if complete is not None:
            schemas, channels, info = complete
        else:
            schemas, channels, messages = _salvage(path)
            info = _rewrite(path, schemas, channels, messages)
            recovered.append(path.name)
            for topic, n in info.counts.items():
                salvaged[topic] = salvaged.get(topic, 0) + n
            channels = [c for c in channels if c.topic in info.counts]
        for t in _topics_of(schemas, channels):
            topics.setdefault(t.name, t)
        files.append(info)
    text = _metadata_text(list(topics.values()), files)
    meta = directory / "metadata.yaml"
    old = meta.read_text() if meta.exists() else None
    if old != text:
        _atomic_write(meta, text.encode())
    return {
        "segments": [f.path for f in files],
        "recovered": recovered,
        "salvaged": salvaged,
        "message_count": sum(f.message_count for f in files),
        "metadata_rewritten": old != text,
    }


# ------------------------------------------------------------------------------------------
# Reading (rosbags)
# ------------------------------------------------------------------------------------------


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
