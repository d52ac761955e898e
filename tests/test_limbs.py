"""Every joint coordinate and the DH chains of tables 1 and 2 (eq. 1)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given

from rehabpm.geometry import Geometry
from rehabpm.kinematics import (
    Status,
    UnreachableError,
    inverse,
    inverse_full,
    limb_frames,
    transform_f_m,
)
from rehabpm.kinematics.limbs import dh_transform
from strategies import (
    HOME_REGIONS,
    assert_within,
    geometry,
    grid_in_home_region,
    poses_in_home_region,
)


@pytest.mark.parametrize("name", sorted(HOME_REGIONS))
def test_every_chain_closes_on_the_platform(name: str) -> None:
    """Each of the four DH chains, fed by inverse_full, reaches the platform point and
    orientation (T_f_m) to 1e-12."""
    g = geometry(name)
    poses = grid_in_home_region(name, 5)
    joints = inverse_full(g, poses, check_limits=False)
    frames = limb_frames(g, joints)
    T_f_m = transform_f_m(poses)
    ups_view = frames.platform_from_ups()
    assert_within(ups_view, np.broadcast_to(T_f_m[:, None], ups_view.shape), 1e-12)
    assert_within(frames.platform_from_rpu(), T_f_m, 1e-12)
    # The UPS chains end at the spherical joint centres B_i = p + R a_i.
    B = poses[:, None, [0, 1]]
    points = frames.ups[..., -1, :3, 3]
    expected = (T_f_m[:, None, :3, :3] @ g.p_m_a[..., None])[..., 0] + np.stack(
        [B[..., 0], 0 * B[..., 0], B[..., 1]], -1
    )
    assert_within(points, expected, 1e-12)


@given(pose=poses_in_home_region("upv_lab_config1"))
def test_closure_on_random_poses(pose: np.ndarray) -> None:
    g = Geometry.upv_lab_config1()
    frames = limb_frames(g, inverse_full(g, pose, check_limits=False))
    T = transform_f_m(pose)
    assert np.max(np.abs(frames.platform_from_ups() - T)) <= 1e-12
    assert np.max(np.abs(frames.platform_from_rpu() - T)) <= 1e-12


def test_actuated_coordinates_agree_with_inverse() -> None:
    g = Geometry.paper()
    poses = grid_in_home_region("paper", 3)
    joints = inverse_full(g, poses)
    result = inverse(g, poses)
    assert_within(joints.q, result.q, 1e-15)
    assert np.array_equal(joints.status, result.status)


def test_eq4_and_home_values() -> None:
    g = Geometry.paper()
    joints = inverse_full(g, g.home_pose)
    q41, q42, q43, q44 = joints.rpu
    assert (q41, q42, q43, q44) == pytest.approx((0.0, 0.635, 0.0, 0.0), abs=1e-15)
    # Universal joints of the UPS legs: leg direction (c1 s2, s1 s2, c2) in {0}.
    # Leg 1 leans inwards in the X-Z plane: q12 = pi/2, q11 = atan2(0.635, 0.2).
    assert joints.ups[0, 1] == pytest.approx(np.pi / 2, abs=1e-15)
    assert joints.ups[0, 0] == pytest.approx(np.arctan2(0.635, 0.2), abs=1e-15)
    # Spherical joints are at the middle of their parametrisation at home.
    assert_within(joints.ups[:, 3:], [[0, np.pi / 2, 0]] * 3, 1e-12)
    pose = np.array([0.03, 0.7, 0.1, -0.05])
    q41, q42, _, _ = inverse_full(g, pose).rpu
    assert -np.sin(q41) * q42 == pytest.approx(pose[0] - g.x4_m, abs=1e-15)
    assert np.cos(q41) * q42 == pytest.approx(pose[1], abs=1e-15)


def test_dh_transform_is_eq1() -> None:
    H = dh_transform(0.3, 0.1, 0.2, 0.7)
    c, s, ca, sa = np.cos(0.7), np.sin(0.7), np.cos(0.3), np.sin(0.3)
    expected = [
        [c, -ca * s, sa * s, 0.1 * c],
        [s, ca * c, -sa * c, 0.1 * s],
        [0, sa, ca, 0.2],
        [0, 0, 0, 1],
    ]
    assert_within(H, expected, 1e-15)


def test_limits_and_bad_input() -> None:
    g = Geometry.paper()
    with pytest.raises(UnreachableError, match="q42"):
        inverse_full(g, [0.0, 0.5, 0.0, 0.0])
    batch = inverse_full(g, [[0.0, 0.5, 0.0, 0.0], [0.0, 0.7, 0.0, 0.0]])
    assert batch.status.tolist() == [Status.STROKE_LIMIT, Status.OK]
    assert batch.ups.shape == (2, 3, 6) and batch.rpu.shape == (2, 4)
