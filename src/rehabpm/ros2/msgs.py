"""ROS 2 messages as Cyclone DDS types, byte-compatible with ROS 2 Jazzy.

ROS 2 (``rmw_cyclonedds_cpp``) maps a message ``pkg/msg/Type`` to the DDS
type ``pkg::msg::dds_::Type_`` and a topic ``/name`` to the DDS topic
``rt/name``, serialized as XCDR1 (plain little-endian CDR). The classes
below declare exactly those names and field types, so a stock ROS 2 node,
``ros2 topic echo``, rviz2 or rosbag2 reads what the bridge writes, with no
ROS installation here. ``tests/test_ros2_msgs.py`` checks every type against
the ``rosbags`` typestore of ROS 2 Jazzy: the same bytes both ways.

ROS 2's ``byte`` is an ``octet`` (one unsigned byte, ``uint8`` here);
``string`` is unbounded; ``T[]`` is an unbounded sequence.

:class:`PortSample` is this project's own type (``rehabpm_msgs``): one
sample of a port sent between the processes of a distributed deployment.
"""

# No ``from __future__ import annotations``: cyclonedds resolves string
# annotations by module attribute lookup, which fails for builtins such as ``str``.

from dataclasses import dataclass, field

from cyclonedds.idl import IdlStruct
from cyclonedds.idl import types as idl
from cyclonedds.idl.types import float64, int32, sequence, uint8, uint32, uint64

__all__ = [
    "DIAGNOSTIC_ERROR",
    "DIAGNOSTIC_OK",
    "DIAGNOSTIC_STALE",
    "DIAGNOSTIC_WARN",
    "ROS_TYPE_NAMES",
    "DiagnosticArray",
    "DiagnosticStatus",
    "Duration",
    "Header",
    "JointState",
    "JointTrajectory",
    "JointTrajectoryPoint",
    "KeyValue",
    "Point",
    "PortSample",
    "Pose",
    "PoseStamped",
    "Quaternion",
    "String",
    "TFMessage",
    "Time",
    "Transform",
    "TransformStamped",
    "Vector3",
    "dds_topic",
    "time_from_ns",
]


def dds_topic(ros_topic: str) -> str:
    """The DDS topic of a ROS 2 topic: ``/joint_states`` -> ``rt/joint_states``."""
    if not ros_topic.startswith("/") or ros_topic == "/":
        raise ValueError(f"a ROS 2 topic is absolute ('/name'), got {ros_topic!r}")
    return "rt" + ros_topic


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32 = 0
    nanosec: uint32 = 0


@dataclass
class Duration(IdlStruct, typename="builtin_interfaces::msg::dds_::Duration_"):
    sec: int32 = 0
    nanosec: uint32 = 0


def time_from_ns(stamp_ns: int) -> Time:
    """A ``builtin_interfaces/Time`` of ``stamp_ns`` nanoseconds."""
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@dataclass
class String(IdlStruct, typename="std_msgs::msg::dds_::String_"):
    data: str = ""


@dataclass
class JointState(IdlStruct, typename="sensor_msgs::msg::dds_::JointState_"):
    header: Header = field(default_factory=Header)
    name: sequence[str] = field(default_factory=list)
    position: sequence[float64] = field(default_factory=list)
    velocity: sequence[float64] = field(default_factory=list)
    effort: sequence[float64] = field(default_factory=list)


@dataclass
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0
    w: float64 = 1.0


@dataclass
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point = field(default_factory=Point)
    orientation: Quaternion = field(default_factory=Quaternion)


@dataclass
class PoseStamped(IdlStruct, typename="geometry_msgs::msg::dds_::PoseStamped_"):
    header: Header = field(default_factory=Header)
    pose: Pose = field(default_factory=Pose)


@dataclass
class Transform(IdlStruct, typename="geometry_msgs::msg::dds_::Transform_"):
    translation: Vector3 = field(default_factory=Vector3)
    rotation: Quaternion = field(default_factory=Quaternion)


@dataclass
class TransformStamped(IdlStruct, typename="geometry_msgs::msg::dds_::TransformStamped_"):
    header: Header = field(default_factory=Header)
    child_frame_id: str = ""
    transform: Transform = field(default_factory=Transform)


@dataclass
class TFMessage(IdlStruct, typename="tf2_msgs::msg::dds_::TFMessage_"):
    transforms: sequence[TransformStamped] = field(default_factory=list)


@dataclass
class KeyValue(IdlStruct, typename="diagnostic_msgs::msg::dds_::KeyValue_"):
    key: str = ""
    value: str = ""


DIAGNOSTIC_OK, DIAGNOSTIC_WARN, DIAGNOSTIC_ERROR, DIAGNOSTIC_STALE = 0, 1, 2, 3
"""``diagnostic_msgs/DiagnosticStatus`` levels."""


@dataclass
class DiagnosticStatus(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticStatus_"):
    level: uint8 = 0
    """One of :data:`DIAGNOSTIC_OK`, ``_WARN``, ``_ERROR``, ``_STALE``."""
    name: str = ""
    message: str = ""
    hardware_id: str = ""
    values: sequence[KeyValue] = field(default_factory=list)


@dataclass
class DiagnosticArray(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticArray_"):
    header: Header = field(default_factory=Header)
    status: sequence[DiagnosticStatus] = field(default_factory=list)


@dataclass
class JointTrajectoryPoint(IdlStruct, typename="trajectory_msgs::msg::dds_::JointTrajectoryPoint_"):
    positions: sequence[float64] = field(default_factory=list)
    velocities: sequence[float64] = field(default_factory=list)
    accelerations: sequence[float64] = field(default_factory=list)
    effort: sequence[float64] = field(default_factory=list)
    time_from_start: Duration = field(default_factory=Duration)


@dataclass
class JointTrajectory(IdlStruct, typename="trajectory_msgs::msg::dds_::JointTrajectory_"):
    header: Header = field(default_factory=Header)
    joint_names: sequence[str] = field(default_factory=list)
    points: sequence[JointTrajectoryPoint] = field(default_factory=list)


@dataclass
class PortSample(IdlStruct, typename="rehabpm_msgs::msg::dds_::PortSample_"):
    """One sample of an output port crossing processes.

    ``stamp`` is the writer's cycle on its ``CLOCK_MONOTONIC`` (the playout's time
    base); ``sequence`` counts the writer's samples (a gap is a lost sample);
    ``time_s`` is the writer's executor time; ``data`` the port's value,
    flattened, as float64 (bool and integer ports convert exactly for the values
    they hold).
    """

    stamp: Time = field(default_factory=Time)
    sequence: uint64 = 0
    time_s: float64 = 0.0
    data: idl.sequence[float64] = field(default_factory=list)


ROS_TYPE_NAMES = {
    Time: "builtin_interfaces/msg/Time",
    Duration: "builtin_interfaces/msg/Duration",
    Header: "std_msgs/msg/Header",
    String: "std_msgs/msg/String",
    JointState: "sensor_msgs/msg/JointState",
    Point: "geometry_msgs/msg/Point",
    Vector3: "geometry_msgs/msg/Vector3",
    Quaternion: "geometry_msgs/msg/Quaternion",
    Pose: "geometry_msgs/msg/Pose",
    PoseStamped: "geometry_msgs/msg/PoseStamped",
    Transform: "geometry_msgs/msg/Transform",
    TransformStamped: "geometry_msgs/msg/TransformStamped",
    TFMessage: "tf2_msgs/msg/TFMessage",
    KeyValue: "diagnostic_msgs/msg/KeyValue",
    DiagnosticStatus: "diagnostic_msgs/msg/DiagnosticStatus",
    DiagnosticArray: "diagnostic_msgs/msg/DiagnosticArray",
    JointTrajectoryPoint: "trajectory_msgs/msg/JointTrajectoryPoint",
    JointTrajectory: "trajectory_msgs/msg/JointTrajectory",
}
"""Each ROS 2 message class and its ROS 2 name (``pkg/msg/Type``)."""
