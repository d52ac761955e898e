"""The audit log: who started, stopped or changed what, when, from where."""

from __future__ import annotations

from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from rehabpm.sessions.db import Database
from rehabpm.sessions.models import AuditEntry

__all__ = ["audit", "audit_entries", "record"]


def record(
    session: Session,
    username: str,
    action: str,
    target: str = "",
    detail: dict[str, Any] | None = None,
    remote: str | None = None,
) -> None:
    """Add an audit entry in an open SQLAlchemy ``session`` (committed with the change it
    records)."""
    session.add(AuditEntry(username=username, action=action, target=target, detail=detail,
                           remote=remote))  # fmt: skip


def audit(
    db: Database,
    username: str,
    action: str,
    target: str = "",
    detail: dict[str, Any] | None = None,
    remote: str | None = None,
) -> None:
    """Record that ``username`` did ``action`` (``"session.start"``, ...) to ``target``,
    with a JSON-able ``detail`` and the ``remote`` address it came from."""
    with db.session() as session:
        record(session, username, action, target, detail, remote)


def audit_entries(db: Database, *, limit: int = 200) -> list[AuditEntry]:
    """The last ``limit`` entries, newest first."""
    with db.session() as session:
        query = select(AuditEntry).order_by(AuditEntry.id.desc()).limit(limit)
        return list(session.scalars(query))
