"""Alembic's environment for the sessions' database (run by ``open_database``).

``open_database`` passes its connection in ``config.attributes["connection"]``;
``alembic -x url=... upgrade head`` (a developer's command line, with a
``script_location`` pointing here) works too.
"""

from __future__ import annotations

from alembic import context
from sqlalchemy import create_engine

from rehabpm.sessions.models import Base

config = context.config


def _run(connection) -> None:
    # Batch mode: SQLite alters a table by copying it, so later migrations stay portable.
    context.configure(
        connection=connection, target_metadata=Base.metadata, render_as_batch=True,
        compare_type=True,
    )  # fmt: skip
    with context.begin_transaction():
        context.run_migrations()


connection = config.attributes.get("connection")
if connection is not None:
    _run(connection)
else:
    url = context.get_x_argument(as_dictionary=True).get("url") or config.get_main_option(
        "sqlalchemy.url"
    )
    if not url:
        raise RuntimeError("no database: pass -x url=... or set sqlalchemy.url")
    engine = create_engine(url)
    try:
        with engine.begin() as connection:
            _run(connection)
    finally:
        engine.dispose()
