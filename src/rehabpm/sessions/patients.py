"""Pseudonymised patients: a code, the patient file, the consent, the accepted range.

A patient is made from a bundled preset (``patients/*.toml``, docs/patient.md)
with its own code, mass, height and sex written into the file's text; the
text is stored whole (``PatientRecord.patient_toml``), so the model a session
ran with can be rebuilt from the database alone. :func:`patient_model` is
that model with the latest *accepted* range-of-motion calibration's knee
flexion in place of the file's: the exercises' checks and the loop's
``PatientSafety`` then enforce it in every later exercise.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import replace

import numpy as np
from sqlalchemy import select

from rehabpm.paths import PATIENTS, patient_file
from rehabpm.patient.model import KNEE, Patient, PatientFileError, RangeOfMotion
from rehabpm.sessions.audit import record
from rehabpm.sessions.db import Database, SessionsError
from rehabpm.sessions.models import PatientRecord, RomCalibration, utc_now

__all__ = [
    "CODE_PATTERN",
    "KNEE",
    "accepted_calibration",
    "add_patient",
    "file_model",
    "get_patient",
    "list_patients",
    "patient_model",
    "set_patient_notes",
]

CODE_PATTERN = r"^[A-Z]{1,4}-[0-9]{3,6}$"
"""A pseudonymised code (``P-0004``): 1-4 capitals, a hyphen, 3-6 digits; never a name."""
SEXES = ("female", "male")


def _bundled_presets() -> list[str]:
    return sorted(p.stem for p in PATIENTS.glob("*.toml"))


def _set_top_level(text: str, key: str, value: str) -> str:
    """``text`` (TOML) with the top-level ``key = value`` line replaced, or added first."""
    lines = text.splitlines()
    for k, line in enumerate(lines):
        if line.lstrip().startswith("["):
            break  # the first table: top-level keys come before it
        if re.match(rf"\s*{re.escape(key)}\s*=", line):
            lines[k] = f"{key} = {value}"
            return "\n".join(lines) + "\n"
    return f"{key} = {value}\n" + "\n".join(lines) + "\n"


def _finite(key: str, value: object) -> float:
    number = isinstance(value, int | float) and not isinstance(value, bool)
    if not number or not math.isfinite(value):
        raise SessionsError(f"{key}: expected a finite number, got {value!r}")
    return float(value)


def add_patient(
    db: Database,
    code: str,
    *,
    base: str = "healthy_adult",
    body_mass_kg: float | None = None,
    height_m: float | None = None,
    sex: str | None = None,
    consent: bool,
    by: str,
    notes: str = "",
) -> PatientRecord:
    """Add a patient made from the bundled preset ``base``; returns the stored record.

    ``body_mass_kg`` (kg), ``height_m`` (m) and ``sex`` (``"female"`` or ``"male"``)
    replace the preset's (``None``: the preset's); the segments follow them (de Leva's
    table, docs/patient.md). ``by`` is the user recorded as having taken the consent.

    Raises:
        SessionsError: no consent; a code not matching :data:`CODE_PATTERN` or already
            taken; an unknown preset; a mass, height or sex the patient file refuses (the
            message names the field).
    """
    if consent is not True:
        raise SessionsError(f"consent: patient {code}: the patient's consent is required")
    if not isinstance(code, str) or not re.fullmatch(CODE_PATTERN, code):
        raise SessionsError(
            f"code: {code!r} is not a pseudonymised code matching {CODE_PATTERN} "
            "(e.g. 'P-0004'); never a name"
        )
    try:
        path = patient_file(base)
    except FileNotFoundError:
        raise SessionsError(
            f"base: no bundled patient {base!r} (known: {', '.join(_bundled_presets())})"
        ) from None
    text = path.read_text(encoding="utf-8")
    raw = tomllib.loads(text)
    values = {
        "body_mass_kg": raw["body_mass_kg"] if body_mass_kg is None else body_mass_kg,
        "height_m": raw["height_m"] if height_m is None else height_m,
        "sex": raw["sex"] if sex is None else sex,
    }
    for key in ("body_mass_kg", "height_m"):
        values[key] = _finite(key, values[key])
    if values["sex"] not in SEXES:
        raise SessionsError(f"sex: expected one of {', '.join(SEXES)}, got {values['sex']!r}")
    text = _set_top_level(text, "code", f'"{code}"')
    text = _set_top_level(text, "body_mass_kg", repr(values["body_mass_kg"]))
    text = _set_top_level(text, "height_m", repr(values["height_m"]))
    text = _set_top_level(text, "sex", f'"{values["sex"]}"')
    try:
        Patient.from_mapping(tomllib.loads(text), f"patient {code}")
    except PatientFileError as exc:
        raise SessionsError(str(exc)) from None
    now = utc_now()
    with db.session() as session:
        if session.scalar(select(PatientRecord).where(PatientRecord.code == code)) is not None:
            raise SessionsError(f"code: a patient {code} exists already")
        patient = PatientRecord(
            code=code, base=base, patient_toml=text, body_mass_kg=values["body_mass_kg"],
            height_m=values["height_m"], sex=values["sex"], consent=True, consent_at=now,
            consent_by=by, created_at=now, created_by=by, notes=notes,
        )  # fmt: skip
        session.add(patient)
        record(session, by, "patient.add", code, {"base": base, **values})
    return patient


def list_patients(db: Database) -> list[PatientRecord]:
    """Every patient, by code."""
    with db.session() as session:
        return list(session.scalars(select(PatientRecord).order_by(PatientRecord.code)))


def get_patient(db: Database, code: str) -> PatientRecord:
    """The patient ``code``.

    Raises:
        SessionsError: no such patient.
    """
    with db.session() as session:
        patient = session.scalar(select(PatientRecord).where(PatientRecord.code == code))
    if patient is None:
        raise SessionsError(f"patient: no patient {code!r}")
    return patient


def set_patient_notes(db: Database, code: str, notes: str, *, by: str) -> None:
    """Replace the patient's notes (free text: write no names in it)."""
    with db.session() as session:
        patient = session.scalar(select(PatientRecord).where(PatientRecord.code == code))
        if patient is None:
            raise SessionsError(f"patient: no patient {code!r}")
        patient.notes = notes
        record(session, by, "patient.notes", code)


def file_model(record_: PatientRecord) -> Patient:
    """The patient as its stored file says (without any calibration)."""
    return Patient.from_mapping(tomllib.loads(record_.patient_toml), f"database:{record_.code}")


def accepted_calibration(db: Database, code: str) -> RomCalibration | None:
    """The patient's latest accepted range-of-motion calibration, or ``None``."""
    patient = get_patient(db, code)
    with db.session() as session:
        query = (
            select(RomCalibration)
            .where(RomCalibration.patient_id == patient.id, RomCalibration.accepted)
            .order_by(RomCalibration.accepted_at.desc(), RomCalibration.id.desc())
            .limit(1)
        )
        return session.scalar(query)


def patient_model(db: Database, code: str) -> Patient:
    """The patient's model (:class:`rehabpm.patient.Patient`) with the latest accepted
    calibration's knee flexion range (deg in the database, rad in the model) in place of
    the file's; the file's range when none was accepted.

    Raises:
        SessionsError: no such patient.
    """
    patient = file_model(get_patient(db, code))
    calibration = accepted_calibration(db, code)
    if calibration is None:
        return patient
    lo = np.array(patient.range_of_motion.min_rad, dtype=float)
    hi = np.array(patient.range_of_motion.max_rad, dtype=float)
    lo[KNEE] = math.radians(calibration.measured_min_deg)
    hi[KNEE] = math.radians(calibration.measured_max_deg)
    return replace(patient, range_of_motion=RangeOfMotion(lo, hi))
