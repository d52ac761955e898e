"""The URDF of the robot, generated from a :class:`~rehabpm.robot.Robot`, and the TF of every link.

The model follows the twin's MJCF (:mod:`rehabpm.description.mjcf`): every link frame is
the paper's DH frame (tables 1 and 2, :mod:`rehabpm.kinematics.limbs`) with its
joint at zero, so a URDF joint value *is* the DH joint coordinate, and a link
that exists in both models (same name) has the same pose.

The tree, rooted at ``base`` (the fixed frame ``{f}``):

- per UPS limb ``i = 1..3``: ``base -> ups{i}_base`` (fixed: the DH frame ``{0}``
  at ``A0_i`` with ``R_F_0``) ``-> ups{i}_cross`` (``q{i}1``) ``-> ups{i}_body``
  (``q{i}2``) ``-> ups{i}_rod`` (``q{i}3``, prismatic, actuated) ``-> ups{i}_sphere1``
  (``q{i}4``) ``-> ups{i}_sphere2`` (``q{i}5``) ``-> ups{i}_mount`` (``q{i}6``). The
  spherical joint is the three revolute joints of table 1; ``ups{i}_mount`` is
  the DH frame ``{6}``, rigidly attached to the platform at ``a_i``.
- the RPU limb: ``base -> rpu_base`` (fixed, at ``(x4, 0, 0)``) ``-> rpu_body``
  (``q41``) ``-> rpu_rod`` (``q42``, prismatic, actuated) ``-> rpu_cross`` (``q43``)
  ``-> platform`` (``q44``); the platform link frame is ``{m}`` (the DH frame
  ``{4}`` composed with ``T_4_m = T_m_4^-1``).

Joint names are the DH coordinates ``q11 .. q16``, ``q21 .. q26``, ``q31 .. q36``,
``q41 .. q44``; the actuated ones are ``q13, q23, q33, q42``.

Why the loops close: URDF describes a tree, so the closed chain is declared as
four open branches, and each UPS branch ends in ``ups{i}_mount`` instead of
reaching ``platform``. Nothing in the URDF enforces the closure; the
kinematics does. :func:`tf_transforms` computes every link's pose from one
platform pose (:func:`~rehabpm.kinematics.inverse_full` and
:func:`~rehabpm.kinematics.limb_frames`), so each ``ups{i}_mount`` lands on the
platform's ``a_i`` and rviz shows the mechanism closed. Publishing
:func:`joint_positions` to ``robot_state_publisher`` gives the same frames.

Numbers are ``repr(float)``; values below ``1e-12`` (the round-off of
``cos(pi/2)``) are written as 0, so the text is deterministic and readable.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from rehabpm.geometry import Geometry
from rehabpm.kinematics import JOINT_NAMES, inverse_full, limb_frames, quaternion_from_matrix
from rehabpm.kinematics.limbs import (
    R_F_0,
    R_M_4,
    RPU_DH,
    UPS_DH,
    dh_row_at_zero,
    spherical_mounts,
)

if TYPE_CHECKING:
    from rehabpm.robot import BodyInertia, Robot

__all__ = [
    "JOINTS",
    "LINK_NAMES",
    "URDF_JOINT_NAMES",
    "UrdfJoint",
    "build_urdf",
    "joint_positions",
    "link_names",
    "tf_transforms",
]

N_UPS = 3

TINY_MASS_KG = 1e-3
"""Mass of the links the source data give none (crosses, spherical joint parts, mounts)."""
TINY_INERTIA_KG_M2 = 1e-7

_ZERO_BELOW = 1e-12
_UPS_LINKS = ("cross", "body", "rod", "sphere1", "sphere2", "mount")
_RPU_LINKS = ("body", "rod", "cross")


class UrdfJoint(NamedTuple):
    """One joint of the URDF tree: ``kind`` is ``"fixed"``, ``"revolute"`` or ``"prismatic"``."""

    name: str
    kind: str
    parent: str
    child: str


def _kind(row: tuple) -> str:
    return "prismatic" if row[2] == "q" else "revolute"


def _tree() -> tuple[UrdfJoint, ...]:
    joints = []
    for limb in range(1, N_UPS + 1):
        parent = f"ups{limb}_base"
        joints.append(UrdfJoint(f"ups{limb}_base_joint", "fixed", "base", parent))
        for j, (row, link) in enumerate(zip(UPS_DH, _UPS_LINKS, strict=True), start=1):
            child = f"ups{limb}_{link}"
            joints.append(UrdfJoint(f"q{limb}{j}", _kind(row), parent, child))
            parent = child
    joints.append(UrdfJoint("rpu_base_joint", "fixed", "base", "rpu_base"))
    parent = "rpu_base"
    for j, (row, child) in enumerate(
        zip(RPU_DH, [f"rpu_{link}" for link in _RPU_LINKS] + ["platform"], strict=True), start=1
    ):
        joints.append(UrdfJoint(f"q4{j}", _kind(row), parent, child))
        parent = child
    return tuple(joints)


JOINTS = _tree()
"""Every joint of the URDF in tree order (26: 4 fixed, 22 moving); :func:`tf_transforms` order."""

LINK_NAMES = ("base", *(joint.child for joint in JOINTS))
"""Every link name in tree order (27)."""

URDF_JOINT_NAMES = tuple(joint.name for joint in JOINTS if joint.kind != "fixed")
"""The 22 moving joints ``q11 .. q16, q21 .. q26, q31 .. q36, q41 .. q44``."""


_PARENTS = tuple(joint.parent for joint in JOINTS)
_CHILDREN = tuple(joint.child for joint in JOINTS)


def link_names() -> tuple[str, ...]:
    """Every link name in tree order; the same for every robot (:data:`LINK_NAMES`)."""
    return LINK_NAMES


# --------------------------------------------------------------------------- #
# Rotations and homogeneous transforms
# --------------------------------------------------------------------------- #


def _snap(values: np.ndarray) -> np.ndarray:
    """``values`` with round-off below :data:`_ZERO_BELOW` (and ``-0.0``) set to ``+0.0``."""
    values = np.asarray(values, dtype=float)
    return np.where(np.abs(values) < _ZERO_BELOW, 0.0, values)


def _rpy(R: np.ndarray) -> np.ndarray:
    """URDF ``(roll, pitch, yaw)`` of ``R = Rz(yaw) Ry(pitch) Rx(roll)``, rad."""
    R = _snap(R)
    cos_pitch = math.hypot(R[0, 0], R[1, 0])
    pitch = math.atan2(-R[2, 0], cos_pitch)
    if cos_pitch < 1e-9:  # gimbal lock: only roll -/+ yaw is defined; take yaw = 0
        sign = 1.0 if pitch > 0.0 else -1.0
        return _snap([math.atan2(sign * R[0, 1], R[1, 1]), pitch, 0.0])
    return _snap([math.atan2(R[2, 1], R[2, 2]), pitch, math.atan2(R[1, 0], R[0, 0])])


def _checked_pose(pose: object, what: str) -> np.ndarray:
    """``pose`` as a finite ``(4,)`` float array, or a ValueError naming ``what``."""
    try:
        array = np.asarray(pose, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(
            f"{what}: expected a pose (x, z, pitch, yaw) in m and rad, got {pose!r} ({exc})"
        ) from None
    if array.shape != (4,):
        raise ValueError(
            f"{what}: expected a pose (x, z, pitch, yaw) of shape (4,), got shape {array.shape}"
        )
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{what}: every value of the pose must be finite, got {array.tolist()}")
    return array


# --------------------------------------------------------------------------- #
# TF and joint states from the kinematics
# --------------------------------------------------------------------------- #


def joint_positions(geometry: Geometry, pose: object) -> tuple[tuple[str, ...], np.ndarray]:
    """All 22 joint coordinates at a platform pose, as a ``sensor_msgs/JointState`` takes them.

    Args:
        pose: ``(4,)`` ``(x, z, pitch, yaw)``, m and rad; limits are not checked.

    Returns:
        :data:`URDF_JOINT_NAMES` and their values ``(22,)`` (``q_i3`` and ``q42`` in m,
        the others in rad).

    Raises:
        ValueError: ``pose`` is not a finite ``(4,)`` vector.
    """
    pose = _checked_pose(pose, "joint_positions")
    joints = inverse_full(geometry, pose, check_limits=False)
    return URDF_JOINT_NAMES, np.concatenate([joints.ups.reshape(-1), joints.rpu])


def tf_transforms(
    geometry: Geometry, pose: object
) -> list[tuple[str, str, np.ndarray, np.ndarray]]:
    """The transform of every URDF joint at a platform pose, from the kinematics alone.

    One entry per joint of :data:`JOINTS` (fixed ones included, so every link but
    ``base`` is a child once): ``(parent_link, child_link, p_parent_child (3,) m,
    quaternion (x, y, z, w))`` of the child frame in the parent frame, as a
    ``geometry_msgs/TransformStamped`` takes them; quaternions are unit with
    ``w >= 0``. The UPS branches end at the platform's ``a_i``, so the loops
    close in TF.

    Args:
        pose: ``(4,)`` ``(x, z, pitch, yaw)``, m and rad; limits are not checked.

    Raises:
        ValueError: ``pose`` is not a finite ``(4,)`` vector.
    """
    pose = _checked_pose(pose, "tf_transforms")
    frames = limb_frames(geometry, inverse_full(geometry, pose, check_limits=False))
    eye = np.broadcast_to(np.eye(4), (N_UPS, 1, 4, 4))
    # T_f_parent and T_f_child of every joint, in JOINTS order: per UPS limb the
    # fixed joint (parent base = {f}) then DH rows 1..6; then the RPU limb.
    parents_ups = np.concatenate([eye, frames.ups[:, :-1]], axis=1).reshape(-1, 4, 4)
    T_m_4 = frames.T_m_rpu_end
    T_4_m = np.eye(4)
    T_4_m[:3, :3] = T_m_4[:3, :3].T
    T_4_m[:3, 3] = -T_m_4[:3, :3].T @ T_m_4[:3, 3]
    T_f_m = frames.rpu[-1] @ T_4_m
    parents = np.concatenate([parents_ups, eye[0], frames.rpu[:-1]])
    children = np.concatenate([frames.ups.reshape(-1, 4, 4), frames.rpu[:-1], T_f_m[None]])
    R_f_parent = parents[:, :3, :3]
    R_parent_child = np.swapaxes(R_f_parent, -1, -2) @ children[:, :3, :3]
    p_parent_child = np.einsum("nji,nj->ni", R_f_parent, children[:, :3, 3] - parents[:, :3, 3])
    quaternions = quaternion_from_matrix(R_parent_child)
    return list(zip(_PARENTS, _CHILDREN, p_parent_child, quaternions, strict=True))


# --------------------------------------------------------------------------- #
# The URDF text
# --------------------------------------------------------------------------- #

_MATERIALS = {
    "base": "0.55 0.57 0.6 1",
    "housing": "0.2 0.35 0.65 1",
    "rod": "0.8 0.8 0.82 1",
    "platform": "0.85 0.55 0.25 1",
    "joint": "0.25 0.25 0.28 1",
}
"""Colours as in the MJCF (rgba)."""

HOUSING_LENGTH_M = {"ups": 0.45, "rpu": 0.40}
HOUSING_RADIUS_M = {"ups": 0.035, "rpu": 0.04}
ROD_LENGTH_M = 0.5
ROD_RADIUS_M = {"ups": 0.015, "rpu": 0.02}
JOINT_MARK_RADIUS_M = {"cross": 0.03, "mount": 0.02}


def _fmt(values: np.ndarray | tuple | list) -> str:
    return " ".join(repr(float(v)) for v in _snap(np.ravel(values)))


def _origin(parent: ET.Element, R: np.ndarray, p: np.ndarray) -> None:
    ET.SubElement(parent, "origin", xyz=_fmt(p), rpy=_fmt(_rpy(R)))


def _inertial(link: ET.Element, body: BodyInertia | None, R: np.ndarray | None = None) -> None:
    """The inertial element; ``R`` is the orientation of the body data's frame in the link."""
    inertial = ET.SubElement(link, "inertial")
    if body is None:
        ET.SubElement(inertial, "origin", xyz="0.0 0.0 0.0", rpy="0.0 0.0 0.0")
        ET.SubElement(inertial, "mass", value=repr(TINY_MASS_KG))
        diagonal = (TINY_INERTIA_KG_M2,) * 3
    else:
        R = np.eye(3) if R is None else R
        _origin(inertial, R, R @ np.asarray(body.com_m, dtype=float))
        ET.SubElement(inertial, "mass", value=repr(float(body.mass_kg)))
        diagonal = body.inertia_kg_m2
    ixx, iyy, izz = (repr(float(v)) for v in diagonal)
    ET.SubElement(inertial, "inertia", ixx=ixx, ixy="0.0", ixz="0.0", iyy=iyy, iyz="0.0", izz=izz)


def _visual(
    link: ET.Element,
    shape: str,
    material: str,
    *,
    R: np.ndarray | None = None,
    p: tuple | np.ndarray = (0.0, 0.0, 0.0),
    **size: float,
) -> None:
    visual = ET.SubElement(link, "visual")
    _origin(visual, np.eye(3) if R is None else R, np.asarray(p, dtype=float))
    geometry = ET.SubElement(visual, "geometry")
    ET.SubElement(geometry, shape, **{k: repr(float(v)) for k, v in size.items()})
    ET.SubElement(visual, "material", name=material)


def _limit(parent: ET.Element, lower: float, upper: float, effort: float, velocity: float) -> None:
    ET.SubElement(
        parent, "limit", lower=repr(float(lower)), upper=repr(float(upper)),
        effort=repr(float(effort)), velocity=repr(float(velocity)),
    )  # fmt: skip


def _revolute_limits(robot: Robot) -> dict[str, tuple[float, float]]:
    """Angle limits of every revolute joint, rad: boxes that contain the joint cones.

    - Universal joints (``q_i1, q_i2``): the leg's direction in ``{0}`` is
      ``(c1 s2, s1 s2, c2)`` and its cone about ``Z_f = y_0`` is ``s1 s2 >= cos u``,
      so (for ``u <= pi/2``) both angles stay within ``u`` of ``pi/2``.
    - Central R and U joints: ``q41`` is the leg's angle from ``Z_f`` and ``q43``
      its angle from ``Z_m``, both within ``+-u``. ``q44 = -yaw`` has no limit.
    - Spherical joints: ``q_i5`` is the angle between the leg and the
      platform-fixed axis ``-y_6``; with the leg inside the cone ``s`` about
      ``Z_m``, it stays within ``s`` of the angle between ``-y_6`` and ``Z_m``.
      ``q_i4`` (spin about the leg) and ``q_i6`` are not bounded by a cone: +-pi.
    """
    g = robot.geometry
    u, s = g.universal_max_rad, g.spherical_max_rad
    if u <= math.pi / 2:
        universal = (math.pi / 2 - u, math.pi / 2 + u)
        universal_q1 = universal
    else:
        universal = (0.0, math.pi)
        universal_q1 = (-math.pi, math.pi)
    limits = {"q41": (-u, u), "q43": (-u, u), "q44": (-math.pi, math.pi)}
    R_m_6 = spherical_mounts(g)
    for i in range(N_UPS):
        limb = i + 1
        delta = math.acos(max(-1.0, min(1.0, -float(R_m_6[i, 2, 1]))))
        limits[f"q{limb}1"] = universal_q1
        limits[f"q{limb}2"] = universal
        limits[f"q{limb}4"] = (-math.pi, math.pi)
        limits[f"q{limb}5"] = (max(0.0, delta - s), min(math.pi, delta + s))
        limits[f"q{limb}6"] = (-math.pi, math.pi)
    return limits


def _drive_limits(robot: Robot) -> tuple[np.ndarray, np.ndarray]:
    """Peak force (N) and no-load speed (m/s) of each drive, ``(4,)`` each.

    Force: torque constant x the amplifier's current limit x motor rad per m x
    screw efficiency. Speed: the motor's no-load speed at the supply voltage.
    """
    drives, motor = robot.drives, robot.drives.motor
    rad_per_m = drives.motor_rad_per_m
    force = (
        motor.torque_constant_nm_per_a
        * robot.amplifier.current_limit_a
        * rad_per_m
        * drives.screw_efficiency
    )
    no_load_rad_s = (
        motor.speed_constant_rpm_per_v * robot.amplifier.supply_voltage_v * 2.0 * math.pi / 60.0
    )
    return force, no_load_rad_s / rad_per_m


def _joint_origins(geometry: Geometry) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``(R, p)`` of every joint frame in its parent link at zero joint value."""
    origins = {}
    for i in range(N_UPS):
        origins[f"ups{i + 1}_base_joint"] = (R_F_0, np.asarray(geometry.p_f_A0[i]))
        for j, row in enumerate(UPS_DH, start=1):
            origins[f"q{i + 1}{j}"] = dh_row_at_zero(row)
    origins["rpu_base_joint"] = (R_F_0, geometry.p_f_R)
    for j, row in enumerate(RPU_DH, start=1):
        origins[f"q4{j}"] = dh_row_at_zero(row)
    # The platform link frame is {m}: T_3_m(q44) = H_4(q44) T_4_m, T_4_m = Ry(pi)^T
    # (the RPU chain's last frame sits at O_m, so T_4_m has no translation).
    R4, p4 = origins["q44"]
    origins["q44"] = (R4 @ R_M_4.T, p4)
    return origins


def _link_bodies(robot: Robot) -> dict[str, tuple[BodyInertia, np.ndarray | None]]:
    """The links that carry the robot's inertial data, with the data frame's orientation.

    Every other link gets :data:`TINY_MASS_KG`. The RPU rod's data are given
    with z along the leg, which is ``z_1`` (the slide axis): in the rod's DH
    frame ``{2}`` that frame has orientation ``R2^T`` (as in the MJCF).
    """
    inertia = robot.inertia
    bodies: dict[str, tuple[BodyInertia, np.ndarray | None]] = {
        "rpu_body": (inertia.rpu_body, None),
        "rpu_rod": (inertia.rpu_rod, dh_row_at_zero(RPU_DH[1])[0].T),
        "platform": (inertia.platform, None),
    }
    for i in range(N_UPS):
        bodies[f"ups{i + 1}_body"] = (inertia.ups_body[i], None)
        bodies[f"ups{i + 1}_rod"] = (inertia.ups_rod, None)
    return bodies


_Visual = tuple[str, str, np.ndarray | None, tuple | np.ndarray, dict[str, float]]


def _link_visuals(geometry: Geometry) -> dict[str, list[_Visual]]:
    """``(shape, material, R, p, size)`` of each link's pictures: the MJCF's capsules as
    cylinders, spheres at the universal crosses and the spherical joint centres."""
    R2 = dh_row_at_zero(RPU_DH[1])[0]
    rod_axis = R2.T @ np.array([0.0, 0.0, 1.0])  # z_1 in the RPU rod's frame {2}
    radius_platform = 1.1 * float(np.max(np.linalg.norm(geometry.p_m_a, axis=1)))
    visuals: dict[str, list[_Visual]] = {
        "platform": [
            ("cylinder", "platform", None, (0.0, 0.0, 0.02),
             {"radius": radius_platform, "length": 0.024}),
        ],
        "rpu_body": [
            ("cylinder", "housing", None, (0.0, 0.0, HOUSING_LENGTH_M["rpu"] / 2),
             {"radius": HOUSING_RADIUS_M["rpu"], "length": HOUSING_LENGTH_M["rpu"]}),
        ],
        "rpu_rod": [
            ("cylinder", "rod", R2.T, -ROD_LENGTH_M / 2 * rod_axis,
             {"radius": ROD_RADIUS_M["rpu"], "length": ROD_LENGTH_M}),
        ],
        "rpu_cross": [("sphere", "joint", None, (0.0, 0.0, 0.0),
                       {"radius": JOINT_MARK_RADIUS_M["cross"]})],
    }  # fmt: skip
    for i in range(N_UPS):
        limb = f"ups{i + 1}"
        visuals[f"{limb}_cross"] = [
            ("sphere", "joint", None, (0.0, 0.0, 0.0), {"radius": JOINT_MARK_RADIUS_M["cross"]})
        ]
        visuals[f"{limb}_body"] = [
            ("cylinder", "housing", None, (0.0, 0.0, HOUSING_LENGTH_M["ups"] / 2),
             {"radius": HOUSING_RADIUS_M["ups"], "length": HOUSING_LENGTH_M["ups"]}),
        ]  # fmt: skip
        visuals[f"{limb}_rod"] = [
            ("cylinder", "rod", None, (0.0, 0.0, -ROD_LENGTH_M / 2),
             {"radius": ROD_RADIUS_M["ups"], "length": ROD_LENGTH_M}),
        ]  # fmt: skip
        visuals[f"{limb}_mount"] = [
            ("sphere", "joint", None, (0.0, 0.0, 0.0), {"radius": JOINT_MARK_RADIUS_M["mount"]})
        ]
    return visuals


_TREE_COMMENT = (
    "URDF is a tree: the closed chain 3UPS+RPU is declared as four open branches from",
    "`base`. Each UPS branch ends in ups{i}_mount (the DH frame {6}, fixed to the platform",
    "at a_i) instead of reaching `platform`; nothing here enforces the closure. The loops",
    "close because the TF of every link is published from the kinematics",
    "(rehabpm.description.urdf.tf_transforms), or robot_state_publisher is fed all 22 joint",
    "values that the kinematics computes (rehabpm.description.urdf.joint_positions).",
    "Link frames are the DH frames of the paper's tables 1 and 2 at zero joint value;",
    "joint values are the DH coordinates; actuated: q13, q23, q33, q42 (m).",
    "Passive joints: effort and velocity 0 (no actuator).",
)


def build_urdf(robot: Robot) -> str:
    """The URDF text of ``robot``: deterministic, 2-space indented, ending with a newline.

    Link frames are the DH frames at zero joint value, so each joint's origin is
    its DH row's constant part and its axis ``z_{j-1}`` expressed in the child
    frame. Prismatic limits are the geometry's strokes; effort and velocity of
    the actuated joints are the drive's peak force and no-load speed; passive
    joints get effort and velocity 0 (no actuator).
    """
    g = robot.geometry
    root = ET.Element("robot", name=f"rehabpm_{robot.name}")
    root.append(ET.Comment("\n".join(["", *(f"    {line}" for line in _TREE_COMMENT), "  "])))
    for name, rgba in _MATERIALS.items():
        ET.SubElement(ET.SubElement(root, "material", name=name), "color", rgba=rgba)

    base = ET.SubElement(root, "link", name="base")
    base_radius_m = 1.2 * float(np.max(np.linalg.norm(g.p_f_A0, axis=1)))
    _visual(base, "cylinder", "base", p=(0.0, 0.0, -0.02), radius=base_radius_m, length=0.02)

    origins = _joint_origins(g)
    angle_limits = _revolute_limits(robot)
    force_n, speed_m_s = _drive_limits(robot)
    bodies = _link_bodies(robot)
    visuals = _link_visuals(g)

    for joint in JOINTS:
        R, p = origins[joint.name]
        element = ET.SubElement(root, "joint", name=joint.name, type=joint.kind)
        _origin(element, R, p)
        ET.SubElement(element, "parent", link=joint.parent)
        ET.SubElement(element, "child", link=joint.child)
        if joint.kind != "fixed":
            # DH joint j moves about/along z_{j-1}; in the child frame that is R^T e_z.
            # A rotation about z_{j-1} through the parent origin is one about the child
            # origin only if that origin is on z_{j-1} (a = 0: true of both tables).
            if joint.kind == "revolute" and np.hypot(p[0], p[1]) > _ZERO_BELOW:
                raise ValueError(f"build_urdf: joint {joint.name} has a DH offset a != 0")
            ET.SubElement(element, "axis", xyz=_fmt(R.T @ np.array([0.0, 0.0, 1.0])))
            if joint.name in JOINT_NAMES:
                k = JOINT_NAMES.index(joint.name)
                _limit(element, g.q_min_m[k], g.q_max_m[k], force_n[k], speed_m_s[k])
            else:
                _limit(element, *angle_limits[joint.name], 0.0, 0.0)

        link = ET.SubElement(root, "link", name=joint.child)
        body, R_body = bodies.get(joint.child, (None, None))
        _inertial(link, body, R_body)
        for shape, material, R_visual, p_visual, size in visuals.get(joint.child, ()):
            _visual(link, shape, material, R=R_visual, p=p_visual, **size)

    ET.indent(root, space="  ")
    header = (
        '<?xml version="1.0"?>\n'
        f"<!-- Generated by rehabpm (rehabpm.description.urdf.build_urdf) from the robot "
        f"description {robot.name!r}; do not edit: regenerate it (`rehabpm urdf`). -->\n"
    )
    return header + ET.tostring(root, encoding="unicode") + "\n"
