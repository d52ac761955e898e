"""Checks of an exercise before motion: the robot, the patient, the forces and the brakes.

:func:`check_exercise` samples the nominal reference (the ExerciseReference's
own generator, without reversals) and refuses the exercise, naming the first
offending time, pose and reason, if

- the robot would leave its limits or come close to a singularity, or move its
  joints too fast (:func:`rehabpm.trajectories.check_trajectory`), or take a joint
  closer than :data:`STROKE_ROOM_M` to its stroke;
- the leg would leave the patient's range of motion (a margin inside it);
- the effort asked is above the mode's interaction limit;
- a stop that engages the brakes could let the platform drop: at every pose
  of the path the static actuator forces with the resting leg on the
  footplate and the effort asked (:func:`rehabpm.statics.holding_forces`)
  must stay below :data:`BRAKE_USE` of the brakes' holding force;
- in the admittance modes, the box the patient may move the robot in
  (``plan.box``) has a pose (of :func:`~rehabpm.exercises.catalogue.box_grid`) the
  robot cannot reach, near a singularity, outside the patient's range of motion less
  its margin, or where the brakes cannot hold the resting leg;
- the robot cannot take the patient's voluntary knee torque (the peaks of their
  ``[voluntary]`` profile, or :data:`DEFAULT_VOLUNTARY_NM`; pushing and pulling) at
  a pose the exercise may take (the path; in the admittance modes the box): the
  resting leg plus that effort within :data:`BRAKE_USE` of the brakes and
  :data:`OVERLOAD_USE` of the safety monitor's overload threshold. The reason
  names the knee angle, the torque and where it comes from, the joint, its force
  and the limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rehabpm.commands import SampledTrajectory
from rehabpm.components.exercise_reference import ExerciseReference
from rehabpm.exercises.catalogue import ExerciseError, ExercisePlan, box_grid
from rehabpm.exercises.feasibility import (
    BRAKE_USE,
    DEFAULT_VOLUNTARY_NM,
    OVERLOAD_USE,
    ROM_MARGIN_DEG,
    STROKE_ROOM_M,
    effort_load,
    feasible_poses,
    reachable_with_room,
    voluntary_effort,
    voluntary_excess,
)
from rehabpm.exercises.modes import Mode
from rehabpm.patient import LEG_JOINT_NAMES
from rehabpm.patient.loop import LegModel
from rehabpm.statics import holding_forces
from rehabpm.trajectories import TrajectoryError, check_trajectory

__all__ = [
    "ADMITTANCE_MODES",
    "BRAKE_USE",
    "DEFAULT_VOLUNTARY_NM",
    "OVERLOAD_USE",
    "ROM_MARGIN_DEG",
    "ExerciseCheck",
    "check_exercise",
]

CHECK_PERIOD_S = 0.01
ADMITTANCE_MODES = (Mode.ACTIVE_ASSISTED, Mode.ACTIVE, Mode.RESISTIVE)
"""The modes in which the patient moves the robot within the plan's box."""


@dataclass(frozen=True)
class ExerciseCheck:
    """What the checks measured."""

    duration_s: float
    samples: int
    min_det_ratio: float
    max_condition: float
    q_min_margin_m: float
    rom_margin_deg: dict
    """Smallest distance to each joint's limits along the path, degrees."""
    brake_use: float
    """Largest ``|f| / holding force`` over the path and the joints."""
    max_holding_force_n: list
    voluntary_nm: dict
    """The voluntary knee torques checked: ``{extension, flexion, source}`` (N m)."""

    def to_dict(self) -> dict:
        return {
            "duration_s": self.duration_s, "samples": self.samples,
            "min_det_ratio": self.min_det_ratio, "max_condition": self.max_condition,
            "q_min_margin_m": self.q_min_margin_m, "rom_margin_deg": self.rom_margin_deg,
            "brake_use": self.brake_use, "max_holding_force_n": self.max_holding_force_n,
            "voluntary_nm": self.voluntary_nm,
        }  # fmt: skip


def nominal_reference(plan: ExercisePlan, period_s: float) -> tuple[np.ndarray, np.ndarray]:
    """``(times, poses)`` of the reference without reversals, every ``period_s``."""
    path = plan.path if plan.reference_path is None else plan.reference_path
    properties = {"path": path.tolist(), **plan.program}
    return ExerciseReference.sample_nominal(properties, period_s)


def check_exercise(plan: ExercisePlan, leg: LegModel) -> ExerciseCheck:
    """Refuse ``plan`` if it is unsafe for this robot and patient (module docstring).

    Raises:
        ExerciseError: naming the exercise, the time, the pose and the reason.
    """
    robot = leg.robot
    times, poses = nominal_reference(plan, CHECK_PERIOD_S)
    duration = float(times[-1])
    trajectory = SampledTrajectory(0.0, CHECK_PERIOD_S, poses)
    try:
        geometry_check = check_trajectory(trajectory, robot.geometry, duration_s=duration)
    except TrajectoryError as exc:
        raise ExerciseError(f"{plan.name}: {exc}") from None
    if geometry_check.q_min_margin_m < STROKE_ROOM_M:
        raise ExerciseError(
            f"{plan.name}: the path takes a joint to {geometry_check.q_min_margin_m * 1e3:.1f} "
            f"mm of its stroke: closer than {STROKE_ROOM_M * 1e3:.1f} mm (the safety monitor "
            "stops 3 mm from a stroke)"
        )
    margins = {}
    low = np.asarray(leg.min_rad)
    high = np.asarray(leg.max_rad)
    angles = plan.path_angles
    for k, joint in enumerate(LEG_JOINT_NAMES):
        margin = np.minimum(angles[:, k] - low[k], high[k] - angles[:, k])
        worst = int(np.argmin(margin))
        margins[joint] = math.degrees(float(margin[worst]))
        if margins[joint] < ROM_MARGIN_DEG:
            raise ExerciseError(
                f"{plan.name}: the path takes {joint} to {math.degrees(angles[worst, k]):.1f} deg "
                f"at pose {np.round(plan.path[worst], 4).tolist()}: outside the patient's range "
                f"[{math.degrees(low[k]):.1f}, {math.degrees(high[k]):.1f}] deg less "
                f"{ROM_MARGIN_DEG} deg"
            )
    if plan.target is not None:
        force = float(np.linalg.norm(plan.target[:3]))
        torque = float(np.linalg.norm(plan.target[3:]))
        if force > plan.limits.force_n or torque > plan.limits.torque_nm:
            raise ExerciseError(
                f"{plan.name}: the effort asked ({force:.0f} N, {torque:.1f} N m) is above the "
                f"{plan.mode.value} mode's limits ({plan.limits.force_n:.0f} N, "
                f"{plan.limits.torque_nm:.1f} N m)"
            )
    # The brakes: the resting leg and the effort asked, at every pose of the path.
    effort = np.zeros(6) if plan.target is None else plan.target
    loads = np.array([effort_load(leg, pose, effort) for pose in plan.path])
    forces = holding_forces(robot, plan.path, load_f=loads)
    use = np.abs(forces) / robot.drives.brake_holding_force_n
    worst = np.unravel_index(int(np.argmax(use)), use.shape)
    if use[worst] > BRAKE_USE:
        raise ExerciseError(
            f"{plan.name}: at pose {np.round(plan.path[worst[0]], 4).tolist()} "
            f"joint {worst[1] + 1} "
            f"needs {forces[worst]:.0f} N at rest with the leg on the platform: above "
            f"{BRAKE_USE:.0%} of its brake's {robot.drives.brake_holding_force_n[worst[1]]:.0f} N "
            "(a stop that engages the brakes could let the platform drop)"
        )
    # The box the patient moves the robot in, and the patient's own push anywhere the
    # exercise may take the leg.
    where = plan.path
    if plan.mode in ADMITTANCE_MODES and plan.box is not None:
        grid = box_grid(plan.box)
        # Poses of the box the robot cannot reach (with the stroke room) are the
        # admittance's to keep away from (its IK and stroke checks); the others must pass.
        where = grid[reachable_with_room(robot.geometry, grid)]
        bad = ~feasible_poses(leg, where, check_rom=True)
        if bad.any():
            pose = where[int(np.argmax(bad))]
            raise ExerciseError(
                f"{plan.name} ({plan.mode.value}): the box the patient may move the robot "
                f"in reaches pose {np.round(pose, 4).tolist()}, which the robot cannot "
                "take with this leg (workspace, singularities, the patient's range of "
                f"motion less {ROM_MARGIN_DEG} deg, brakes)"
            )
    effort = voluntary_effort(leg.patient)
    excess = voluntary_excess(leg, where, effort)
    if excess is not None:
        raise ExerciseError(
            f"{plan.name} ({plan.mode.value} on {robot.name}): {excess.reason(effort)}"
        )
    return ExerciseCheck(
        duration_s=duration, samples=geometry_check.samples,
        min_det_ratio=geometry_check.min_det_ratio, max_condition=geometry_check.max_condition,
        q_min_margin_m=geometry_check.q_min_margin_m, rom_margin_deg=margins,
        brake_use=float(use[worst]), max_holding_force_n=np.abs(forces).max(axis=0).tolist(),
        voluntary_nm={"extension": effort.extension_nm, "flexion": effort.flexion_nm,
                      "source": effort.source},
    )  # fmt: skip
