"""The console's logins and the login throttle live in the database.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-29

``console_logins``: one row per login (the SHA-256 of its cookie's random id, never
the id), so that a restart keeps the logins and every console process of the database
sees a logout, an idle time or a password change. ``login_throttle``: the failed
logins per account name and per client address and when the next attempt is allowed
(docs/console.md, "Security"). Plain SQLAlchemy types, as in ``0001``.
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None


def _time(name: str, *, nullable: bool = False) -> sa.Column:
    return sa.Column(name, sa.DateTime(timezone=True), nullable=nullable)


def upgrade() -> None:
    op.create_table(
        "console_logins",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("token_sha256", sa.String(length=64), nullable=False),
        sa.Column("username", sa.String(length=32), nullable=False),
        sa.Column("role", sa.String(length=16), nullable=False),
        sa.Column("remote", sa.String(length=64), nullable=True),
        _time("created_at"),
        _time("last_seen_at"),
        sa.Column("must_change_password", sa.Boolean(), nullable=False),
        sa.Column("run_only", sa.Boolean(), nullable=False),
        _time("ended_at", nullable=True),
        sa.Column("ended_reason", sa.String(length=32), nullable=True),
        sa.PrimaryKeyConstraint("id"),
        sa.UniqueConstraint("token_sha256"),
    )
    with op.batch_alter_table("console_logins") as batch:
        batch.create_index(batch.f("ix_console_logins_username"), ["username"], unique=False)
    op.create_table(
        "login_throttle",
        sa.Column("kind", sa.String(length=16), nullable=False),
        sa.Column("name", sa.String(length=64), nullable=False),
        sa.Column("failures", sa.Integer(), nullable=False),
        _time("last_failure_at"),
        _time("blocked_until", nullable=True),
        sa.Column("refused", sa.Integer(), nullable=False),
        sa.PrimaryKeyConstraint("kind", "name"),
    )


def downgrade() -> None:
    op.drop_table("login_throttle")
    op.drop_table("console_logins")  # its index goes with it
