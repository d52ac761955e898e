"""The paper's knee exercises, specified in the patient's terms (docs/interaction.md).

The paper names them: "wall squats, decline eccentric squats, exercises that
involve applying a relevant force in the anteroposterior [direction], or the
ability to control the torque applied to the knee", with "the mobile platform
[simulating] the foot trajectory". Each exercise here takes its parameters
in the patient's terms (knee angles, speeds in degrees per second, efforts
in newtons, repetitions, hold times) and becomes, through the leg model
(:class:`rehabpm.patient.loop.LegModel`), a path of platform poses, a program
for the :class:`~rehabpm.components.exercise_reference.ExerciseReference`
and the effort the patient is asked for.

- ``knee_flexion_extension``: the knee between two angles in the sagittal
  plane; the ankle moves on the line from the hip through its place at the
  start (a closed-chain "leg press" path: hip and knee flex together), the
  footplate keeps its pitch.
- ``wall_squat``: the knee held flexed, an effort along the shank (pushes of
  ``hold_s`` with ``rest_s`` between them).
- ``decline_eccentric_squat``: the footplate declined (toes down), the knee
  flexed slowly while the patient pushes along the shank (the quadriceps
  work eccentrically), back at the same speed.
- ``anteroposterior_force``: the knee held flexed, an effort along ``X_f``
  (a tangential effort).
- ``knee_torque``: the platform turns about its normal with no translation
  (a moment about the shank's axis: tibial rotation).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from rehabpm.components.admittance import AdmittanceProperties
from rehabpm.components.exercise_reference import exercise_duration_s
from rehabpm.exercises.feasibility import (
    VoluntaryEffort,
    feasible_poses,
    knee_interval,
    largest_effort,
    voluntary_effort,
)
from rehabpm.exercises.modes import ACTIVE_SET, LIMITS, STIFF_SET, AdmittanceSet, Limits, Mode
from rehabpm.patient.loop import LegModel

__all__ = [
    "EXERCISES",
    "Exercise",
    "ExerciseError",
    "ExercisePlan",
    "allowed_knee_range",
    "box_grid",
    "effective_admittance",
    "plan_exercise",
]

PATH_SAMPLES = 101
"""Poses in a path table (the reference interpolates between them)."""


class ExerciseError(ValueError):
    """An exercise cannot be run as asked; the message says what and why."""


class _Params(BaseModel):
    model_config = ConfigDict(extra="forbid")
    repetitions: int = Field(3, ge=1, le=100)
    settle_s: float = Field(2.0, ge=1.0, le=30.0)
    """Rest before the first motion: the force sensor is tared then."""


class KneeFlexionExtension(_Params):
    knee_min_deg: float | None = Field(None, ge=0.0, le=150.0)
    """None: the smallest the robot and the patient allow (within 20-90 deg)."""
    knee_max_deg: float | None = Field(None, ge=0.0, le=150.0)
    speed_deg_s: float = Field(6.0, gt=0.0, le=60.0)
    pause_s: float = Field(1.0, ge=0.0, le=30.0)
    warmup_repetitions: int = Field(1, ge=0, le=10)
    warmup_start: float = Field(0.6, gt=0.0, le=1.0)
    footplate_pitch_deg: float = Field(0.0, ge=-14.0, le=14.0)
    reverse_force_n: float | None = Field(60.0, gt=0.0)


class WallSquat(_Params):
    knee_deg: float | None = Field(None, ge=0.0, le=120.0)
    """None: the middle of the range the robot and the patient allow."""
    force_n: float | None = Field(None, gt=0.0, le=400.0)
    """None: 60 N, or less if the brakes could not hold it (a fraction of the largest)."""
    hold_s: float = Field(4.0, gt=0.0, le=60.0)
    rest_s: float = Field(3.0, ge=0.0, le=60.0)
    footplate_pitch_deg: float = Field(0.0, ge=-14.0, le=14.0)


class DeclineEccentricSquat(_Params):
    knee_min_deg: float | None = Field(None, ge=0.0, le=150.0)
    knee_max_deg: float | None = Field(None, ge=0.0, le=150.0)
    decline_deg: float = Field(8.0, ge=0.0, le=14.0)
    speed_deg_s: float = Field(4.0, gt=0.0, le=30.0)
    force_n: float | None = Field(None, gt=0.0, le=400.0)
    pause_s: float = Field(1.0, ge=0.0, le=30.0)
    reverse_force_n: float | None = Field(120.0, gt=0.0)


class AnteroposteriorForce(_Params):
    knee_deg: float | None = Field(None, ge=0.0, le=120.0)
    force_n: float | None = Field(None, gt=0.0, le=400.0)
    """None: 40 N, or less if the brakes could not hold it."""
    hold_s: float = Field(4.0, gt=0.0, le=60.0)
    rest_s: float = Field(3.0, ge=0.0, le=60.0)


class KneeTorque(_Params):
    knee_deg: float | None = Field(None, ge=0.0, le=120.0)
    rotation_deg: float = Field(4.0, gt=0.0, le=15.0)
    speed_deg_s: float = Field(2.0, gt=0.0, le=30.0)
    pause_s: float = Field(1.0, ge=0.0, le=30.0)
    torque_nm: float = Field(3.0, gt=0.0, le=30.0)


SCAN_KNEE_DEG = (20.0, 90.0)
"""Where a knee range that is not given is looked for."""
EFFORT_SHARE = 0.6
"""A default effort is at most this share of the largest the brakes hold."""


@dataclass(frozen=True)
class ExercisePlan:
    """An exercise turned into what the loop needs (before its checks).

    Attributes:
        path: ``(n, 4)`` poses along the phase ``s`` in ``[0, 1]``.
        path_angles: ``(n, 4)`` the leg's angles along the path, rad.
        program: the ExerciseReference's properties besides ``path``.
        admittance: the Admittance's properties.
        limits: the patient-safety limits of the mode.
        target: ``(6,)`` the effort asked of the patient as a wrench direction
            times its level (force N, moment N m, in ``{f}``), or ``None``.
        target_windows_s: ``(k, 2)`` times (from the start) when the effort is asked.
        parameters: the exercise's parameters as given (patient terms).
    """

    name: str
    mode: Mode
    path: np.ndarray
    path_angles: np.ndarray
    program: dict
    admittance: dict
    limits: Limits
    target: np.ndarray | None
    target_windows_s: np.ndarray
    parameters: dict
    reference_path: np.ndarray | None = None
    """What the reference follows (``path`` unless the mode holds the start)."""
    box: tuple[np.ndarray, np.ndarray] | None = None
    """The admittance's pose box ``(pose_min, pose_max)``, checked before motion."""
    notes: tuple[str, ...] = field(default_factory=tuple)


@dataclass(frozen=True)
class Exercise:
    name: str
    description: str
    Parameters: type[_Params]
    default_mode: Mode
    modes: tuple[Mode, ...]
    build: Callable[..., tuple[np.ndarray, dict, np.ndarray | None, np.ndarray, tuple[str, ...]]]


# --------------------------------------------------------------------------- #
# Paths
# --------------------------------------------------------------------------- #


def _leg_press_path(leg: LegModel, knee_a: float, knee_b: float, pitch: float) -> np.ndarray:
    """Poses that put the ankle on the hip's line through its place at home, the knee
    from ``knee_a`` to ``knee_b`` (rad), the footplate at ``pitch``."""
    home = leg.robot.geometry.home_pose
    start = leg.ankle_f(home)
    hip = leg.hip_f
    direction = (start - hip) / np.linalg.norm(start - hip)
    thigh, shank = leg.thigh_length_m, leg.shank_length_m
    knees = np.linspace(knee_a, knee_b, PATH_SAMPLES)
    # Hip-ankle distance of a two-link leg with the knee flexed by theta.
    distance = np.sqrt(thigh**2 + shank**2 + 2.0 * thigh * shank * np.cos(knees))
    ankles = hip + distance[:, None] * direction
    return np.array([leg.pose_at_ankle(a, pitch) for a in ankles])


def _knee_range(leg: LegModel, lo_deg, hi_deg, pitch: float, what: str):
    """The knee range asked, or the widest feasible one; notes say which."""
    notes = []
    if lo_deg is None or hi_deg is None:
        try:
            lo, hi = knee_interval(
                leg, lambda k: _leg_press_path(leg, k, k, pitch)[0], *SCAN_KNEE_DEG,
                voluntary=voluntary_effort(leg.patient),
            )  # fmt: skip
        except ValueError as exc:
            raise ExerciseError(f"{what}: {exc}") from None
        if lo_deg is not None:
            lo = math.radians(lo_deg)
        if hi_deg is not None:
            hi = math.radians(hi_deg)
        notes.append(
            f"knee range {math.degrees(lo):.1f}-{math.degrees(hi):.1f} deg: the widest this "
            "robot and patient allow (strokes, workspace, singularities, range of motion, "
            "brakes, the patient's voluntary knee torque)"
        )
    else:
        lo, hi = math.radians(lo_deg), math.radians(hi_deg)
    if not lo < hi:
        raise ExerciseError(f"{what}: knee_min_deg must be below knee_max_deg")
    return lo, hi, notes


def _knee_hold(leg: LegModel, knee_deg, pitch: float, what: str):
    if knee_deg is not None:
        return math.radians(knee_deg), []
    lo, hi, _ = _knee_range(leg, None, None, pitch, what)
    knee = 0.5 * (lo + hi)
    return knee, [f"knee held at {math.degrees(knee):.1f} deg: the middle of the feasible range"]


def allowed_knee_range(
    name: str, leg: LegModel, *, parameters: dict | None = None
) -> tuple[float, float]:
    """The knee flexion range (rad) the exercise ``name`` can take this leg through on this
    robot, at the footplate pitch its ``parameters`` ask: the one it takes when its knee
    angles are not given (strokes, singularities, the patient's range of motion less its
    margin, brakes; :func:`~rehabpm.exercises.feasibility.knee_interval`).

    Raises:
        ExerciseError: an unknown exercise, invalid parameters, or no knee angle allowed.
    """
    if name not in EXERCISES:
        raise ExerciseError(f"no exercise {name!r} (known: {', '.join(EXERCISES)})")
    try:
        params = EXERCISES[name].Parameters.model_validate(parameters or {})
    except ValidationError as exc:
        raise ExerciseError(f"{name}: invalid parameters: {exc.errors()[0]['msg']}") from None
    # The decline squat's footplate is its decline (toes down, a positive pitch).
    pitch_deg = getattr(params, "decline_deg", getattr(params, "footplate_pitch_deg", 0.0))
    lo, hi, _ = _knee_range(leg, None, None, math.radians(pitch_deg), name)
    return lo, hi


def _effort(leg: LegModel, pose: np.ndarray, direction: np.ndarray, asked, nominal: float):
    """The effort level: as asked, or ``nominal`` capped to a share of what the brakes hold."""
    if asked is not None:
        return float(asked), []
    largest = largest_effort(leg, pose, direction)
    level = min(nominal, EFFORT_SHARE * largest)
    if level <= 0.0:
        return nominal, []  # the check will refuse it, with the reason
    note = (
        []
        if level == nominal
        else [
            f"effort {level:.1f}: {EFFORT_SHARE:.0%} of the largest the brakes hold "
            f"({largest:.1f}) with the leg on the platform, instead of {nominal}"
        ]
    )
    return level, note


def _windows(settle_s: float, repetitions: int, hold_s: float, rest_s: float) -> np.ndarray:
    starts = settle_s + np.arange(repetitions) * (hold_s + rest_s)
    return np.stack([starts, starts + hold_s], axis=1)


def _cpm_program(p, span_deg: float, mode: Mode, **extra) -> dict:
    return {
        "settle_s": p.settle_s, "repetitions": p.repetitions,
        "speed_per_s": p.speed_deg_s / span_deg,
        "acceleration_per_s2": 4.0 * p.speed_deg_s / span_deg, "pause_s": p.pause_s,
        "reverse_force_n": getattr(p, "reverse_force_n", None) if mode is Mode.PASSIVE else None,
        **extra,
    }  # fmt: skip


def _knee_flexion_extension(p: KneeFlexionExtension, leg: LegModel, mode: Mode):
    pitch = math.radians(p.footplate_pitch_deg)
    lo, hi, notes = _knee_range(leg, p.knee_min_deg, p.knee_max_deg, pitch,
                                "knee_flexion_extension")  # fmt: skip
    path = _leg_press_path(leg, lo, hi, pitch)
    program = _cpm_program(
        p, math.degrees(hi - lo), mode, warmup_repetitions=p.warmup_repetitions,
        warmup_start=p.warmup_start,
    )  # fmt: skip
    return path, program, None, np.zeros((0, 2)), tuple(notes)


def _effort_hold(leg, knee, pitch, p, direction_of, asked, nominal, notes):
    path = _leg_press_path(leg, knee, knee, pitch)[:2]
    direction = direction_of(path[0])
    level, effort_notes = _effort(leg, path[0], direction, asked, nominal)
    duration = p.repetitions * (p.hold_s + p.rest_s)
    program = {
        "settle_s": p.settle_s, "repetitions": 1, "speed_per_s": 1.0,
        "acceleration_per_s2": 4.0, "pause_s": 0.0, "end_hold_s": duration,
    }  # fmt: skip
    windows = _windows(p.settle_s, p.repetitions, p.hold_s, p.rest_s)
    return path, program, level * direction, windows, tuple(notes + effort_notes)


def _along_shank(leg: LegModel):
    # The patient pushes the footplate away from the knee, along the shank.
    return lambda pose: np.concatenate([-leg.shank_axis_f(pose), np.zeros(3)])


def _wall_squat(p: WallSquat, leg: LegModel, mode: Mode):
    pitch = math.radians(p.footplate_pitch_deg)
    knee, notes = _knee_hold(leg, p.knee_deg, pitch, "wall_squat")
    return _effort_hold(leg, knee, pitch, p, _along_shank(leg), p.force_n, 60.0, notes)


def _anteroposterior_force(p: AnteroposteriorForce, leg: LegModel, mode: Mode):
    knee, notes = _knee_hold(leg, p.knee_deg, 0.0, "anteroposterior_force")
    forward = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    return _effort_hold(leg, knee, 0.0, p, lambda pose: forward, p.force_n, 40.0, notes)


def _decline_eccentric_squat(p: DeclineEccentricSquat, leg: LegModel, mode: Mode):
    # Toes down: a positive pitch turns +X_m towards -Z_f (R = Ry(pitch) Rz(yaw)).
    pitch = math.radians(p.decline_deg)
    lo, hi, notes = _knee_range(leg, p.knee_min_deg, p.knee_max_deg, pitch,
                                "decline_eccentric_squat")  # fmt: skip
    path = _leg_press_path(leg, lo, hi, pitch)
    span = math.degrees(hi - lo)
    program = _cpm_program(p, span, mode)
    middle = path[PATH_SAMPLES // 2]
    direction = _along_shank(leg)(middle)
    level, effort_notes = _effort(leg, middle, direction, p.force_n, 40.0)
    duration = p.settle_s + p.repetitions * (2.0 * span / p.speed_deg_s + 2.0 * p.pause_s)
    notes.append(
        f"decline {p.decline_deg} deg: a decline board is usually 25 deg; the platform's "
        "pitch is limited to 0.25 rad (14 deg) by the workspace"
    )
    return (path, program, level * direction, np.array([[p.settle_s, duration]]),
            tuple(notes + effort_notes))  # fmt: skip


PITCH_LIMIT_RAD = 0.24
"""The largest footplate pitch an exercise asks (the safety monitor's workspace: 0.25 rad)."""
SHANK_AXIS_TOLERANCE_DEG = 2.0
"""``knee_torque``'s sweep: the largest angle between the platform's yaw axis and the shank.
The leg (hip flexion, knee flexion and rotation, ankle: no hip rotation or ab/adduction,
no subtalar joint) follows a yaw only about the shank's axis; the rest of the turn loads
the knee in ab/adduction through the strap. On the twin a 1 deg yaw about an axis 12 deg
from the shank pulled 15 N m (the passive mode's limit); 2 deg off, a 4 deg sweep stays
under it."""


def _shank_pitch(leg: LegModel, pose: np.ndarray) -> float:
    """The footplate pitch that puts the platform's yaw axis ``z_m`` (``Ry(pitch) e_z``)
    along the shank (ankle to knee) with the ankle where ``pose`` has it."""
    u = leg.shank_axis_f(pose)
    return math.atan2(float(u[0]), float(u[2]))


def _shank_aligned(leg: LegModel, knee: float, yaw: float) -> tuple[np.ndarray, float | None]:
    """The pose at ``knee`` on the leg-press line with the footplate pitched (within the
    workspace) towards the shank's axis, and the angle left between the two (rad);
    ``(flat pose, None)`` when no pitch passes the static checks with the sweep (the
    checks before motion then say why)."""
    flat = _leg_press_path(leg, knee, knee, 0.0)[0]
    aligned = _shank_pitch(leg, flat)
    limit = min(max(aligned, -PITCH_LIMIT_RAD), PITCH_LIMIT_RAD)
    # The pitch nearest the shank's that the robot can take with the sweep; none: flat
    # (the checks then say why).
    voluntary = voluntary_effort(leg.patient)
    turn = np.array([0.0, 0.0, 0.0, yaw])
    for candidate in np.linspace(limit, 0.0, 9):
        pose = leg.pose_at_ankle(leg.ankle_f(flat), float(candidate))
        if np.all(feasible_poses(leg, np.array([pose + turn, pose, pose - turn]),
                                 voluntary=voluntary)):  # fmt: skip
            return pose, abs(aligned - float(candidate))
    return flat, None


def _knee_torque(p: KneeTorque, leg: LegModel, mode: Mode):
    yaw = math.radians(p.rotation_deg)
    if p.knee_deg is not None:
        knee, notes = math.radians(p.knee_deg), []
    else:
        # The knee held where the yaw axis can lie closest to the shank (the sweep is a
        # rotation about the shank's own axis there), within the feasible range.
        lo, hi, _ = _knee_range(leg, None, None, 0.0, "knee_torque")
        knees = np.linspace(lo, hi, max(2, round(math.degrees(hi - lo)) + 1))
        misalignment = [_shank_aligned(leg, float(k), yaw)[1] for k in knees]
        knee = float(knees[int(np.argmin([math.inf if m is None else m for m in misalignment]))])
        notes = [
            f"knee held at {math.degrees(knee):.1f} deg: where, in the feasible range, the "
            "platform's yaw axis comes closest to the shank's"
        ]
    centre, off = _shank_aligned(leg, knee, yaw)
    pitch = float(centre[2])
    axis = np.array([math.sin(pitch), 0.0, math.cos(pitch)])  # z_m in {f}
    target = np.concatenate([np.zeros(3), p.torque_nm * axis])
    if off is not None:
        notes.append(
            f"footplate pitched {math.degrees(pitch):.1f} deg: the yaw axis "
            f"{math.degrees(off):.1f} deg from the shank's"
        )
    if mode is Mode.ISOMETRIC:
        # Isometric: the pose held (no yaw), the patient turns against it.
        span = 2.0 * p.rotation_deg
        duration = p.repetitions * (2.0 * span / p.speed_deg_s + 2.0 * p.pause_s)
        program = {
            "settle_s": p.settle_s, "repetitions": 1, "speed_per_s": 1.0,
            "acceleration_per_s2": 4.0, "pause_s": 0.0, "end_hold_s": duration,
        }  # fmt: skip
        path = np.repeat(centre[None, :], 2, axis=0)
        windows = np.array([[p.settle_s, p.settle_s + duration]])
        return path, program, target, windows, tuple(notes)
    if off is not None and off > math.radians(SHANK_AXIS_TOLERANCE_DEG):
        raise ExerciseError(
            f"knee_torque ({mode.value}): at knee {math.degrees(knee):.1f} deg the robot "
            f"cannot turn the foot about the shank's axis: the platform's yaw axis stays "
            f"{math.degrees(off):.1f} deg from it (at most {SHANK_AXIS_TOLERANCE_DEG} deg), "
            "and the leg cannot follow the rest of the turn (no hip rotation or ab/adduction): "
            "it would load the knee sideways"
        )
    path = np.repeat(centre[None, :], PATH_SAMPLES, axis=0)
    path[:, 3] = centre[3] + np.linspace(-yaw, yaw, PATH_SAMPLES)
    program = _cpm_program(p, 2.0 * p.rotation_deg, mode)
    notes.append("the knee's moment about the shank's axis comes from the platform's yaw")
    return path, program, target, np.zeros((0, 2)), tuple(notes)


EXERCISES: dict[str, Exercise] = {
    e.name: e
    for e in (
        Exercise(
            "knee_flexion_extension", "the knee between two angles in the sagittal plane",
            KneeFlexionExtension, Mode.PASSIVE,
            (Mode.PASSIVE, Mode.ACTIVE_ASSISTED, Mode.ACTIVE, Mode.RESISTIVE),
            _knee_flexion_extension,
        ),
        Exercise(
            "wall_squat", "the knee held flexed, an effort along the shank", WallSquat,
            Mode.ISOMETRIC, (Mode.ISOMETRIC, Mode.RESISTIVE), _wall_squat,
        ),
        Exercise(
            "decline_eccentric_squat",
            "footplate declined, the knee flexed slowly against the patient's push",
            DeclineEccentricSquat, Mode.PASSIVE, (Mode.PASSIVE, Mode.RESISTIVE),
            _decline_eccentric_squat,
        ),
        Exercise(
            "anteroposterior_force", "the knee held flexed, an effort along X_f (tangential)",
            AnteroposteriorForce, Mode.ISOMETRIC, (Mode.ISOMETRIC, Mode.RESISTIVE),
            _anteroposterior_force,
        ),
        Exercise(
            "knee_torque", "a moment about the shank's axis with no translation of the platform",
            KneeTorque, Mode.PASSIVE, (Mode.PASSIVE, Mode.ISOMETRIC), _knee_torque,
        ),
    )
}  # fmt: skip
"""Every exercise by name."""


HOLD_KNEE_BAND_DEG = 5.0
"""Resistive mode of an exercise that holds the knee (the wall squat, the anteroposterior
push): the patient may move the knee this far either way of the angle held, on the
leg-press line (a narrower band where the robot or the patient's range needs it)."""
SPEED_SHARE = 0.75
"""Admittance modes: the damping on x and z is raised, where the patient's peak voluntary
force needs it, so that this force moves the platform at most at this share of the
admittance's speed limit (``max_velocity``): the limit then never cuts the configured law
(the share leaves room for the leg's changing load on the way)."""


def box_grid(box: tuple[np.ndarray, np.ndarray], n: int = 5) -> np.ndarray:
    """``(m, 4)`` poses of the box: ``n x n`` in x and z, both ends of pitch and yaw (one
    value where an axis is held)."""
    lo, hi = box
    return np.array([
        [x, z, pitch, yaw]
        for x in np.linspace(lo[0], hi[0], n) for z in np.linspace(lo[1], hi[1], n)
        for pitch in sorted({lo[2], hi[2]}) for yaw in sorted({lo[3], hi[3]})
    ])  # fmt: skip


def _range_box(path: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The admittance modes: the box the patient moves the robot in is the bounding
    box of the path over the exercise's knee range, and no wider. On the leg-press line
    (a ray from the hip, the footplate's pitch held) every pose of that box keeps the knee
    inside the range: the hip-ankle distance grows towards one corner and falls towards
    the other, which are the range's ends. Pitch and yaw are the path's (held where the
    path holds them: the exercise prescribes the footplate)."""
    return path.min(axis=0).copy(), path.max(axis=0).copy()


def _hold_band(leg: LegModel, path: np.ndarray) -> np.ndarray:
    """Resistive mode of a hold: the leg-press path over the knee held plus or minus
    :data:`HOLD_KNEE_BAND_DEG` (narrowed where a pose of it fails the static checks)."""
    knee = float(leg.angles(path[0].tolist())[1])
    pitch = float(path[0, 2])
    voluntary = voluntary_effort(leg.patient)
    for band_deg in (HOLD_KNEE_BAND_DEG, 0.6 * HOLD_KNEE_BAND_DEG, 0.2 * HOLD_KNEE_BAND_DEG):
        band = math.radians(band_deg)
        candidate = _leg_press_path(leg, knee - band, knee + band, pitch)
        if np.all(feasible_poses(leg, candidate[:: PATH_SAMPLES // 10], voluntary=voluntary)):
            return candidate
    return path


def _peak_axis_force(
    leg: LegModel, box: tuple[np.ndarray, np.ndarray], voluntary: VoluntaryEffort
) -> tuple[float, float]:
    """The largest ``|Fx|`` and ``|Fz|`` (N) the patient's voluntary torque puts on the
    footplate anywhere in the box (the admittance's x and z are driven by them)."""
    fx = fz = 0.0
    for pose in box_grid(box):
        for torque in voluntary.torques_nm:
            w = leg.effort_plate_load(pose, torque)
            fx, fz = max(fx, abs(float(w[0]))), max(fz, abs(float(w[2])))
    return fx, fz


def _admittance(
    mode: Mode, box: tuple[np.ndarray, np.ndarray], leg: LegModel, voluntary: VoluntaryEffort
) -> tuple[dict, tuple[str, ...]]:
    """The admittance's properties for ``mode`` and the notes on them."""
    chosen: AdmittanceSet = (
        STIFF_SET if mode in (Mode.RESISTIVE, Mode.ACTIVE_ASSISTED) else (ACTIVE_SET)
    )
    settings = {
        "mode": mode.value, **chosen.to_dict(),
        "pose_min": box[0].tolist(), "pose_max": box[1].tolist(),
    }  # fmt: skip
    notes: list[str] = []
    if mode is Mode.RESISTIVE:
        # The resistance: the set's damping once more (twice in all), no extra spring.
        settings["resistive_damping"] = list(chosen.damping)
        settings["resistive_stiffness"] = [0.0, 0.0, 0.0, 0.0]
    if mode in (Mode.ACTIVE, Mode.RESISTIVE, Mode.ACTIVE_ASSISTED):
        defaults = AdmittanceProperties()
        # The offset bounds never bind inside the box (the box is the limit).
        settings["offset_min"] = [
            min(o, lo - hi - 1e-3) for o, lo, hi in zip(defaults.offset_min, *box, strict=True)
        ]
        settings["offset_max"] = [
            max(o, hi - lo + 1e-3) for o, lo, hi in zip(defaults.offset_max, *box, strict=True)
        ]
    if mode in (Mode.ACTIVE, Mode.RESISTIVE):
        # A strong patient: more damping, so that the speed limit never cuts the law (with
        # no spring, or the stiff set's overdamped one, the speed stays below F / D).
        defaults = AdmittanceProperties()
        for k, force in zip((0, 1), _peak_axis_force(leg, box, voluntary), strict=True):
            extra = settings.get("resistive_damping", [0.0] * 4)[k]
            damping = settings["damping"][k] + extra
            needed = force / (SPEED_SHARE * defaults.max_velocity[k])
            if needed > damping:
                scale = needed / damping
                settings["damping"][k] *= scale
                if "resistive_damping" in settings:
                    settings["resistive_damping"][k] *= scale
                notes.append(
                    f"damping on {'xz'[k]} raised to {needed:.0f} N s/m (the set's "
                    f"{damping:.0f}): the patient's voluntary knee torque (extension "
                    f"{voluntary.extension_nm:g} N m, flexion {voluntary.flexion_nm:g} N m: "
                    f"{voluntary.source}) puts up to {force:.0f} N on it, which then moves the "
                    f"platform at {SPEED_SHARE:.0%} of the admittance's speed limit "
                    f"({defaults.max_velocity[k]} m/s)"
                )
    if mode is Mode.ACTIVE_ASSISTED:
        # The assistance's gain scales with the set's damping (g = 3 D per second: stable
        # with a margin, docs/interaction.md), not the active set's default.
        settings["assist_gain"] = [3.0 * d for d in settings["damping"]]
    return settings, tuple(notes)


def effective_admittance(settings: dict) -> dict:
    """``{mass, damping, stiffness}`` the admittance applies (the resistance included)."""
    resistive = settings.get("mode") == Mode.RESISTIVE.value
    extra_d = settings.get("resistive_damping", [0.0] * 4) if resistive else [0.0] * 4
    extra_k = settings.get("resistive_stiffness", [0.0] * 4) if resistive else [0.0] * 4
    return {
        "mass": list(settings["mass"]),
        "damping": [d + e for d, e in zip(settings["damping"], extra_d, strict=True)],
        "stiffness": [k + e for k, e in zip(settings["stiffness"], extra_k, strict=True)],
    }


def _still(path: np.ndarray, program: dict) -> tuple[np.ndarray, dict]:
    """The active mode's reference: the middle of the path held as long as the program
    would last (the patient can move both ways from there)."""
    duration = exercise_duration_s({"path": path.tolist(), **program})
    settle = program["settle_s"]
    hold = {
        "settle_s": settle, "repetitions": 1, "speed_per_s": 1.0, "acceleration_per_s2": 4.0,
        "pause_s": 0.0, "end_hold_s": max(duration - settle, 1.0),
    }  # fmt: skip
    middle = path[len(path) // 2]
    return np.repeat(middle[None, :], 2, axis=0), hold


def plan_exercise(
    name: str, leg: LegModel, *, mode: Mode | str | None = None, parameters: dict | None = None
) -> ExercisePlan:
    """The exercise ``name`` for the patient and placement of ``leg``.

    Raises:
        ExerciseError: an unknown exercise or mode, or a parameter out of range.
    """
    if name not in EXERCISES:
        raise ExerciseError(f"no exercise {name!r} (known: {', '.join(EXERCISES)})")
    exercise = EXERCISES[name]
    try:
        chosen = exercise.default_mode if mode is None else Mode(mode)
    except ValueError:
        raise ExerciseError(
            f"{name}: no mode {mode!r} (known: {', '.join(m.value for m in Mode)})"
        ) from None
    if chosen not in exercise.modes:
        raise ExerciseError(
            f"{name}: mode {chosen.value!r} is not one of this exercise's "
            f"({', '.join(m.value for m in exercise.modes)})"
        )
    try:
        params = exercise.Parameters.model_validate(parameters or {})
    except ValidationError as exc:
        details = "; ".join(
            f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in exc.errors()
        )
        raise ExerciseError(f"{name}: invalid parameters: {details}") from None
    path, program, target, windows, notes = exercise.build(params, leg, chosen)
    angles = np.array([leg.angles(pose) for pose in path])
    reference_path = path
    if chosen in (Mode.ACTIVE, Mode.RESISTIVE):
        reference_path, program = _still(path, program)
        notes = (
            *notes,
            f"{chosen.value}: the reference holds the path's middle; the patient moves the "
            "robot within the box of the exercise's knee range",
        )
    voluntary = voluntary_effort(leg.patient)
    if chosen is Mode.RESISTIVE and np.all(path.min(axis=0) == path.max(axis=0)):
        box = _range_box(_hold_band(leg, path))  # a hold: a band of knee about it
    else:
        box = _range_box(path)
    admittance, admittance_notes = _admittance(chosen, box, leg, voluntary)
    return ExercisePlan(
        name=name, mode=chosen, path=path, path_angles=angles, program=program,
        reference_path=reference_path, box=box,
        admittance=admittance, limits=LIMITS[chosen], target=target,
        target_windows_s=np.asarray(windows, dtype=float).reshape(-1, 2),
        parameters=params.model_dump(), notes=(*notes, *admittance_notes),
    )  # fmt: skip
