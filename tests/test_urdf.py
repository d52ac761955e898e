"""The URDF generated from the robot description, and the TF of every link from the kinematics.

The committed ``robots/*.urdf`` are :func:`build_urdf`'s output; yourdfpy's
forward kinematics of the URDF, fed :func:`joint_positions`, equals the
composition of :func:`tf_transforms`; the loops close in TF; and every link the
MJCF also has sits where the twin's MuJoCo model puts it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import yourdfpy

from rehabpm.description.urdf import (
    JOINTS,
    LINK_NAMES,
    URDF_JOINT_NAMES,
    _rpy,
    build_urdf,
    joint_positions,
    link_names,
    tf_transforms,
)
from rehabpm.kinematics import JOINT_NAMES, Status, inverse_full, limb_frames, transform_f_m
from rehabpm.paths import ROBOTS as BUNDLED_ROBOTS
from rehabpm.robot import Robot
from strategies import assert_within

ROBOTS = ("paper", "upv_lab_config1", "upv_5p_config1")
REGENERATE = (
    '.venv/bin/python -c "from pathlib import Path; from rehabpm.robot import Robot; '
    "from rehabpm.description.urdf import build_urdf; "
    "[Path(f'robots/{n}.urdf').write_text(build_urdf(Robot.load(n))) "
    "for n in ('paper', 'upv_lab_config1', 'upv_5p_config1')]\""
)
EXPECTED_JOINTS = tuple(f"q{i}{j}" for i in (1, 2, 3) for j in range(1, 7)) + tuple(
    f"q4{j}" for j in range(1, 5)
)


def _robot(name: str) -> Robot:
    return Robot.load(BUNDLED_ROBOTS / f"{name}.toml")


def _urdf(name: str) -> yourdfpy.URDF:
    return yourdfpy.URDF.load(
        str(BUNDLED_ROBOTS / f"{name}.urdf"), load_meshes=False, build_scene_graph=True
    )


def _poses(robot: Robot, n: int, seed: int) -> np.ndarray:
    """``n`` poses near home (x, z +-0.05 m, pitch, yaw +-0.15 rad) whose joints are in limits."""
    rng = np.random.default_rng(seed)
    half = np.array([0.05, 0.05, 0.15, 0.15])
    candidates = robot.geometry.home_pose + half * rng.uniform(-1.0, 1.0, (20 * n, 4))
    ok = inverse_full(robot.geometry, candidates).status == Status.OK
    assert ok.sum() >= n, f"only {ok.sum()} of {len(candidates)} candidate poses are reachable"
    return candidates[ok][:n]


def _matrix(p: np.ndarray, q_xyzw: np.ndarray) -> np.ndarray:
    x, y, z, w = q_xyzw
    T = np.eye(4)
    T[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    T[:3, 3] = p
    return T


def _world(robot: Robot, pose: np.ndarray) -> dict[str, np.ndarray]:
    """``T_base_link`` of every link, composing :func:`tf_transforms` along the tree."""
    world = {"base": np.eye(4)}
    for parent, child, p, q in tf_transforms(robot.geometry, pose):
        world[child] = world[parent] @ _matrix(p, q)
    return world


@pytest.mark.parametrize("name", ROBOTS)
def test_committed_urdf_is_the_generated_one(name: str) -> None:
    text = build_urdf(_robot(name))
    committed = (BUNDLED_ROBOTS / f"{name}.urdf").read_bytes()
    assert committed == text.encode("utf-8"), (
        f"robots/{name}.urdf differs from build_urdf(Robot.load({name!r})); "
        f"regenerate it from the repository root with:\n{REGENERATE}"
    )
    assert build_urdf(_robot(name)) == text  # deterministic
    assert text.endswith("</robot>\n")
    assert f'<robot name="rehabpm_{name}">' in text
    assert "<mesh" not in text


@pytest.mark.parametrize("name", ROBOTS)
def test_yourdfpy_reads_the_tree(name: str) -> None:
    robot = _robot(name)
    model = _urdf(name)
    assert model.base_link == "base"
    assert tuple(model.actuated_joint_names) == EXPECTED_JOINTS == URDF_JOINT_NAMES
    kinds = {j.name: j.type for j in model.robot.joints if j.type != "fixed"}
    prismatic = {n for n, kind in kinds.items() if kind == "prismatic"}
    assert prismatic == set(JOINT_NAMES) == {"q13", "q23", "q33", "q42"}
    assert set(kinds.values()) == {"prismatic", "revolute"}
    children = {child for _, child, _, _ in tf_transforms(robot.geometry, robot.geometry.home_pose)}
    assert {link.name for link in model.robot.links} == children | {"base"} == set(LINK_NAMES)
    assert len(LINK_NAMES) == 27 == len(link_names())
    assert [(j.name, j.type, j.parent, j.child) for j in model.robot.joints] == [
        tuple(j) for j in JOINTS
    ]
    # Strokes are the geometry's; the platform's mass is the robot's.
    for k, joint in enumerate(JOINT_NAMES):
        limit = model.joint_map[joint].limit
        assert (limit.lower, limit.upper) == (robot.geometry.q_min_m[k], robot.geometry.q_max_m[k])
    assert model.link_map["platform"].inertial.mass == robot.inertia.platform.mass_kg


@pytest.mark.parametrize("name", ROBOTS)
def test_urdf_forward_kinematics_equals_tf(name: str) -> None:
    """yourdfpy's forward kinematics of the URDF (joint origins and axes) fed
    joint_positions equals the composition of tf_transforms (limb_frames) to 1e-9."""
    robot = _robot(name)
    model = _urdf(name)
    worst = 0.0
    for pose in _poses(robot, 20, seed=7):
        names, values = joint_positions(robot.geometry, pose)
        model.update_cfg(dict(zip(names, values, strict=True)))
        world = _world(robot, pose)
        for link in LINK_NAMES:
            worst = max(
                worst, float(np.max(np.abs(model.get_transform(link, "base") - world[link])))
            )
    assert worst <= 1e-9, f"max |T_urdf - T_tf| = {worst:.3e}"


@pytest.mark.parametrize("name", ROBOTS)
def test_joint_positions_are_within_the_urdf_limits(name: str) -> None:
    robot = _robot(name)
    model = _urdf(name)
    for pose in _poses(robot, 20, seed=11):
        names, values = joint_positions(robot.geometry, pose)
        for joint, value in zip(names, values, strict=True):
            limit = model.joint_map[joint].limit
            assert limit.lower <= value <= limit.upper, (joint, value, limit)


@pytest.mark.parametrize("name", ROBOTS)
def test_loops_close_in_tf(name: str) -> None:
    """The RPU branch reaches T_f_m and each UPS branch the platform-fixed mount, to 1e-9."""
    robot = _robot(name)
    g = robot.geometry
    T_m_ups_end = limb_frames(g, inverse_full(g, g.home_pose)).T_m_ups_end
    for pose in _poses(robot, 20, seed=3):
        world = _world(robot, pose)
        T_f_m = transform_f_m(pose)
        assert_within(world["platform"], T_f_m, 1e-9)
        for i in range(3):
            assert_within(world[f"ups{i + 1}_mount"], T_f_m @ T_m_ups_end[i], 1e-9)
            # The mount's origin is the platform point a_i.
            assert_within(world[f"ups{i + 1}_mount"][:3, 3], (T_f_m @ [*g.p_m_a[i], 1.0])[:3], 1e-9)


@pytest.mark.parametrize("name", ROBOTS)
def test_links_sit_where_the_twin_puts_its_bodies(name: str) -> None:
    """Every link the MJCF also has is at the MJCF body's world pose, to 1e-9."""
    import mujoco

    from rehabpm.description.mjcf import build_mjcf

    robot = _robot(name)
    model = mujoco.MjModel.from_xml_string(build_mjcf(robot))
    data = mujoco.MjData(model)
    shared = ["platform"] + [f"rpu_{p}" for p in ("base", "body", "rod", "cross")]
    shared += [f"ups{i}_{p}" for i in (1, 2, 3) for p in ("base", "cross", "body", "rod")]
    mjcf_joints = {f"q{i}{j}": f"ups{i}_q{j}" for i in (1, 2, 3) for j in (1, 2, 3)}
    mjcf_joints |= {f"q4{j}": f"rpu_q{j}" for j in (1, 2, 3, 4)}
    poses = np.vstack([robot.geometry.home_pose, _poses(robot, 3, seed=5)])
    for pose in poses:
        names, values = joint_positions(robot.geometry, pose)
        by_name = dict(zip(names, values, strict=True))
        for urdf_joint, mjcf_joint in mjcf_joints.items():
            address = model.jnt_qposadr[
                mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, mjcf_joint)
            ]
            data.qpos[address] = by_name[urdf_joint]
        mujoco.mj_kinematics(model, data)
        world = _world(robot, pose)
        for link in shared:
            body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, link)
            assert body >= 0, link
            assert_within(world[link][:3, 3], data.xpos[body], 1e-9)
            assert_within(world[link][:3, :3], data.xmat[body].reshape(3, 3), 1e-9)


def test_tf_quaternions_are_unit_with_nonnegative_w() -> None:
    robot = _robot("paper")
    for pose in _poses(robot, 5, seed=2):
        q = np.array([entry[3] for entry in tf_transforms(robot.geometry, pose)])
        assert q.shape == (26, 4)
        assert_within(np.linalg.norm(q, axis=1), 1.0, 1e-12)
        assert np.all(q[:, 3] >= 0.0)


def test_rpy_round_trips_including_gimbal_lock() -> None:
    def rotation(roll: float, pitch: float, yaw: float) -> np.ndarray:
        cr, sr, cp, sp, cy, sy = (f(a) for a in (roll, pitch, yaw) for f in (math.cos, math.sin))
        rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
        ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
        rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
        return rz @ ry @ rx

    rng = np.random.default_rng(1)
    angles = list(rng.uniform(-3.0, 3.0, (50, 3)))
    angles += [np.array([0.3, math.pi / 2, -0.4]), np.array([0.3, -math.pi / 2, 0.7])]
    for rpy in angles:
        R = rotation(*rpy)
        assert_within(rotation(*_rpy(R)), R, 1e-12)


@pytest.mark.parametrize(
    "pose", [[0.0, math.nan, 0.0, 0.0], [0.0, 0.6, 0.0], [[0.0, 0.6, 0.0, 0.0]], "home"]
)
def test_tf_transforms_rejects_a_bad_pose(pose: object) -> None:
    g = _robot("paper").geometry
    with pytest.raises(ValueError, match="tf_transforms"):
        tf_transforms(g, pose)
    with pytest.raises(ValueError, match="joint_positions"):
        joint_positions(g, pose)


def test_rviz_config_shows_the_robot_and_tf_in_base() -> None:
    text = (BUNDLED_ROBOTS / "rehabpm.rviz").read_text(encoding="utf-8")
    assert "    Fixed Frame: base\n" in text
    for display in ("RobotModel", "TF", "Grid"):
        assert f"Class: rviz_default_plugins/{display}\n" in text
    assert "Value: /robot_description\n" in text
