"""The sessions' database: where it is, opening it, its migrations (docs/sessions.md).

Any SQLAlchemy URL works; a path is a SQLite file (the embedded default,
:func:`default_database_path`), ``postgresql+psycopg://user@host/rehabpm`` a
clinic's server. :func:`open_database` runs the Alembic migrations shipped
in ``migrations/`` to their head, so a new database gets the schema and an
old one is upgraded; no ``alembic.ini`` is involved.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path

import platformdirs
from alembic import command
from alembic.config import Config
from sqlalchemy import Engine, create_engine, event, inspect
from sqlalchemy.engine import make_url
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker

__all__ = [
    "MIGRATIONS",
    "Database",
    "DatabaseError",
    "SessionsError",
    "database_url",
    "default_database_path",
    "open_database",
]

MIGRATIONS = Path(__file__).resolve().parent / "migrations"
"""Alembic's script location (``env.py``, ``versions/``), inside the package."""

SQLITE_BUSY_TIMEOUT_MS = 5000
"""How long a SQLite writer waits for the other process's lock (the console and its runner
both write), ms."""


class DatabaseError(RuntimeError):
    """The database cannot be opened or has no rehabpm schema; the message says which."""


class SessionsError(ValueError):
    """Bad input to the sessions' API (an unknown or duplicate code, an invalid program, a
    role that may not do it, ...); the message names the field."""


def default_database_path() -> Path:
    """``<user data dir>/rehabpm/rehabpm.db`` (platformdirs; ``~/.local/share`` on Linux)."""
    return platformdirs.user_data_path("rehabpm") / "rehabpm.db"


def database_url(db: str | Path | None) -> str:
    """The SQLAlchemy URL of ``db``: a URL (it contains ``://``) as given, a path as
    ``sqlite:///<absolute path>``, ``None`` as the default path's."""
    if db is None:
        db = default_database_path()
    text = str(db)
    if "://" in text:
        return text
    return f"sqlite:///{Path(text).expanduser().resolve()}"


class Database:
    """An open database: its URL, engine, the folder of its sessions' files, its sessions.

    Attributes:
        url: the SQLAlchemy URL (a password in it is not printed by ``repr``).
        engine: the SQLAlchemy engine.
        data_dir: where the calibrations' and sessions' folders go: beside a SQLite
            file, ``<stem>_data/``; for a server, ``<user data dir>/rehabpm/sessions_data``.
    """

    def __init__(self, url: str, engine: Engine, data_dir: Path) -> None:
        self.url = url
        self.engine = engine
        self.data_dir = data_dir
        self._sessions = sessionmaker(engine, expire_on_commit=False)

    @contextlib.contextmanager
    def session(self) -> Iterator[Session]:
        """A SQLAlchemy session that commits when the block ends and rolls back on an error.

        Objects read in it stay readable after it (they are not expired at commit).
        """
        with self._sessions() as session:
            try:
                yield session
                session.commit()
            except BaseException:
                session.rollback()
                raise

    def path_of(self, folder: str) -> Path:
        """The absolute path of a folder stored relative to :attr:`data_dir`."""
        return self.data_dir / folder

    def new_folder(self, stem: str) -> str:
        """Make a new, empty folder ``data_dir/stem`` (``stem-2``, ``-3``, ... if it exists:
        e.g. the files of an older database of the same name); returns it relative."""
        for k in range(1, 1000):
            relative = stem if k == 1 else f"{stem}-{k}"
            try:
                (self.data_dir / relative).mkdir(parents=True)
            except FileExistsError:
                continue
            return relative
        raise DatabaseError(f"{self.data_dir / stem}: 999 folders of that name exist")

    def close(self) -> None:
        """Close every pooled connection (the database can then be opened again or deleted)."""
        self.engine.dispose()

    def __enter__(self) -> Database:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Database({make_url(self.url)!r}, data_dir={str(self.data_dir)!r})"


def _sqlite_pragmas(dbapi_connection, _record) -> None:
    # Foreign keys are off by default in SQLite; WAL lets the console read while the
    # runner writes; the busy timeout makes a writer wait instead of failing at once.
    cursor = dbapi_connection.cursor()
    cursor.execute("PRAGMA foreign_keys=ON")
    cursor.execute("PRAGMA journal_mode=WAL")
    cursor.execute(f"PRAGMA busy_timeout={SQLITE_BUSY_TIMEOUT_MS}")
    cursor.close()


def _has_schema(engine: Engine) -> bool:
    return "alembic_version" in inspect(engine).get_table_names()


def _upgrade(engine: Engine) -> None:
    config = Config()
    config.set_main_option("script_location", str(MIGRATIONS))
    with engine.begin() as connection:
        config.attributes["connection"] = connection
        command.upgrade(config, "head")


def open_database(
    db: str | Path | None = None, *, create: bool = True, data_dir: str | Path | None = None
) -> Database:
    """Open (and, with ``create``, make) the database ``db`` and migrate it to the head.

    ``db``: a path (SQLite), a SQLAlchemy URL, or ``None`` for
    :func:`default_database_path`. The parent folder of a SQLite file is made.
    ``data_dir`` overrides where the sessions' files go (:class:`Database`).
    SQLite connections have foreign keys on, the WAL journal and a 5 s busy timeout.

    Raises:
        DatabaseError: with ``create=False``, the database does not exist or has no rehabpm
            schema; or it cannot be reached, or its migration failed.
    """
    url = database_url(db)
    parsed = make_url(url)
    sqlite = parsed.get_backend_name() == "sqlite"
    in_file = sqlite and parsed.database not in (None, "", ":memory:")
    path = Path(parsed.database) if in_file else None
    if path is not None:
        if not create and not path.is_file():
            raise DatabaseError(f"{path}: no such database (open it with create to make one)")
        path.parent.mkdir(parents=True, exist_ok=True)
    engine = create_engine(url)
    if sqlite:
        event.listen(engine, "connect", _sqlite_pragmas)
    try:
        if not create and not _has_schema(engine):
            raise DatabaseError(
                f"{path or parsed.render_as_string(hide_password=True)}: not a rehabpm database "
                "(no schema; open it with create, or 'rehabpm console --init', to make one)"
            )
        _upgrade(engine)
    except DatabaseError:
        engine.dispose()
        raise
    except SQLAlchemyError as exc:
        engine.dispose()
        where = path or parsed.render_as_string(hide_password=True)
        raise DatabaseError(f"{where}: cannot open the database ({exc.__class__.__name__}: "
                            f"{str(exc).splitlines()[0]})") from exc  # fmt: skip
    if data_dir is not None:
        folder = Path(data_dir)
    elif path is not None:
        folder = path.with_name(f"{path.stem}_data")
    else:
        folder = platformdirs.user_data_path("rehabpm") / "sessions_data"
    return Database(url, engine, folder)
