"""The single-sample DynamicsModel against the vectorised dynamics (rehabpm.dynamics.model)."""

from __future__ import annotations

import numpy as np
import pytest

from rehabpm.dynamics import DynamicsModel, gravity_forces, inverse_dynamics, joint_mass_matrix
from rehabpm.kinematics import inverse_full, jacobian
from rehabpm.robot import Robot
from strategies import HOME_REGIONS

ROBOTS = ("paper", "upv_lab_config1", "upv_5p_config1")


@pytest.fixture(scope="module", params=ROBOTS)
def robot(request) -> Robot:
    return Robot.load(request.param)


def random_poses(robot: Robot, n: int, seed: int) -> np.ndarray:
    low, high = (np.array(v) for v in HOME_REGIONS[robot.name])
    poses = np.random.default_rng(seed).uniform(low, high, (4 * n, 4))
    accepted = poses[inverse_full(robot.geometry, poses).status == 0]
    assert accepted.shape[0] >= n
    return accepted[:n]


def test_the_model_agrees_with_the_vectorised_functions(robot):
    model = DynamicsModel(robot)
    rng = np.random.default_rng(1)
    for pose in random_poses(robot, 3, seed=2):
        v, a = rng.normal(size=4) * 0.2, rng.normal(size=4)
        np.testing.assert_allclose(model.gravity(pose), gravity_forces(robot, pose), rtol=1e-9)
        np.testing.assert_allclose(
            model.inverse(pose, v, a), inverse_dynamics(robot, pose, v, a), rtol=1e-9
        )
        np.testing.assert_allclose(
            model.joint_mass_matrix(pose), joint_mass_matrix(robot, pose), rtol=1e-9
        )
        J = jacobian(robot.geometry, pose)
        q_dot = J @ v
        q_ddot_rest = J @ a  # with v = 0, J_dot v = 0
        np.testing.assert_allclose(
            model.joint_forces(pose, [0.0] * 4, q_ddot_rest),
            inverse_dynamics(robot, pose, np.zeros(4), a),
            rtol=1e-9,
        )
        assert len(model.joint_forces(pose, q_dot, q_ddot_rest)) == 4


def test_an_unreachable_pose_raises(robot):
    model = DynamicsModel(robot)
    far = robot.geometry.home_pose + np.array([0.0, 1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="unreachable"):
        model.gravity(far)
