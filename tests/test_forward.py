"""Forward kinematics: round trips, working mode, honest `converged`, the 11-equation baseline."""

from __future__ import annotations

import importlib

import numpy as np
import pytest
from hypothesis import given

from rehabpm.geometry import Geometry
from rehabpm.kinematics import (
    ForwardResult,
    InvalidInputError,
    Status,
    UnreachableError,
    forward,
    forward_full,
    inverse,
    singularity_indices,
)
from strategies import (
    HOME_REGIONS,
    assert_within,
    geometry,
    grid_in_home_region,
    poses_in_home_region,
)

forward_module = importlib.import_module("rehabpm.kinematics.forward")


def _round_trip(name: str, pose: np.ndarray) -> None:
    g = geometry(name)
    try:
        q = inverse(g, pose)
    except UnreachableError:
        return  # outside a stroke at the box's corner: nothing to invert
    from_home = forward(g, q)
    assert from_home.converged and from_home.status == Status.OK
    assert_within(from_home.pose, pose, 1e-10)
    warm = forward(g, q, pose + np.array([1e-3, -1e-3, 5e-3, -5e-3]))
    assert warm.converged
    assert_within(warm.pose, pose, 1e-10)
    assert warm.residual <= forward_module.TOLERANCE_M


@given(pose=poses_in_home_region("paper"))
def test_round_trip_paper(pose: np.ndarray) -> None:
    _round_trip("paper", pose)


@given(pose=poses_in_home_region("upv_lab_config1"))
def test_round_trip_upv_config1(pose: np.ndarray) -> None:
    _round_trip("upv_lab_config1", pose)


@pytest.mark.parametrize("name", sorted(HOME_REGIONS))
def test_batch_round_trip_from_home_and_warm(name: str) -> None:
    g = geometry(name)
    poses = grid_in_home_region(name, 6)
    inv = inverse(g, poses)
    poses, q = poses[inv.ok], inv.q[inv.ok]
    assert len(q) > 0.8 * len(inv.q)
    for guess in (None, poses + 1e-3):
        result = forward(g, q, guess)
        assert isinstance(result, ForwardResult)
        assert result.converged.all() and np.all(result.status == Status.OK)
        assert_within(result.pose, poses, 1e-10)
        assert np.max(result.residual) <= forward_module.TOLERANCE_M


def test_batch_and_scalar_agree_without_guess() -> None:
    g = Geometry.paper()
    rng = np.random.default_rng(11)
    poses = rng.uniform([-0.1, 0.62, -0.4, -0.4], [0.1, 0.8, 0.4, 0.4], size=(300, 4))
    inv = inverse(g, poses)
    q = inv.q[inv.ok]
    batch = forward(g, q)
    statuses = set(batch.status.tolist())
    assert Status.OK in statuses and len(statuses) > 1  # the sweep leaves the home mode too
    for k in range(0, len(q), 3):
        one = forward(g, q[k])
        assert one.status == batch.status[k] and one.iterations == batch.iterations[k]
        assert_within(one.pose, batch.pose[k], 1e-13)


def test_batch_and_scalar_agree() -> None:
    g = Geometry.paper()
    poses = grid_in_home_region("paper", 3)
    inv = inverse(g, poses)
    poses, q = poses[inv.ok], inv.q[inv.ok]
    batch = forward(g, q, poses + 2e-3)
    for k in range(len(q)):
        one = forward(g, q[k], poses[k] + 2e-3)
        assert one.iterations == batch.iterations[k]
        assert_within(one.pose, batch.pose[k], 1e-14)


def test_default_guess_stays_in_the_home_working_mode() -> None:
    """The forward problem has several solutions. A warm start converges to the one it
    is near; the default (continuation from home) returns the one connected to home, or
    says it left the home working mode."""
    g = Geometry.paper()
    sign_home = np.sign(singularity_indices(g, g.home_pose)[0])
    # Beyond the yaw singularity at +0.145 rad (x=0, z=0.68, pitch=0): det J has the
    # other sign, yet these lengths also assemble inside the home working mode.
    other = np.array([0.0, 0.68, 0.0, 0.25])
    q = inverse(g, other)
    assert np.sign(singularity_indices(g, other)[0]) != sign_home
    warm = forward(g, q, other + 0.01)
    assert warm.converged
    assert_within(warm.pose, other, 1e-10)  # Newton finds what it starts near
    default = forward(g, q)
    assert default.converged
    assert np.sign(singularity_indices(g, default.pose)[0]) == sign_home
    assert_within(inverse(g, default.pose), q, 1e-13)  # a true solution of the same q
    assert np.max(np.abs(default.pose - other)) > 0.05  # and another assembly mode
    # Here the continuation path crosses the singular surface and ends on the far side:
    # reported as such, never as a converged home-mode pose.
    crossing = np.array([0.01, 0.74, 0.23, 0.03])
    q = inverse(g, crossing)
    result = forward(g, q)
    assert not result.converged and result.status == Status.LEFT_WORKING_MODE
    assert forward(g, q, crossing + 0.005).converged
    batch = forward(g, np.stack([q, inverse(g, g.home_pose)]))
    assert batch.status.tolist() == [Status.LEFT_WORKING_MODE, Status.OK]


def test_never_reports_non_converged_as_converged() -> None:
    g = Geometry.paper()
    q = inverse(g, np.array([0.01, 0.7, 0.02, 0.01]))
    one_step = forward(g, q, g.home_pose, max_iterations=1)
    assert not one_step.converged and one_step.status == Status.NOT_CONVERGED
    assert one_step.residual > forward_module.TOLERANCE_M
    batch = forward(g, np.stack([q, q]), np.stack([g.home_pose, g.home_pose]), max_iterations=1)
    assert not batch.converged.any()
    assert np.all(batch.residual > forward_module.TOLERANCE_M)
    # Lengths inside every stroke that no pose can assemble (leg 1 long, leg 2 short
    # while the central leg holds the platform low): Newton must not claim success.
    impossible = np.array([0.93, 0.65, 0.93, 0.56])
    for guess in (None, g.home_pose):
        result = forward(g, impossible, guess)
        assert not result.converged and result.status == Status.NOT_CONVERGED
        assert result.residual > 1e-3  # the last iterate is far from closing the legs


def test_bad_input() -> None:
    g = Geometry.paper()
    with pytest.raises(InvalidInputError, match="finite"):
        forward(g, [0.7, np.nan, 0.7, 0.66])
    with pytest.raises(InvalidInputError, match="shape"):
        forward(g, [0.7, 0.7, 0.66])
    with pytest.raises(UnreachableError, match=r"q42 = 0\.400000 m is outside its stroke"):
        forward(g, [0.7, 0.7, 0.7, 0.4])
    with pytest.raises(InvalidInputError, match="guess"):
        forward(g, [0.7, 0.7, 0.7, 0.66], [0.0, np.inf, 0.0, 0.0])
    batch = forward(
        g, [[0.7, 0.7, 0.7, 0.4], [0.7, 0.7, np.nan, 0.66], list(inverse(g, g.home_pose))]
    )
    assert batch.status.tolist() == [Status.STROKE_LIMIT, Status.NOT_FINITE, Status.OK]
    assert batch.converged.tolist() == [False, False, True]
    with pytest.raises(UnreachableError):
        batch.raise_if_failed()


def test_eleven_equation_baseline_agrees() -> None:
    g = Geometry.upv_lab_config1()
    poses = grid_in_home_region("upv_lab_config1", 4)
    inv = inverse(g, poses)
    poses, q = poses[inv.ok], inv.q[inv.ok]
    full = forward_full(g, q, poses + 1e-3)
    assert full.converged.all()
    assert_within(full.pose, poses, 1e-10)
    one = forward_full(g, q[0], poses[0] + 1e-3)
    assert one.converged and one.status == Status.OK
    assert_within(one.pose, poses[0], 1e-10)
    # Its default start is the home pose.
    assert_within(forward_full(g, inverse(g, g.home_pose)).pose, g.home_pose, 1e-12)


def test_eleven_equation_jacobian_matches_finite_differences() -> None:
    g = Geometry.paper()
    rng = np.random.default_rng(5)
    q = np.array([0.70, 0.69, 0.71, 0.68])
    for _ in range(5):
        u = np.concatenate([rng.uniform(1.0, 2.0, 7), [0.01, 0.68, 0.05, -0.03]])
        _, J = forward_module._full_residual_and_jacobian(g, q, u)
        h = 1e-6
        numeric = np.stack(
            [
                (
                    forward_module._full_residual_and_jacobian(g, q, u + h * e)[0]
                    - forward_module._full_residual_and_jacobian(g, q, u - h * e)[0]
                )
                / (2 * h)
                for e in np.eye(11)
            ],
            axis=-1,
        )
        assert_within(J, numeric, 1e-9)
