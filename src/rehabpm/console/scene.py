"""The console's 3D view as line segments in ``{f}`` (m): the robot at a pose and the leg on it.

The browser draws a wireframe (``static/app.js`` projects it); this module
says where the lines are, from the same models the loop uses:

- the robot (``geometry``, ``kinematics``): each UPS limb from its universal
  joint ``A0_i`` to its spherical joint ``B_i = p_f_m + R_f_m a_i`` and the RPU
  limb from its R joint to the platform's origin ``O_m`` (the first and last
  frames of each limb's DH chain, :func:`~rehabpm.kinematics.limb_frames`,
  computed directly: 0.1 ms a frame with the leg instead of 2 ms; a test checks
  that they agree); the base triangle ``A0_1 A0_2 A0_3``; the platform triangle
  ``B_1 B_2 B_3`` with spokes from ``O_m``; the footplate's top outline on the
  force sensor's frame ``{s}``;
- the leg (``patient.loop.LegModel``): the trunk line from the hip, the thigh
  (hip to knee), the shank (knee to ankle) and the sole (heel to toe), the
  ankle on the footplate where the foot is strapped.

A pose the leg cannot reach (a fault far from the path) draws the robot alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rehabpm.kinematics import rotation_f_m
from rehabpm.patient.leg import FOOTPLATE_TOP_M
from rehabpm.patient.loop import LegModel
from rehabpm.robot import Robot

__all__ = ["FOOTPLATE_OUTLINE_S_M", "KINDS", "TRUNK_DRAWN_M", "Scene", "SceneBuilder"]

FOOTPLATE_OUTLINE_S_M = np.array(
    [
        [x, y, FOOTPLATE_TOP_M]
        for x, y in ((-0.03, -0.06), (0.27, -0.06), (0.27, 0.06), (-0.03, 0.06))
    ]
)
"""The footplate's top face in ``{s}`` (m): the twin's boot (a 0.30 x 0.12 m box centred
at x = 0.12 m in ``{s}``, ``description/mjcf.py``) at the height the sole rests on."""

TRUNK_DRAWN_M = 0.45
"""Length of the trunk line drawn from the hip, m (a drawing: the trunk is not modelled)."""

KINDS = ("base", "limb", "rpu", "platform", "footplate", "trunk", "thigh", "shank", "foot")
"""What a segment is (the browser colours them by kind)."""


@dataclass(frozen=True)
class Scene:
    """Line segments of one frame of the 3D view.

    Attributes:
        segments: ``(n, 2, 3)`` end points in ``{f}``, m.
        kinds: ``n`` names from :data:`KINDS`.
    """

    segments: np.ndarray
    kinds: tuple[str, ...]

    def of_kind(self, kind: str) -> np.ndarray:
        """The segments of one kind, ``(k, 2, 3)``."""
        return self.segments[[i for i, k in enumerate(self.kinds) if k == kind]]

    def to_json(self, digits: int = 4) -> dict:
        """``{"kinds": [...], "segments": [[x0, y0, z0, x1, y1, z1], ...]}``, rounded to
        ``digits`` decimals (0.1 mm at 4): what the live feed sends."""
        flat = np.round(self.segments.reshape(-1, 6), digits)
        return {"kinds": list(self.kinds), "segments": flat.tolist()}


class SceneBuilder:
    """The scene of one robot (and optionally one leg on it) at any pose.

    Args:
        robot: the robot description.
        leg: the patient's leg on that robot, or None for the robot alone.
    """

    def __init__(self, robot: Robot, leg: LegModel | None = None) -> None:
        self.robot = robot
        self.leg = leg
        sensor = robot.force_sensor
        if sensor is None:
            self._plate_m = None
        else:
            outline_m = FOOTPLATE_OUTLINE_S_M @ sensor.mount_rotation.T
            self._plate_m = sensor.mount_position_m + outline_m

    @property
    def home_pose(self) -> np.ndarray:
        return np.asarray(self.robot.geometry.home_pose, dtype=float)

    def robot_segments(self, pose: object) -> list[tuple[str, np.ndarray, np.ndarray]]:
        """The robot's segments at ``pose`` ``(x, z, pitch, yaw)`` (m, rad)."""
        pose = np.asarray(pose, dtype=float)
        geometry = self.robot.geometry
        R_f_m = rotation_f_m(pose[2], pose[3])
        o_m = np.array([pose[0], 0.0, pose[1]])
        a0 = geometry.p_f_A0  # (3, 3) universal joint centres
        b = o_m + geometry.p_m_a @ R_f_m.T  # (3, 3) spherical joint centres
        r_joint = geometry.p_f_R
        out: list[tuple[str, np.ndarray, np.ndarray]] = []
        for i in range(3):
            out.append(("limb", a0[i], b[i]))
        out.append(("rpu", r_joint, o_m))
        for i in range(3):
            out.append(("base", a0[i], a0[(i + 1) % 3]))
            out.append(("platform", b[i], b[(i + 1) % 3]))
            out.append(("platform", o_m, b[i]))
        if self._plate_m is not None:
            corners = o_m + self._plate_m @ R_f_m.T
            for i in range(4):
                out.append(("footplate", corners[i], corners[(i + 1) % 4]))
        return out

    def leg_segments(self, pose: object) -> list[tuple[str, np.ndarray, np.ndarray]]:
        """The leg's segments at ``pose`` (empty without a leg or where it cannot reach)."""
        leg = self.leg
        if leg is None:
            return []
        pose = np.asarray(pose, dtype=float)
        try:
            knee = leg.knee_f(pose)
        except ValueError:
            return []
        hip = leg.hip_f
        ankle = leg.ankle_f(pose)
        recline = leg.seat.trunk_recline_rad
        shoulder = hip + TRUNK_DRAWN_M * np.array([-math.sin(recline), 0.0, math.cos(recline)])
        R_f_s = rotation_f_m(pose[2], pose[3]) @ leg.robot.force_sensor.mount_rotation
        c, s = math.cos(leg.placement.foot_pitch_rad), math.sin(leg.placement.foot_pitch_rad)
        R_f_foot = R_f_s @ np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
        length, height = leg.patient.foot.length_m, leg.patient.ankle_height_m
        heel = ankle + R_f_foot @ np.array([-0.25 * length, 0.0, -height])
        toe = ankle + R_f_foot @ np.array([0.75 * length, 0.0, -height])
        return [
            ("trunk", hip, shoulder),
            ("thigh", hip, knee),
            ("shank", knee, ankle),
            ("foot", ankle, heel),
            ("foot", heel, toe),
        ]

    def scene(self, pose: object | None = None) -> Scene:
        """The scene at ``pose`` (default: the robot's home pose)."""
        pose = self.home_pose if pose is None else np.asarray(pose, dtype=float)
        parts = self.robot_segments(pose) + self.leg_segments(pose)
        segments = np.array([[p0, p1] for _, p0, p1 in parts], dtype=float)
        return Scene(segments=segments, kinds=tuple(kind for kind, _, _ in parts))
