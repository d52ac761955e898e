"""A session refused before motion has a status of its own, ``refused`` (was ``stopped``).

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-25

Data only: the status column is a string. A session that the runner ended because an
exercise was refused before motion was stored as ``stopped`` with the reason
``exercise K (NAME) refused: ...``; those become ``refused``. The downgrade turns every
``refused`` session back into ``stopped``.
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None

_sessions = sa.table("sessions", sa.column("status", sa.String), sa.column("stop_reason", sa.Text))


def upgrade() -> None:
    refused_before_motion = _sessions.c.stop_reason.like("exercise % refused:%")
    op.execute(
        _sessions.update()
        .where(_sessions.c.status == "stopped", refused_before_motion)
        .values(status="refused")
    )


def downgrade() -> None:
    op.execute(_sessions.update().where(_sessions.c.status == "refused").values(status="stopped"))
