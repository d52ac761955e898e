"""The leg model as the loop and the exercises use it: one object per patient on a robot.

:class:`LegModel` binds a :class:`~rehabpm.patient.model.Patient`, where they sit
(:class:`~rehabpm.patient.leg.Seat`), how the foot is strapped
(:class:`~rehabpm.patient.leg.FootPlacement`) and the robot, and gives the maps
of :mod:`rehabpm.patient.leg` as methods: the leg's angles of a pose (what the
patient-safety component enforces every cycle), the knee load of a foot wrench
(the KneeLoad component), the resting leg's load on the footplate (the
exercises' brake check), and the small geometry the exercise planner needs.

It is a resource of the run (``leg_model``), made by the application.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from rehabpm.kinematics import rotation_f_m
from rehabpm.patient.leg import (
    FootPlacement,
    LegUnreachableError,
    Seat,
    leg_effort_plate_wrench,
    leg_static_plate_wrench,
    scalar_maps,
)
from rehabpm.patient.model import Patient
from rehabpm.robot import Robot

__all__ = ["LegModel"]


@dataclass(frozen=True, eq=False)
class LegModel:
    """A patient's leg on a robot (module docstring).

    Attributes:
        start_pose: the pose where the run starts and the force sensor is tared
            (the leg's resting load there is in the tare).
    """

    patient: Patient
    robot: Robot
    seat: Seat
    placement: FootPlacement
    start_pose: tuple[float, float, float, float]

    def __post_init__(self) -> None:
        # The leg's plain-float constants and scalar maps, bound once (the cycle's path).
        angles, knee_load = scalar_maps(self.patient, self.seat, self.placement, self.robot)
        object.__setattr__(self, "_angles", angles)
        object.__setattr__(self, "_knee_load", knee_load)

    @classmethod
    def default(cls, patient: Patient, robot: Robot) -> LegModel:
        """The default seat and foot placement (:meth:`Seat.default_for`), starting at home."""
        placement = FootPlacement.default_for(patient, robot)
        seat = Seat.default_for(patient, robot, placement)
        home = tuple(float(v) for v in robot.geometry.home_pose)
        return cls(patient, robot, seat, placement, home)

    def starting_at(self, pose: object) -> LegModel:
        """The same leg, its run starting (and tared) at ``pose``."""
        return replace(self, start_pose=tuple(float(v) for v in np.asarray(pose, dtype=float)))

    # -- what the components use ---------------------------------------- #

    @property
    def min_rad(self) -> list[float]:
        return self.patient.range_of_motion.min_rad.tolist()

    @property
    def max_rad(self) -> list[float]:
        return self.patient.range_of_motion.max_rad.tolist()

    def angles(self, pose) -> list[float]:
        """The leg's angles (LEG_JOINT_NAMES, rad) at a pose (4 floats).

        Raises:
            ValueError: the leg cannot reach the footplate there.
        """
        try:
            return list(self._angles(pose[0], pose[1], pose[2], pose[3]))
        except LegUnreachableError as exc:
            raise ValueError(str(exc)) from None

    def knee_load(self, pose, pose_dot, pose_ddot, wrench_plate_on_foot) -> tuple[float, ...]:
        """The knee load (6 floats, KNEE_LOAD_FRAME) from the wrench the plate exerts on the
        foot (``{f}``, moment about the ankle), by :func:`~rehabpm.patient.leg.knee_load_one`."""
        return self._knee_load(pose, pose_dot, pose_ddot, wrench_plate_on_foot)

    @property
    def p_m_sensor(self) -> np.ndarray:
        """Origin of the sensor frame ``{s}`` in ``{m}``."""
        return np.asarray(self.robot.force_sensor.mount_position_m, dtype=float)

    @property
    def p_m_ankle(self) -> np.ndarray:
        """The ankle joint centre in ``{m}``."""
        sensor = self.robot.force_sensor
        return sensor.mount_position_m + sensor.mount_rotation @ np.asarray(
            self.placement.p_s_ankle_m
        )

    def rest_wrench_s(self, pose: object) -> np.ndarray:
        """``(6,)`` the resting leg's wrench on the footplate at ``pose``, in the sensor frame
        ``{s}`` (force, moment about the origin of ``{s}``): what the tare at that pose holds."""
        pose = np.asarray(pose, dtype=float)
        w = leg_static_plate_wrench(self.patient, self.seat, self.placement, self.robot, pose)
        R_f_m = rotation_f_m(pose[2], pose[3])
        origin = np.array([pose[0], 0.0, pose[1]])
        sensor_f = origin + R_f_m @ self.p_m_sensor
        moment = w[3:] + np.cross(origin - sensor_f, w[:3])  # about the sensor's origin
        R_f_s = R_f_m @ self.robot.force_sensor.mount_rotation
        return np.concatenate([R_f_s.T @ w[:3], R_f_s.T @ moment])

    # -- what the exercises use ----------------------------------------- #

    @property
    def hip_f(self) -> np.ndarray:
        return np.asarray(self.seat.p_f_hip_m, dtype=float)

    @property
    def thigh_length_m(self) -> float:
        return self.patient.thigh.length_m

    @property
    def shank_length_m(self) -> float:
        return self.patient.shank.length_m

    def ankle_f(self, pose: object) -> np.ndarray:
        """The ankle joint centre in ``{f}`` with the platform at ``pose``."""
        pose = np.asarray(pose, dtype=float)
        return np.array([pose[0], 0.0, pose[1]]) + rotation_f_m(pose[2], pose[3]) @ self.p_m_ankle

    def pose_at_ankle(self, ankle_f: object, pitch: float, yaw: float = 0.0) -> np.ndarray:
        """The platform pose that puts the ankle at ``ankle_f`` (its ``y`` ignored)."""
        ankle = np.asarray(ankle_f, dtype=float)
        r = rotation_f_m(pitch, yaw) @ self.p_m_ankle
        return np.array([ankle[0] - r[0], ankle[2] - r[2], pitch, yaw])

    def knee_f(self, pose: object) -> np.ndarray:
        """The knee joint centre in ``{f}`` (the leg's planar chain) at ``pose``."""
        hip = self.angles(np.asarray(pose, dtype=float).tolist())[0]
        elevation = hip - 0.5 * math.pi + self.seat.trunk_recline_rad
        return self.hip_f + self.thigh_length_m * np.array(
            [math.cos(elevation), 0.0, math.sin(elevation)]
        )

    def shank_axis_f(self, pose: object) -> np.ndarray:
        """Unit vector from the ankle to the knee in ``{f}`` at ``pose``."""
        d = self.knee_f(pose) - self.ankle_f(pose)
        return d / np.linalg.norm(d)

    def rest_plate_load(self, pose: object) -> np.ndarray:
        """``(9,)``: the resting leg's wrench on the footplate (force, moment about ``O_m``)
        and ``O_m``, in ``{f}`` (:func:`rehabpm.statics.holding_forces`' ``load_f``)."""
        pose = np.asarray(pose, dtype=float)
        w = leg_static_plate_wrench(self.patient, self.seat, self.placement, self.robot, pose)
        return np.concatenate([w, [pose[0], 0.0, pose[1]]])

    def effort_plate_load(self, pose: object, knee_extension_nm: float) -> np.ndarray:
        """``(9,)``: what a knee extension torque (N m; negative: flexion) adds to the leg's
        wrench on the footplate (:func:`~rehabpm.patient.leg.leg_effort_plate_wrench`), and
        ``O_m``, in ``{f}``: add it to :meth:`rest_plate_load`'s wrench."""
        pose = np.asarray(pose, dtype=float)
        w = leg_effort_plate_wrench(
            self.patient, self.seat, self.placement, self.robot, pose, knee_extension_nm
        )
        return np.concatenate([w, [pose[0], 0.0, pose[1]]])

    def describe_seat(self) -> dict:
        return {
            "hip_f_m": list(self.seat.p_f_hip_m),
            "trunk_recline_deg": math.degrees(self.seat.trunk_recline_rad),
            "ankle_s_m": list(self.placement.p_s_ankle_m),
            "foot_pitch_deg": math.degrees(self.placement.foot_pitch_rad),
            "start_pose": list(self.start_pose),
        }
