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

from rehabpm.components.exercise_reference import exercise_duration_s
from rehabpm.components.safety import SafetyProperties
from rehabpm.exercises.feasibility import feasible_poses, knee_interval, largest_effort
from rehabpm.exercises.modes import ACTIVE_SET, LIMITS, STIFF_SET, AdmittanceSet, Limits, Mode
from rehabpm.patient.loop import LegModel

__all__ = [
    "EXERCISES",
    "Exercise",
    "ExerciseError",
    "ExercisePlan",
    "allowed_knee_range",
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
                leg, lambda k: _leg_press_path(leg, k, k, pitch)[0], *SCAN_KNEE_DEG
            )
        except ValueError as exc:
            raise ExerciseError(f"{what}: {exc}") from None
        if lo_deg is not None:
            lo = math.radians(lo_deg)
        if hi_deg is not None:
            hi = math.radians(hi_deg)
        notes.append(
            f"knee range {math.degrees(lo):.1f}-{math.degrees(hi):.1f} deg: the widest this "
            "robot and patient allow (strokes, singularities, range of motion, brakes)"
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


def _knee_torque(p: KneeTorque, leg: LegModel, mode: Mode):
    knee, notes = _knee_hold(leg, p.knee_deg, 0.0, "knee_torque")
    centre = _leg_press_path(leg, knee, knee, 0.0)[0]
    yaw = math.radians(p.rotation_deg)
    path = np.repeat(centre[None, :], PATH_SAMPLES, axis=0)
    path[:, 3] = centre[3] + np.linspace(-yaw, yaw, PATH_SAMPLES)
    program = _cpm_program(p, 2.0 * p.rotation_deg, mode)
    target = np.array([0.0, 0.0, 0.0, 0.0, 0.0, p.torque_nm])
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


BOX_MARGINS = ((0.02, 0.05), (0.01, 0.02), (0.005, 0.01), (0.0, 0.0))
"""Margins (m for x and z, rad for pitch and yaw) tried, widest first, around the path's
bounding box for the admittance's pose box; the widest whose grid passes the static checks
(singularities, brakes; the strokes the admittance itself keeps to, the range of motion the
patient's safety) is taken."""


def _pose_box(leg: LegModel, path: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The admittance's pose box: the path's bounding box with the widest margin of
    :data:`BOX_MARGINS` whose grid of poses (5 x 5 in x, z, at both ends of pitch and yaw)
    passes :func:`~rehabpm.exercises.feasibility.feasible_poses`, within the safety box."""
    defaults = SafetyProperties()
    safe_lo, safe_hi = np.array(defaults.workspace_min), np.array(defaults.workspace_max)
    for linear, angular in BOX_MARGINS:
        margin = np.array([linear, linear, angular, angular])
        lo = np.maximum(path.min(axis=0) - margin, safe_lo)
        hi = np.minimum(path.max(axis=0) + margin, safe_hi)
        grid = np.array([
            [x, z, pitch, yaw]
            for x in np.linspace(lo[0], hi[0], 5) for z in np.linspace(lo[1], hi[1], 5)
            for pitch in {lo[2], hi[2]} for yaw in {lo[3], hi[3]}
        ])  # fmt: skip
        if np.all(feasible_poses(leg, grid, unreachable_ok=True, check_rom=False)):
            return lo, hi
    return _nonempty(path.min(axis=0), path.max(axis=0))


def _nonempty(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A box whose zero-width axes are given a width of 1e-9 (the admittance's bounds
    must be ordered; the pose cannot move along them)."""
    return lo - 5e-10 * (hi <= lo), hi + 5e-10 * (hi <= lo)


def _admittance(mode: Mode, box: tuple[np.ndarray, np.ndarray]) -> dict:
    chosen: AdmittanceSet = (
        STIFF_SET if mode in (Mode.RESISTIVE, Mode.ACTIVE_ASSISTED) else (ACTIVE_SET)
    )
    settings = {
        "mode": mode.value, **chosen.to_dict(),
        "pose_min": box[0].tolist(), "pose_max": box[1].tolist(),
    }  # fmt: skip
    if mode is Mode.ACTIVE_ASSISTED:
        # The assistance's gain scales with the set's damping (g = 3 D per second: stable
        # with a margin, docs/interaction.md), not the active set's default.
        settings["assist_gain"] = [3.0 * d for d in chosen.damping]
    if mode is Mode.RESISTIVE:
        # The resistance: the set's damping once more (twice in all), no extra spring.
        settings["resistive_damping"] = list(chosen.damping)
        settings["resistive_stiffness"] = [0.0, 0.0, 0.0, 0.0]
    return settings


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
            "robot within the path's box",
        )
    box = (
        _pose_box(leg, path)
        if chosen not in (Mode.PASSIVE, Mode.ISOMETRIC)
        else _nonempty(path.min(axis=0), path.max(axis=0))
    )
    return ExercisePlan(
        name=name, mode=chosen, path=path, path_angles=angles, program=program,
        reference_path=reference_path, box=box,
        admittance=_admittance(chosen, box), limits=LIMITS[chosen], target=target,
        target_windows_s=np.asarray(windows, dtype=float).reshape(-1, 2),
        parameters=params.model_dump(), notes=notes,
    )  # fmt: skip
