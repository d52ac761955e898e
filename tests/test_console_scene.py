"""The console's 3D view: its segments are where the kinematics and the leg model put the bodies."""

from __future__ import annotations

import numpy as np
import pytest

from rehabpm.console.scene import FOOTPLATE_OUTLINE_S_M, KINDS, SceneBuilder
from rehabpm.geometry import robot_file
from rehabpm.kinematics import inverse_full, limb_frames, rotation_f_m
from rehabpm.paths import patient_file
from rehabpm.patient import Patient
from rehabpm.patient.loop import LegModel
from rehabpm.robot import Robot


@pytest.fixture(scope="module")
def builder() -> SceneBuilder:
    robot = Robot.load(robot_file("upv_lab_config1"))
    leg = LegModel.default(Patient.load(patient_file("healthy_adult")), robot)
    return SceneBuilder(robot, leg)


POSES = [None, (0.02, 0.70, 0.08, -0.04), (-0.03, 0.72, -0.05, 0.03)]


@pytest.mark.parametrize("pose", POSES)
def test_the_limbs_end_at_the_kinematics_joint_centres(builder, pose):
    pose = builder.home_pose if pose is None else np.asarray(pose)
    geometry = builder.robot.geometry
    frames = limb_frames(geometry, inverse_full(geometry, pose))
    scene = builder.scene(pose)
    limbs = scene.of_kind("limb")
    assert limbs.shape == (3, 2, 3)
    # From each universal joint (DH frame 0) to its spherical joint (the chain's last frame).
    np.testing.assert_allclose(limbs[:, 0], frames.ups[:, 0, :3, 3], atol=1e-12)
    np.testing.assert_allclose(limbs[:, 1], frames.ups[:, -1, :3, 3], atol=1e-12)
    (rpu,) = scene.of_kind("rpu")
    np.testing.assert_allclose(rpu[0], frames.rpu[0, :3, 3], atol=1e-12)
    np.testing.assert_allclose(rpu[1], frames.rpu[-1, :3, 3], atol=1e-12)
    # The platform joins the limbs' ends; the limbs' lengths are the actuated strokes.
    platform_points = {tuple(np.round(p, 9)) for seg in scene.of_kind("platform") for p in seg}
    for end in frames.ups[:, -1, :3, 3]:
        assert tuple(np.round(end, 9)) in platform_points
    lengths = np.linalg.norm(limbs[:, 1] - limbs[:, 0], axis=1).tolist()
    lengths.append(float(np.linalg.norm(rpu[1] - rpu[0])))
    np.testing.assert_allclose(lengths, inverse_full(geometry, pose).q, atol=1e-12)


@pytest.mark.parametrize("pose", POSES)
def test_the_leg_reaches_the_footplate(builder, pose):
    pose = builder.home_pose if pose is None else np.asarray(pose)
    leg = builder.leg
    scene = builder.scene(pose)
    assert set(scene.kinds) <= set(KINDS)
    (thigh,), (shank,) = scene.of_kind("thigh"), scene.of_kind("shank")
    np.testing.assert_allclose(thigh[0], leg.seat.p_f_hip_m, atol=1e-12)
    np.testing.assert_allclose(thigh[1], shank[0], atol=1e-12)  # the knee joins them
    assert np.linalg.norm(thigh[1] - thigh[0]) == pytest.approx(leg.thigh_length_m, abs=1e-9)
    assert np.linalg.norm(shank[1] - shank[0]) == pytest.approx(leg.shank_length_m, abs=1e-9)
    # The ankle is where the foot is strapped: {s} carried by the platform's pose.
    R_f_m = rotation_f_m(pose[2], pose[3])
    sensor = builder.robot.force_sensor
    ankle_f = np.array([pose[0], 0.0, pose[1]]) + R_f_m @ (
        sensor.mount_position_m + sensor.mount_rotation @ np.asarray(leg.placement.p_s_ankle_m)
    )
    np.testing.assert_allclose(shank[1], ankle_f, atol=1e-12)
    # The sole (heel to toe) lies in the footplate's top face.
    plate = scene.of_kind("footplate")[:, 0]  # its four corners
    normal = np.cross(plate[1] - plate[0], plate[3] - plate[0])
    normal /= np.linalg.norm(normal)
    sole = scene.of_kind("foot")[1]
    for point in sole:
        assert abs((point - plate[0]) @ normal) < 1e-12
    assert np.linalg.norm(sole[1] - sole[0]) == pytest.approx(leg.patient.foot.length_m)
    assert np.ptp(FOOTPLATE_OUTLINE_S_M[:, 2]) == 0.0


def test_the_scene_serialises_to_rounded_segments(builder):
    scene = builder.scene()
    payload = scene.to_json()
    assert len(payload["segments"]) == len(payload["kinds"]) == scene.segments.shape[0] == 22
    assert all(len(s) == 6 for s in payload["segments"])
    np.testing.assert_allclose(
        np.array(payload["segments"]).reshape(-1, 2, 3), scene.segments, atol=5e-5
    )


def test_without_a_leg_the_robot_alone(builder):
    alone = SceneBuilder(builder.robot).scene()
    assert "thigh" not in alone.kinds and "limb" in alone.kinds
