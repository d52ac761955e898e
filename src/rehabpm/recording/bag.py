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
``rosbag2`` metadata record (``serialized_metadata``) and the footer
(:mod:`rehabpm.recording.segments`). Messages
are CDR (little endian), byte for byte what ``rclpy`` would publish: a
``rosbags`` message is serialized by the typestore's ``serialize_cdr``, and
the recorder hands over its messages already serialized
(:class:`~rehabpm.recording.messages.Serialized`, from the fixed layouts of
:mod:`rehabpm.recording.messages`, which give the same bytes). Log time and
publish time are both the message stamp (nanoseconds, the caller's clock).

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
the death of the process, not a power cut).
:func:`~rehabpm.recording.recovery.recover` turns it back into a complete file.

Threads
-------
A :class:`Ros2BagWriter` is **not** thread-safe: write, flush and close it from
one thread (the recorder's writer, which drains the recorder's ring and calls
:meth:`Ros2BagWriter.write`, in its own thread or its own process). Closing a
segment (fsync) takes milliseconds there, never on the real-time loop.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from types import TracebackType

from rehabpm.recording.messages import Serialized, typestore
from rehabpm.recording.segments import (
    DEFAULT_QOS,
    MESSAGE_ENCODING,
    SCHEMA_ENCODING,
    FileInfo,
    SegmentFile,
    TopicInfo,
    atomic_write,
    metadata_text,
    offered_qos_yaml,
)

__all__ = ["Ros2BagWriter", "prepare_directory"]


def prepare_directory(directory: str | Path) -> Path:
    """Create ``directory`` for a new bag (and its parents); refuse one that holds a bag.

    Raises ``FileExistsError`` if it already holds ``metadata.yaml`` or ``.mcap`` files,
    and what ``mkdir`` raises if it cannot be made (e.g. a file is in the way).
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    if (directory / "metadata.yaml").exists() or any(directory.glob("*.mcap")):
        raise FileExistsError(f"{directory} already holds a bag; not overwriting it")
    return directory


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
        self._topics: dict[str, TopicInfo] = {}
        self._schemas: dict[str, bytes] = {}
        qos_yaml = offered_qos_yaml(DEFAULT_QOS)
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
            self._topics[name] = TopicInfo(name, msgtype, qos_yaml, store.hash_rihs01(msgtype))

        self.directory = prepare_directory(directory)
        self.segment_duration_ns = round(segment_duration_s * 1e9)
        self.flush_interval_ns = round(flush_interval_s * 1e9)
        self._store = store
        self._segment: SegmentFile | None = None
        self._closed_files: list[FileInfo] = []
        self._closed = False
        self.messages_written = 0
        self._write_metadata()

    # -- public ------------------------------------------------------------------------------

    @property
    def segments(self) -> list[str]:
        """Names of the closed segment files (the ones ``metadata.yaml`` lists)."""
        return [f.path for f in self._closed_files]

    def write(self, topic: str, stamp_ns: int, message) -> None:
        """Write ``message``: a ``rosbags`` message of the topic's type, serialized here, or a
        :class:`~rehabpm.recording.messages.Serialized` one of that type, written as it is.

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
        if type(message) is Serialized:
            data = message.data
        else:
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

    def write_cdr(self, topic: str, stamp_ns: int, data: bytes) -> None:
        """Write ``data``, a message of the topic's type already in CDR (encapsulation first),
        as :meth:`write` does (it is :meth:`write` with a ``Serialized`` message)."""
        info = self._topics.get(topic)
        msgtype = info.msgtype if info is not None else ""  # write() refuses the topic
        self.write(topic, stamp_ns, Serialized(msgtype, bytes(data)))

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

    def _open_segment(self, start_ns: int) -> SegmentFile:
        index = len(self._closed_files)
        path = self.directory / f"{self.directory.name}_{index}.mcap"
        segment = SegmentFile(path, open(path, "xb"), start_ns)
        for msgtype, msgdef in self._schemas.items():
            segment.add_schema(msgtype, SCHEMA_ENCODING, msgdef)
        for t in self._topics.values():
            segment.add_channel(t.name, t.msgtype, MESSAGE_ENCODING, t.channel_metadata())
        self._segment = segment
        return segment

    def _close_segment(self) -> None:
        segment, self._segment = self._segment, None
        assert segment is not None
        self._closed_files.append(segment.close(list(self._topics.values())))
        self._write_metadata()

    def _write_metadata(self) -> None:
        text = metadata_text(list(self._topics.values()), self._closed_files)
        atomic_write(self.directory / "metadata.yaml", text.encode())
