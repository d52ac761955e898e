"""The tables of the sessions' database (docs/sessions.md), as SQLAlchemy 2 typed models.

Portable types only, so the same models run on SQLite (the default) and
PostgreSQL: ``sqlalchemy.JSON`` for structured values, :class:`UTCDateTime`
for times (timezone-aware UTC in and out, on every backend). The schema is
made by the migrations in ``migrations/versions`` (``open_database`` applies
them); ``tests/test_sessions_db.py`` checks that they agree with these models.
"""

from __future__ import annotations

from datetime import UTC, datetime
from enum import StrEnum
from typing import Any, ClassVar

from sqlalchemy import (
    JSON,
    Boolean,
    DateTime,
    Float,
    ForeignKey,
    Integer,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.engine import Dialect
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship
from sqlalchemy.types import TypeDecorator

__all__ = [
    "Account",
    "AuditEntry",
    "Base",
    "ConsoleLogin",
    "LoginEnd",
    "LoginThrottle",
    "PatientRecord",
    "Program",
    "ProgramExercise",
    "RomCalibration",
    "SafetyEventRecord",
    "SessionExercise",
    "SessionRecord",
    "Setting",
    "ThrottleKind",
    "UTCDateTime",
    "utc_now",
]


def utc_now() -> datetime:
    """The present time, timezone-aware UTC (what every time column holds)."""
    return datetime.now(UTC)


class UTCDateTime(TypeDecorator):
    """A timezone-aware UTC ``datetime`` on every backend.

    PostgreSQL keeps the zone (``timestamp with time zone``); SQLite keeps a
    text without one, so the value is stored as UTC and read back with
    ``tzinfo=UTC``. A naive ``datetime`` is refused (``ValueError``): its zone
    would be a guess.
    """

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError(f"a naive datetime ({value.isoformat()}): give it a time zone")
        value = value.astimezone(UTC)
        return value.replace(tzinfo=None) if dialect.name == "sqlite" else value

    def process_result_value(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        return value.replace(tzinfo=UTC) if value.tzinfo is None else value.astimezone(UTC)


class Base(DeclarativeBase):
    type_annotation_map: ClassVar = {datetime: UTCDateTime, dict[str, Any]: JSON, list[Any]: JSON}


class Account(Base):
    """Who may log in: a therapist (runs sessions) or an engineer (also changes settings)."""

    __tablename__ = "accounts"

    id: Mapped[int] = mapped_column(primary_key=True)
    username: Mapped[str] = mapped_column(String(32), unique=True)
    password_hash: Mapped[str] = mapped_column(String(255))
    role: Mapped[str] = mapped_column(String(16))
    """``"therapist"`` or ``"engineer"``."""
    created_at: Mapped[datetime] = mapped_column(default=utc_now)
    must_change_password: Mapped[bool] = mapped_column(Boolean, default=False)
    active: Mapped[bool] = mapped_column(Boolean, default=True)


class PatientRecord(Base):
    """A pseudonymised patient: a code (never a name), the patient file, the consent."""

    __tablename__ = "patients"

    id: Mapped[int] = mapped_column(primary_key=True)
    code: Mapped[str] = mapped_column(String(16), unique=True)
    base: Mapped[str] = mapped_column(String(64))
    """The bundled preset the patient file was made from (``healthy_adult``, ...)."""
    patient_toml: Mapped[str] = mapped_column(Text)
    """The whole patient file (docs/patient.md), with the code, mass, height and sex."""
    body_mass_kg: Mapped[float] = mapped_column(Float)
    height_m: Mapped[float] = mapped_column(Float)
    sex: Mapped[str] = mapped_column(String(8))
    consent: Mapped[bool] = mapped_column(Boolean)
    consent_at: Mapped[datetime]
    consent_by: Mapped[str] = mapped_column(String(32))
    created_at: Mapped[datetime] = mapped_column(default=utc_now)
    created_by: Mapped[str] = mapped_column(String(32))
    notes: Mapped[str] = mapped_column(Text, default="")

    calibrations: Mapped[list[RomCalibration]] = relationship(
        back_populates="patient", order_by="RomCalibration.id"
    )


class RomCalibration(Base):
    """A knee range of motion measured on the robot; enforced once accepted."""

    __tablename__ = "rom_calibrations"

    id: Mapped[int] = mapped_column(primary_key=True)
    patient_id: Mapped[int] = mapped_column(ForeignKey("patients.id"), index=True)
    created_at: Mapped[datetime] = mapped_column(default=utc_now)
    created_by: Mapped[str] = mapped_column(String(32))
    folder: Mapped[str] = mapped_column(String(255))
    """The calibration run's folder, relative to the database's ``data_dir``."""
    measured_min_deg: Mapped[float] = mapped_column(Float)
    measured_max_deg: Mapped[float] = mapped_column(Float)
    """The knee flexion's extremes in the run (the leg model on the measured pose), deg."""
    accepted: Mapped[bool] = mapped_column(Boolean, default=False)
    accepted_at: Mapped[datetime | None]
    accepted_by: Mapped[str | None] = mapped_column(String(32))
    details: Mapped[dict[str, Any] | None]
    """The run's robot, status, start angle, the therapist's torque profile; on the twin
    also the truth's extremes."""

    patient: Mapped[PatientRecord] = relationship(back_populates="calibrations")


class Program(Base):
    """A prescribed program: ordered exercises with their parameters and progression."""

    __tablename__ = "programs"

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(64), unique=True)
    description: Mapped[str] = mapped_column(Text, default="")
    robot: Mapped[str] = mapped_column(String(64), default="upv_lab_config1")
    created_at: Mapped[datetime] = mapped_column(default=utc_now)
    created_by: Mapped[str] = mapped_column(String(32))

    exercises: Mapped[list[ProgramExercise]] = relationship(
        back_populates="program", order_by="ProgramExercise.position", lazy="selectin",
        cascade="all, delete-orphan",
    )  # fmt: skip


class ProgramExercise(Base):
    """One exercise of a program, in the patient's terms (``rehabpm exercise list``)."""

    __tablename__ = "program_exercises"
    __table_args__ = (UniqueConstraint("program_id", "position"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    program_id: Mapped[int] = mapped_column(ForeignKey("programs.id"), index=True)
    position: Mapped[int] = mapped_column(Integer)
    exercise: Mapped[str] = mapped_column(String(64))
    mode: Mapped[str] = mapped_column(String(32))
    parameters: Mapped[dict[str, Any]]
    """The exercise's Parameters fields as prescribed (the others take their defaults)."""
    progression: Mapped[dict[str, Any]]
    """``{parameter: {"step": s, "max": m}}``: per completed session of the program by the
    patient, ``step`` added to the parameter, never past ``max``."""

    program: Mapped[Program] = relationship(back_populates="exercises")


class SessionRecord(Base):
    """A therapy session: who ran which program for which patient, when, with what."""

    __tablename__ = "sessions"

    id: Mapped[int] = mapped_column(primary_key=True)
    patient_id: Mapped[int] = mapped_column(ForeignKey("patients.id"), index=True)
    program_id: Mapped[int] = mapped_column(ForeignKey("programs.id"), index=True)
    operator: Mapped[str] = mapped_column(String(32))
    started_at: Mapped[datetime] = mapped_column(default=utc_now)
    ended_at: Mapped[datetime | None]
    status: Mapped[str] = mapped_column(String(16))
    """``running``, ``completed``, ``stopped``, ``refused`` (before motion: the program does
    not fit the patient, or an exercise's checks refused it), ``fault`` or ``aborted``."""
    settings: Mapped[dict[str, Any]]
    """The robot, seed, realtime, the program as run, the software, the runner's pid."""
    folder: Mapped[str] = mapped_column(String(255))
    """Relative to the database's ``data_dir``; one sub-folder per exercise."""
    notes: Mapped[str] = mapped_column(Text, default="")
    stop_reason: Mapped[str | None] = mapped_column(Text)

    patient: Mapped[PatientRecord] = relationship()
    program: Mapped[Program] = relationship()
    exercises: Mapped[list[SessionExercise]] = relationship(
        back_populates="session", order_by="SessionExercise.position"
    )
    events: Mapped[list[SafetyEventRecord]] = relationship(
        back_populates="session", order_by="SafetyEventRecord.id"
    )


class SessionExercise(Base):
    """One exercise as run in a session: its parameters after progression, its results."""

    __tablename__ = "session_exercises"
    __table_args__ = (UniqueConstraint("session_id", "position"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id"), index=True)
    position: Mapped[int] = mapped_column(Integer)
    exercise: Mapped[str] = mapped_column(String(64))
    mode: Mapped[str] = mapped_column(String(32))
    parameters: Mapped[dict[str, Any]]
    folder: Mapped[str] = mapped_column(String(255))
    status: Mapped[str] = mapped_column(String(16))
    """The run's status (``completed``, ``stopped``, ``fault``) or ``refused`` (its checks
    refused it before motion)."""
    metrics: Mapped[dict[str, Any]]
    experiment: Mapped[dict[str, Any]]
    started_at: Mapped[datetime]
    ended_at: Mapped[datetime | None]

    session: Mapped[SessionRecord] = relationship(back_populates="exercises")


class SafetyEventRecord(Base):
    """A safety event of a session's exercise (``components/safety_events.py``)."""

    __tablename__ = "safety_events"

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id"), index=True)
    session_exercise_id: Mapped[int | None] = mapped_column(ForeignKey("session_exercises.id"))
    time_s: Mapped[float] = mapped_column(Float)
    """On the run's clock, s from its start."""
    wall_time: Mapped[datetime]
    code: Mapped[str] = mapped_column(String(32))
    """The ``FaultCode``'s name."""
    reaction: Mapped[str] = mapped_column(String(16))
    """The ``Reaction``'s name."""
    stop_category: Mapped[int] = mapped_column(Integer)
    """0, 1 or 2 (IEC 60204-1); -1 for no stop."""
    message: Mapped[str] = mapped_column(Text)

    session: Mapped[SessionRecord] = relationship(back_populates="events")


class AuditEntry(Base):
    """Who did what, when, from where."""

    __tablename__ = "audit"

    id: Mapped[int] = mapped_column(primary_key=True)
    at: Mapped[datetime] = mapped_column(default=utc_now, index=True)
    username: Mapped[str] = mapped_column(String(32))
    action: Mapped[str] = mapped_column(String(64))
    target: Mapped[str] = mapped_column(String(255), default="")
    detail: Mapped[dict[str, Any] | None]
    remote: Mapped[str | None] = mapped_column(String(64))


class Setting(Base):
    """A deployment setting an engineer changes (``rehabpm.sessions.settings``)."""

    __tablename__ = "settings"

    key: Mapped[str] = mapped_column(String(128), primary_key=True)
    value: Mapped[Any] = mapped_column(JSON)
    updated_at: Mapped[datetime] = mapped_column(default=utc_now)
    updated_by: Mapped[str] = mapped_column(String(32))


class LoginEnd(StrEnum):
    """Why a console login ended (``ConsoleLogin.ended_reason``)."""

    LOGOUT = "logout"
    IDLE = "idle"
    """No request for the configured idle time (``idle_timeout_s``)."""
    LIFETIME = "lifetime"
    """Older than the configured lifetime (``session_lifetime_s``)."""
    PASSWORD_CHANGED = "password_changed"
    """The account's password was changed from another login."""


class ConsoleLogin(Base):
    """A login to the console: what its session cookie names (docs/console.md, "Security").

    Kept in the database so that every console process of the database sees it and a
    restart keeps it. The cookie holds a random login id; this table holds only its
    SHA-256 (a copy of the database gives no usable cookie).
    """

    __tablename__ = "console_logins"

    id: Mapped[int] = mapped_column(primary_key=True)
    token_sha256: Mapped[str] = mapped_column(String(64), unique=True)
    username: Mapped[str] = mapped_column(String(32), index=True)
    role: Mapped[str] = mapped_column(String(16))
    remote: Mapped[str | None] = mapped_column(String(64))
    created_at: Mapped[datetime] = mapped_column(default=utc_now)
    last_seen_at: Mapped[datetime] = mapped_column(default=utc_now)
    """The login's last request (written at most every few seconds), for the idle time."""
    must_change_password: Mapped[bool] = mapped_column(Boolean, default=False)
    """Logged in with a one-time password: nothing but changing it is allowed."""
    run_only: Mapped[bool] = mapped_column(Boolean, default=False)
    """Ended for everything but the run it started (the password was changed elsewhere
    while that run went on): it may watch and stop the run, then it ends."""
    ended_at: Mapped[datetime | None]
    ended_reason: Mapped[str | None] = mapped_column(String(32))
    """A :class:`LoginEnd`'s value."""


class ThrottleKind(StrEnum):
    """What a login throttle counts the failures of."""

    ACCOUNT = "account"
    ADDRESS = "address"


class LoginThrottle(Base):
    """The failed logins of one account name or one client address, and when the next
    attempt is allowed (``rehabpm.sessions.accounts``, docs/console.md's schedule)."""

    __tablename__ = "login_throttle"

    kind: Mapped[str] = mapped_column(String(16), primary_key=True)
    """A :class:`ThrottleKind`'s value."""
    name: Mapped[str] = mapped_column(String(64), primary_key=True)
    """The user name as typed (an account that exists or not) or the client's address."""
    failures: Mapped[int] = mapped_column(Integer, default=0)
    """Failed attempts since the last success, unlock or quiet hour."""
    last_failure_at: Mapped[datetime]
    blocked_until: Mapped[datetime | None]
    """No attempt is checked before this time (each is answered 429 at once)."""
    refused: Mapped[int] = mapped_column(Integer, default=0)
    """Attempts refused while blocked (audited once per block, counted here)."""
