"""Does a program fit the patient? The check before a session starts, and the fitting.

A program prescribes knee angles in the patient's terms (``knee_min_deg``,
``knee_max_deg``, ``knee_deg``). The patient's knee range is the accepted
range-of-motion calibration's, else the patient file's (:func:`patient_model`);
every pose of an exercise's path must stay
:data:`~rehabpm.exercises.feasibility.ROM_MARGIN_DEG` inside it, so the *usable*
range is the patient's less that margin at each end (0-60 deg: usable 6-54 deg).

:func:`program_fit` checks each exercise as the patient's next session runs it
(progression applied), before anything moves:

- its knee angles must lie in the usable range; if not, the exercise does not fit
  and the message says so in the patient's terms: "the program asks 60-80 deg of
  knee flexion; this patient's range is 0-60 deg (patient file), usable 6-54 deg
  (calibrate, or choose another program)";
- then the exercise's own checks before motion (the robot's limits and
  singularities, the patient's range, the efforts, the brakes:
  :func:`~rehabpm.exercises.check.check_exercise`); a refusal there is given
  with its reason.

When some exercise's knee angles leave the usable range, it also works out the
*fitting*: the program's knee angles scaled linearly from their span (the least
to the most angle the program gives) onto the range every exercise with knee
angles can use with this leg on this robot
(:func:`~rehabpm.exercises.catalogue.allowed_knee_range`: inside the usable
range, where the robot takes the leg), and no closer to the ends of the
patient's range than a planned angle is put
(:data:`rehabpm.sessions.programs.ROM_MARGIN_DEG`, 7 deg). The fitted program is checked again; it
is offered only if every exercise passes. A session runs it only when asked
(``run_session(..., fit_to_patient=True)``, ``rehabpm session run
--fit-to-patient``, the console's button); what was scaled is then kept in the
session's settings and the audit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import StrEnum
from typing import Any

from rehabpm.exercises.catalogue import ExerciseError, allowed_knee_range, plan_exercise
from rehabpm.exercises.check import check_exercise
from rehabpm.exercises.feasibility import ROM_MARGIN_DEG
from rehabpm.patient.loop import LegModel
from rehabpm.patient.model import Patient
from rehabpm.robot import Robot
from rehabpm.sessions.db import Database, SessionsError
from rehabpm.sessions.patients import KNEE, accepted_calibration, patient_model
from rehabpm.sessions.programs import (
    KNEE_ANGLE_PARAMETERS,
    PlannedExercise,
    get_program,
    inside_knee_range,
    prescribed_exercises,
)
from rehabpm.sessions.programs import ROM_MARGIN_DEG as PLANNED_MARGIN_DEG
from rehabpm.sessions.settings import get_settings

__all__ = [
    "ExerciseFit",
    "FitStatus",
    "ProgramDoesNotFitError",
    "ProgramFit",
    "check_planned",
    "knee_span_text",
    "program_fit",
]

FITTED_DIGITS = 1
"""A fitted knee angle is rounded to 0.1 deg (what a therapist reads and writes)."""


class FitStatus(StrEnum):
    """How one exercise of a program fits the patient."""

    FITS = "fits"
    OUTSIDE_RANGE = "outside_range"
    """Its knee angles leave the patient's usable range."""
    REFUSED = "refused"
    """Its knee angles fit, but its checks before motion refuse it (the robot, the brakes)."""


def _deg(value: float) -> str:
    """A knee angle as a therapist reads it: 0.1 deg, no trailing zero (``60``, ``53.9``)."""
    rounded = round(float(value), 1) + 0.0  # + 0.0: no "-0"
    return f"{rounded:g}"


def knee_span_text(lo: float, hi: float) -> str:
    """``"60-80 deg"`` (``"-20 to -10 deg"`` when an end is negative)."""
    joiner = "-" if min(lo, hi) >= 0.0 else " to "
    return f"{_deg(lo)}{joiner}{_deg(hi)} deg"


def _knee_angles(parameters: dict[str, Any]) -> dict[str, float]:
    return {n: float(parameters[n]) for n in KNEE_ANGLE_PARAMETERS
            if parameters.get(n) is not None}  # fmt: skip


def _asked_text(angles: dict[str, float]) -> str:
    """What the exercise asks of the knee, in words (``60-80 deg``, ``65 deg``, ``from 60
    deg``)."""
    if "knee_deg" in angles:
        return f"{_deg(angles['knee_deg'])} deg"
    lo, hi = angles.get("knee_min_deg"), angles.get("knee_max_deg")
    if lo is not None and hi is not None:
        return knee_span_text(lo, hi)
    return f"from {_deg(lo)} deg" if lo is not None else f"up to {_deg(hi)} deg"


@dataclass(frozen=True)
class ExerciseFit:
    """One exercise of the program against the patient (see :class:`FitStatus`)."""

    index: int
    exercise: str
    mode: str
    status: FitStatus
    asked_deg: dict[str, float]
    """The knee angles it prescribes (after progression), deg; empty if it gives none."""
    reason: str | None = None
    """Why it does not fit (``None`` when it fits)."""

    def to_dict(self) -> dict[str, Any]:
        return {"index": self.index, "exercise": self.exercise, "mode": self.mode,
                "status": self.status.value, "asked_deg": dict(self.asked_deg),
                "asked_text": _asked_text(self.asked_deg) if self.asked_deg else None,
                "reason": self.reason}  # fmt: skip


@dataclass(frozen=True)
class ProgramFit:
    """:func:`program_fit`'s answer: whether the program fits, why not, and the fitting."""

    program: str
    patient: str
    robot: str
    knee_range_deg: tuple[float, float]
    """The patient's knee flexion range, deg."""
    range_source: str
    """Where it comes from: ``"patient file"`` or ``"accepted calibration N"``."""
    usable_deg: tuple[float, float]
    """The knee range an exercise's path may use: the patient's less the margin each end."""
    exercises: tuple[ExerciseFit, ...]
    prescribed: tuple[PlannedExercise, ...]
    """The exercises as prescribed (progression applied, knee angles as given)."""
    planned: tuple[PlannedExercise, ...]
    """The exercises as the session runs them without fitting."""
    fitted: tuple[PlannedExercise, ...] | None = None
    """The exercises fitted to the patient (every one passes its checks), or ``None``."""
    scaled_from_deg: tuple[float, float] | None = None
    """The program's knee span the fitting maps ..."""
    scaled_into_deg: tuple[float, float] | None = None
    """... onto this range (inside the usable one, where the robot takes the leg), deg."""
    not_fittable: str | None = None
    """Why no fitting is offered when the program does not fit."""

    @property
    def fits(self) -> bool:
        return all(e.status is FitStatus.FITS for e in self.exercises)

    @property
    def can_be_fitted(self) -> bool:
        return not self.fits and self.fitted is not None

    @property
    def refused(self) -> list[ExerciseFit]:
        """The exercises that do not fit, in the program's order."""
        return [e for e in self.exercises if e.status is not FitStatus.FITS]

    @property
    def reason(self) -> str | None:
        """The refusal, one clause per exercise that does not fit (``None`` if it fits):
        ``exercise 0 (knee_flexion_extension) refused: the program asks ...``."""
        if self.fits:
            return None
        return "; ".join(f"exercise {e.index} ({e.exercise}) refused: {e.reason}"
                         for e in self.refused)  # fmt: skip

    def scaled(self) -> list[dict[str, Any]]:
        """What the fitting changes: ``{index, exercise, parameter, prescribed_deg,
        fitted_deg}`` per knee angle."""
        if self.fitted is None:
            return []
        changes = []
        for k, (asked, fitted) in enumerate(zip(self.prescribed, self.fitted, strict=True)):
            for name, before in _knee_angles(asked.parameters).items():
                changes.append({"index": k, "exercise": asked.exercise, "parameter": name,
                                "prescribed_deg": before,
                                "fitted_deg": fitted.parameters[name]})  # fmt: skip
        return changes

    @property
    def offer(self) -> str | None:
        """The fitting in words, or ``None`` when there is none: ``its knee angles scaled
        from 60-80 deg into 50-52 deg (exercise 0: knee_min_deg 60 -> 50, ...)``."""
        if self.fitted is None or self.scaled_from_deg is None or self.scaled_into_deg is None:
            return None
        by_exercise: dict[int, list[str]] = {}
        for c in self.scaled():
            by_exercise.setdefault(c["index"], []).append(
                f"{c['parameter']} {_deg(c['prescribed_deg'])} -> {_deg(c['fitted_deg'])}"
            )
        changes = "; ".join(f"exercise {k}: {', '.join(v)}" for k, v in by_exercise.items())
        return (f"its knee angles scaled linearly from {knee_span_text(*self.scaled_from_deg)} "
                f"into {knee_span_text(*self.scaled_into_deg)}, the part of the usable range "
                f"this robot takes this leg through ({changes})")  # fmt: skip

    def to_dict(self) -> dict[str, Any]:
        """The fit as JSON (the console's refusal, the session's settings)."""
        return {
            "program": self.program, "patient": self.patient, "robot": self.robot,
            "fits": self.fits, "reason": self.reason,
            "knee_range_deg": list(self.knee_range_deg), "range_source": self.range_source,
            "knee_range_text": knee_span_text(*self.knee_range_deg),
            "usable_deg": list(self.usable_deg), "usable_text": knee_span_text(*self.usable_deg),
            "exercises": [e.to_dict() for e in self.exercises],
            "can_be_fitted": self.can_be_fitted, "offer": self.offer,
            "scaled_from_deg": None if self.scaled_from_deg is None else list(
                self.scaled_from_deg),
            "scaled_into_deg": None if self.scaled_into_deg is None else list(
                self.scaled_into_deg),
            "scaled": self.scaled(), "not_fittable": self.not_fittable,
        }  # fmt: skip


class ProgramDoesNotFitError(SessionsError):
    """A session refused before start: its program does not fit the patient. ``fit`` is the
    :class:`ProgramFit` (the reason, the ranges, the fitting if one is offered)."""

    def __init__(self, fit: ProgramFit) -> None:
        super().__init__(fit.reason or "the program does not fit the patient")
        self.fit = fit


def check_planned(leg: LegModel, planned: PlannedExercise) -> None:
    """The exercise's checks before motion, as the session runs it (the plan, then
    :func:`~rehabpm.exercises.check.check_exercise` with the leg at the path's start).

    Raises:
        ExerciseError: the exercise is refused (the reason in the message).
    """
    plan = plan_exercise(planned.exercise, leg, mode=planned.mode, parameters=planned.parameters)
    check_exercise(plan, leg.starting_at(plan.reference_path[0]))


def _refusal(leg: LegModel, planned: PlannedExercise) -> str | None:
    try:
        check_planned(leg, planned)
    except ExerciseError as exc:
        return str(exc)
    return None


def _scale(value: float, source: tuple[float, float], target: tuple[float, float]) -> float:
    (p_lo, p_hi), (t_lo, t_hi) = source, target
    if p_hi - p_lo <= 0.0:
        scaled = 0.5 * (t_lo + t_hi)  # one angle only: the middle of what can be used
    else:
        scaled = t_lo + (value - p_lo) * (t_hi - t_lo) / (p_hi - p_lo)
    # Rounded, and kept inside the target (the rounding may step out by 0.05 deg); the
    # target's ends to 1e-6 deg first, so that 53.9999999 stays 54.
    lowest = math.ceil(round(t_lo * 10**FITTED_DIGITS, 6)) / 10**FITTED_DIGITS
    highest = math.floor(round(t_hi * 10**FITTED_DIGITS, 6)) / 10**FITTED_DIGITS
    return min(max(round(scaled, FITTED_DIGITS), lowest), highest)


def _fitting(
    leg: LegModel, prescribed: list[PlannedExercise], knee_range: tuple[float, float]
) -> tuple[tuple[PlannedExercise, ...] | None, tuple | None, tuple | None, str | None]:
    """``(fitted, scaled_from_deg, scaled_into_deg, why_not)`` for the prescribed exercises."""
    with_knee = [p for p in prescribed if _knee_angles(p.parameters)]
    angles = [v for p in with_knee for v in _knee_angles(p.parameters).values()]
    source = (min(angles), max(angles))
    # No closer to the patient's range's ends than a planned angle may be (inside_knee_range
    # would move it again), and where every exercise's path can go.
    target_lo = knee_range[0] + PLANNED_MARGIN_DEG
    target_hi = knee_range[1] - PLANNED_MARGIN_DEG
    for p in with_knee:
        free = {k: v for k, v in p.parameters.items() if k not in KNEE_ANGLE_PARAMETERS}
        try:
            lo, hi = allowed_knee_range(p.exercise, leg, parameters=free)
        except ExerciseError as exc:
            return None, source, None, f"{p.exercise}: {exc}"
        target_lo, target_hi = max(target_lo, math.degrees(lo)), min(target_hi, math.degrees(hi))
    if not target_lo < target_hi:
        why = "its exercises share no knee range this robot can take this leg through"
        return None, source, None, why
    target = (round(target_lo, 6), round(target_hi, 6))
    fitted = []
    for p in prescribed:
        parameters = dict(p.parameters)
        notes = list(p.notes)
        for name, value in _knee_angles(p.parameters).items():
            parameters[name] = _scale(value, source, target)
            notes.append(
                f"{name} {_deg(value)} -> {_deg(parameters[name])}: fitted to the patient "
                f"({knee_span_text(*source)} scaled into {knee_span_text(*target)})"
            )
        fitted.append(inside_knee_range(replace(p, parameters=parameters, notes=tuple(notes)),
                                        *knee_range))  # fmt: skip
    for k, p in enumerate(fitted):
        refusal = _refusal(leg, p)
        if refusal is not None:
            why = f"fitted, exercise {k} ({p.exercise}) is refused: {refusal}"
            return None, source, target, why
    return tuple(fitted), source, target, None


def program_fit(
    db: Database, program_name: str, patient_code: str, *, robot: str | None = None
) -> ProgramFit:
    """Check the program ``program_name`` against the patient ``patient_code`` on ``robot``
    (default: the ``robot`` setting, else the program's), as the patient's next session
    runs it (see the module doc). Nothing moves.

    Raises:
        SessionsError: no such program or patient.
    """
    program = get_program(db, program_name)
    robot = robot or get_settings(db)["robot"] or program.robot
    patient: Patient = patient_model(db, patient_code)
    rom = patient.range_of_motion
    # In degrees as the file and the calibration give it (not 59.99999999999999).
    knee_range = (round(math.degrees(float(rom.min_rad[KNEE])), 9),
                  round(math.degrees(float(rom.max_rad[KNEE])), 9))  # fmt: skip
    calibration = accepted_calibration(db, patient_code)
    source = "patient file" if calibration is None else f"accepted calibration {calibration.id}"
    usable = (knee_range[0] + ROM_MARGIN_DEG, knee_range[1] - ROM_MARGIN_DEG)
    leg = LegModel.default(patient, Robot.load(robot))
    prescribed = prescribed_exercises(db, program_name, patient_code)
    planned = [inside_knee_range(p, *knee_range) for p in prescribed]
    fits = []
    for k, (asked, run) in enumerate(zip(prescribed, planned, strict=True)):
        angles = _knee_angles(asked.parameters)
        outside = [v for v in angles.values() if not usable[0] <= v <= usable[1]]
        if outside:
            reason = (
                f"the program asks {_asked_text(angles)} of knee flexion; this patient's range "
                f"is {knee_span_text(*knee_range)} ({source}), usable "
                f"{knee_span_text(*usable)} (calibrate, or choose another program)"
            )
            fits.append(ExerciseFit(k, asked.exercise, asked.mode, FitStatus.OUTSIDE_RANGE,
                                    angles, reason))  # fmt: skip
            continue
        refusal = _refusal(leg, run)
        status = FitStatus.FITS if refusal is None else FitStatus.REFUSED
        fits.append(ExerciseFit(k, asked.exercise, asked.mode, status, angles, refusal))
    fit = ProgramFit(
        program=program_name, patient=patient_code, robot=robot, knee_range_deg=knee_range,
        range_source=source, usable_deg=usable, exercises=tuple(fits),
        prescribed=tuple(prescribed), planned=tuple(planned),
    )  # fmt: skip
    if fit.fits:
        return fit
    if not any(e.status is FitStatus.OUTSIDE_RANGE for e in fits):
        return replace(fit, not_fittable="its knee angles fit the patient; the robot refuses it")
    fitted, scaled_from, scaled_into, why_not = _fitting(leg, prescribed, knee_range)
    return replace(fit, fitted=fitted, scaled_from_deg=scaled_from, scaled_into_deg=scaled_into,
                   not_fittable=why_not)  # fmt: skip
