"""Velocity Jacobians against finite differences; singularity indices and surfaces."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given

from rehabpm.geometry import Geometry
from rehabpm.kinematics import (
    inverse,
    jacobian,
    joint_velocity,
    pose_velocity,
    singularity_indices,
)
from rehabpm.kinematics._core import actuated_from_pose
from strategies import (
    HOME_REGIONS,
    assert_within,
    geometry,
    grid_in_home_region,
    poses_in_home_region,
)


def finite_difference_jacobian(g: Geometry, pose: np.ndarray, h: float = 1e-6) -> np.ndarray:
    columns = []
    for k in range(4):
        e = np.zeros(4)
        e[k] = h
        columns.append(
            (actuated_from_pose(g, pose + e) - actuated_from_pose(g, pose - e)) / (2 * h)
        )
    return np.stack(columns, axis=-1)


@pytest.mark.parametrize("name", sorted(HOME_REGIONS))
def test_jacobian_matches_finite_differences(name: str) -> None:
    g = geometry(name)
    poses = grid_in_home_region(name, 4)
    J = jacobian(g, poses)
    for pose, Jp in zip(poses, J, strict=True):
        # central differences: truncation ~h^2 * q''' ~ 1e-12, rounding ~eps/h ~ 1e-10
        assert_within(Jp, finite_difference_jacobian(g, pose), 2e-9)


@given(pose=poses_in_home_region("paper"))
def test_velocity_maps_are_inverse(pose: np.ndarray) -> None:
    g = Geometry.paper()
    pose_dot = np.array([0.01, -0.02, 0.1, -0.05])
    q_dot = joint_velocity(g, pose, pose_dot)
    assert_within(pose_velocity(g, pose, q_dot), pose_dot, 1e-11)


def test_joint_velocity_is_the_time_derivative_of_inverse() -> None:
    g = Geometry.upv_lab_config1()
    pose0, pose_dot = np.array([0.02, 0.68, 0.05, -0.05]), np.array([0.1, 0.05, -0.2, 0.3])
    dt = 1e-6
    numeric = (inverse(g, pose0 + pose_dot * dt) - inverse(g, pose0 - pose_dot * dt)) / (2 * dt)
    assert_within(joint_velocity(g, pose0, pose_dot), numeric, 1e-9)


@pytest.mark.parametrize("name", sorted(HOME_REGIONS))
def test_home_region_is_singularity_free(name: str) -> None:
    """The boxes the round-trip tests draw from keep the sign of det J at home."""
    g = geometry(name)
    poses = grid_in_home_region(name, 11)
    det, cond = singularity_indices(g, poses)
    det_home, _ = singularity_indices(g, g.home_pose)
    assert np.all(np.sign(det) == np.sign(det_home))
    assert np.max(cond) < 2e3


def _crossings(values: np.ndarray, det: np.ndarray) -> list[float]:
    i = np.flatnonzero(np.sign(det[:-1]) != np.sign(det[1:]))
    return [
        float(values[k] - det[k] * (values[k + 1] - values[k]) / (det[k + 1] - det[k])) for k in i
    ]


def test_paper_singular_surfaces_near_home() -> None:
    """MECHANISM.md: at x=0, z=0.68, pitch=0 det changes sign at yaw ~ -0.135 and +0.145;
    at yaw=0, x=0 near pitch ~ +0.2 (closer for x < 0)."""
    g = Geometry.paper()
    yaw = np.linspace(-0.3, 0.3, 6001)
    det, cond = singularity_indices(g, np.stack([0 * yaw, 0 * yaw + 0.68, 0 * yaw, yaw], -1))
    roots = _crossings(yaw, det)
    assert len(roots) == 2
    assert roots[0] == pytest.approx(-0.135, abs=0.005)
    assert roots[1] == pytest.approx(0.145, abs=0.005)
    assert np.max(cond) > 1e4  # the condition number blows up on the surface
    pitch = np.linspace(-0.1, 0.4, 5001)

    def pitch_root(x: float) -> float:
        poses = np.stack([0 * pitch + x, 0 * pitch + 0.68, pitch, 0 * pitch], -1)
        roots = _crossings(pitch, singularity_indices(g, poses)[0])
        return min(r for r in roots if r > 0)

    assert pitch_root(0.0) == pytest.approx(0.2, abs=0.03)
    assert pitch_root(-0.03) < pitch_root(0.0)


def test_upv_config1_is_far_from_singular_on_its_trajectory(upv_lab_trajectory) -> None:
    cart, _ = upv_lab_trajectory
    det, cond = singularity_indices(Geometry.upv_lab_config1(), cart)
    assert np.all(det > 0.015)  # the lab's own detector threshold on |det J|
    assert np.max(cond) < 50
