"""What a robot can do with a patient's leg: the knee angles it can take the leg through,
and the effort it can stand, found before an exercise is planned.

Both are scans of static checks (no motion): at each candidate pose the robot
must reach it (strokes and joint cones), stay away from singularities
(:class:`rehabpm.trajectories.CommandLimits`' ``det J`` ratio and condition
number, with a margin), keep the leg inside its range of motion (a margin
inside), and hold the resting leg (and the effort asked) with the brakes
alone (:data:`BRAKE_USE` of the holding force). An exercise whose knee range or
effort is not given takes the widest range and a fraction of the largest
effort these allow (its notes say so); one that is given is checked as given.
"""

from __future__ import annotations

import math

import numpy as np

from rehabpm.components.patient_safety import PatientSafetyProperties
from rehabpm.kinematics import Status, inverse, singularity_indices
from rehabpm.patient.loop import LegModel
from rehabpm.statics import holding_forces
from rehabpm.trajectories import CommandLimits

__all__ = [
    "BRAKE_USE",
    "DET_MARGIN",
    "ROM_MARGIN_DEG",
    "effort_load",
    "feasible_poses",
    "knee_interval",
    "largest_effort",
]

BRAKE_USE = 0.8
"""The largest share of a brake's holding force an exercise may need at rest."""
ROM_MARGIN_DEG = PatientSafetyProperties().rom_margin_deg + 1.0
"""How far inside the patient's range of motion every pose of a path must stay, deg: 1 deg
beyond the patient's safety's band (``rom_margin_deg``, 5 deg), within which a motion
towards the limit is blocked and holds the exercise (a path planned into that band would
stall there without a fault)."""
DET_MARGIN = 1.1
"""The scans ask 10 % more distance from a singularity than the trajectory check."""
SCAN_STEP_DEG = 1.0
EDGE_DEG = 2.0
"""A fitted knee range stays this far inside the feasible interval found."""


def feasible_poses(
    leg: LegModel,
    poses: np.ndarray,
    *,
    brake_use: float = BRAKE_USE,
    unreachable_ok: bool = False,
    check_rom: bool = True,
) -> np.ndarray:
    """``(n,)`` bool: each pose passes the static checks of the module docstring.

    ``unreachable_ok``: a pose outside the strokes passes (nothing can take the robot
    there); ``check_rom=False`` leaves the range of motion to the patient's safety.
    """
    robot = leg.robot
    g = robot.geometry
    limits = CommandLimits()
    poses = np.atleast_2d(poses)
    reachable = inverse(g, poses).status == Status.OK
    ok = reachable.copy()
    det_home, _ = singularity_indices(g, g.home_pose)
    det, cond = singularity_indices(g, poses)
    ok &= (det / det_home >= DET_MARGIN * limits.min_det_ratio) & (
        cond <= limits.max_condition / DET_MARGIN
    )
    low = np.asarray(leg.min_rad) + math.radians(ROM_MARGIN_DEG)
    high = np.asarray(leg.max_rad) - math.radians(ROM_MARGIN_DEG)
    for k in np.flatnonzero(ok if check_rom else np.zeros_like(ok)):
        try:
            angles = np.asarray(leg.angles(poses[k].tolist()))
        except ValueError:
            ok[k] = False
            continue
        if np.any(angles < low) or np.any(angles > high):
            ok[k] = False
    if ok.any():
        rows = np.flatnonzero(ok)
        loads = np.array([leg.rest_plate_load(poses[k]) for k in rows])
        forces = holding_forces(robot, poses[rows], load_f=loads)
        use = np.max(np.abs(forces) / robot.drives.brake_holding_force_n, axis=1)
        ok[rows] &= use <= brake_use
    if unreachable_ok:
        ok |= ~reachable
    return ok


def knee_interval(leg: LegModel, path_of, lo_deg: float, hi_deg: float) -> tuple[float, float]:
    """The widest knee interval (rad) inside ``[lo_deg, hi_deg]`` whose poses
    (``path_of(knee_rad) -> pose``) all pass :func:`feasible_poses`, less
    :data:`EDGE_DEG` each side.

    Raises:
        ValueError: no knee angle there passes.
    """
    knees = np.radians(np.arange(lo_deg, hi_deg + 1e-9, SCAN_STEP_DEG))
    poses = np.array([path_of(k) for k in knees])
    ok = feasible_poses(leg, poses)
    best, start = (0, -1), None
    for i, good in enumerate([*ok.tolist(), False]):
        if good and start is None:
            start = i
        elif not good and start is not None:
            if i - start > best[1] - best[0] + 1:
                best = (start, i - 1)
            start = None
    if best[1] < best[0]:
        raise ValueError(
            f"no knee angle in [{lo_deg}, {hi_deg}] deg that this robot can hold this leg at "
            "(strokes, singularities, range of motion, brakes)"
        )
    edge = math.radians(EDGE_DEG)
    lo, hi = float(knees[best[0]]), float(knees[best[1]])
    if hi - lo > 2 * edge + math.radians(SCAN_STEP_DEG):
        lo, hi = lo + edge, hi - edge
    return lo, hi


def effort_load(leg: LegModel, pose: np.ndarray, effort: np.ndarray) -> np.ndarray:
    """``(9,)`` the resting leg's load plus ``effort`` (a ``(6,)`` wrench in ``{f}`` the
    patient applies at the ankle), as :func:`~rehabpm.statics.holding_forces`' ``load_f``."""
    load = leg.rest_plate_load(pose)
    effort = np.asarray(effort, dtype=float)
    arm = leg.ankle_f(pose) - load[6:9]
    load[:3] += effort[:3]
    load[3:6] += effort[3:] + np.cross(arm, effort[:3])
    return load


def largest_effort(leg: LegModel, pose: np.ndarray, direction: np.ndarray) -> float:
    """The largest level ``e`` (N or N m) of the effort ``e * direction`` (a unit ``(6,)``
    wrench in ``{f}``, moment about ``O_m``) the brakes hold at ``pose`` with the resting
    leg, within :data:`BRAKE_USE` (0 if even the resting leg is too much)."""
    robot = leg.robot
    rest = leg.rest_plate_load(pose)
    f_rest = holding_forces(robot, pose, load_f=rest)
    f_unit = holding_forces(robot, pose, load_f=effort_load(leg, pose, direction)) - f_rest
    limit = BRAKE_USE * robot.drives.brake_holding_force_n
    best = math.inf
    for k in range(4):
        if abs(f_rest[k]) > limit[k]:
            return 0.0
        if abs(f_unit[k]) > 1e-12:
            # |f_rest + e f_unit| <= limit for e >= 0.
            best = min(
                best, (limit[k] - math.copysign(1.0, f_unit[k]) * f_rest[k]) / abs(f_unit[k])
            )
    return float(best)
