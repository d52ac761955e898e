"""The DDS message types are byte-compatible with ROS 2 Jazzy (the ``rosbags`` typestore)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rehabpm.recording.messages import typestore
from rehabpm.ros2 import msgs as m

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
text = st.text(st.characters(codec="utf-8", exclude_characters="\x00"), max_size=12)
floats = st.lists(finite, max_size=5)


def _field_is_float_array(cls, name: str) -> bool:
    return "float64" in str(cls.__annotations__[name])


def _normalise_empty(value, store):
    # rosbags wants numpy arrays for float64[] even when empty.
    if dataclasses.is_dataclass(value):
        cls = store.types[m.ROS_TYPE_NAMES[type(value)]]
        kwargs = {}
        for f in dataclasses.fields(value):
            v = getattr(value, f.name)
            if isinstance(v, list) and not v and _field_is_float_array(type(value), f.name):
                kwargs[f.name] = np.array([], dtype=np.float64)
            else:
                kwargs[f.name] = _normalise_empty(v, store)
        return cls(**kwargs)
    if isinstance(value, list):
        if value and all(isinstance(v, float) for v in value):
            return np.array(value, dtype=np.float64)
        return [_normalise_empty(v, store) for v in value]
    return value


def _check_both_ways(message) -> None:
    store = typestore()
    name = m.ROS_TYPE_NAMES[type(message)]
    theirs = bytes(store.serialize_cdr(_normalise_empty(message, store), name))
    ours = bytes(message.serialize())
    assert ours == theirs, name
    assert type(message).deserialize(theirs) == message
    back = store.deserialize_cdr(ours, name)
    assert bytes(store.serialize_cdr(back, name)) == ours


times = st.builds(m.Time, sec=st.integers(-(2**31), 2**31 - 1), nanosec=st.integers(0, 999_999_999))
headers = st.builds(m.Header, stamp=times, frame_id=text)
quaternions = st.builds(m.Quaternion, x=finite, y=finite, z=finite, w=finite)
poses = st.builds(
    m.Pose, position=st.builds(m.Point, x=finite, y=finite, z=finite), orientation=quaternions
)
transforms = st.builds(
    m.TransformStamped, header=headers, child_frame_id=text,
    transform=st.builds(m.Transform, translation=st.builds(m.Vector3, x=finite, y=finite, z=finite),
                        rotation=quaternions),
)  # fmt: skip
statuses = st.builds(
    m.DiagnosticStatus, level=st.integers(0, 3), name=text, message=text, hardware_id=text,
    values=st.lists(st.builds(m.KeyValue, key=text, value=text), max_size=3),
)  # fmt: skip
points = st.builds(
    m.JointTrajectoryPoint, positions=floats, velocities=floats, accelerations=floats,
    effort=floats, time_from_start=st.builds(m.Duration, sec=st.integers(0, 100),
                                             nanosec=st.integers(0, 999_999_999)),
)  # fmt: skip

MESSAGES = {
    "JointState": st.builds(
        m.JointState,
        header=headers,
        name=st.lists(text, max_size=4),
        position=floats,
        velocity=floats,
        effort=floats,
    ),
    "PoseStamped": st.builds(m.PoseStamped, header=headers, pose=poses),
    "TFMessage": st.builds(m.TFMessage, transforms=st.lists(transforms, max_size=3)),
    "DiagnosticArray": st.builds(
        m.DiagnosticArray, header=headers, status=st.lists(statuses, max_size=3)
    ),
    "JointTrajectory": st.builds(
        m.JointTrajectory,
        header=headers,
        joint_names=st.lists(text, max_size=4),
        points=st.lists(points, max_size=3),
    ),
    "String": st.builds(m.String, data=text),
}


@pytest.mark.parametrize("kind", sorted(MESSAGES))
@settings(max_examples=40, deadline=None, derandomize=True)
@given(data=st.data())
def test_same_bytes_as_ros2_jazzy_both_ways(kind, data) -> None:
    _check_both_ways(data.draw(MESSAGES[kind]))


def test_every_type_is_named_as_ros2_names_it_on_dds() -> None:
    for cls, ros_name in m.ROS_TYPE_NAMES.items():
        package, _, type_name = ros_name.split("/")
        assert cls.__idl_typename__ == f"{package}::msg::dds_::{type_name}_"
    assert m.dds_topic("/joint_states") == "rt/joint_states"
    assert m.dds_topic("/a/b") == "rt/a/b"
    with pytest.raises(ValueError, match="absolute"):
        m.dds_topic("joint_states")


def test_time_from_ns_splits_seconds_exactly() -> None:
    assert m.time_from_ns(1_500_000_123) == m.Time(1, 500_000_123)
    assert m.time_from_ns(0) == m.Time(0, 0)
    t = m.time_from_ns(2**40 + 7)
    assert t.sec * 1_000_000_000 + t.nanosec == 2**40 + 7
    assert math.isclose(t.sec, 1099, abs_tol=1)


def test_port_sample_round_trips() -> None:
    sample = m.PortSample(stamp=m.Time(3, 4), sequence=2**40, time_s=1.5, data=[1.0, -2.5, 0.0])
    assert m.PortSample.deserialize(sample.serialize()) == sample
