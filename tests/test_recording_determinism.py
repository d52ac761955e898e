"""A lockstep run's recording is the same, message for message and byte for byte, however
it is written: by the writer thread or the writer process, with the fixed-layout CDR or
the rosbags typestore; and the fast reader reads from it what rosbags reads."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from rehabpm.components.recorder import WIDTH
from rehabpm.experiments.paper import load_recording
from rehabpm.recording.reader import listed_segments, read_arrays, read_bag
from rehabpm.recording.writer import RecordingWriter, Serializer
from rehabpm.rt.handoff import SnapshotRing
from rehabpm.run import RunHooks, robot_of, run_deployment
from tests_paths import PAPER_PID

DURATION_S = 2.0
ROWS = 2000  # 2 s at 1 kHz


def _messages(bag: Path) -> dict[str, list[tuple[int, int, bytes]]]:
    """Per topic, in the files' order: ``(log time, publish time, CDR bytes)``."""
    out: dict[str, list] = {}
    for path in listed_segments(bag):
        with open(path, "rb") as f:
            for _, channel, m in make_reader(f).iter_messages(log_time_order=False):
                out.setdefault(channel.topic, []).append((m.log_time, m.publish_time, m.data))
    return out


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    """The same 2 s of paper_pid written four ways, and the run's rows."""
    root = tmp_path_factory.mktemp("determinism")
    runs = {}
    for name, process in (("thread", False), ("process", True)):
        runs[name] = run_deployment(
            PAPER_PID, duration_s=DURATION_S, out_dir=root / name, recorder_process=process
        )
    # The rows themselves: a run that records into its ring only (no writer drains it).
    graphs = []
    hooks = RunHooks(on_graph=graphs.append)
    run_deployment(PAPER_PID, duration_s=DURATION_S, record=True, hooks=hooks)
    recorder = next(c for c in graphs[0].order if c.name == "recorder")
    rows = recorder.resources["recording_ring"].drain()
    geometry = robot_of(runs["thread"].deployment).geometry
    for serializer in Serializer:
        ring = SnapshotRing(rows.shape[0], WIDTH)
        for row in rows:
            ring.offer(row)
        bag = root / serializer.value / "recording"  # the same name: the files name themselves
        writer = RecordingWriter(bag, ring, geometry, serializer=serializer)
        writer.start()
        report = writer.stop()
        assert report["error"] is None and report["rows_written"] == ROWS
    bags = {name: root / name / "recording" for name in [*runs, *(s.value for s in Serializer)]}
    return runs, bags, rows


def test_every_way_of_writing_gives_the_same_messages(recordings):
    runs, bags, rows = recordings
    assert rows.shape == (ROWS, WIDTH)
    for name, run in runs.items():
        recording = run.summary.recording
        assert recording["rows_written"] == recording["rows_offered"] == ROWS, name
        assert recording["rows_dropped"] == 0, name
    assert runs["process"].summary.recording["process"] == "sidecar"
    assert "process" not in runs["thread"].summary.recording
    reference = _messages(bags["thread"])
    assert sorted(reference) == sorted([
        "/joint_states", "/joint_reference", "/joint_command", "/twin/joint_states",
        "/pose_reference", "/pose_measured",
    ])  # fmt: skip
    assert {len(m) for m in reference.values()} == {ROWS}
    for name in ("process", "fixed", "rosbags"):
        assert _messages(bags[name]) == reference, name
    # The segment files too, byte for byte: their chunks follow the stamps only.
    for name in ("process", "fixed", "rosbags"):
        ours = [p.read_bytes() for p in listed_segments(bags[name])]
        assert ours == [p.read_bytes() for p in listed_segments(bags["thread"])], name


def test_the_fast_reader_reads_what_rosbags_reads(recordings):
    _, bags, rows = recordings
    bag = bags["process"]
    fast = read_arrays(bag)
    slow: dict[str, list] = {}
    for topic, stamp, message in read_bag(bag):
        slow.setdefault(topic, []).append((stamp, message))
    assert sorted(fast) == sorted(slow)
    for topic, arrays in fast.items():
        messages = slow[topic]
        assert arrays.stamp_ns.tolist() == [s for s, _ in messages], topic
        header = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in messages]
        assert arrays.header_stamp_ns.tolist() == header, topic
        assert {m.header.frame_id for _, m in messages} == {arrays.frame_id}, topic
        if arrays.msgtype == "sensor_msgs/msg/JointState":
            assert {tuple(m.name) for _, m in messages} == {arrays.names}, topic
            for field in ("position", "velocity", "effort"):
                expected = np.array([getattr(m, field) for _, m in messages])
                assert arrays.fields[field].shape == expected.shape, (topic, field)
                assert arrays.fields[field].tobytes() == expected.tobytes(), (topic, field)
        else:
            position = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z]
                                 for _, m in messages])  # fmt: skip
            orientation = np.array([[m.pose.orientation.x, m.pose.orientation.y,
                                     m.pose.orientation.z, m.pose.orientation.w]
                                    for _, m in messages])  # fmt: skip
            assert arrays.fields["position"].tobytes() == position.tobytes(), topic
            assert arrays.fields["orientation"].tobytes() == orientation.tobytes(), topic
    # What the loop offered is what comes back: the measured joints, the truth, the time.
    np.testing.assert_array_equal(fast["/joint_states"].fields["position"], rows[:, 1:5])
    np.testing.assert_array_equal(fast["/twin/joint_states"].fields["effort"], rows[:, 29:33])
    assert fast["/joint_states"].stamp_ns.tolist() == np.rint(rows[:, 0] * 1e9).tolist()
    rec = load_recording(bag)
    np.testing.assert_array_equal(rec.u, rows[:, 13:17])
    np.testing.assert_allclose(rec.pose_ref, rows[:, 17:21], rtol=0, atol=1e-12)
