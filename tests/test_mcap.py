"""rosbag2 (MCAP) recording, :mod:`rehabpm.recording.bag` and its recovery: read back with
rosbags and mcap."""

from __future__ import annotations

import hashlib
import math
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader
from ruamel.yaml import YAML  # rosbags' own YAML library: an independent reader of our YAML

from rehabpm.kinematics import quaternion_from_matrix as quaternion_from_rotation
from rehabpm.recording.bag import Ros2BagWriter
from rehabpm.recording.messages import (
    Serialized,
    joint_state,
    joint_state_layout,
    pose_stamped,
    pose_stamped_layout,
    typestore,
)
from rehabpm.recording.reader import bag_topics, read_arrays, read_bag
from rehabpm.recording.recovery import recover
from rehabpm.recording.segments import yaml_dump

REPO = Path(__file__).resolve().parents[1]
NAMES = ("q13", "q23", "q33", "q42")
JS, PS = "sensor_msgs/msg/JointState", "geometry_msgs/msg/PoseStamped"
TOPICS = {"/joint_states": JS, "/pose_reference": PS}
MS = 1_000_000  # ns


def _joints(k: int):
    """The k-th sample (1 kHz): stamp, positions, velocities."""
    stamp = k * MS
    position = [0.001 * k, -0.5 + 1e-4 * k, math.sin(k / 100.0), 1.0 / (k + 1)]
    velocity = [1.0, 0.1 * k, math.cos(k / 100.0), -float(k)]
    return stamp, position, velocity


def _pose(k: int):
    return pose_stamped(k * MS, 0.001 * k, 0.0, 0.9, 0.0, math.sin(k / 1e3), 0.0, 1.0, "base")


def _write_samples(writer: Ros2BagWriter, ks) -> None:
    for k in ks:
        stamp, position, velocity = _joints(k)
        writer.write(
            "/joint_states", stamp, joint_state(stamp, NAMES, position=position, velocity=velocity)
        )
        writer.write("/pose_reference", stamp, _pose(k))


def _mcap_files(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.glob("*.mcap"))


def _metadata(directory: Path) -> dict:
    return YAML(typ="safe").load((directory / "metadata.yaml").read_text())[
        "rosbag2_bagfile_information"
    ]


def _has_footer(path: Path) -> bool:
    try:
        with open(path, "rb") as f:
            return make_reader(f).get_summary() is not None
    except Exception:
        return False


def _stamps(directory: Path) -> dict[str, list[int]]:
    out: dict[str, list[int]] = {topic: [] for topic in TOPICS}
    for topic, stamp, message in read_bag(directory):
        out[topic].append(stamp)
        ns = message.header.stamp.sec * 1_000_000_000 + message.header.stamp.nanosec
        assert ns == stamp
        k = stamp // MS
        if topic == "/joint_states":
            np.testing.assert_array_equal(message.position, _joints(k)[1])
        else:
            assert message.pose.position.x == 0.001 * k
    return out


# ------------------------------------------------------------------------------------------


def test_segments_round_trip_through_rosbags(tmp_path):
    bag = tmp_path / "run"
    with Ros2BagWriter(bag, TOPICS, segment_duration_s=1.0) as writer:
        _write_samples(writer, range(3500))  # 3.5 s at 1 kHz
    names = ["run_0.mcap", "run_1.mcap", "run_2.mcap", "run_3.mcap"]
    assert _mcap_files(bag) == names
    assert writer.segments == names
    assert writer.messages_written == 7000

    # metadata.yaml, read by a YAML library and by rosbags
    meta = _metadata(bag)
    assert meta["version"] == 9
    assert meta["storage_identifier"] == "mcap"
    assert meta["relative_file_paths"] == names
    assert [f["path"] for f in meta["files"]] == names
    assert [f["message_count"] for f in meta["files"]] == [2000, 2000, 2000, 1000]
    assert [f["starting_time"]["nanoseconds_since_epoch"] for f in meta["files"]] == [
        0,
        1_000_000_000,
        2_000_000_000,
        3_000_000_000,
    ]
    assert [f["duration"]["nanoseconds"] for f in meta["files"]] == [999 * MS] * 3 + [499 * MS]
    assert meta["message_count"] == 7000
    assert meta["duration"]["nanoseconds"] == 3499 * MS
    assert meta["starting_time"]["nanoseconds_since_epoch"] == 0
    assert [
        (t["topic_metadata"]["name"], t["topic_metadata"]["type"], t["message_count"])
        for t in meta["topics_with_message_count"]
    ] == [("/joint_states", JS, 3500), ("/pose_reference", PS, 3500)]
    store = typestore()
    for t in meta["topics_with_message_count"]:
        assert t["topic_metadata"]["serialization_format"] == "cdr"
        assert t["topic_metadata"]["type_description_hash"] == store.hash_rihs01(
            t["topic_metadata"]["type"]
        )
        assert t["topic_metadata"]["offered_qos_profiles"][0]["reliability"] == "reliable"
    assert bag_topics(bag) == {"/joint_states": (JS, 3500), "/pose_reference": (PS, 3500)}
    with Reader(bag) as reader:
        assert reader.message_count == 7000
        assert reader.start_time == 0
        assert reader.end_time == 3499 * MS + 1

    # every message back, with its stamp and values (AnyReader with the Jazzy typestore)
    with AnyReader([bag], default_typestore=store) as reader:
        got: dict[str, list] = {"/joint_states": [], "/pose_reference": []}
        for connection, stamp, raw in reader.messages():
            got[connection.topic].append((stamp, reader.deserialize(raw, connection.msgtype)))
    for topic in TOPICS:
        assert [s for s, _ in got[topic]] == [k * MS for k in range(3500)]
    for k, (stamp, message) in enumerate(got["/joint_states"]):
        _, position, velocity = _joints(k)
        assert message.name == list(NAMES)
        np.testing.assert_array_equal(message.position, position)
        np.testing.assert_array_equal(message.velocity, velocity)
        assert message.effort.shape == (0,)
        assert (message.header.stamp.sec, message.header.stamp.nanosec) == divmod(stamp, 10**9)
    for k, (_, message) in enumerate(got["/pose_reference"]):
        expected = _pose(k)
        assert message.header.frame_id == "base"
        assert message.pose.position.x == expected.pose.position.x
        assert message.pose.orientation.y == expected.pose.orientation.y


def test_mcap_schemas_and_cdr_bytes_are_ros2(tmp_path):
    bag = tmp_path / "run"
    with Ros2BagWriter(bag, TOPICS, segment_duration_s=1.0) as writer:
        _write_samples(writer, range(1500))
    store = typestore()
    for name in _mcap_files(bag):
        with open(bag / name, "rb") as f:
            reader = make_reader(f, validate_crcs=True)
            assert reader.get_header().profile == "ros2"
            summary = reader.get_summary()
            schemas = {s.name: s for s in summary.schemas.values()}
            assert sorted(schemas) == [PS, JS]
            for typename, schema in schemas.items():
                assert schema.encoding == "ros2msg"
                assert schema.data == store.generate_msgdef(typename, ros_version=2)[0].encode()
            assert {c.topic: c.message_encoding for c in summary.channels.values()} == {
                "/joint_states": "cdr",
                "/pose_reference": "cdr",
            }
            for c in summary.channels.values():
                assert c.metadata["topic_type_hash"] == store.hash_rihs01(TOPICS[c.topic])
                assert "reliability: reliable" in c.metadata["offered_qos_profiles"]
            n = 0
            for _, channel, message in reader.iter_messages():
                k = message.log_time // MS
                assert message.publish_time == message.log_time
                if channel.topic == "/joint_states":
                    stamp, position, velocity = _joints(k)
                    expected = joint_state(stamp, NAMES, position=position, velocity=velocity)
                else:
                    expected = _pose(k)
                typename = TOPICS[channel.topic]
                assert message.data == bytes(store.serialize_cdr(expected, typename))
                n += 1
            assert n == summary.statistics.message_count == (2000 if name == "run_0.mcap" else 1000)


def test_recover_on_a_complete_bag_changes_nothing(tmp_path):
    bag = tmp_path / "run"
    with Ros2BagWriter(bag, TOPICS, segment_duration_s=0.5) as writer:
        _write_samples(writer, range(1200))
    before = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in bag.iterdir()}
    report = recover(bag)
    assert report == {
        "segments": ["run_0.mcap", "run_1.mcap", "run_2.mcap"],
        "recovered": [],
        "salvaged": {},
        "message_count": 2400,
        "metadata_rewritten": False,
    }
    after = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in bag.iterdir()}
    assert after == before
    assert recover(bag) == report
    assert sum(1 for _ in read_bag(bag)) == 2400


def test_recover_salvages_a_truncated_open_segment(tmp_path):
    bag = tmp_path / "run"
    writer = Ros2BagWriter(bag, TOPICS, segment_duration_s=1.0, flush_interval_s=0.1)
    _write_samples(writer, range(1450))  # segment 1 open: 1.0 .. 1.449 s
    writer.flush()  # everything written so far is in the file, the footer is not
    open_segment = bag / "run_1.mcap"
    size = open_segment.stat().st_size
    assert not _has_footer(open_segment)
    assert _metadata(bag)["relative_file_paths"] == ["run_0.mcap"]
    assert {t: len(s) for t, s in _stamps(bag).items()} == {t: 1000 for t in TOPICS}

    copies = {}
    for cut in (size, size - 5, size // 2, 40):  # whole, torn last record, half, header only
        copy = tmp_path / f"cut{cut}" / "run"
        shutil.copytree(bag, copy)
        with open(copy / "run_1.mcap", "r+b") as f:
            f.truncate(cut)
        copies[cut] = copy
    writer.close()

    # the whole flushed file: every message comes back
    report = recover(copies[size])
    assert report["recovered"] == ["run_1.mcap"]
    assert report["salvaged"] == {"/joint_states": 450, "/pose_reference": 450}
    assert report["segments"] == ["run_0.mcap", "run_1.mcap"]
    assert report["message_count"] == 2900
    assert report["metadata_rewritten"] is True
    assert _stamps(copies[size]) == {t: [k * MS for k in range(1450)] for t in TOPICS}
    assert all(_has_footer(copies[size] / n) for n in _mcap_files(copies[size]))
    again = recover(copies[size])
    assert (again["recovered"], again["metadata_rewritten"], again["message_count"]) == (
        [],
        False,
        2900,
    )

    # torn or cut files: a prefix of the chunks, no gaps, always a readable bag
    previous = 2900
    for cut in (size - 5, size // 2, 40):
        report = recover(copies[cut])
        stamps = _stamps(copies[cut])
        assert report["message_count"] == sum(len(s) for s in stamps.values()) <= previous
        previous = report["message_count"]
        for topic in TOPICS:
            n = len(stamps[topic])
            assert stamps[topic] == [k * MS for k in range(n)]
            assert n >= 1000  # segment 0 is untouched
        assert _metadata(copies[cut])["relative_file_paths"] == ["run_0.mcap", "run_1.mcap"]
    assert recover(copies[40])["message_count"] == 2000  # nothing in the header-only file


_KILLED_WRITER = textwrap.dedent(
    """
    import math, sys, time
    from pathlib import Path
    from rehabpm.recording.bag import Ros2BagWriter
    from rehabpm.recording.messages import joint_state, pose_stamped

    names = ("q13", "q23", "q33", "q42")
    topics = {"/joint_states": "sensor_msgs/msg/JointState",
              "/pose_reference": "geometry_msgs/msg/PoseStamped"}
    writer = Ros2BagWriter(Path(sys.argv[1]), topics, segment_duration_s=1.0,
                           flush_interval_s=0.1)
    t0 = time.perf_counter()
    k = 0
    while True:  # until killed: a fake 1 kHz clock, paced at about real time
        stamp = k * 1_000_000
        position = [0.001 * k, -0.5 + 1e-4 * k, math.sin(k / 100.0), 1.0 / (k + 1)]
        writer.write("/joint_states", stamp, joint_state(stamp, names, position=position))
        writer.write("/pose_reference", stamp,
                     pose_stamped(stamp, 0.001 * k, 0.0, 0.9, 0.0, 0.0, 0.0, 1.0, "base"))
        if k % 10 == 0:
            print(stamp, flush=True)  # both messages of this stamp were written
        k += 1
        ahead = k * 1e-3 - (time.perf_counter() - t0)
        if ahead > 0:
            time.sleep(ahead)
    """
)


def _stamps_of(directory: Path) -> dict[str, list[int]]:
    out: dict[str, list[int]] = {topic: [] for topic in TOPICS}
    for topic, stamp, message in read_bag(directory):
        out[topic].append(stamp)
        k = stamp // MS
        if topic == "/joint_states":
            assert message.position[0] == 0.001 * k
    return out


def test_sigkill_keeps_closed_segments_and_recover_salvages_the_open_one(tmp_path):
    bag = tmp_path / "run"
    env = dict(os.environ, PYTHONPATH=str(REPO / "src"))
    proc = subprocess.Popen(
        [sys.executable, "-c", _KILLED_WRITER, str(bag)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    last = -1
    try:
        for line in proc.stdout:
            last = int(line)
            if last >= 2_500_000_000:  # 2.5 s of stamps written
                break
        proc.kill()  # SIGKILL: no close, no footer, no final metadata
    finally:
        proc.kill()
        rest, err = proc.communicate()
    assert last >= 2_500_000_000, f"the writer stopped early: {err}"
    for line in rest.splitlines(keepends=True):  # printed before it died: written too
        if line.endswith("\n"):
            last = int(line)
    assert proc.returncode == -9

    # directly, without recover: every message at least 1 s older than the last one written
    files = _mcap_files(bag)
    listed = _metadata(bag)["relative_file_paths"]
    unlisted = [n for n in files if n not in listed]
    assert all(_has_footer(bag / n) for n in listed)
    assert len(unlisted) == 1
    direct = _stamps_of(bag)
    for topic in TOPICS:
        n = len(direct[topic])
        assert direct[topic] == [k * MS for k in range(n)]  # a prefix, no gap
        assert direct[topic][-1] >= last - 1_000_000_000
    broken = [n for n in files if not _has_footer(bag / n)]

    # recover: what was flushed (every 0.1 s of stamps) comes back, the bag is complete
    report = recover(bag)
    assert report["recovered"] == broken
    assert report["segments"] == files
    recovered = _stamps_of(bag)
    for topic in TOPICS:
        n = len(recovered[topic])
        assert recovered[topic] == [k * MS for k in range(n)]
        assert recovered[topic][-1] >= last - 200 * MS
        assert n > len([s for s in direct[topic] if s <= last - 1_000_000_000])
        assert n >= len(direct[topic])
    assert report["message_count"] == sum(len(s) for s in recovered.values())
    assert sum(report["salvaged"].values()) == report["message_count"] - sum(
        len(s) for s in direct.values()
    )
    meta = _metadata(bag)
    assert meta["relative_file_paths"] == files
    assert meta["message_count"] == report["message_count"]
    assert all(_has_footer(bag / n) for n in files)
    assert recover(bag)["metadata_rewritten"] is False


# ------------------------------------------------------------------------------------------


def test_bad_input(tmp_path):
    with pytest.raises(ValueError, match="sensor_msgs/msg/NoSuchType"):
        Ros2BagWriter(tmp_path / "a", {"/x": "sensor_msgs/msg/NoSuchType"})
    with pytest.raises(ValueError, match="segment_duration_s"):
        Ros2BagWriter(tmp_path / "b", TOPICS, segment_duration_s=0.0)
    with pytest.raises(ValueError, match="no topics"):
        Ros2BagWriter(tmp_path / "c", {})
    bag = tmp_path / "run"
    writer = Ros2BagWriter(bag, TOPICS)
    message = joint_state(0, NAMES, position=[0.0] * 4)
    with pytest.raises(ValueError, match="/not_a_topic"):
        writer.write("/not_a_topic", 0, message)
    with pytest.raises(ValueError, match="geometry_msgs/msg/PoseStamped"):
        writer.write("/pose_reference", 0, message)
    with pytest.raises(ValueError, match="negative stamp"):
        writer.write("/joint_states", -1, message)
    with pytest.raises(ValueError, match="3 values for 4 names"):
        joint_state(0, NAMES, position=[0.0] * 3)
    writer.close()
    with pytest.raises(RuntimeError, match="closed"):
        writer.write("/joint_states", 0, message)
    with pytest.raises(FileExistsError):
        Ros2BagWriter(bag, TOPICS)


def test_stamps_may_go_back_inside_the_open_segment_only(tmp_path):
    bag = tmp_path / "run"
    with Ros2BagWriter(bag, {"/joint_states": JS}, segment_duration_s=1.0) as writer:
        for ms in (5, 10, 7, 999, 500):  # backwards, but not before the segment's start
            writer.write("/joint_states", ms * MS, joint_state(ms * MS, ["a"], position=[ms]))
        with pytest.raises(ValueError, match="before the open segment's start"):
            writer.write("/joint_states", 4 * MS, joint_state(4 * MS, ["a"]))
        writer.write("/joint_states", 1010 * MS, joint_state(1010 * MS, ["a"], position=[1010]))
        with pytest.raises(ValueError, match="before the open segment's start"):
            writer.write("/joint_states", 1000 * MS, joint_state(1000 * MS, ["a"]))
    got = [(stamp, float(m.position[0])) for _, stamp, m in read_bag(bag)]
    assert got == [(ms * MS, float(ms)) for ms in (5, 7, 10, 500, 999, 1010)]
    files = _metadata(bag)["files"]
    assert [(f["path"], f["message_count"]) for f in files] == [
        ("run_0.mcap", 5),
        ("run_1.mcap", 1),
    ]
    assert files[0]["starting_time"]["nanoseconds_since_epoch"] == 5 * MS
    assert files[0]["duration"]["nanoseconds"] == 994 * MS


def test_a_bag_without_messages_is_valid(tmp_path):
    bag = tmp_path / "empty"
    with Ros2BagWriter(bag, TOPICS):
        pass
    assert _mcap_files(bag) == []
    assert bag_topics(bag) == {"/joint_states": (JS, 0), "/pose_reference": (PS, 0)}
    assert list(read_bag(bag)) == []
    assert _metadata(bag)["relative_file_paths"] == []


def test_message_helpers():
    m = joint_state(1_500_000_001, NAMES, effort=np.arange(4.0), frame_id="base")
    assert (m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id) == (
        1,
        500_000_001,
        "base",
    )
    assert (m.position.shape, m.velocity.shape) == ((0,), (0,))
    np.testing.assert_array_equal(m.effort, [0.0, 1.0, 2.0, 3.0])
    p = pose_stamped(7, 1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0, "base")
    assert (p.pose.position.x, p.pose.position.y, p.pose.position.z) == (1.0, 2.0, 3.0)
    assert p.pose.orientation.w == 1.0

    assert quaternion_from_rotation(np.eye(3)).tolist() == [0.0, 0.0, 0.0, 1.0]
    a = 0.3
    Rz = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0, 0, 1]])
    np.testing.assert_allclose(
        quaternion_from_rotation(Rz), (0.0, 0.0, math.sin(a / 2), math.cos(a / 2)), atol=1e-15
    )
    Rx_pi = np.diag([1.0, -1.0, -1.0])  # the trace <= 0 branches
    np.testing.assert_allclose(quaternion_from_rotation(Rx_pi), (1.0, 0.0, 0.0, 0.0), atol=1e-15)
    Ry_pi = np.diag([-1.0, 1.0, -1.0])
    np.testing.assert_allclose(quaternion_from_rotation(Ry_pi), (0.0, 1.0, 0.0, 0.0), atol=1e-15)
    Rz_pi = np.diag([-1.0, -1.0, 1.0])
    np.testing.assert_allclose(quaternion_from_rotation(Rz_pi), (0.0, 0.0, 1.0, 0.0), atol=1e-15)


def test_yaml_strings_read_back_by_a_yaml_library():
    value = {
        "plain": "/joint_states",
        "words": ["", "yes", "no", "null", "~", "a: b", "#x", "- y", "ü", "1", "x'y\"z"],
        "numbers": [0, -3, 9223372036],
        "flags": [True, False, None],
        "empty": {"list": [], "map": {}},
        "nested": [{"a": [{"b": 1}, 2]}, [3, [4]]],
    }
    assert YAML(typ="safe").load(yaml_dump(value)) == value


def test_serialized_messages_are_written_as_they_are(tmp_path):
    """``write`` with the fixed-layout bytes gives the file ``write`` with objects gives."""
    objects, serialized = tmp_path / "a" / "run", tmp_path / "b" / "run"
    with Ros2BagWriter(objects, TOPICS) as writer:
        _write_samples(writer, range(1200))
    joints = joint_state_layout(NAMES, position=True, velocity=True)
    poses = pose_stamped_layout("base")
    with Ros2BagWriter(serialized, TOPICS) as writer:
        for k in range(1200):
            stamp, position, velocity = _joints(k)
            (data,) = joints.serialize([stamp], position=[position], velocity=[velocity])
            writer.write("/joint_states", stamp, Serialized(JS, data))
            p = _pose(k).pose
            (data,) = poses.serialize(
                [stamp], position=[[p.position.x, p.position.y, p.position.z]],
                orientation=[[p.orientation.x, p.orientation.y, p.orientation.z,
                              p.orientation.w]],
            )  # fmt: skip
            writer.write_cdr("/pose_reference", stamp, data)
        wrong = "carries geometry_msgs/msg/PoseStamped, got a message of type " + JS
        with pytest.raises(ValueError, match=wrong):
            writer.write("/pose_reference", 0, Serialized(JS, data))
        with pytest.raises(ValueError, match="unknown topic '/nowhere'"):
            writer.write_cdr("/nowhere", 0, data)
    for a, b in zip(_mcap_files(objects), _mcap_files(serialized), strict=True):
        assert (objects / a).read_bytes() == (serialized / b).read_bytes()


def test_read_arrays_reads_what_read_bag_reads(tmp_path):
    bag = tmp_path / "run"
    with Ros2BagWriter(bag, {**TOPICS, "/empty": JS}, segment_duration_s=0.5) as writer:
        _write_samples(writer, range(1300))
    arrays = read_arrays(bag)
    assert sorted(arrays) == ["/joint_states", "/pose_reference"]  # "/empty" has no message
    got = {t: [(s, m) for topic, s, m in read_bag(bag) if topic == t] for t in TOPICS}
    joints = arrays["/joint_states"]
    assert joints.names == NAMES and joints.frame_id == ""
    assert (
        joints.stamp_ns.tolist()
        == [s for s, _ in got["/joint_states"]]
        == list(range(0, 1300 * MS, MS))
    )
    positions = [m.position for _, m in got["/joint_states"]]
    np.testing.assert_array_equal(joints.fields["position"], positions)
    np.testing.assert_array_equal(joints.fields["velocity"], [_joints(k)[2] for k in range(1300)])
    assert joints.fields["effort"].shape == (1300, 0)
    poses = arrays["/pose_reference"]
    assert poses.frame_id == "base"
    np.testing.assert_array_equal(poses.fields["position"][:, 0], 0.001 * np.arange(1300))
    np.testing.assert_array_equal(
        poses.fields["orientation"][:, 1], [m.pose.orientation.y for _, m in got["/pose_reference"]]
    )
    assert read_arrays(bag, ["/pose_reference"]).keys() == {"/pose_reference"}


def test_read_arrays_without_a_fixed_layout_and_its_errors(tmp_path):
    bag = tmp_path / "run"
    store = typestore()
    with Ros2BagWriter(bag, {"/nameless": JS, "/frames": PS, "/text": "std_msgs/msg/String"}) as w:
        for k in range(3):
            w.write("/nameless", k, joint_state(k, []))  # no names: decoded one by one
            w.write("/frames", k, pose_stamped(k, k, 0, 0, 0, 0, 0, 1, f"frame{k % 2}"))
            w.write("/text", k, store.types["std_msgs/msg/String"](data="hello"))
    nameless = read_arrays(bag, ["/nameless"])["/nameless"]
    assert nameless.names == () and nameless.stamp_ns.tolist() == [0, 1, 2]
    assert nameless.fields["position"].shape == (3, 0)
    with pytest.raises(ValueError, match=r"frames \['frame0', 'frame1'\]; use read_bag"):
        read_arrays(bag, ["/frames"])
    with pytest.raises(ValueError, match="/text is of type std_msgs/msg/String"):
        read_arrays(bag, ["/text"])
    with pytest.raises(ValueError, match="/missing is not in the bag"):
        read_arrays(bag, ["/missing"])
    with pytest.raises(FileNotFoundError, match=r"no metadata\.yaml"):
        read_arrays(tmp_path)


def test_read_arrays_of_files_without_indexes_and_of_mixed_sizes(tmp_path):
    """A segment without message indexes is read with mcap's reader; messages of one topic
    with different sizes are decoded one by one: the same arrays either way."""
    from mcap.writer import IndexType
    from mcap.writer import Writer as McapWriter

    bag = tmp_path / "run"
    with Ros2BagWriter(bag, {**TOPICS, "/names": JS}) as writer:
        _write_samples(writer, range(300))
        for k in range(300):  # one name, then two: sizes differ within a chunk
            writer.write("/names", k * MS, joint_state(k * MS, ["a", "b"][: 1 + k % 2]))
    expected = read_arrays(bag, TOPICS)
    with pytest.raises(ValueError, match="/names: the messages name different joints"):
        read_arrays(bag, ["/names"])
    (segment,) = [bag / n for n in _mcap_files(bag)]
    with open(segment, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        messages = list(reader.iter_messages(log_time_order=False))
    with open(segment, "wb") as f:  # the same messages, chunked, with no index at all
        out = McapWriter(f, index_types=IndexType.NONE)
        out.start(profile="ros2", library="test")
        schema_ids = {s.id: out.register_schema(s.name, s.encoding, s.data)
                      for s in summary.schemas.values()}  # fmt: skip
        channel_ids = {c.id: out.register_channel(c.topic, c.message_encoding,
                                                  schema_ids[c.schema_id], c.metadata)
                       for c in summary.channels.values()}  # fmt: skip
        for _, channel, m in messages:
            out.add_message(channel_ids[channel.id], m.log_time, m.data, m.publish_time)
        out.finish()
    with open(segment, "rb") as f:
        assert make_reader(f).get_summary().chunk_indexes == []
    again = read_arrays(bag, TOPICS)
    assert again.keys() == expected.keys()
    for topic, arrays in expected.items():
        assert again[topic].stamp_ns.tolist() == arrays.stamp_ns.tolist()
        for field, values in arrays.fields.items():
            np.testing.assert_array_equal(again[topic].fields[field], values)
