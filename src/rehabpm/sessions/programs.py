"""Therapy programs: ordered exercises with their parameters and their progression.

A program is a TOML file (``programs/*.toml``, docs/sessions.md) or a
mapping, validated by :class:`ProgramSpec` against the exercises' catalogue
(:data:`rehabpm.exercises.EXERCISES`: the exercise, its modes, its
``Parameters`` model) and stored in the database (``programs``,
``program_exercises``). :func:`planned_exercises` is what a session runs:
each exercise's parameters with the progression applied for the number of
sessions of that program the patient has completed, and the knee angles
prescribed kept inside the patient's range of motion.
"""

from __future__ import annotations

import math
import tomllib
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator
from sqlalchemy import func, select

from rehabpm.exercises import EXERCISES
from rehabpm.exercises.check import ROM_MARGIN_DEG as CHECK_ROM_MARGIN_DEG
from rehabpm.geometry import GeometryFileError, robot_file
from rehabpm.paths import PROGRAMS
from rehabpm.sessions.audit import record
from rehabpm.sessions.db import Database, SessionsError
from rehabpm.sessions.models import Program, ProgramExercise, SessionRecord
from rehabpm.sessions.patients import KNEE, get_patient, patient_model

__all__ = [
    "KNEE_ANGLE_PARAMETERS",
    "MAX_DESCRIPTION_CHARS",
    "MAX_EXERCISES",
    "NAME_PATTERN",
    "ROBOT_NAME_PATTERN",
    "PlannedExercise",
    "ProgramExerciseSpec",
    "ProgramSpec",
    "ProgressionSpec",
    "add_program",
    "completed_sessions",
    "get_program",
    "import_bundled_programs",
    "inside_knee_range",
    "list_programs",
    "load_program_file",
    "planned_exercises",
    "prescribed_exercises",
    "program_spec",
]

NAME_PATTERN = r"^[a-z0-9][a-z0-9_-]{1,63}$"
ROBOT_NAME_PATTERN = r"^[a-z0-9_]{1,64}$"
"""A robot is named by a bundled robot's name (``rehabpm.paths.robot_file_path``)."""
MAX_EXERCISES = 20
"""A program's exercises at most (the bundled ones have 1 and 3; a session of 20 is hours)."""
MAX_DESCRIPTION_CHARS = 2000
MAX_PARAMETERS = 32
"""An exercise's parameters (and progressions) at most: more than any exercise has."""
KNEE_ANGLE_PARAMETERS = ("knee_min_deg", "knee_max_deg", "knee_deg")
"""Exercise parameters that are knee flexion angles (deg): kept inside the patient's range."""
ROM_MARGIN_DEG = CHECK_ROM_MARGIN_DEG + 1.0
"""How far inside the patient's knee range a prescribed angle is put, deg: 1 deg more than
the exercise's check asks of every pose of the path (6 deg: 1 deg beyond the patient's
safety's band, within which a motion towards the limit holds the exercise), since a
sampled path passes its end angles by a fraction of a degree."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ProgressionSpec(_Strict):
    """Per completed session, ``step`` added to the parameter, never past ``max``."""

    step: float = Field(allow_inf_nan=False)
    max: float = Field(allow_inf_nan=False)


class ProgramExerciseSpec(_Strict):
    """One exercise of a program: its name, mode (``None``: its default), parameters (the
    exercise's ``Parameters`` fields; the others take their defaults) and progression."""

    exercise: str = Field(max_length=64)
    mode: str | None = Field(default=None, max_length=32)
    parameters: dict[str, Any] = Field(default_factory=dict, max_length=MAX_PARAMETERS)
    progression: dict[str, ProgressionSpec] = Field(default_factory=dict, max_length=MAX_PARAMETERS)


def _number_kind(annotation: Any) -> type | None:
    """``int`` or ``float`` for a numeric field (``float | None`` included), else ``None``."""
    options = typing.get_args(annotation) if isinstance(annotation, types.UnionType) else ()
    for kind in (annotation, *options):
        if kind in (int, float):
            return kind
    return None


def _validation_text(exc: ValidationError, prefix: str) -> str:
    """``prefix.loc: message; ...`` of a pydantic error (``[k]`` for list indices)."""
    parts = []
    for error in exc.errors():
        where = prefix
        for item in error["loc"]:
            where += f"[{item}]" if isinstance(item, int) else (f".{item}" if where else item)
        if error["type"] == "value_error" and "error" in error.get("ctx", {}):
            message = str(error["ctx"]["error"])  # ours: it names its place itself
            parts.append(f"{where}: {message}" if where else message)
        else:
            parts.append(f"{where}: {error['msg']}" if where else error["msg"])
    return "; ".join(parts)


def _check_exercise(k: int, spec: ProgramExerciseSpec) -> None:
    """Raise ``ValueError("exercises[k]....: why")`` unless ``spec`` fits the catalogue."""
    here = f"exercises[{k}]"
    if spec.exercise not in EXERCISES:
        raise ValueError(
            f"{here}.exercise: no exercise {spec.exercise!r} (known: {', '.join(EXERCISES)})"
        )
    exercise = EXERCISES[spec.exercise]
    modes = [m.value for m in exercise.modes]
    if spec.mode is None:
        spec.mode = exercise.default_mode.value
    elif spec.mode not in modes:
        raise ValueError(
            f"{here}.mode: {spec.mode!r} is not a mode of {spec.exercise} ({', '.join(modes)})"
        )

    def validate(parameters: dict, what: str) -> Any:
        try:
            values = exercise.Parameters.model_validate(parameters)
        except ValidationError as exc:
            raise ValueError(_validation_text(exc, f"{here}.parameters") + what) from None
        lo, hi = getattr(values, "knee_min_deg", None), getattr(values, "knee_max_deg", None)
        if lo is not None and hi is not None and not lo < hi:
            raise ValueError(
                f"{here}.parameters.knee_min_deg: {lo} must be below knee_max_deg ({hi}){what}"
            )
        return values

    values = validate(spec.parameters, "")
    fields = exercise.Parameters.model_fields
    for name, step in spec.progression.items():
        where = f"{here}.progression.{name}"
        if name not in fields:
            raise ValueError(f"{where}: {spec.exercise} has no parameter {name!r}")
        kind = _number_kind(fields[name].annotation)
        if kind is None:
            raise ValueError(f"{where}: {name} is not a number")
        base = getattr(values, name)
        if base is None:
            raise ValueError(f"{where}: give {name} in parameters (it is fitted when not given)")
        if step.step == 0.0:
            raise ValueError(f"{where}.step: must not be 0")
        if kind is int and not (step.step.is_integer() and step.max.is_integer()):
            raise ValueError(f"{where}: {name} is an integer; step and max must be too")
        if (step.max - base) * step.step < 0.0:
            raise ValueError(
                f"{where}.max: {step.max} lies behind the base value {base} (step {step.step})"
            )
        validate({**spec.parameters, name: kind(step.max)}, f" (at the max of {name})")


class ProgramSpec(_Strict):
    """A program: a name (``^[a-z0-9][a-z0-9_-]{1,63}$``), a description, the robot it is
    written for (a bundled robot's name) and at least one exercise.

    ``ProgramSpec.model_validate`` checks every exercise against the catalogue (an
    unknown exercise, a mode the exercise does not have, a parameter it does not take or
    out of its range, a progression beyond the parameter's range); use
    :meth:`from_mapping` for a :class:`SessionsError` naming the place, e.g.
    ``exercises[1].parameters.speed_deg_s`` (exercises are counted from 0).
    """

    name: str = Field(pattern=NAME_PATTERN)
    description: str = Field(default="", max_length=MAX_DESCRIPTION_CHARS)
    robot: str = Field(default="upv_lab_config1", pattern=ROBOT_NAME_PATTERN)
    """A bundled robot's name, never a path (a path, or a name that is not bundled, is
    refused the same way whether such a file exists or not)."""
    exercises: list[ProgramExerciseSpec] = Field(min_length=1, max_length=MAX_EXERCISES)

    @model_validator(mode="after")
    def _against_catalogue(self) -> ProgramSpec:
        try:
            robot_file(self.robot)
        except GeometryFileError:
            raise ValueError(f"robot: no bundled robot {self.robot!r}") from None
        for k, exercise in enumerate(self.exercises):
            _check_exercise(k, exercise)
        return self

    @classmethod
    def from_mapping(cls, raw: Mapping[str, Any], source: str = "") -> ProgramSpec:
        """Validate a program's mapping (a TOML file's contents).

        Raises:
            SessionsError: the program is invalid; the message names ``source`` and the
                place (``exercises[1].parameters.xyz: ...``).
        """
        try:
            return cls.model_validate(dict(raw))
        except ValidationError as exc:
            text = _validation_text(exc, "")
            raise SessionsError(f"{source}: {text}" if source else text) from None


@dataclass(frozen=True)
class PlannedExercise:
    """An exercise as a session will run it: name, mode, parameters (progression applied,
    knee angles inside the patient's range) and notes saying what was changed."""

    exercise: str
    mode: str
    parameters: dict[str, Any]
    notes: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        return {"exercise": self.exercise, "mode": self.mode, "parameters": self.parameters,
                "notes": list(self.notes)}  # fmt: skip


def load_program_file(path: str | Path) -> ProgramSpec:
    """A program file (TOML; docs/sessions.md) validated.

    Raises:
        SessionsError: the file cannot be read, is not TOML, or the program is invalid.
    """
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise SessionsError(f"{path}: cannot read the program ({exc.strerror or exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise SessionsError(f"{path}: not valid TOML ({exc})") from None
    return ProgramSpec.from_mapping(raw, str(path))


def program_spec(program: Program) -> ProgramSpec:
    """The stored program as a :class:`ProgramSpec`."""
    return ProgramSpec(
        name=program.name, description=program.description, robot=program.robot,
        exercises=[
            ProgramExerciseSpec(exercise=e.exercise, mode=e.mode, parameters=dict(e.parameters),
                                progression=dict(e.progression))
            for e in program.exercises
        ],
    )  # fmt: skip


def add_program(db: Database, spec: ProgramSpec | Mapping[str, Any], *, by: str) -> Program:
    """Store a program (a :class:`ProgramSpec`, or a mapping validated as one).

    Raises:
        SessionsError: the program is invalid, or one of that name exists.
    """
    if not isinstance(spec, ProgramSpec):
        spec = ProgramSpec.from_mapping(spec)
    with db.session() as session:
        if session.scalar(select(Program).where(Program.name == spec.name)) is not None:
            raise SessionsError(f"name: a program {spec.name!r} exists already")
        program = Program(
            name=spec.name, description=spec.description, robot=spec.robot, created_by=by,
            exercises=[
                ProgramExercise(
                    position=k, exercise=e.exercise, mode=e.mode, parameters=e.parameters,
                    progression={n: p.model_dump() for n, p in e.progression.items()},
                )
                for k, e in enumerate(spec.exercises)
            ],
        )  # fmt: skip
        session.add(program)
        record(session, by, "program.add", spec.name, {"exercises": len(spec.exercises)})
    return program


def import_bundled_programs(db: Database, *, by: str) -> list[str]:
    """Add the bundled programs (``programs/*.toml``) the database does not have yet;
    returns the names added."""
    with db.session() as session:
        present = set(session.scalars(select(Program.name)))
    added = []
    for path in sorted(PROGRAMS.glob("*.toml")):
        spec = load_program_file(path)
        if spec.name not in present:
            add_program(db, spec, by=by)
            added.append(spec.name)
    return added


def list_programs(db: Database) -> list[Program]:
    """Every program (with its exercises), by name."""
    with db.session() as session:
        return list(session.scalars(select(Program).order_by(Program.name)))


def get_program(db: Database, name: str) -> Program:
    """The program ``name`` with its exercises.

    Raises:
        SessionsError: no such program.
    """
    with db.session() as session:
        program = session.scalar(select(Program).where(Program.name == name))
    if program is None:
        raise SessionsError(f"program: no program {name!r}")
    return program


def completed_sessions(db: Database, program_name: str, patient_code: str) -> int:
    """How many sessions of the program the patient has completed."""
    program = get_program(db, program_name)
    patient = get_patient(db, patient_code)
    with db.session() as session:
        query = select(func.count()).select_from(SessionRecord).where(
            SessionRecord.program_id == program.id, SessionRecord.patient_id == patient.id,
            SessionRecord.status == "completed",
        )  # fmt: skip
        return int(session.scalar(query) or 0)


def _progressed(base: float, step: float, limit: float, n: int, kind: type) -> float | int:
    value = base + n * step
    value = min(value, limit) if step > 0.0 else max(value, limit)
    return round(value) if kind is int else round(float(value), 9)


def prescribed_exercises(
    db: Database, program_name: str, patient_code: str
) -> list[PlannedExercise]:
    """The program's exercises for the patient's next session as prescribed: with ``n`` the
    patient's completed sessions of the program, each parameter with a progression is
    ``base + n step``, never past its ``max``; the knee angles as the program gives them
    (:func:`planned_exercises` keeps them inside the patient's range).

    Raises:
        SessionsError: no such program or patient.
    """
    program = get_program(db, program_name)
    n = completed_sessions(db, program_name, patient_code)
    prescribed = []
    for row in program.exercises:
        fields = EXERCISES[row.exercise].Parameters.model_fields
        parameters = dict(row.parameters)
        notes = []
        for name, step in row.progression.items():
            kind = _number_kind(fields[name].annotation)
            value = _progressed(parameters[name], step["step"], step["max"], n, kind)
            if value != parameters[name]:
                notes.append(f"{name} {parameters[name]} -> {value} after {n} sessions")
            parameters[name] = value
        prescribed.append(PlannedExercise(row.exercise, row.mode, parameters, tuple(notes)))
    return prescribed


def inside_knee_range(
    planned: PlannedExercise, knee_min_deg: float, knee_max_deg: float
) -> PlannedExercise:
    """``planned`` with each knee angle given (:data:`KNEE_ANGLE_PARAMETERS`) that lies
    outside ``[knee_min_deg + m, knee_max_deg - m]`` (the patient's knee range, deg; ``m``
    :data:`ROM_MARGIN_DEG`) put at its nearest end; the notes say what changed."""
    knee_lo, knee_hi = knee_min_deg + ROM_MARGIN_DEG, knee_max_deg - ROM_MARGIN_DEG
    parameters, notes = dict(planned.parameters), list(planned.notes)
    for name in KNEE_ANGLE_PARAMETERS:
        value = parameters.get(name)
        if value is not None and knee_lo < knee_hi and not knee_lo <= value <= knee_hi:
            inside = round(min(max(value, knee_lo), knee_hi), 3)
            notes.append(
                f"{name} {value} -> {inside}: inside the patient's knee range "
                f"{knee_min_deg:.1f}-{knee_max_deg:.1f} deg"
            )
            parameters[name] = inside
    return PlannedExercise(planned.exercise, planned.mode, parameters, tuple(notes))


def planned_exercises(db: Database, program_name: str, patient_code: str) -> list[PlannedExercise]:
    """The program's exercises as the patient's next session runs them.

    :func:`prescribed_exercises` (the progression applied), with each knee angle given
    (:data:`KNEE_ANGLE_PARAMETERS`) outside the patient's knee range (the accepted
    calibration's, else the file's) moved :data:`ROM_MARGIN_DEG` (7 deg) inside it
    (:func:`inside_knee_range`); the notes say so. A session refuses a program whose knee
    angles leave the range the exercises can use (:mod:`rehabpm.sessions.fitting`), so
    there this moves an angle by 1 deg at most.

    Raises:
        SessionsError: no such program or patient.
    """
    rom = patient_model(db, patient_code).range_of_motion
    knee_min = math.degrees(float(rom.min_rad[KNEE]))
    knee_max = math.degrees(float(rom.max_rad[KNEE]))
    return [
        inside_knee_range(planned, knee_min, knee_max)
        for planned in prescribed_exercises(db, program_name, patient_code)
    ]
