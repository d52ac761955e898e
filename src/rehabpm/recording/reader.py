"""Read a bag back: with ``rosbags`` (generic), or a recorder's bag fast, as arrays.

- :func:`read_bag`: every message as a ``rosbags`` message object, read with
  ``rosbags``' ``AnyReader``: what ``ros2 bag`` and other tools would read,
  for any bag;
- :func:`read_arrays`: the joint-state and pose topics as arrays
  (:class:`TopicArrays`), for the recorder's bags. It reads the segments that
  ``metadata.yaml`` lists with mcap's reader, gathers each topic's messages
  and decodes them together with the fixed layout of their first message
  (:class:`~rehabpm.recording.messages.FixedLayout`), after checking that
  every message has that layout's constant bytes (names, frame id, array
  lengths). A topic whose messages differ is decoded message by message by
  the typestore instead. About 50 times faster than :func:`read_bag` on a
  recording; ``tests/test_mcap.py`` checks that both give the same values.
- :func:`bag_topics`: the topics, their types and message counts.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader
from ruamel.yaml import YAML  # rosbags' YAML library, which reads metadata.yaml there too

from rehabpm.recording.messages import (
    JOINT_STATE,
    POSE_STAMPED,
    FixedLayout,
    joint_state_layout,
    pose_stamped_layout,
    typestore,
)

__all__ = ["ARRAY_TYPES", "TopicArrays", "bag_topics", "listed_segments", "read_arrays", "read_bag"]

ARRAY_TYPES = (JOINT_STATE, POSE_STAMPED)
"""The message types :func:`read_arrays` reads."""
_JOINT_ARRAYS = ("position", "velocity", "effort")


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


@dataclass(frozen=True)
class TopicArrays:
    """One topic's messages as arrays, one row per message, in stamp order."""

    msgtype: str
    stamp_ns: np.ndarray
    """``(n,)`` int64: each message's log time, ns (the stamp :func:`read_bag` gives)."""
    header_stamp_ns: np.ndarray
    """``(n,)`` int64: each message's ``header.stamp``, ns."""
    frame_id: str
    fields: dict[str, np.ndarray] = field(default_factory=dict)
    """``JointState``: ``position``, ``velocity``, ``effort``, each ``(n, len(names))``, or
    ``(n, 0)`` where the messages leave it empty. ``PoseStamped``: ``position`` ``(n, 3)``
    (x, y, z; m) and ``orientation`` ``(n, 4)`` (x, y, z, w)."""
    names: tuple[str, ...] = ()
    """``JointState``: the joint names."""


def listed_segments(directory: str | Path) -> list[Path]:
    """The segment files ``metadata.yaml`` lists (the closed ones), in its order."""
    directory = Path(directory)
    path = directory / "metadata.yaml"
    if not path.is_file():
        raise FileNotFoundError(f"{directory}: no metadata.yaml (not a rosbag2 directory)")
    info = YAML(typ="safe").load(path.read_text())
    try:
        files = info["rosbag2_bagfile_information"]["relative_file_paths"]
    except (KeyError, TypeError) as exc:
        raise ValueError(f"{path}: no rosbag2_bagfile_information.relative_file_paths") from exc
    return [directory / name for name in files or []]


def read_arrays(
    directory: str | Path, topics: Iterable[str] | None = None
) -> dict[str, TopicArrays]:
    """The topics of the bag in ``directory`` of :data:`ARRAY_TYPES`, as arrays.

    ``topics``: only these (each must be in the bag, of one of those types);
    default: every topic of those types. A topic without messages is left out.
    See the module doc.

    Raises:
        ValueError: a topic asked for is missing or of another type, or its messages
            cannot be stacked (their names, frame ids or array lengths differ).
    """
    wanted = None if topics is None else set(topics)
    raw: dict[str, tuple[str, list[int], list[bytes]]] = {}
    types: dict[str, str] = {}
    for path in listed_segments(directory):
        with open(path, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            schemas = summary.schemas if summary is not None else {}
            for channel in (summary.channels if summary is not None else {}).values():
                schema = schemas.get(channel.schema_id)
                types[channel.topic] = schema.name if schema is not None else ""
            chosen = [
                t for t, msgtype in types.items()
                if (wanted is None and msgtype in ARRAY_TYPES) or (wanted and t in wanted)
            ]  # fmt: skip
            if not chosen:
                continue
            for schema, channel, message in reader.iter_messages(
                topics=chosen, log_time_order=False
            ):
                entry = raw.get(channel.topic)
                if entry is None:
                    entry = raw[channel.topic] = (schema.name, [], [])
                entry[1].append(message.log_time)
                entry[2].append(message.data)
    if wanted is not None:
        for topic in sorted(wanted):
            if types.get(topic) not in ARRAY_TYPES:
                why = "not in the bag" if topic not in types else f"of type {types[topic]}"
                raise ValueError(f"{directory}: topic {topic} is {why}; read_arrays reads "
                                 f"{', '.join(ARRAY_TYPES)} (read_bag reads any)")  # fmt: skip
    return {
        topic: _decode(topic, msgtype, stamps, data)
        for topic, (msgtype, stamps, data) in sorted(raw.items())
    }


def _layout_of(message, msgtype: str) -> FixedLayout | None:
    """The fixed layout of a decoded message, or ``None`` if it has none."""
    if msgtype == POSE_STAMPED:
        return pose_stamped_layout(message.header.frame_id)
    names = tuple(message.name)
    lengths = {f: len(getattr(message, f)) for f in _JOINT_ARRAYS}
    if not names or any(n not in (0, len(names)) for n in lengths.values()):
        return None  # (no names: every array empty; arrays of other lengths: no layout)
    return joint_state_layout(
        names, message.header.frame_id, **{f: n > 0 for f, n in lengths.items()}
    )


def _decode(topic: str, msgtype: str, stamps: list[int], data: list[bytes]) -> TopicArrays:
    stamp_ns = np.array(stamps, dtype=np.int64)
    order = np.argsort(stamp_ns, kind="stable")  # the files' order is already it, usually
    data = [data[k] for k in order.tolist()]
    stamp_ns = stamp_ns[order]
    store = typestore()
    first = store.deserialize_cdr(data[0], msgtype)
    layout = _layout_of(first, msgtype)
    names = tuple(first.name) if msgtype == JOINT_STATE else ()
    if layout is not None and all(len(d) == layout.size for d in data):
        block = np.frombuffer(b"".join(data), dtype=np.uint8).reshape(len(data), layout.size)
        if np.all(layout.matches(block)):
            values = layout.deserialize(block)
            header = values.pop("stamp_ns")
            if msgtype == JOINT_STATE:
                empty = np.empty((len(data), 0))
                values = {f: values.get(f, empty) for f in _JOINT_ARRAYS}
            return TopicArrays(msgtype, stamp_ns, header, first.header.frame_id, values, names)
    return _decode_each(topic, msgtype, stamp_ns, [store.deserialize_cdr(d, msgtype) for d in data])


def _decode_each(topic: str, msgtype: str, stamp_ns: np.ndarray, messages: list) -> TopicArrays:
    """The slow path: messages decoded one by one, stacked if they have one shape."""
    first = messages[0]
    frame_ids = {m.header.frame_id for m in messages}
    header = np.array(
        [m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec for m in messages],
        dtype=np.int64,
    )
    if msgtype == POSE_STAMPED:
        fields = {
            "position": np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z]
                                  for m in messages]),
            "orientation": np.array([[m.pose.orientation.x, m.pose.orientation.y,
                                      m.pose.orientation.z, m.pose.orientation.w]
                                     for m in messages]),
        }  # fmt: skip
        names: tuple[str, ...] = ()
    else:
        names = tuple(first.name)
        if any(tuple(m.name) != names for m in messages):
            raise ValueError(f"{topic}: the messages name different joints; use read_bag")
        fields = {}
        for f in _JOINT_ARRAYS:
            lengths = {len(getattr(m, f)) for m in messages}
            if len(lengths) > 1:
                raise ValueError(f"{topic}: {f} has {sorted(lengths)} values; use read_bag")
            fields[f] = np.array([getattr(m, f) for m in messages], dtype=np.float64).reshape(
                len(messages), lengths.pop()
            )
    if len(frame_ids) > 1:
        raise ValueError(f"{topic}: the messages are in frames {sorted(frame_ids)}; use read_bag")
    return TopicArrays(msgtype, stamp_ns, header, first.header.frame_id, fields, names)
