"""Complete a bag after a crash: salvage its open segment, list every segment again.

:func:`recover` rebuilds a complete bag from what was flushed: every ``.mcap``
file of the directory without a readable summary and footer is read with
mcap's stream reader up to the first truncated or corrupt record, and the
schemas, channels and messages read are written again as a complete MCAP file
(same name, temporary file, fsync, ``os.replace``); then ``metadata.yaml`` is
rebuilt from all segment files (only if it changes). On a complete bag it
changes nothing. It is meant for bags written by
:class:`~rehabpm.recording.bag.Ros2BagWriter` (whose module doc says what a
crash leaves): ``custom_data`` of foreign bags is not kept.
"""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from pathlib import Path

from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader

from rehabpm.recording.segments import (
    FileInfo,
    SegmentFile,
    TopicInfo,
    atomic_write,
    fsync_directory,
    metadata_text,
)

__all__ = ["recover"]

_SEGMENT_RE = re.compile(r"_(\d+)\.mcap$")


def _segment_key(path: Path) -> tuple:
    m = _SEGMENT_RE.search(path.name)
    return (0, int(m.group(1)), path.name) if m else (1, 0, path.name)


def _read_complete(path: Path) -> tuple[list[Schema], list[Channel], FileInfo] | None:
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
    info = FileInfo(path.name, int(stats.message_start_time), int(stats.message_end_time), counts)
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


def _rewrite(path: Path, schemas, channels, messages) -> FileInfo:
    """Write the salvaged records as a complete MCAP file in place of ``path``."""
    tmp = path.with_name(path.name + ".recover.tmp")
    schema_names = {s.id: s.name for s in schemas}
    segment = SegmentFile(path, open(tmp, "wb"), 0)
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
    fsync_directory(path.parent)
    return info


def _topics_of(schemas: Sequence[Schema], channels: Sequence[Channel]) -> list[TopicInfo]:
    names = {s.id: s.name for s in schemas}
    return [
        TopicInfo(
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
    topics: dict[str, TopicInfo] = {}
    files: list[FileInfo] = []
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
    text = metadata_text(list(topics.values()), files)
    meta = directory / "metadata.yaml"
    old = meta.read_text() if meta.exists() else None
    if old != text:
        atomic_write(meta, text.encode())
    return {
        "segments": [f.path for f in files],
        "recovered": recovered,
        "salvaged": salvaged,
        "message_count": sum(f.message_count for f in files),
        "metadata_rewritten": old != text,
    }
