"""What a robot can do with a patient's leg: the knee angles it can take the leg through,
and the effort it can stand, found before an exercise is planned.

Both are scans of static checks (no motion): at each candidate pose the robot
must reach it (strokes, :data:`STROKE_ROOM_M` inside them, and joint cones) inside the
safety monitor's workspace box,
stay away from singularities
(:class:`rehabpm.trajectories.CommandLimits`' ``det J`` ratio and condition
number, with a margin), keep the leg inside its range of motion (a margin
inside), and hold the resting leg (and the effort asked) with the brakes
alone (:data:`BRAKE_USE` of the holding force). With the patient's voluntary knee
torque (:func:`voluntary_effort`: the peaks of their ``[voluntary]`` profile, or
:data:`DEFAULT_VOLUNTARY_NM`) it must also take the resting leg plus that effort, in
extension and in flexion, within :data:`BRAKE_USE` of the brakes and
:data:`OVERLOAD_USE` of the safety monitor's overload threshold (a patient may push in
any mode: in a protective hold the drives bear it, after a stop the brakes).
An exercise whose knee range or
effort is not given takes the widest range and a fraction of the largest
effort these allow (its notes say so); one that is given is checked as given.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rehabpm.components.patient_safety import PatientSafetyProperties
from rehabpm.components.safety import SafetyProperties
from rehabpm.kinematics import Status, inverse, singularity_indices
from rehabpm.patient.loop import LegModel
from rehabpm.patient.model import Patient
from rehabpm.statics import holding_forces
from rehabpm.trajectories import CommandLimits

__all__ = [
    "BRAKE_USE",
    "DEFAULT_VOLUNTARY_NM",
    "DET_MARGIN",
    "OVERLOAD_USE",
    "ROM_MARGIN_DEG",
    "STROKE_ROOM_M",
    "VoluntaryEffort",
    "VoluntaryExcess",
    "effort_load",
    "feasible_poses",
    "knee_interval",
    "largest_effort",
    "reachable_with_room",
    "voluntary_effort",
    "voluntary_excess",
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
DEFAULT_VOLUNTARY_NM = 10.0
"""The knee torque (N m) a patient with no ``[voluntary]`` profile (the console's patients,
three of the presets) is taken to push and to pull with, in every mode: a weak effort (a
healthy knee extends with 150 N m or more), of the order of the spastic preset's catch at
CPM speeds (about 10 N m at 15 deg/s) and of what the wall squat asks (its 60 N along the
shank is about 11 N m at 65 deg). An assumption (docs/interaction.md), not a measurement."""
STROKE_ROOM_M = 0.005
"""How far inside its stroke every joint must stay at every pose of an exercise, m: the
safety monitor stops at 3 mm (``stroke_margin_m``), the admittance keeps 3.5 mm, and the
PID's following error adds up to about 1 mm (docs/experiments.md: below 0.7 mm)."""
OVERLOAD_USE = 0.8
"""The largest share of the safety monitor's overload threshold (``overload_force_n``,
from the motor current) the resting leg and the patient's voluntary effort may need: the
drives bear a push in a protective hold, and the threshold must not stop the exercise."""


@dataclass(frozen=True)
class VoluntaryEffort:
    """The knee torques a patient may push (extend) and pull (flex) with, N m, positive,
    and where the numbers come from (for the checks' reasons)."""

    extension_nm: float
    flexion_nm: float
    source: str

    @property
    def torques_nm(self) -> tuple[float, ...]:
        """The knee extension torques to check (negative: flexion), the zero ones left out."""
        return tuple(t for t in (self.extension_nm, -self.flexion_nm) if t != 0.0)

    def describe(self, torque_nm: float) -> str:
        """``voluntary knee extension of 12 N m (the peak of their [voluntary] profile)``."""
        what = "extension" if torque_nm > 0.0 else "flexion"
        return f"voluntary knee {what} of {abs(torque_nm):g} N m ({self.source})"


def voluntary_effort(patient: Patient) -> VoluntaryEffort:
    """The patient's voluntary knee torques: the peaks of their ``[voluntary]`` profile in
    extension and in flexion, or :data:`DEFAULT_VOLUNTARY_NM` both ways without one."""
    profile = patient.voluntary
    if profile is None:
        return VoluntaryEffort(
            DEFAULT_VOLUNTARY_NM, DEFAULT_VOLUNTARY_NM,
            "the default for a patient with no [voluntary] profile",
        )  # fmt: skip
    return VoluntaryEffort(
        profile.extension_peak_nm, profile.flexion_peak_nm, "the peak of their [voluntary] profile"
    )


@dataclass(frozen=True)
class VoluntaryExcess:
    """Where the robot cannot take the patient's voluntary torque: the first pose, the
    torque, the joint and its force, and the limit it passes."""

    pose: np.ndarray
    knee_deg: float
    torque_nm: float
    joint: int
    force_n: float
    limit_n: float
    limit: str

    def reason(self, effort: VoluntaryEffort) -> str:
        return (
            f"at knee {self.knee_deg:.1f} deg (pose {np.round(self.pose, 4).tolist()}), with "
            f"the leg on the platform and the patient's {effort.describe(self.torque_nm)}, "
            f"joint {self.joint + 1} needs {self.force_n:.0f} N: above {self.limit_n:.0f} N, "
            f"{self.limit}"
        )


def _voluntary_use(leg: LegModel, poses: np.ndarray, torques: tuple[float, ...]):
    """``(forces (n, k, 4), use (n, k, 4))``: the static actuator forces with the resting
    leg plus each of ``torques`` at each pose, and their share of the binding limit (the
    brakes' :data:`BRAKE_USE`, the overload threshold's :data:`OVERLOAD_USE`)."""
    n, k = poses.shape[0], len(torques)
    rest = np.array([leg.rest_plate_load(pose) for pose in poses]).reshape(n, 9)
    # The effort's wrench is linear in the torque: one solve per pose.
    unit = np.array([leg.effort_plate_load(pose, 1.0)[:6] for pose in poses]).reshape(n, 6)
    loads = np.repeat(rest[:, None, :], k, axis=1)
    loads[:, :, :6] += np.asarray(torques, dtype=float)[None, :, None] * unit[:, None, :]
    forces = holding_forces(
        leg.robot, np.repeat(poses, k, axis=0), load_f=loads.reshape(n * k, 9)
    ).reshape(n, k, 4)
    limits = _voluntary_limits(leg.robot)
    return forces, np.abs(forces) / np.min(limits, axis=0)


def _voluntary_ok(leg: LegModel, poses: np.ndarray, voluntary: VoluntaryEffort) -> np.ndarray:
    """``(n,)`` bool: the robot takes the resting leg plus the voluntary effort at each pose."""
    if not voluntary.torques_nm or poses.shape[0] == 0:
        return np.ones(poses.shape[0], dtype=bool)
    _, use = _voluntary_use(leg, poses, voluntary.torques_nm)
    return np.max(use, axis=(1, 2)) <= 1.0


def _voluntary_limits(robot) -> np.ndarray:
    """``(2, 4)``: per joint the brakes' share and the overload threshold's share, N."""
    overload = np.asarray(SafetyProperties().overload_force_n, dtype=float)
    return np.stack([BRAKE_USE * robot.drives.brake_holding_force_n, OVERLOAD_USE * overload])


def voluntary_excess(
    leg: LegModel, poses: np.ndarray, effort: VoluntaryEffort
) -> VoluntaryExcess | None:
    """The worst pose of ``poses`` ``(n, 4)`` where the resting leg plus the patient's
    voluntary torque needs more than a joint's limit (module docstring), or ``None``."""
    poses = np.atleast_2d(np.asarray(poses, dtype=float))
    torques = effort.torques_nm
    if not torques or poses.shape[0] == 0:
        return None
    forces, use = _voluntary_use(leg, poses, torques)
    i, t, j = np.unravel_index(int(np.argmax(use)), use.shape)
    if use[i, t, j] <= 1.0:
        return None
    limits = _voluntary_limits(leg.robot)
    brake, overload = limits[:, j]
    if brake <= overload:
        limit = (
            f"{BRAKE_USE:.0%} of its brake's {leg.robot.drives.brake_holding_force_n[j]:.0f} N "
            "(after a stop the patient could push the platform through the brakes)"
        )
    else:
        limit = (
            f"{OVERLOAD_USE:.0%} of the safety monitor's overload threshold "
            f"{SafetyProperties().overload_force_n[j]:.0f} N (the push would stop the exercise)"
        )
    knee = math.degrees(leg.angles(poses[i].tolist())[1])
    return VoluntaryExcess(
        pose=poses[i], knee_deg=knee, torque_nm=torques[t], joint=int(j),
        force_n=float(forces[i, t, j]), limit_n=float(min(brake, overload)), limit=limit,
    )  # fmt: skip


def reachable_with_room(geometry, poses: np.ndarray) -> np.ndarray:
    """``(n,)`` bool: the robot reaches each pose with every joint :data:`STROKE_ROOM_M`
    inside its stroke (and the joint cones)."""
    solved = inverse(geometry, np.atleast_2d(poses))
    q = np.where(np.isfinite(solved.q), solved.q, 0.0)
    room = np.min(np.minimum(q - geometry.q_min_m, geometry.q_max_m - q), axis=1)
    return (solved.status == Status.OK) & (room >= STROKE_ROOM_M)


def feasible_poses(
    leg: LegModel,
    poses: np.ndarray,
    *,
    brake_use: float = BRAKE_USE,
    unreachable_ok: bool = False,
    check_rom: bool = True,
    voluntary: VoluntaryEffort | None = None,
) -> np.ndarray:
    """``(n,)`` bool: each pose passes the static checks of the module docstring.

    ``unreachable_ok``: a pose outside the strokes passes (nothing can take the robot
    there); ``check_rom=False`` leaves the range of motion to the patient's safety;
    ``voluntary``: the patient's voluntary effort must be taken too.
    """
    robot = leg.robot
    g = robot.geometry
    limits = CommandLimits()
    poses = np.atleast_2d(poses)
    reachable = reachable_with_room(g, poses)
    safety = SafetyProperties()
    inside = np.all(
        (poses >= np.asarray(safety.workspace_min)) & (poses <= np.asarray(safety.workspace_max)),
        axis=1,
    )
    ok = reachable & inside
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
    if voluntary is not None and ok.any():
        rows = np.flatnonzero(ok)
        ok[rows] &= _voluntary_ok(leg, poses[rows], voluntary)
    if unreachable_ok:
        ok |= ~reachable
    return ok


def knee_interval(
    leg: LegModel, path_of, lo_deg: float, hi_deg: float, *, voluntary: VoluntaryEffort | None
    = None,
) -> tuple[float, float]:  # fmt: skip
    """The widest knee interval (rad) inside ``[lo_deg, hi_deg]`` whose poses
    (``path_of(knee_rad) -> pose``) all pass :func:`feasible_poses` (with the patient's
    ``voluntary`` effort if given), less :data:`EDGE_DEG` each side.

    Raises:
        ValueError: no knee angle there passes; with ``voluntary``, if only the effort
            fails, the reason names it (knee, torque, joint, force and limit).
    """
    knees = np.radians(np.arange(lo_deg, hi_deg + 1e-9, SCAN_STEP_DEG))
    poses = np.array([path_of(k) for k in knees])
    ok = feasible_poses(leg, poses)
    if voluntary is not None and ok.any():
        with_effort = ok.copy()
        with_effort[ok] = _voluntary_ok(leg, poses[ok], voluntary)
        if not with_effort.any():
            # The leg alone fits somewhere; the patient's push does not: say where it is
            # closest to fitting and why not.
            candidates = poses[ok]
            _, use = _voluntary_use(leg, candidates, voluntary.torques_nm)
            best_pose = candidates[int(np.argmin(np.max(use, axis=(1, 2))))]
            excess = voluntary_excess(leg, best_pose, voluntary)
            raise ValueError(
                f"no knee angle in [{lo_deg}, {hi_deg}] deg where this robot can take the "
                f"patient's voluntary knee torque; where it comes closest, "
                f"{excess.reason(voluntary)}"
            )
        ok = with_effort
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
