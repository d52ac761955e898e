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

import functools
import json
import os
import re
import struct
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.writer import LIBRARY_IDENTIFIER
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
    "COMPRESSION",
    "DEFAULT_QOS",
    "MAGIC",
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
COMPRESSION = "zstd"  # of the chunks, as rosbag2's MCAP plugin writes them
MAGIC = b"\x89MCAP0\r\n"  # at the start and the end of an MCAP file
_MESSAGE = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, log time, publish time
_OP_MESSAGE = int(Opcode.MESSAGE)
_MESSAGE_INDEX = struct.Struct("<BQHI")  # opcode, length, channel, bytes of (time, offset) pairs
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
    return [dict(x) for x in dump_qos_v9(list(_parsed_qos(qos_yaml)))]


@functools.lru_cache(maxsize=64)
def _parsed_qos(qos_yaml: str) -> tuple[Qos, ...]:
    # Parsed once per text: YAML parsing cost about 3 ms a topic, at every segment's close.
    return tuple(parse_qos(qos_yaml))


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
    """One MCAP file being written: schemas, channels, messages; closed with footer + fsync.

    The records written once per file or per chunk (header, schemas, channels,
    chunk, chunk index, statistics, metadata, summary, footer) are mcap's own
    record classes. The two written per message are built here with
    ``struct``, because the mcap writer's ``add_message`` (about 10 µs) cost
    more than everything else the recorder does per message: the message
    record (appended to the open chunk) and, per chunk and channel, the message
    index of ``(log time, offset)`` pairs. Schemas and channels are written
    before the first chunk; each flush finishes the open chunk and writes it,
    zstd-compressed, with its message indexes.
    """

    def __init__(self, path: Path, stream: BinaryIO, start_ns: int) -> None:
        self.path = path
        self.stream = stream
        self.schema_ids: dict[str, int] = {}
        self.channel_ids: dict[str, int] = {}
        self.sequence: dict[str, int] = {}
        self.info = FileInfo(path.name, start_ns, start_ns)
        self.first_ns = start_ns  # no message of this file is older (Ros2BagWriter.write)
        self.last_flush_ns = start_ns
        self._offset = 0  # bytes written to the stream
        self._messages = 0
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._channel_counts: dict[int, int] = {}
        self._chunk_indexes: list[ChunkIndex] = []
        self._chunk = bytearray()  # the open chunk's records, uncompressed
        self._chunk_entries: dict[int, list[int]] = {}  # channel: [log time, offset, ...]
        self._chunk_start_ns = self._chunk_end_ns = 0
        self._write(MAGIC + _record(Header(PROFILE, _LIBRARY)))

    def add_schema(self, name: str, encoding: str, data: bytes) -> None:
        if name not in self.schema_ids:
            schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
            self.schema_ids[name] = schema.id
            self._schemas.append(schema)
            self._write(_record(schema))

    def add_channel(self, topic: str, schema_name: str, encoding: str, metadata: dict) -> None:
        if topic not in self.channel_ids:
            channel = Channel(
                id=len(self._channels) + 1, topic=topic, message_encoding=encoding,
                schema_id=self.schema_ids[schema_name], metadata=dict(metadata),
            )  # fmt: skip
            self.channel_ids[topic] = channel.id
            self._channels.append(channel)
            self._channel_counts[channel.id] = 0
            self._write(_record(channel))
            self.info.counts[topic] = 0
            self.sequence[topic] = 0

    def add(self, topic: str, stamp_ns: int, data: bytes, publish_ns: int | None = None) -> None:
        # Per message: the record and its index entry only; counts and times per chunk.
        channel = self.channel_ids[topic]
        sequence = self.sequence[topic]
        self.sequence[topic] = sequence + 1
        chunk = self._chunk
        if not chunk:
            self._chunk_start_ns = self._chunk_end_ns = stamp_ns
        elif stamp_ns < self._chunk_start_ns:
            self._chunk_start_ns = stamp_ns
        elif stamp_ns > self._chunk_end_ns:
            self._chunk_end_ns = stamp_ns
        entries = self._chunk_entries.get(channel)
        if entries is None:
            entries = self._chunk_entries[channel] = []
        entries += (stamp_ns, len(chunk))
        publish = stamp_ns if publish_ns is None else publish_ns
        chunk += _MESSAGE.pack(_OP_MESSAGE, 22 + len(data), channel, sequence, stamp_ns, publish)
        chunk += data
        if len(chunk) >= CHUNK_SIZE:
            self._finish_chunk()

    def flush(self) -> None:
        """Finish the chunk in progress and hand everything to the OS (no fsync)."""
        self._finish_chunk()
        self.stream.flush()

    def close(self, topics: Sequence[TopicInfo]) -> FileInfo:
        """Summary, ``rosbag2`` metadata record, footer; flush, fsync and close the file."""
        self._finish_chunk()
        own = [
            TopicInfo(t.name, t.msgtype, t.qos_yaml, t.type_hash)
            for t in topics
            if t.name in self.channel_ids
        ]
        serialized = yaml_dump(_bag_info(own, [self.info]))
        metadata = _record(Metadata(name="rosbag2", metadata={"serialized_metadata": serialized}))
        metadata_index = MetadataIndex(offset=self._offset, length=len(metadata), name="rosbag2")
        self._write(metadata + _record(DataEnd(data_section_crc=0)))
        self._write(self._summary_and_footer([metadata_index]) + MAGIC)
        self.stream.flush()
        os.fsync(self.stream.fileno())
        self.stream.close()
        return self.info

    # -- internals ---------------------------------------------------------------------------

    def _write(self, data: bytes) -> None:
        self.stream.write(data)
        self._offset += len(data)

    def _finish_chunk(self) -> None:
        """Write the open chunk (compressed) and its message indexes; start a new chunk."""
        if not self._chunk_entries:
            return
        records = bytes(self._chunk)
        compressed = zstandard.compress(records)
        chunk = _record(Chunk(
            message_start_time=self._chunk_start_ns, message_end_time=self._chunk_end_ns,
            uncompressed_size=len(records), uncompressed_crc=zlib.crc32(records),
            compression=COMPRESSION, data=compressed,
        ))  # fmt: skip
        chunk_start = self._offset
        indexes = bytearray()
        offsets = {}
        for channel in sorted(self._chunk_entries):
            entries = self._chunk_entries[channel]
            offsets[channel] = chunk_start + len(chunk) + len(indexes)
            size = 8 * len(entries)
            indexes += _MESSAGE_INDEX.pack(Opcode.MESSAGE_INDEX, 6 + size, channel, size)
            indexes += struct.pack(f"<{len(entries)}Q", *entries)
        self._write(chunk + indexes)
        info = self.info
        if self._messages == 0:
            info.start_ns, info.end_ns = self._chunk_start_ns, self._chunk_end_ns
        else:
            info.start_ns = min(info.start_ns, self._chunk_start_ns)
            info.end_ns = max(info.end_ns, self._chunk_end_ns)
        for topic, channel in self.channel_ids.items():
            n = len(self._chunk_entries.get(channel, ())) // 2
            info.counts[topic] += n
            self._channel_counts[channel] += n
            self._messages += n
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=self._chunk_start_ns, message_end_time=self._chunk_end_ns,
            chunk_start_offset=chunk_start, chunk_length=len(chunk),
            message_index_offsets=offsets, message_index_length=len(indexes),
            compression=COMPRESSION, compressed_size=len(compressed),
            uncompressed_size=len(records),
        ))  # fmt: skip
        self._chunk = bytearray()
        self._chunk_entries = {}

    def _summary_and_footer(self, metadata_indexes: list[MetadataIndex]) -> bytes:
        """The summary section (each group with its summary offset) and the footer."""
        summary_start = self._offset
        statistics = Statistics(
            message_count=self._messages, schema_count=len(self._schemas),
            channel_count=len(self._channels), attachment_count=0, metadata_count=1,
            chunk_count=len(self._chunk_indexes),
            message_start_time=self.info.start_ns if self._messages else 0,
            message_end_time=self.info.end_ns if self._messages else 0,
            channel_message_counts={c: n for c, n in self._channel_counts.items() if n},
        )  # fmt: skip
        groups = [
            (Opcode.SCHEMA, self._schemas),
            (Opcode.CHANNEL, self._channels),
            (Opcode.STATISTICS, [statistics]),
            (Opcode.CHUNK_INDEX, self._chunk_indexes),
            (Opcode.METADATA_INDEX, metadata_indexes),
        ]
        summary = bytearray()
        group_offsets = []
        for opcode, records in groups:
            if records:
                data = b"".join(_record(r) for r in records)
                group_offsets.append(SummaryOffset(opcode, summary_start + len(summary), len(data)))
                summary += data
        offsets_start = summary_start + len(summary)
        summary += b"".join(_record(o) for o in group_offsets)
        footer_start = struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, offsets_start)
        crc = zlib.crc32(footer_start, zlib.crc32(summary))
        return bytes(summary) + footer_start + struct.pack("<I", crc)


def _record(record) -> bytes:
    """One mcap record (opcode, length, fields) as bytes."""
    builder = RecordBuilder()
    record.write(builder)
    return builder.end()


# ------------------------------------------------------------------------------------------
