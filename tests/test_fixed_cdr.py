"""The fixed-layout CDR of :mod:`rehabpm.recording.messages`: the rosbags typestore's bytes."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rehabpm.recording.messages import (
    JOINT_STATE,
    POSE_STAMPED,
    Serialized,
    joint_state,
    joint_state_layout,
    pose_stamped,
    pose_stamped_layout,
    typestore,
)

NS_PER_S = 1_000_000_000
stamps = st.integers(0, 2**31 * NS_PER_S - 1)
text = st.text(st.characters(codec="utf-8", exclude_characters="\x00"), max_size=12)
any_float = st.floats(width=64)  # NaN and the infinities included
FIELDS = ("position", "velocity", "effort")


@st.composite
def joint_state_blocks(draw):
    """Names, frame id, which arrays are filled, and a block of stamps and values."""
    names = tuple(draw(st.lists(text, max_size=5)))
    frame_id = draw(text)
    # An array is filled with one value per name (with no names, every array is empty).
    filled = {f: bool(names) and draw(st.booleans()) for f in FIELDS}
    n = draw(st.integers(1, 4))
    block_stamps = draw(st.lists(stamps, min_size=n, max_size=n))
    values = {
        f: np.array(draw(st.lists(st.lists(any_float, min_size=len(names), max_size=len(names)),
                                  min_size=n, max_size=n)), dtype=np.float64).reshape(n, len(names))
        for f, on in filled.items() if on
    }  # fmt: skip
    return names, frame_id, filled, block_stamps, values


@st.composite
def pose_blocks(draw):
    frame_id = draw(text)
    n = draw(st.integers(1, 4))
    block_stamps = draw(st.lists(stamps, min_size=n, max_size=n))
    numbers = np.array(
        draw(st.lists(st.lists(any_float, min_size=7, max_size=7), min_size=n, max_size=n))
    )
    return frame_id, block_stamps, numbers


def _same_floats(a, b) -> bool:
    """Equal bit for bit (NaN payloads included)."""
    return np.asarray(a, dtype=np.float64).tobytes() == np.asarray(b, dtype=np.float64).tobytes()


@settings(max_examples=300, deadline=None, derandomize=True)
@given(joint_state_blocks())
def test_joint_state_bytes_are_the_typestores(block):
    names, frame_id, filled, block_stamps, values = block
    layout = joint_state_layout(names, frame_id, **filled)
    data = layout.serialize(np.array(block_stamps), **values)
    store = typestore()
    assert len(data) == len(block_stamps)
    for k, (stamp, ours) in enumerate(zip(block_stamps, data, strict=True)):
        arrays = {f: values[f][k] for f in values}
        message = joint_state(stamp, names, frame_id=frame_id, **arrays)
        assert ours == bytes(store.serialize_cdr(message, JOINT_STATE))
        assert len(ours) == layout.size
    # ... and read back: the same numbers.
    back = layout.deserialize(np.frombuffer(b"".join(data), dtype=np.uint8).reshape(len(data), -1))
    assert back["stamp_ns"].tolist() == block_stamps
    assert set(back) == {"stamp_ns", *values}
    for field, expected in values.items():
        assert _same_floats(back[field], expected), field


@settings(max_examples=200, deadline=None, derandomize=True)
@given(pose_blocks())
def test_pose_stamped_bytes_are_the_typestores(block):
    frame_id, block_stamps, numbers = block
    layout = pose_stamped_layout(frame_id)
    data = layout.serialize(
        np.array(block_stamps), position=numbers[:, :3], orientation=numbers[:, 3:]
    )
    store = typestore()
    for stamp, row, ours in zip(block_stamps, numbers.tolist(), data, strict=True):
        message = pose_stamped(stamp, *row, frame_id)
        assert ours == bytes(store.serialize_cdr(message, POSE_STAMPED))
        back = store.deserialize_cdr(ours, POSE_STAMPED)  # and rosbags reads them
        assert back.header.frame_id == frame_id
        assert (back.header.stamp.sec, back.header.stamp.nanosec) == divmod(stamp, NS_PER_S)
        assert _same_floats([back.pose.position.x, back.pose.orientation.w], [row[0], row[6]])
    back = layout.deserialize(np.frombuffer(b"".join(data), dtype=np.uint8).reshape(len(data), -1))
    assert _same_floats(back["position"], numbers[:, :3])
    assert _same_floats(back["orientation"], numbers[:, 3:])


def test_the_recorders_layouts_in_numbers():
    names = ("q13", "q23", "q33", "q42")
    # encapsulation 4, stamp 8, frame id "" 4 + 1 (+3 padding), 4 names of 4 + 4 bytes,
    # then each array: its count (4), padding to 8 (4) and 4 doubles (32), or its count alone.
    assert joint_state_layout(names, position=True, velocity=True).size == 4 + 8 + 8 + 4 + 32 + 80
    assert joint_state_layout(names).size == 4 + 8 + 8 + 4 + 32 + 3 * 4
    # encapsulation 4, stamp 8, "base" 4 + 5 (+7 padding to 8), 7 doubles.
    assert pose_stamped_layout("base").size == 4 + 8 + 16 + 56


def test_bad_input_is_refused():
    layout = joint_state_layout(("a", "b"), position=True)
    with pytest.raises(ValueError, match=r"fields \['position'\], got \['velocity'\]"):
        layout.serialize(np.array([0]), velocity=np.zeros((1, 2)))
    with pytest.raises(ValueError, match="stamps must be in"):
        layout.serialize(np.array([-1]), position=np.zeros((1, 2)))
    with pytest.raises(ValueError, match="NUL"):
        joint_state_layout(("a\0b",))
    other = joint_state_layout(("a", "c"), position=True)  # same size, another name
    data = np.frombuffer(other.serialize([0], position=np.zeros((1, 2)))[0], dtype=np.uint8)
    with pytest.raises(ValueError, match="message 0 of 1 is not of this layout"):
        layout.deserialize(data.reshape(1, -1))
    assert repr(Serialized(JOINT_STATE, b"1234")) == (
        "Serialized('sensor_msgs/msg/JointState', 4 bytes)"
    )
