"""The dynamic model (rehabpm.dynamics) against the statics and the twin's physics (MuJoCo).

MuJoCo's side is computed independently of the model: its own mass matrix and
bias forces of the twin's MJCF (``mj_inverse`` with the constraints off), the
joints' velocities and accelerations by differentiating the joint coordinates
in time, and the actuator forces from the closed chain's generalised-force
balance ``qfrc_inverse = B f + J_c^T lambda`` (``B`` the four slides, ``J_c``
MuJoCo's site Jacobians of the three spherical closures). The drives' rotor
inertia, friction and damping and the 1 g universal-joint crosses are not
bodies of the robot file: they are removed from the MuJoCo model for the check
(like with like).
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from rehabpm.description.mjcf import ModelOptions, build_mjcf
from rehabpm.dynamics import gravity_forces, inverse_dynamics, joint_mass_matrix, task_mass_matrix
from rehabpm.kinematics import inverse_full, jacobian
from rehabpm.robot import Robot
from rehabpm.statics import holding_forces
from rehabpm.trajectories import paper_movement_1, paper_movement_2
from rehabpm.twin import Twin, TwinOptions
from rehabpm.twin.physics import Physics
from strategies import HOME_REGIONS

ROBOTS = ("paper", "upv_5p_config1")

D1 = np.array([1.0, -8.0, 0.0, 8.0, -1.0]) / 12.0
D2 = np.array([-1.0, 16.0, -30.0, 16.0, -1.0]) / 12.0
TIME_STEP_S = 1e-3


@pytest.fixture(scope="module", params=ROBOTS)
def robot(request) -> Robot:
    return Robot.load(request.param)


def random_poses(robot: Robot, n: int, seed: int) -> np.ndarray:
    """``n`` poses from the robot's singularity-free box that the kinematics accepts."""
    low, high = (np.array(v) for v in HOME_REGIONS[robot.name])
    poses = np.random.default_rng(seed).uniform(low, high, (4 * n, 4))
    accepted = poses[inverse_full(robot.geometry, poses).status == 0]
    assert accepted.shape[0] >= n
    return accepted[:n]


class RigidMujoco:
    """The twin's MJCF with only the robot file's bodies: no drive terms, no crosses."""

    def __init__(self, robot: Robot) -> None:
        model = mujoco.MjModel.from_xml_string(build_mjcf(robot, ModelOptions()))
        model.dof_armature[:] = 0.0
        model.dof_damping[:] = 0.0
        model.dof_frictionloss[:] = 0.0
        model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
        for body in range(model.nbody):
            if mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, body).endswith("_cross"):
                model.body_mass[body] = 0.0
                model.body_inertia[body] = 0.0
        physics = Physics(model)  # the twin's named indices
        self.robot = robot
        self.model = model
        self.data = physics.data
        self.ups_qpos = physics.ups_qpos
        self.rpu_qpos = physics.rpu_qpos
        self.slide_dof = physics.slide_dof
        self.tips = physics.tip_sites
        self.anchors = physics.platform_sites
        assert model.nq == model.nv == 13  # hinges and slides only: qvel is d(qpos)/dt

    def joint_vector(self, poses: np.ndarray) -> np.ndarray:
        joints = inverse_full(self.robot.geometry, poses, check_limits=False)
        qpos = np.zeros((poses.shape[0], self.model.nq))
        qpos[:, self.ups_qpos.ravel()] = joints.ups[:, :, :3].reshape(-1, 9)
        qpos[:, self.rpu_qpos] = joints.rpu
        return qpos

    def actuator_forces(self, qpos: np.ndarray, qvel: np.ndarray, qacc: np.ndarray) -> np.ndarray:
        m, d = self.model, self.data
        jac_tip, jac_anchor = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        out = np.empty((qpos.shape[0], 4))
        for k in range(qpos.shape[0]):
            d.qpos[:], d.qvel[:], d.qacc[:] = qpos[k], qvel[k], qacc[k]
            mujoco.mj_inverse(m, d)
            A = np.zeros((m.nv, m.nv))
            A[self.slide_dof, np.arange(4)] = 1.0
            for i in range(3):
                mujoco.mj_jacSite(m, d, jac_tip, None, self.tips[i])
                mujoco.mj_jacSite(m, d, jac_anchor, None, self.anchors[i])
                A[:, 4 + 3 * i : 7 + 3 * i] = (jac_tip - jac_anchor).T
            out[k] = np.linalg.solve(A, d.qfrc_inverse)[:4]
        return out


def time_derivatives(f, t: np.ndarray, h: float = TIME_STEP_S):
    """``f(t)``, ``f'(t)``, ``f''(t)`` by five-point stencils (``f``: ``(n,)`` -> ``(n, k)``)."""
    values = np.stack([f(t + k * h) for k in (-2, -1, 0, 1, 2)])
    return values[2], np.tensordot(D1, values, 1) / h, np.tensordot(D2, values, 1) / h**2


def movements(robot: Robot):
    """The paper's movements 1 and 2, shifted in z to the robot's home height."""
    dz = float(robot.geometry.home_pose[1]) - 0.635
    g = robot.geometry
    yield "movement 1", paper_movement_1(g, z_center_m=0.665 + dz)
    yield (
        "movement 2",
        paper_movement_2(
            g, start=(0.0, 0.635 + dz), corner_1_m=(0.05, 0.69 + dz), corner_2_m=(0.05, 0.75 + dz)
        ),
    )


# --------------------------------------------------------------------------- #
# Statics
# --------------------------------------------------------------------------- #


def test_gravity_forces_equal_the_statics_holding_forces(robot):
    poses = random_poses(robot, 50, seed=1)
    expected = holding_forces(robot, poses, footplate=False)
    np.testing.assert_allclose(gravity_forces(robot, poses), expected, rtol=1e-6, atol=1e-6)
    if robot.force_sensor is not None:
        np.testing.assert_allclose(
            gravity_forces(robot, poses, footplate=True),
            holding_forces(robot, poses, footplate=True),
            rtol=1e-6, atol=1e-6,
        )  # fmt: skip


def test_gravity_forces_match_the_twins_brakes_at_random_poses(robot):
    # The whole twin (drives, friction, 1 g crosses), held by its brakes: 1e-3 relative.
    for pose in random_poses(robot, 3, seed=2):
        twin = Twin(robot, options=TwinOptions(model=ModelOptions()))
        twin.reset(pose)
        twin.advance(0.2)
        state = twin.state()
        assert np.all(state.brakes_locked)
        expected = gravity_forces(robot, pose)
        error = np.max(np.abs(state.actuator_force_n - expected))
        assert error <= 1e-3 * np.max(np.abs(expected)), (pose, state.actuator_force_n, expected)


def test_gravity_forces_match_mujoco_inverse_dynamics_at_rest(robot):
    mj = RigidMujoco(robot)
    poses = random_poses(robot, 40, seed=3)
    qpos = mj.joint_vector(poses)
    zeros = np.zeros_like(qpos)
    expected = mj.actuator_forces(qpos, zeros, zeros)
    model = gravity_forces(robot, poses)
    relative = np.max(np.abs(model - expected), axis=1) / np.max(np.abs(expected), axis=1)
    assert relative.max() < 1e-6


# --------------------------------------------------------------------------- #
# Dynamics against MuJoCo
# --------------------------------------------------------------------------- #


def test_forces_along_the_papers_movements_match_mujoco(robot):
    mj = RigidMujoco(robot)
    for label, movement in movements(robot):
        times = np.arange(0.0, movement.duration_s, 0.01)

        def poses(t: np.ndarray, movement=movement) -> np.ndarray:
            return np.stack([movement.pose(float(s)) for s in t])

        pose, pose_dot, pose_ddot = time_derivatives(poses, times)
        qpos, qvel, qacc = time_derivatives(lambda t: mj.joint_vector(poses(t)), times)
        expected = mj.actuator_forces(qpos, qvel, qacc)
        model = inverse_dynamics(robot, pose, pose_dot, pose_ddot)
        rms_error = np.sqrt(np.mean((model - expected) ** 2, axis=0))
        # The 1 % of the RMS force, per joint ...
        assert np.all(rms_error < 0.01 * np.sqrt(np.mean(expected**2, axis=0))), label
        # ... and, since gravity dominates, 1e-4 of the RMS of the inertial part alone.
        inertial = expected - gravity_forces(robot, pose)
        assert np.all(rms_error < 1e-4 * np.sqrt(np.mean(inertial**2, axis=0))), label
        assert np.max(np.abs(inertial)) > 0.1, label  # the movement is not quasi-static


def test_fast_random_motions_match_mujoco(robot):
    # Velocities and accelerations well beyond the paper's: the velocity terms count.
    mj = RigidMujoco(robot)
    rng = np.random.default_rng(4)
    poses = random_poses(robot, 20, seed=5)
    pose_dot = rng.uniform(-1.0, 1.0, poses.shape) * np.array([0.3, 0.3, 1.0, 1.0])
    pose_ddot = rng.uniform(-1.0, 1.0, poses.shape) * np.array([2.0, 2.0, 5.0, 5.0])
    # MuJoCo's joint rates: the joint coordinates along pose + s v + s^2/2 a, differentiated in s.
    _, qvel, qacc = time_derivatives(
        lambda s: np.stack(
            [mj.joint_vector(poses + si * pose_dot + 0.5 * si**2 * pose_ddot)[k]
             for k, si in enumerate(s)]
        ),
        np.zeros(poses.shape[0]),
        h=1e-4,
    )  # fmt: skip
    qpos = mj.joint_vector(poses)
    expected = mj.actuator_forces(qpos, qvel, qacc)
    model = inverse_dynamics(robot, poses, pose_dot, pose_ddot)
    inertial = expected - gravity_forces(robot, poses)
    error = np.max(np.abs(model - expected), axis=1)
    assert np.all(error < 1e-5 * np.max(np.abs(inertial), axis=1))
    assert np.min(np.max(np.abs(inertial), axis=1)) > 1.0


# --------------------------------------------------------------------------- #
# Mass matrices, batches, bad input
# --------------------------------------------------------------------------- #


def test_mass_matrices_are_symmetric_positive_definite_and_consistent(robot):
    poses = random_poses(robot, 30, seed=6)
    M_x = task_mass_matrix(robot, poses)
    M_q = joint_mass_matrix(robot, poses)
    for M in (M_x, M_q):
        np.testing.assert_array_equal(M, np.swapaxes(M, -1, -2))
        assert np.all(np.linalg.eigvalsh(M) > 0.0)
    J = jacobian(robot.geometry, poses)
    # Kinetic energy is the same in task and joint coordinates.
    v = np.random.default_rng(7).normal(size=poses.shape)
    q_dot = np.einsum("nij,nj->ni", J, v)
    np.testing.assert_allclose(
        np.einsum("ni,nij,nj->n", v, M_x, v), np.einsum("ni,nij,nj->n", q_dot, M_q, q_dot),
        rtol=1e-9,
    )  # fmt: skip
    # At rest, the accelerating force is M_x pose_ddot through J^-T.
    a = np.random.default_rng(8).normal(size=poses.shape)
    extra = inverse_dynamics(robot, poses, np.zeros_like(a), a) - gravity_forces(robot, poses)
    np.testing.assert_allclose(
        np.einsum("nji,nj->ni", J, extra), np.einsum("nij,nj->ni", M_x, a), rtol=1e-6, atol=1e-6
    )


def test_a_batch_equals_its_samples(robot):
    poses = random_poses(robot, 4, seed=9)
    rng = np.random.default_rng(10)
    v, a = rng.normal(size=poses.shape) * 0.1, rng.normal(size=poses.shape)
    batch = inverse_dynamics(robot, poses, v, a)
    assert batch.shape == (4, 4)
    for k in range(4):
        single = inverse_dynamics(robot, poses[k], v[k], a[k])
        assert single.shape == (4,)
        np.testing.assert_allclose(single, batch[k], rtol=1e-9, atol=1e-9)
    assert task_mass_matrix(robot, poses[0]).shape == (4, 4)
    assert joint_mass_matrix(robot, poses).shape == (4, 4, 4)


def test_bad_input_is_refused_naming_the_argument(robot):
    home = robot.geometry.home_pose
    zero = np.zeros(4)
    with pytest.raises(ValueError, match="inverse_dynamics: pose_dot: expected shape"):
        inverse_dynamics(robot, home, np.zeros(3), zero)
    with pytest.raises(ValueError, match="inverse_dynamics: pose_ddot: NaN"):
        inverse_dynamics(robot, home, zero, [0.0, np.inf, 0.0, 0.0])
    with pytest.raises(ValueError, match="inverse_dynamics: pose_dot: expected 2 sample"):
        inverse_dynamics(robot, np.stack([home, home]), np.zeros((3, 4)), np.zeros((2, 4)))
    with pytest.raises(ValueError, match="gravity_forces: pose: NaN"):
        gravity_forces(robot, [0.0, np.nan, 0.0, 0.0])
    with pytest.raises(ValueError, match="task_mass_matrix: pose sample 1 is unreachable"):
        task_mass_matrix(robot, np.stack([home, home + np.array([0.0, 1.0, 0.0, 0.0])]))
    with pytest.raises(ValueError, match="joint_mass_matrix: pose: expected shape"):
        joint_mass_matrix(robot, np.zeros((2, 5)))
