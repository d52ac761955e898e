"""The paper's experiment end to end: ROS 2 recordings, metrics from them, crash safety."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from rehabpm import analysis
from rehabpm.cli import app
from rehabpm.experiments.paper import load_recording, metrics_from_recording, run_paper_experiment
from rehabpm.recording.reader import read_bag
from rehabpm.recording.recovery import recover
from rehabpm.run import run_deployment
from tests_paths import PAPER_PID

REPO = Path(__file__).resolve().parents[1]
runner = CliRunner()
# Shorter than the experiment's movements, as slow: the twin tracks them as well.
SHORT = {
    "movement_1": {"cycles": 1, "ramp_s": 1.0, "frequency_hz": 0.4},
    "movement_2": {"line_1_s": 2.0, "line_2_s": 1.2, "cycles": 2, "period_s": 2.5, "ramp_s": 1.0},
}


@pytest.fixture(scope="module")
def experiment(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    return run_paper_experiment(out, parameters=SHORT), out


def test_the_recording_is_a_ros2_bag_with_the_papers_topics(experiment):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    _, out = experiment
    bag = out / "movement_1" / "recording"
    metrics = json.loads((out / "movement_1" / "metrics.json").read_text())
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        counts = {c.topic: c.msgcount for c in reader.connections}
        first = next(
            reader.deserialize(raw, c.msgtype)
            for c, _, raw in reader.messages(
                connections=[c for c in reader.connections if c.topic == "/joint_states"]
            )
        )
    assert types == {
        "/joint_states": "sensor_msgs/msg/JointState",
        "/joint_reference": "sensor_msgs/msg/JointState",
        "/joint_command": "sensor_msgs/msg/JointState",
        "/twin/joint_states": "sensor_msgs/msg/JointState",
        "/pose_reference": "geometry_msgs/msg/PoseStamped",
        "/pose_measured": "geometry_msgs/msg/PoseStamped",
        "/safety/events": "std_msgs/msg/String",
    }
    assert counts.pop("/safety/events") == 0  # a clean movement
    n = metrics["samples"]
    assert n == 4500  # 1 cycle of 2.5 s plus two 1 s ramps at 1 kHz
    assert set(counts.values()) == {n}
    assert list(first.name) == ["q13", "q23", "q33", "q42"]
    assert first.header.stamp.sec == 0 and first.header.stamp.nanosec == 1_000_000  # executor clock


def test_metrics_json_equals_the_metrics_of_its_recording(experiment):
    _, out = experiment
    for name in ("movement_1", "movement_2"):
        info = json.loads((out / name / "experiment.json").read_text())
        again = metrics_from_recording(
            out / name / "recording",
            steady_interval_s=tuple(info["steady_interval_s"]),
            period_s=info["cycle_period_s"],
        )
        stored = json.loads((out / name / "metrics.json").read_text())
        for key in (
            "mean_error_m",
            "rms_error_m",
            "max_abs_error_m",
            "phase_offset_s",
            "cartesian",
        ):
            assert again[key] == stored[key], key
        assert stored["paper"]["mean_error_m"] == analysis.PAPER_TABLE3[name]
        assert (
            stored["gains"]["kp_v_per_m"][0] > 0 and stored["trajectory"]["name"] == f"paper_{name}"
        )


def test_recorded_errors_match_the_loop_and_track_the_paper_robot(experiment):
    results, out = experiment
    rec = load_recording(out / "movement_1" / "recording")
    np.testing.assert_array_equal(
        results["movement_1"]["mean_error_m"],
        analysis.tracking_errors(rec.q, rec.q_ref)["mean_error_m"],
    )
    # The twin's truth is recorded too: the encoder reads it to within one count.
    step = 1.0 / 50000.0
    assert np.max(np.abs(rec.q[:, :3] - rec.q_true[:, :3])) <= step
    for name in ("movement_1", "movement_2"):
        m = results[name]
        assert max(m["max_abs_error_m"]) < 2e-3, name
        assert 0.0 < m["phase_offset_s"]["mean"] < 0.05, name


def test_report_and_figures_are_written(experiment, tmp_path):
    _, out = experiment
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") == 8
    assert "Table 3" in html and "-4.570e-05" in html
    for name in ("movement_1", "movement_2"):
        for fig in (
            "fig8_cartesian_reference",
            "fig9_joints_and_errors",
            "fig10_xz_path",
            "fig11_joints_and_control",
        ):
            assert (out / name / f"{fig}.png").stat().st_size > 10_000
    # `rehabpm report` recomputes the same metrics elsewhere.
    result = runner.invoke(app, ["report", str(out / "movement_2"), "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    again = json.loads((tmp_path / "metrics.json").read_text())
    stored = json.loads((out / "movement_2" / "metrics.json").read_text())
    assert again["mean_error_m"] == stored["mean_error_m"]
    assert again["phase_offset_s"] == stored["phase_offset_s"]
    assert (tmp_path / "fig10_xz_path.png").is_file()


def test_every_run_with_out_records(tmp_path):
    run = run_deployment(PAPER_PID, duration_s=1.5, out_dir=tmp_path)
    assert run.summary.recording["rows_written"] == 1500
    assert run.summary.recording["rows_dropped"] == 0
    topics = {}
    for topic, _, _ in read_bag(tmp_path / "recording"):
        topics[topic] = topics.get(topic, 0) + 1
    assert topics["/joint_command"] == 1500 and len(topics) == 6  # no safety event


def test_a_killed_run_loses_at_most_the_last_second(tmp_path):
    from rehabpm.experiments.faults import kill_a_recording_run

    out = tmp_path / "killed"
    assert kill_a_recording_run(out, segments=4), "the run ended before it could be killed"
    # Directly readable: every closed segment.
    direct = [stamp for topic, stamp, _ in read_bag(out / "recording") if topic == "/joint_states"]
    assert len(direct) >= 2000
    np.testing.assert_array_equal(np.diff(direct), 1_000_000)  # no gap
    report = recover(out / "recording")
    recovered = [
        stamp for topic, stamp, _ in read_bag(out / "recording") if topic == "/joint_states"
    ]
    assert recovered[: len(direct)] == direct
    # What was lost without recover is at most the last second of what was written.
    assert recovered[-1] - direct[-1] <= 1_000_000_000
    assert report["message_count"] >= 6 * len(recovered) - 6


def test_recorded_orientation_is_the_mechanisms():
    """The recorder's closed-form quaternion is the kinematics' R_f_m = Ry(pitch) Rz(yaw)."""
    from rehabpm.kinematics import quaternion_from_matrix as quaternion_from_rotation
    from rehabpm.kinematics import quaternion_from_pitch_yaw as pose_quaternion
    from rehabpm.kinematics import rotation_f_m

    for pitch, yaw in np.random.default_rng(4).uniform(-1.2, 1.2, size=(200, 2)):
        expected = quaternion_from_rotation(rotation_f_m(pitch, yaw))
        np.testing.assert_allclose(pose_quaternion(pitch, yaw), expected, atol=1e-12)
