"""The closed-form dynamics: DynamicsModel (floats) against the vectorised functions and against
numerical differentiation of the body poses.

Two independent references:

- the vectorised functions of :mod:`rehabpm.dynamics.model` (the same closed-form
  arithmetic on numpy arrays, behind their own boundary checks): the single-sample
  methods, including the joint-space conversion and the mass matrix, must equal them;
- virtual power with every body's motion differentiated numerically from
  :func:`rehabpm.dynamics.body_transforms` (the DH chains of ``inverse_full`` and
  ``limb_frames``, no closed-form derivative at all): five-point stencils, whose
  error here is about 1e-11 of the force, so 1e-9 tests the derivation.

Poses are seeded random samples of each robot's singularity-free box that the
kinematics accepts, with velocities and accelerations beyond the paper's.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rehabpm.dynamics import (
    GRAVITY_M_S2,
    DynamicsModel,
    body_transforms,
    gravity_forces,
    inverse_dynamics,
    joint_mass_matrix,
    rigid_bodies,
    task_mass_matrix,
)
from rehabpm.kinematics import inverse_full, jacobian
from rehabpm.robot import Robot
from strategies import HOME_REGIONS

ROBOTS = ("paper", "upv_lab_config1", "upv_5p_config1")
RELATIVE = 1e-9
"""Agreement asked of every force vector, relative to its norm."""

D1 = np.array([1.0, -8.0, 0.0, 8.0, -1.0]) / 12.0
D2 = np.array([-1.0, 16.0, -30.0, 16.0, -1.0]) / 12.0
STENCIL = np.array([-2.0, -1.0, 0.0, 1.0, 2.0])
SPEED = np.array([0.3, 0.3, 1.0, 1.0])  # m/s, m/s, rad/s, rad/s
ACCELERATION = np.array([2.0, 2.0, 5.0, 5.0])  # m/s^2, m/s^2, rad/s^2, rad/s^2


@pytest.fixture(scope="module", params=ROBOTS)
def robot(request) -> Robot:
    return Robot.load(request.param)


@pytest.fixture(params=(False, True), ids=("robot", "with_footplate"))
def footplate(request) -> bool:
    return request.param


def random_states(robot: Robot, n: int, seed: int):
    """``n`` accepted poses with random rates and accelerations, each ``(n, 4)``."""
    rng = np.random.default_rng(seed)
    low, high = (np.array(v) for v in HOME_REGIONS[robot.name])
    poses = rng.uniform(low, high, (4 * n, 4))
    poses = poses[inverse_full(robot.geometry, poses).status == 0][:n]
    assert poses.shape[0] == n
    pose_dot = rng.uniform(-1.0, 1.0, poses.shape) * SPEED
    pose_ddot = rng.uniform(-1.0, 1.0, poses.shape) * ACCELERATION
    return poses, pose_dot, pose_ddot


def relative_error(value, reference) -> float:
    """Largest ``|value - reference| / |reference|`` over samples (norms of the last axis)."""
    value, reference = np.asarray(value), np.asarray(reference)
    error = np.linalg.norm(value - reference, axis=-1)
    return float(np.max(error / np.linalg.norm(reference, axis=-1)))


# --------------------------------------------------------------------------- #
# The numerical reference
# --------------------------------------------------------------------------- #


def _vee(A: np.ndarray) -> np.ndarray:
    return 0.5 * np.stack(
        [A[..., 2, 1] - A[..., 1, 2], A[..., 0, 2] - A[..., 2, 0], A[..., 1, 0] - A[..., 0, 1]],
        axis=-1,
    )


def numerical_forces(robot, pose, pose_dot, pose_ddot, *, footplate, gravity=GRAVITY_M_S2):
    """``(f, M_x)`` at one pose by virtual power with differentiated body poses.

    ``J_b``, ``J_wb``: five-point stencils of step 1e-3 per pose coordinate;
    ``a_b``, ``w_b``, ``alpha_b``: five-point stencils along ``pose + s v + s^2/2 a``
    (step 1e-3 s), ``w^ = R' R^T``, ``alpha = vee(R'' R^T)``.
    """
    bodies = rigid_bodies(robot, footplate=footplate)
    masses = np.array([b.mass_kg for b in bodies])
    coms = np.stack([b.com_b_m for b in bodies])
    inertias = np.stack([b.inertia_b_kg_m2 for b in bodies])
    h_pose, h_s = 1e-3, 1e-3
    steps = h_pose * STENCIL[:, None, None] * np.eye(4)[None]  # (5, 4, 4): stencil, coordinate
    s = h_s * STENCIL
    curve = pose + s[:, None] * pose_dot + 0.5 * (s**2)[:, None] * pose_ddot
    around = np.concatenate([(pose + steps).reshape(-1, 4), curve])
    T = body_transforms(robot, around, footplate=footplate)
    R = T[..., :3, :3]
    p = np.einsum("...ij,...j->...i", R, coms) + T[..., :3, 3]
    p_grid, R_grid = p[:20].reshape(5, 4, -1, 3), R[:20].reshape(5, 4, -1, 3, 3)
    p_curve, R_curve = p[20:], R[20:]
    R0 = R_curve[2]
    J_b = np.einsum("k,kc...->c...", D1, p_grid) / h_pose  # (4, nb, 3)
    dR = np.einsum("k,kc...->c...", D1, R_grid) / h_pose
    J_wb = _vee(dR @ np.swapaxes(R0, -1, -2)[None])  # (4, nb, 3)
    a = np.einsum("k,k...->...", D2, p_curve) / h_s**2
    w = _vee(np.einsum("k,k...->...", D1, R_curve) / h_s @ np.swapaxes(R0, -1, -2))
    alpha = _vee(np.einsum("k,k...->...", D2, R_curve) / h_s**2 @ np.swapaxes(R0, -1, -2))
    I_f = R0 @ inertias @ np.swapaxes(R0, -1, -2)
    linear = masses[:, None] * (a + np.array([0.0, 0.0, gravity]))
    Iw = np.einsum("bij,bj->bi", I_f, w)
    angular = np.einsum("bij,bj->bi", I_f, alpha) + np.cross(w, Iw)
    Q = np.einsum("cbi,bi->c", J_b, linear) + np.einsum("cbi,bi->c", J_wb, angular)
    M_x = np.einsum("b,kbi,lbi->kl", masses, J_b, J_b) + np.einsum(
        "kbi,bij,lbj->kl", J_wb, I_f, J_wb
    )
    return np.linalg.solve(jacobian(robot.geometry, pose).T, Q), M_x


def joint_rates(robot, pose, pose_dot, pose_ddot):
    """``q_dot = J v`` and ``q_ddot = J a + J_dot v`` from the kinematics' own ``J``.

    ``J_dot v = d/ds J(pose + s v) v`` by a five-point stencil of 1e-3 (a first
    derivative: about 1e-12 relative; the second derivative of ``q`` itself
    would lose 1e-10 m/s^2 to rounding, which ``J^-1`` amplifies).
    """
    h = 1e-3
    Js = np.stack([jacobian(robot.geometry, pose + si * pose_dot) for si in h * STENCIL])
    J, J_dot = Js[2], np.tensordot(D1, Js, 1) / h
    return J @ pose_dot, J @ pose_ddot + J_dot @ pose_dot


# --------------------------------------------------------------------------- #
# The closed form against the numerical reference
# --------------------------------------------------------------------------- #


def test_the_closed_form_equals_numerically_differentiated_body_poses(robot, footplate):
    poses, pose_dot, pose_ddot = random_states(robot, 6, seed=1)
    forces = inverse_dynamics(robot, poses, pose_dot, pose_ddot, footplate=footplate)
    at_rest = gravity_forces(robot, poses, footplate=footplate)
    M_x = task_mass_matrix(robot, poses, footplate=footplate)
    for k in range(poses.shape[0]):
        expected, expected_M = numerical_forces(
            robot, poses[k], pose_dot[k], pose_ddot[k], footplate=footplate
        )
        assert relative_error(forces[k], expected) < RELATIVE, poses[k]
        rest, _ = numerical_forces(robot, poses[k], np.zeros(4), np.zeros(4), footplate=footplate)
        assert relative_error(at_rest[k], rest) < RELATIVE, poses[k]
        assert np.max(np.abs(M_x[k] - expected_M)) < RELATIVE * np.max(np.abs(expected_M))


def test_the_inertial_part_alone_equals_the_numerical_reference(robot):
    # Without gravity the check is not dominated by the static forces.
    poses, pose_dot, pose_ddot = random_states(robot, 6, seed=2)
    model = DynamicsModel(robot)
    for pose, v, a in zip(poses, pose_dot, pose_ddot, strict=True):
        inertial = np.array(model.inverse(pose, v, a)) - model.gravity(pose)
        expected = (
            numerical_forces(robot, pose, v, a, footplate=False)[0]
            - numerical_forces(robot, pose, np.zeros(4), np.zeros(4), footplate=False)[0]
        )
        assert relative_error(inertial, expected) < 1e-7, pose
        assert np.linalg.norm(expected) > 1.0


# --------------------------------------------------------------------------- #
# DynamicsModel against the vectorised functions
# --------------------------------------------------------------------------- #


def test_the_single_sample_methods_equal_the_vectorised_functions(robot, footplate):
    model = DynamicsModel(robot, footplate=footplate)
    poses, pose_dot, pose_ddot = random_states(robot, 20, seed=3)
    gravity = gravity_forces(robot, poses, footplate=footplate)
    forces = inverse_dynamics(robot, poses, pose_dot, pose_ddot, footplate=footplate)
    M_q = joint_mass_matrix(robot, poses, footplate=footplate)
    for k, (pose, v, a) in enumerate(zip(poses, pose_dot, pose_ddot, strict=True)):
        assert relative_error(model.gravity(pose.tolist()), gravity[k]) < RELATIVE
        assert relative_error(model.inverse(pose.tolist(), v.tolist(), a.tolist()), forces[k]) < (
            RELATIVE
        )
        assert relative_error(model.inverse(pose, v, a), forces[k]) < RELATIVE  # numpy in
        M = np.array(model.joint_mass_matrix(pose))
        assert np.max(np.abs(M - M_q[k])) < RELATIVE * np.max(np.abs(M_q[k]))
        np.testing.assert_array_equal(M, M.T)


def test_joint_forces_equal_the_forces_of_the_same_motion_in_pose_rates(robot, footplate):
    model = DynamicsModel(robot, footplate=footplate)
    poses, pose_dot, pose_ddot = random_states(robot, 10, seed=4)
    forces = inverse_dynamics(robot, poses, pose_dot, pose_ddot, footplate=footplate)
    for k, (pose, v, a) in enumerate(zip(poses, pose_dot, pose_ddot, strict=True)):
        q_dot, q_ddot = joint_rates(robot, pose, v, a)
        assert relative_error(model.joint_forces(pose, q_dot, q_ddot), forces[k]) < RELATIVE
    pose = poses[0]
    zero = [0.0] * 4
    assert model.joint_forces(pose, zero, zero) == pytest.approx(model.gravity(pose), rel=1e-12)


def test_the_joint_mass_matrix_gives_the_accelerating_force_at_rest(robot):
    model = DynamicsModel(robot)
    poses, _, _ = random_states(robot, 5, seed=5)
    rng = np.random.default_rng(6)
    for pose in poses:
        q_ddot = rng.normal(size=4)
        extra = np.array(model.joint_forces(pose, [0.0] * 4, q_ddot)) - model.gravity(pose)
        M = np.array(model.joint_mass_matrix(pose))
        np.testing.assert_allclose(extra, M @ q_ddot, rtol=1e-9, atol=1e-9 * np.abs(extra).max())
        assert np.all(np.linalg.eigvalsh(M) > 0.0)


def test_the_methods_return_lists_of_python_floats(robot):
    model = DynamicsModel(robot)
    home = robot.geometry.home_pose.tolist()
    zero = [0.0] * 4
    for value in (model.gravity(home), model.inverse(home, zero, zero)):
        assert isinstance(value, list) and len(value) == 4
        assert all(type(v) is float for v in value)
    M = model.joint_mass_matrix(home)
    assert isinstance(M, list) and all(type(v) is float for row in M for v in row)


# --------------------------------------------------------------------------- #
# Unreachable and singular poses raise, never NaN
# --------------------------------------------------------------------------- #


def test_an_unreachable_pose_raises_naming_the_method(robot):
    model = DynamicsModel(robot)
    far = (robot.geometry.home_pose + np.array([0.0, 1.0, 0.0, 0.0])).tolist()
    zero = [0.0] * 4
    with pytest.raises(ValueError, match=r"DynamicsModel\.gravity: pose is unreachable.*STROKE"):
        model.gravity(far)
    with pytest.raises(ValueError, match=r"DynamicsModel\.joint_forces: pose is unreachable"):
        model.joint_forces(far, zero, zero)
    with pytest.raises(ValueError, match=r"DynamicsModel\.joint_mass_matrix: pose is unreachable"):
        model.joint_mass_matrix(far)


def test_a_singular_pose_raises():
    # The paper robot's Type II surface near yaw = -0.135 rad (MECHANISM.md): bisect det J.
    robot = Robot.load("paper")
    model = DynamicsModel(robot)

    def det(yaw: float) -> float:
        return float(np.linalg.det(jacobian(robot.geometry, np.array([0.0, 0.68, 0.0, yaw]))))

    low, high = -0.2, -0.05
    assert det(low) * det(high) < 0.0
    while True:
        middle = 0.5 * (low + high)
        if middle in (low, high):
            break
        low, high = (middle, high) if det(middle) * det(high) < 0.0 else (low, middle)
    pose = [0.0, 0.68, 0.0, low]
    with pytest.raises(ValueError, match=r"DynamicsModel\.inverse: pose .* is singular"):
        model.inverse(pose, [0.0, 0.0, 0.0, 0.1], [0.0] * 4)
    with pytest.raises(ValueError, match="is singular"):
        model.joint_forces(pose, [0.0, 0.0, 0.0, 0.1], [0.0] * 4)


def test_non_finite_rates_raise_instead_of_returning_nan(robot):
    model = DynamicsModel(robot)
    home = robot.geometry.home_pose.tolist()
    with pytest.raises(ValueError, match="not finite"):
        model.inverse(home, [math.nan, 0.0, 0.0, 0.0], [0.0] * 4)
    with pytest.raises(ValueError, match="not finite"):
        model.joint_forces(home, [0.0] * 4, [0.0, math.inf, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"DynamicsModel\.gravity: pose is not valid"):
        model.gravity([math.nan, *home[1:]])
