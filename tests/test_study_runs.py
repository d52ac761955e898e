"""One run of the controller study (study/runs.py): the paired seeds, the variations, and
its metrics recomputed from its recording by another reader.

The study's metrics come from rehabpm's own fast reader (``read_arrays``); here the
bag is read with ``rosbags``' ``AnyReader`` and the formulas are written out again
with numpy: the two must agree to rounding.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from rehabpm.kinematics import forward, pitch_yaw_from_quaternion
from rehabpm.robot import Robot
from rehabpm.study.runs import LAB_RESULTS, RunSpec, Variation, run_one, run_seed


@pytest.fixture(scope="module")
def labc_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("labc") / "run"
    return out, run_one(RunSpec("labc", 3, run_seed(7, 3), duration_s=6.0), out)


def read_with_rosbags(directory: Path) -> dict[str, np.ndarray]:
    columns: dict[str, list] = {}
    with AnyReader([directory], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        for connection, _, raw in reader.messages():
            message = reader.deserialize(raw, connection.msgtype)
            topic = connection.topic
            if topic == "/joint_states":
                columns.setdefault("q", []).append(message.position)
            elif topic == "/joint_reference":
                columns.setdefault("q_ref", []).append(message.position)
            elif topic == "/joint_command":
                columns.setdefault("u", []).append(message.effort)
            elif topic == "/twin/joint_states":
                columns.setdefault("q_true", []).append(message.position)
            elif topic == "/pose_reference":
                p, o = message.pose.position, message.pose.orientation
                pitch, yaw = pitch_yaw_from_quaternion(o.x, o.y, o.z, o.w)
                columns.setdefault("pose_ref", []).append([p.x, p.z, pitch, yaw])
    return {name: np.array(rows, dtype=float) for name, rows in columns.items()}


def test_metrics_recomputed_by_another_reader_equal_the_studys(labc_run) -> None:
    out, entry = labc_run
    data = read_with_rosbags(out / "recording")
    h = 0.01
    assert len(data["q"]) == 600
    e = data["q"] - data["q_ref"]
    m = entry["metrics"]
    np.testing.assert_allclose(m["rmse_m"], np.sqrt(np.mean(e**2, axis=0)), rtol=1e-12)
    np.testing.assert_allclose(m["max_error_m"], np.max(np.abs(e), axis=0), rtol=1e-12)
    np.testing.assert_allclose(m["iae_m_s"], np.sum(np.abs(e), axis=0) * h, rtol=1e-9)
    np.testing.assert_allclose(m["tve"], np.sum(np.abs(data["u"]), axis=0) * h, rtol=1e-9)
    np.testing.assert_allclose(
        m["tvc"], np.sum(np.abs(np.diff(data["u"], axis=0)), axis=0), rtol=1e-12
    )
    pose = forward(Robot.load("upv_5p_config1").geometry, data["q_true"]).pose
    d = pose - data["pose_ref"]
    cartesian = m["cartesian_rmse"]
    assert cartesian["x_mm"] == pytest.approx(1e3 * np.sqrt(np.mean(d[:, 0] ** 2)), rel=1e-9)
    assert cartesian["z_mm"] == pytest.approx(1e3 * np.sqrt(np.mean(d[:, 1] ** 2)), rel=1e-9)
    assert cartesian["yaw_mrad"] == pytest.approx(1e3 * np.sqrt(np.mean(d[:, 3] ** 2)), rel=1e-9)
    # No trace.npz beside the recording (it would duplicate it); the rest is there.
    assert not (out / "trace.npz").exists()
    assert {"run.json", "summary.json", "safety_events.json"} <= {p.name for p in out.iterdir()}
    # The run was real: it tracked within a millimetre and its command moved.
    assert 0.0 < max(m["rmse_m"]) < 1e-3 and min(m["tvc"]) > 0.1


def test_paired_seeds_and_the_draws_they_set(labc_run, tmp_path) -> None:
    _, entry = labc_run
    assert entry["seed"] == run_seed(7, 3) and entry["run"] == 3
    assert run_seed(7, 3) == run_seed(7, 3) != run_seed(7, 4) != run_seed(8, 3)
    # The same pair for another controller: the same payload and start pose.
    other = run_one(RunSpec("pid", 3, run_seed(7, 3), duration_s=0.5), tmp_path / "pid")
    for key in ("payload_kg", "payload_offset_x_m", "start_pose"):
        assert other["settings"][key] == entry["settings"][key]
    v = Variation()
    assert 0.0 <= entry["settings"]["payload_kg"] <= v.payload_max_kg
    home = np.array(Robot.load("upv_5p_config1").geometry.home_pose)
    offset = np.array(entry["settings"]["start_pose"]) - home
    assert np.all(np.abs(offset[:2]) <= v.start_offset_m) and np.any(offset != 0.0)
    # Another pair: another payload.
    third = run_one(RunSpec("pid", 4, run_seed(7, 4), duration_s=0.5), tmp_path / "pid4")
    assert third["settings"]["payload_kg"] != entry["settings"]["payload_kg"]


def test_a_rerun_overwrites_the_run_directory(tmp_path) -> None:
    spec = RunSpec("pid", 0, run_seed(0, 0), duration_s=0.5)
    first = run_one(spec, tmp_path / "run")
    (tmp_path / "run" / "stale.txt").write_text("from a lost worker")
    second = run_one(spec, tmp_path / "run")
    assert not (tmp_path / "run" / "stale.txt").exists()
    assert first["metrics"] == second["metrics"]  # deterministic for its seed


def test_bad_specs_are_refused_with_the_field_named() -> None:
    with pytest.raises(ValueError, match=r"RunSpec\.controller: unknown 'mpc'"):
        RunSpec("mpc", 0, 1)
    with pytest.raises(ValueError, match="no controller deployments for 'upv_lab_config1'"):
        RunSpec("pid", 0, 1, robot="upv_lab_config1")
    with pytest.raises(ValueError, match=r"333\.0 Hz is not a whole number"):
        RunSpec("pid", 0, 1, rate_hz=333.0)
    with pytest.raises(ValueError, match=r"Variation\.payload_max_kg"):
        Variation(payload_max_kg=-1.0)
    assert LAB_RESULTS["wilcoxon_labc_vs_pid_q13"] == {"w": 78, "p": 0.0005, "r": 0.88}
