"""``rehabpm console``: the operator console in the browser (docs/console.md).

The first start on a database without accounts (or ``--init``, which does not
serve) creates the schema, the engineer account and the bundled programs, and
prints the engineer's one-time password once. Serving beyond the loopback needs
a configuration file with ``allow_remote = true`` and a TLS certificate and key.
The database, its WAL and the data folder (runs, reports) are made readable by
their owner only, and so is everything the console and its runners write.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from rehabpm.cli.format import EXIT_ERROR, errors_to_exit, print_error, stdout

__all__ = ["WS_MAX_BYTES", "console", "register"]

WS_MAX_BYTES = 4096
"""The largest WebSocket message the console's server takes (uvicorn's default: 16 MiB)."""


def _print_account(created: tuple[str, str] | None) -> None:
    if created is None:
        stdout.print("accounts exist already: log in with one of them")
        return
    username, password = created
    # One value a line, so that a script (or a test) reads them back.
    stdout.print("created the engineer account; its one-time password is shown only now:")
    stdout.print(f"  username: {username}", markup=False, highlight=False, soft_wrap=True)
    stdout.print(f"  password: {password}", markup=False, highlight=False, soft_wrap=True)


def console(
    db: Annotated[
        str | None,
        typer.Option(
            "--db",
            metavar="PATH",
            help="SQLite file or SQLAlchemy URL. Default: "
            "$REHABPM_DB, else the user's data folder.",
            show_default=False,
        ),
    ] = None,
    host: Annotated[
        str | None,
        typer.Option(
            "--host",
            help="Address to listen on. Default: 127.0.0.1 (or the config's).",
            show_default=False,
        ),
    ] = None,
    port: Annotated[
        int | None,
        typer.Option(
            "--port",
            help="Port. Default: 8080 (or the config's).",
            show_default=False,
            min=1,
            max=65535,
        ),
    ] = None,
    config: Annotated[
        Path | None,
        typer.Option(
            "--config",
            metavar="FILE",
            help="TOML: host, port, allow_remote, [tls] certfile and keyfile, session_lifetime_s, "
            "idle_timeout_s.",
            show_default=False,
        ),
    ] = None,
    init: Annotated[
        bool,
        typer.Option(
            "--init",
            help="Create the database and the engineer account, "
            "print its one-time password, do not serve.",
        ),
    ] = False,
) -> None:
    """Serve the console: patients, programs, calibration, sessions on the twin, live 3D view,
    plots and the stop button, in the browser."""  # fmt: skip
    import os

    from rehabpm.console.config import ConsoleConfigError, check_binding, load_config
    from rehabpm.console.security import OWNER_ONLY_UMASK, owner_only
    from rehabpm.sessions.accounts import initialise
    from rehabpm.sessions.db import DatabaseError, SessionsError, open_database

    with errors_to_exit(ConsoleConfigError, DatabaseError, SessionsError):
        settings = load_config(config)
        host = host or settings.host
        port = port or settings.port
        if not init:
            check_binding(host, settings)  # before anything is created or printed
        # Before the database is made: its file and WAL are created for their owner only.
        umask = os.umask(OWNER_ONLY_UMASK)
        try:
            database = open_database(db or os.environ.get("REHABPM_DB"))
            owner_only(database)  # an older database, and folders made before this rule
            created = initialise(database)
        finally:
            if init:  # the serving process keeps it (its runners inherit it)
                os.umask(umask)
    if init:
        stdout.print(f"database: {database.url}", markup=False, highlight=False, soft_wrap=True)
        _print_account(created)
        database.close()
        return
    if created is not None:
        _print_account(created)
    _serve(database, settings, host, port)


def _serve(database, settings, host: str, port: int) -> None:
    import uvicorn

    from rehabpm.console.app import create_app
    from rehabpm.sessions.runner import recover_sessions

    recovered = recover_sessions(database)
    if recovered:
        stdout.print(f"sessions left running by a runner that is gone, now aborted: {recovered}")
    app = create_app(database, config=settings)
    scheme = "https" if settings.secure else "http"
    shown = f"[{host}]" if ":" in host else host
    stdout.print(f"rehabpm console: {scheme}://{shown}:{port}/  (database {database.url})",
                 markup=False, highlight=False, soft_wrap=True)  # fmt: skip
    tls = {}
    if settings.tls is not None:
        tls = {"ssl_certfile": str(settings.tls.certfile), "ssl_keyfile": str(settings.tls.keyfile)}
    try:
        # A live feed stays open: shutting down waits for it 3 s at most; then the app's
        # shutdown stops a run that goes (category 1) before the heartbeat ends.
        # A page's live-feed message is a few bytes ({"patient": CODE}): 4 KiB bounds one.
        uvicorn.run(app, host=host, port=port, log_level="warning", ws="websockets-sansio",
                    timeout_graceful_shutdown=3, ws_max_size=WS_MAX_BYTES, **tls)  # fmt: skip
    except OSError as exc:  # the port is taken, the address not ours
        print_error(f"{host}:{port}: {exc.strerror or exc}")
        raise typer.Exit(EXIT_ERROR) from None
    finally:
        database.close()


def register(app: typer.Typer) -> None:
    """Add ``rehabpm console`` to ``app``."""
    app.command("console")(console)
