"""A separate process with its own DDS participant: what a ROS 2 node on this host would see.

    python tests/ros2_peer.py --seconds S --out result.json [--domain N]
        [--pose-command X Z PITCH YAW --at T] [--flood-hz HZ] [--commands JSON]

Counts and stamps every message of the bridge's topics; keeps the CDR bytes
(re-serialized from what arrived) of the first messages for the test to decode
with the ``rosbags`` typestore; optionally sends one pose command at ``T`` s,
or floods ``/pose_command`` at ``HZ`` with small moves around the home pose.
``--commands`` is a JSON list of ``{"at": s, "pose": [x, y, z, qx, qy, qz, qw]}``
or ``{"at": s, "joints": [names], "points": [[t, q1, q2, q3, q4], ...]}``.
"""

from __future__ import annotations

import argparse
import json
import math
import time

from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

from rehabpm.kinematics import quaternion_from_pitch_yaw as pose_quaternion
from rehabpm.ros2 import msgs as msg
from rehabpm.ros2.bridge import PUBLISHED_TOPICS
from rehabpm.ros2.dds import NetworkOptions, participant, ros2_qos
from rehabpm.rt.shm import keep_off_cpu


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seconds", type=float, required=True)
    parser.add_argument("--out", required=True)
    parser.add_argument("--domain", type=int, default=None)
    parser.add_argument("--pose-command", type=float, nargs=4, default=None)
    parser.add_argument("--at", type=float, default=1.0)
    parser.add_argument("--flood-hz", type=float, default=0.0)
    parser.add_argument("--home", type=float, nargs=4, default=[0.0, 0.635, 0.0, 0.0])
    parser.add_argument("--commands", default="[]")
    parser.add_argument("--avoid-cpu", type=int, default=None, help="Stay off this CPU.")
    args = parser.parse_args()
    if args.avoid_cpu is not None:
        keep_off_cpu(args.avoid_cpu)
    dp = participant(NetworkOptions(domain_id=args.domain))
    readers = {}
    for topic, cls in PUBLISHED_TOPICS.items():
        qos = ros2_qos(100)
        if topic == "/robot_description":
            qos = ros2_qos(1, transient_local=True)
        readers[topic] = DataReader(dp, Topic(dp, msg.dds_topic(topic), cls, qos=qos), qos=qos)
    command = DataWriter(dp, Topic(dp, "rt/pose_command", msg.PoseStamped, qos=ros2_qos()),
                         qos=ros2_qos())  # fmt: skip
    joint_command = DataWriter(
        dp, Topic(dp, "rt/joint_trajectory", msg.JointTrajectory, qos=ros2_qos()), qos=ros2_qos()
    )
    scripted = sorted(json.loads(args.commands), key=lambda c: c["at"])
    result = {topic: {"count": 0, "stamps_ns": [], "first_cdr_hex": []} for topic in readers}
    result["tf_frames"] = []
    result["diagnostic_names"] = []
    result["diagnostic_messages"] = []
    result["bridge_published"] = []  # [states published, stamp of the last] per diagnostic
    result["joint_names"] = []
    result["commands_sent"] = 0
    sent = False
    # Times count from the first /joint_states received (the run has started then).
    launched = time.monotonic()
    start = None
    flood_period = 1.0 / args.flood_hz if args.flood_hz > 0 else None
    next_flood = None
    k = 0
    while start is None or time.monotonic() - start < args.seconds:
        if start is None and result["/joint_states"]["count"]:
            start = next_flood = time.monotonic()
        if start is None:
            if time.monotonic() - launched > 120.0:
                break
            _take(readers, result)
            time.sleep(0.002)
            continue
        now = time.monotonic() - start
        while scripted and now >= scripted[0]["at"]:
            c = scripted.pop(0)
            if "pose" in c:
                x, y, z, qx, qy, qz, qw = c["pose"]
                command.write(msg.PoseStamped(
                    header=msg.Header(frame_id=c.get("frame", "base")),
                    pose=msg.Pose(position=msg.Point(x=x, y=y, z=z),
                                  orientation=msg.Quaternion(x=qx, y=qy, z=qz, w=qw)),
                ))  # fmt: skip
            else:
                points = [msg.JointTrajectoryPoint(
                    positions=[float(v) for v in p[1:]],
                    time_from_start=msg.Duration(sec=int(p[0]), nanosec=round(p[0] % 1 * 1e9)),
                ) for p in c["points"]]  # fmt: skip
                joint_command.write(msg.JointTrajectory(joint_names=c["joints"], points=points))
            result["commands_sent"] += 1
        if args.pose_command is not None and not sent and now >= args.at:
            x, z, pitch, yaw = args.pose_command
            _send(command, x, z, pitch, yaw)
            result["commands_sent"] += 1
            sent = True
        if flood_period is not None:
            while time.monotonic() >= next_flood:
                h = args.home
                # The same motion at any rate: x follows sin(10 t), t the command's time.
                _send(command, h[0] + 0.002 * math.sin(10.0 * k * flood_period), h[1], h[2], h[3])
                result["commands_sent"] += 1
                k += 1
                next_flood += flood_period
        _take(readers, result)
        time.sleep(0.0005 if flood_period is not None and flood_period < 0.001 else 0.002)
    with open(args.out, "w") as f:
        json.dump(result, f)


def _take(readers, result) -> None:
    for topic, reader in readers.items():
        for sample in reader.take(N=256):
            if not isinstance(sample, PUBLISHED_TOPICS[topic]):
                continue
            entry = result[topic]
            entry["count"] += 1
            header = getattr(sample, "header", None)
            if header is not None:
                entry["stamps_ns"].append(header.stamp.sec * 10**9 + header.stamp.nanosec)
            if len(entry["first_cdr_hex"]) < 3:
                entry["first_cdr_hex"].append(sample.serialize().hex())
            if topic == "/tf":
                for t in sample.transforms:
                    pair = [t.header.frame_id, t.child_frame_id]
                    if pair not in result["tf_frames"]:
                        result["tf_frames"].append(pair)
            if topic == "/joint_states" and not result["joint_names"]:
                result["joint_names"] = list(sample.name)
            if topic == "/diagnostics":
                for status in sample.status:
                    if status.name not in result["diagnostic_names"]:
                        result["diagnostic_names"].append(status.name)
                    if status.name == "rehabpm: command refused":
                        result["diagnostic_messages"].append(status.message)
                    if status.name == "rehabpm: ros2 bridge":
                        values = {v.key: v.value for v in status.values}
                        result["bridge_published"].append(
                            [int(values["states_published"]), int(values["last_state_stamp_ns"])]
                        )
            if topic == "/platform_pose":
                p = sample.pose.position
                o = sample.pose.orientation
                result["last_pose"] = [p.x, p.y, p.z, o.x, o.y, o.z, o.w]


def _send(writer, x: float, z: float, pitch: float, yaw: float) -> None:
    qx, qy, qz, qw = pose_quaternion(pitch, yaw)
    writer.write(msg.PoseStamped(
        header=msg.Header(frame_id="base"),
        pose=msg.Pose(position=msg.Point(x=x, y=0.0, z=z),
                      orientation=msg.Quaternion(x=qx, y=qy, z=qz, w=qw)),
    ))  # fmt: skip


if __name__ == "__main__":
    main()
