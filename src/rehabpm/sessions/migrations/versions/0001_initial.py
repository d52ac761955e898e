"""The first schema: accounts, patients, calibrations, programs, sessions, events, audit.

Revision ID: 0001
Revises:
Create Date: 2026-12-17

Written from the models of that day (``rehabpm.sessions.models``) with plain
SQLAlchemy types, so that the migration does not change when the models do:
times are ``DateTime(timezone=True)`` (the models' ``UTCDateTime`` is that
type on the database), structured values ``JSON``.
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None


def _time(name: str, *, nullable: bool = False) -> sa.Column:
    return sa.Column(name, sa.DateTime(timezone=True), nullable=nullable)


def _id() -> sa.Column:
    return sa.Column("id", sa.Integer(), nullable=False)


def _user(name: str, *, nullable: bool = False) -> sa.Column:
    return sa.Column(name, sa.String(length=32), nullable=nullable)


def _index(table: str, column: str) -> None:
    with op.batch_alter_table(table) as batch:
        batch.create_index(batch.f(f"ix_{table}_{column}"), [column], unique=False)


def upgrade() -> None:
    op.create_table(
        "accounts",
        _id(),
        sa.Column("username", sa.String(length=32), nullable=False),
        sa.Column("password_hash", sa.String(length=255), nullable=False),
        sa.Column("role", sa.String(length=16), nullable=False),
        _time("created_at"),
        sa.Column("must_change_password", sa.Boolean(), nullable=False),
        sa.Column("active", sa.Boolean(), nullable=False),
        sa.PrimaryKeyConstraint("id"),
        sa.UniqueConstraint("username"),
    )
    op.create_table(
        "audit",
        _id(),
        _time("at"),
        _user("username"),
        sa.Column("action", sa.String(length=64), nullable=False),
        sa.Column("target", sa.String(length=255), nullable=False),
        sa.Column("detail", sa.JSON(), nullable=True),
        sa.Column("remote", sa.String(length=64), nullable=True),
        sa.PrimaryKeyConstraint("id"),
    )
    _index("audit", "at")
    op.create_table(
        "patients",
        _id(),
        sa.Column("code", sa.String(length=16), nullable=False),
        sa.Column("base", sa.String(length=64), nullable=False),
        sa.Column("patient_toml", sa.Text(), nullable=False),
        sa.Column("body_mass_kg", sa.Float(), nullable=False),
        sa.Column("height_m", sa.Float(), nullable=False),
        sa.Column("sex", sa.String(length=8), nullable=False),
        sa.Column("consent", sa.Boolean(), nullable=False),
        _time("consent_at"),
        _user("consent_by"),
        _time("created_at"),
        _user("created_by"),
        sa.Column("notes", sa.Text(), nullable=False),
        sa.PrimaryKeyConstraint("id"),
        sa.UniqueConstraint("code"),
    )
    op.create_table(
        "programs",
        _id(),
        sa.Column("name", sa.String(length=64), nullable=False),
        sa.Column("description", sa.Text(), nullable=False),
        sa.Column("robot", sa.String(length=64), nullable=False),
        _time("created_at"),
        _user("created_by"),
        sa.PrimaryKeyConstraint("id"),
        sa.UniqueConstraint("name"),
    )
    op.create_table(
        "settings",
        sa.Column("key", sa.String(length=128), nullable=False),
        sa.Column("value", sa.JSON(), nullable=False),
        _time("updated_at"),
        _user("updated_by"),
        sa.PrimaryKeyConstraint("key"),
    )
    op.create_table(
        "program_exercises",
        _id(),
        sa.Column("program_id", sa.Integer(), nullable=False),
        sa.Column("position", sa.Integer(), nullable=False),
        sa.Column("exercise", sa.String(length=64), nullable=False),
        sa.Column("mode", sa.String(length=32), nullable=False),
        sa.Column("parameters", sa.JSON(), nullable=False),
        sa.Column("progression", sa.JSON(), nullable=False),
        sa.ForeignKeyConstraint(["program_id"], ["programs.id"]),
        sa.PrimaryKeyConstraint("id"),
        sa.UniqueConstraint("program_id", "position"),
    )
    _index("program_exercises", "program_id")
    op.create_table(
        "rom_calibrations",
        _id(),
        sa.Column("patient_id", sa.Integer(), nullable=False),
        _time("created_at"),
        _user("created_by"),
        sa.Column("folder", sa.String(length=255), nullable=False),
        sa.Column("measured_min_deg", sa.Float(), nullable=False),
        sa.Column("measured_max_deg", sa.Float(), nullable=False),
        sa.Column("accepted", sa.Boolean(), nullable=False),
        _time("accepted_at", nullable=True),
        _user("accepted_by", nullable=True),
        sa.Column("details", sa.JSON(), nullable=True),
        sa.ForeignKeyConstraint(["patient_id"], ["patients.id"]),
        sa.PrimaryKeyConstraint("id"),
    )
    _index("rom_calibrations", "patient_id")
    op.create_table(
        "sessions",
        _id(),
        sa.Column("patient_id", sa.Integer(), nullable=False),
        sa.Column("program_id", sa.Integer(), nullable=False),
        _user("operator"),
        _time("started_at"),
        _time("ended_at", nullable=True),
        sa.Column("status", sa.String(length=16), nullable=False),
        sa.Column("settings", sa.JSON(), nullable=False),
        sa.Column("folder", sa.String(length=255), nullable=False),
        sa.Column("notes", sa.Text(), nullable=False),
        sa.Column("stop_reason", sa.Text(), nullable=True),
        sa.ForeignKeyConstraint(["patient_id"], ["patients.id"]),
        sa.ForeignKeyConstraint(["program_id"], ["programs.id"]),
        sa.PrimaryKeyConstraint("id"),
    )
    _index("sessions", "patient_id")
    _index("sessions", "program_id")
    op.create_table(
        "session_exercises",
        _id(),
        sa.Column("session_id", sa.Integer(), nullable=False),
        sa.Column("position", sa.Integer(), nullable=False),
        sa.Column("exercise", sa.String(length=64), nullable=False),
        sa.Column("mode", sa.String(length=32), nullable=False),
        sa.Column("parameters", sa.JSON(), nullable=False),
        sa.Column("folder", sa.String(length=255), nullable=False),
        sa.Column("status", sa.String(length=16), nullable=False),
        sa.Column("metrics", sa.JSON(), nullable=False),
        sa.Column("experiment", sa.JSON(), nullable=False),
        _time("started_at"),
        _time("ended_at", nullable=True),
        sa.ForeignKeyConstraint(["session_id"], ["sessions.id"]),
        sa.PrimaryKeyConstraint("id"),
        sa.UniqueConstraint("session_id", "position"),
    )
    _index("session_exercises", "session_id")
    op.create_table(
        "safety_events",
        _id(),
        sa.Column("session_id", sa.Integer(), nullable=False),
        sa.Column("session_exercise_id", sa.Integer(), nullable=True),
        sa.Column("time_s", sa.Float(), nullable=False),
        _time("wall_time"),
        sa.Column("code", sa.String(length=32), nullable=False),
        sa.Column("reaction", sa.String(length=16), nullable=False),
        sa.Column("stop_category", sa.Integer(), nullable=False),
        sa.Column("message", sa.Text(), nullable=False),
        sa.ForeignKeyConstraint(["session_exercise_id"], ["session_exercises.id"]),
        sa.ForeignKeyConstraint(["session_id"], ["sessions.id"]),
        sa.PrimaryKeyConstraint("id"),
    )
    _index("safety_events", "session_id")


def downgrade() -> None:
    for table in (
        "safety_events", "session_exercises", "sessions", "rom_calibrations",
        "program_exercises", "settings", "programs", "patients", "audit", "accounts",
    ):  # fmt: skip
        op.drop_table(table)  # their indexes go with them
