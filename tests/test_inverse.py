"""Closed-form inverse kinematics: values, scalar/batch agreement, limits and bad input."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from rehabpm.geometry import Geometry
from rehabpm.kinematics import (
    InvalidInputError,
    InverseResult,
    Status,
    UnreachableError,
    inverse,
    inverse_one,
    rotation_f_m,
)
from strategies import HOME_REGIONS, assert_within, geometry, poses_in_home_region


def reference_lengths(g: Geometry, pose: np.ndarray) -> np.ndarray:
    """q_i = ||p + R a_i - A0_i||, q42 = ||(x - x4, z)|| written out with matrices."""
    x, z, pitch, yaw = pose
    R = rotation_f_m(pitch, yaw)
    p = np.array([x, 0.0, z])
    legs = [np.linalg.norm(p + R @ g.p_m_a[i] - g.p_f_A0[i]) for i in range(3)]
    return np.array([*legs, np.hypot(x - g.x4_m, z)])


def test_home_pose_of_the_paper() -> None:
    g = Geometry.paper()
    q = inverse(g, g.home_pose)
    # MECHANISM.md: q ~ (0.6658, 0.6676, 0.6676, 0.635) m at home.
    assert_within(q, [0.6658, 0.6676, 0.6676, 0.635], 5e-5)
    assert q[1] == pytest.approx(q[2], abs=1e-12)  # the paper's layout is symmetric at home


def test_rotation_is_pitch_then_yaw() -> None:
    R = rotation_f_m(0.3, 0.2)
    c, s = np.cos, np.sin
    Ry = np.array([[c(0.3), 0, s(0.3)], [0, 1, 0], [-s(0.3), 0, c(0.3)]])
    Rz = np.array([[c(0.2), -s(0.2), 0], [s(0.2), c(0.2), 0], [0, 0, 1]])
    assert_within(R, Ry @ Rz, 1e-15)


@pytest.mark.parametrize("name", sorted(HOME_REGIONS))
@given(data=st.data())
def test_scalar_matches_matrix_reference(name: str, data: st.DataObject) -> None:
    g = geometry(name)
    pose = data.draw(poses_in_home_region(name))
    try:
        q = inverse(g, pose)
    except UnreachableError:
        return  # limits are tested below; this test is about the values
    assert_within(q, reference_lengths(g, pose), 1e-14)


def test_batch_matches_scalar_and_keeps_shape() -> None:
    g = Geometry.paper()
    rng = np.random.default_rng(7)
    low, high = HOME_REGIONS["paper"]
    poses = rng.uniform(low, high, size=(5, 7, 4))
    result = inverse(g, poses)
    assert isinstance(result, InverseResult)
    assert result.q.shape == (5, 7, 4) and result.status.shape == (5, 7)
    for index in np.ndindex(5, 7):
        if result.ok[index]:
            assert_within(result.q[index], inverse(g, poses[index]), 1e-15)
        else:
            with pytest.raises(UnreachableError):
                inverse(g, poses[index])


def test_batch_status_matches_scalar_errors_on_a_wide_sweep() -> None:
    g = Geometry.paper()
    rng = np.random.default_rng(3)
    poses = rng.uniform([-0.3, 0.4, -0.9, -0.9], [0.3, 1.0, 0.9, 0.9], size=(400, 4))
    result = inverse(g, poses)
    counts = np.bincount(result.status, minlength=len(Status))
    # The sweep reaches every kind of limit, and no sample is misclassified.
    assert counts[Status.OK] > 0 and counts[Status.STROKE_LIMIT] > 0
    assert counts[Status.SPHERICAL_LIMIT] > 0
    for pose, code in zip(poses, result.status, strict=True):
        if code == Status.OK:
            inverse(g, pose)
        else:
            with pytest.raises(UnreachableError) as info:
                inverse(g, pose)
            assert info.value.status == code


@pytest.mark.parametrize(
    ("pose", "status", "words"),
    [
        ((0.0, 0.50, 0.0, 0.0), Status.STROKE_LIMIT, "q42 = 0.500000 m is outside its stroke"),
        ((0.0, 1.00, 0.0, 0.0), Status.STROKE_LIMIT, "q13"),
        ((0.0, 0.80, 0.5, 0.0), Status.SPHERICAL_LIMIT, "spherical joint of limb"),
    ],
)
def test_unreachable_pose_raises_with_reason(pose, status, words) -> None:
    with pytest.raises(UnreachableError) as info:
        inverse(Geometry.paper(), pose)
    assert info.value.status == status
    assert words in str(info.value)
    assert "x=0" in str(info.value)  # the message quotes the pose


def test_universal_limit() -> None:
    g = Geometry.paper()
    # A narrower universal cone makes a tilted leg fail while strokes still hold.
    from dataclasses import replace

    narrow = replace(g, universal_max_rad=np.radians(10.0))
    with pytest.raises(UnreachableError, match="universal joint of limb 1") as info:
        inverse(narrow, g.home_pose)  # leg 1 leans 17.5 degrees at home
    assert info.value.status == Status.UNIVERSAL_LIMIT


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_pose(bad: float) -> None:
    g = Geometry.paper()
    with pytest.raises(InvalidInputError, match="finite"):
        inverse(g, [0.0, bad, 0.0, 0.0])
    result = inverse(g, np.array([[0.0, 0.7, 0.0, 0.0], [0.0, bad, 0.0, 0.0]]))
    assert result.status.tolist() == [Status.OK, Status.NOT_FINITE]
    assert not np.any(np.isnan(result.q[0]))
    with pytest.raises(UnreachableError, match="1 of 2 poses"):
        result.raise_if_any()


@pytest.mark.parametrize("bad", [[0.0, 0.7, 0.0], np.zeros((3, 5)), 0.7, "pose", [[1, 2], [3, 4]]])
def test_wrong_shapes(bad) -> None:
    with pytest.raises(InvalidInputError, match=r"shape|expected"):
        inverse(Geometry.paper(), bad)


def test_float32_and_integer_inputs_take_the_same_path() -> None:
    g = Geometry.paper()
    q = inverse(g, np.array([0.0, 0.7, 0.0, 0.0], dtype=np.float32))
    assert_within(q, inverse(g, (0, 0.7, 0, 0)), 1e-7)


@given(pose=poses_in_home_region("paper"))
def test_inverse_one_is_inverse_on_plain_floats(pose) -> None:
    g = Geometry.paper()
    q = inverse_one(g, *(float(v) for v in pose))
    assert type(q) is list and q == inverse(g, pose).tolist()


def test_inverse_one_refuses_what_inverse_refuses() -> None:
    g = Geometry.paper()
    x, z, pitch, yaw = g.home_pose.tolist()
    with pytest.raises(InvalidInputError, match="pitch=nan"):
        inverse_one(g, x, z, float("nan"), yaw)
    with pytest.raises(UnreachableError):
        inverse_one(g, x, z + 5.0, pitch, yaw)
