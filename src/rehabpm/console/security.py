"""Who may use the console, and how a request proves it (docs/console.md, "Security").

- **Logins.** The login form checks the user name and password against the
  database's accounts (argon2 hashes, :mod:`rehabpm.sessions.accounts`), after the
  login throttle (``accounts.login_blocked``). A login is a random id in the browser's
  session cookie (signed: Starlette's ``SessionMiddleware``, itsdangerous;
  ``HttpOnly``, ``SameSite=Strict``, ``Secure`` under TLS) and a row of the database's
  ``console_logins`` holding its SHA-256 (:class:`LoginRegistry`): a logout, an idle
  time or a password change ends it on the server for every console process of the
  database, and a restart keeps it. A login ends after ``idle_timeout_s`` without a
  request (the live feed's frames are not requests) or ``session_lifetime_s`` after it
  began, except while the run it started goes on.
- **Every route but the login page is closed** to a request without a login
  (:class:`AccessGuard`, an ASGI middleware in front of every route, static files
  included): an API or WebSocket request gets 401, a page a redirect to ``/login``,
  never data. A login made with a one-time password may only change it (every other
  request: 403, or a page's redirect to ``/password``). A login ended by a password
  change made elsewhere while its run goes on keeps the run's controls, its pages and
  the live feed, and nothing else, until that run ends.
- **CSRF.** Each browser session holds a random token (made when the login page is
  first shown, replaced at login). A request that changes state (POST, PUT, PATCH,
  DELETE) must carry it: the ``X-CSRF-Token`` header (the page's JavaScript) or the
  ``csrf_token`` field of a form (the login and logout forms); otherwise 403. Such a
  request, and every WebSocket, must also come from the console's own origin when
  the browser says where it comes from (``Origin``).
- **Limits** (:class:`BodyLimit`): a body of more than :data:`MAX_BODY_BYTES` gets 413
  before it is parsed, a JSON body nested deeper than :data:`MAX_JSON_DEPTH` 400.
- **Headers** (:class:`SecurityHeaders`): every answer, an error's and a server
  error's included, carries the Content-Security-Policy and the other headers.
- **Roles.** ``therapist``: patients, programs, calibration, sessions.
  ``engineer``: also the robot's and deployment's settings and the accounts
  (:func:`require_role`).
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import os
import re
import secrets
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from datetime import datetime, timedelta
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

from sqlalchemy import select, update
from starlette.concurrency import run_in_threadpool
from starlette.requests import HTTPConnection
from starlette.responses import JSONResponse, RedirectResponse, Response
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from rehabpm.sessions.accounts import ENGINEER, ROLES, THERAPIST, has_role
from rehabpm.sessions.db import Database
from rehabpm.sessions.models import ConsoleLogin, LoginEnd, utc_now

__all__ = [
    "CONTENT_SECURITY_POLICY",
    "CSRF_FIELD",
    "CSRF_HEADER",
    "ENGINEER",
    "MAX_BODY_BYTES",
    "MAX_JSON_DEPTH",
    "PUBLIC_ROUTES",
    "ROLES",
    "THERAPIST",
    "AccessGuard",
    "AttemptGate",
    "BodyLimit",
    "Login",
    "LoginRegistry",
    "SecurityHeaders",
    "csrf_token",
    "json_depth",
    "owner_only",
    "require_role",
    "session_secret",
]

CSRF_HEADER = "X-CSRF-Token"
CSRF_FIELD = "csrf_token"

PUBLIC_ROUTES = frozenset({("GET", "/login"), ("HEAD", "/login"), ("POST", "/login")})
"""What a request without a login may reach."""
PASSWORD_PAGE = "/password"
ONE_TIME_ROUTES = frozenset({
    ("GET", PASSWORD_PAGE), ("HEAD", PASSWORD_PAGE), ("POST", "/api/account/password"),
    ("GET", "/api/me"), ("POST", "/logout"),
})  # fmt: skip
"""What a login made with a one-time password may reach (and the static files)."""
RUN_CONTROLS = frozenset(
    ("POST", f"/api/run/{name}") for name in ("pause", "resume", "stop", "estop")
)
"""The run's controls: a login that keeps only its run may use them."""
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})

MAX_BODY_BYTES = 64 * 1024
"""A request body larger than this gets 413 before it is parsed. The console's largest
legitimate bodies are a program (a few kB: its description is at most 2000 characters,
at most 20 exercises) and a session's notes (4000 characters, at most 24 kB as escaped
JSON)."""
MAX_JSON_DEPTH = 32
"""A JSON body nested deeper than this gets 400 (a program, the deepest, nests 5 levels;
Python's parser raised RecursionError, a 500, on some thousands)."""

SECRET_FILE = "console_secret"
CACHE_S = 1.0
"""How long a login read from the database is trusted before it is read again, s: a
logout or a password change in another console process takes effect within this."""
TOUCH_WRITE_S = 10.0
"""A login's last request is written to the database at most this often, s (the idle
time other processes and a restart see is this much late at most)."""
PURGE_AFTER = timedelta(days=7)
"""Ended logins are kept this long (the login page says why one ended), then deleted."""

CONTENT_SECURITY_POLICY = (
    "default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; "
    "img-src 'self' data:; connect-src 'self'; frame-ancestors 'none'; base-uri 'none'; "
    "form-action 'self'"
)
"""Nothing from elsewhere, no inline script (the page's data comes as JSON elements);
inline styles and ``data:`` images for the session reports' figures."""

SECURITY_HEADERS = (
    (b"content-security-policy", CONTENT_SECURITY_POLICY.encode()),
    (b"x-content-type-options", b"nosniff"),
    (b"x-frame-options", b"DENY"),
    # Not no-referrer: with it a browser sends "Origin: null" on a form's POST, which the
    # CSRF guard refuses.
    (b"referrer-policy", b"same-origin"),
    (b"cache-control", b"no-store"),
)


def session_secret(folder: Path) -> str:
    """The key that signs the console's cookies, made once in ``folder / console_secret``.

    The file is created with mode 0600 (its owner only); a later start reads it,
    so a restart keeps the browsers' cookies valid (and their logins: they live in the
    database, :class:`LoginRegistry`).

    Raises:
        OSError: the folder cannot be created or the file read.
        ValueError: the file exists but holds no usable key.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True, mode=0o700)
    path = folder / SECRET_FILE
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        key = path.read_text(encoding="ascii").strip()
        if len(key) < 32:
            raise ValueError(f"{path}: not a console key (delete it to make a new one)") from None
        return key
    key = secrets.token_urlsafe(48)
    with os.fdopen(fd, "w", encoding="ascii") as out:
        out.write(key + "\n")
    return key


OWNER_ONLY_UMASK = 0o077
"""The console's processes (and so its runners) make files and folders for their owner
only: the database (password hashes, patients), its WAL, the run folders, the reports."""


def owner_only(db: Database) -> list[Path]:
    """Make what ``db`` keeps readable by its owner only; returns the paths changed.

    A SQLite file and its ``-wal``, ``-shm`` and ``-journal`` become 0600 (SQLite gives a
    new WAL the database file's mode), the data folder (sessions, calibrations, the
    console's runs and reports) and everything in it lose their group and other bits.
    A server database (PostgreSQL) keeps its own access rules: only the folder is changed.
    New files of this process and its children are owner-only too (umask 077).
    """
    from sqlalchemy.engine import make_url

    os.umask(OWNER_ONLY_UMASK)
    changed = []

    def restrict(path: Path) -> None:
        try:
            mode = path.lstat().st_mode
        except FileNotFoundError:
            return
        if not path.is_symlink() and mode & 0o077:
            os.chmod(path, mode & 0o700)
            changed.append(path)

    url = make_url(db.url)
    if url.get_backend_name() == "sqlite" and url.database not in (None, "", ":memory:"):
        base = Path(url.database)
        for suffix in ("", "-wal", "-shm", "-journal"):
            restrict(base.with_name(base.name + suffix))
    data = Path(db.data_dir)
    data.mkdir(parents=True, exist_ok=True, mode=0o700)
    restrict(data)
    for folder, names, files in os.walk(data):
        for name in (*names, *files):
            restrict(Path(folder) / name)
    return changed


def csrf_token(session: dict) -> str:
    """The CSRF token of a browser session, made if it has none."""
    token = session.get("csrf")
    if not token:
        token = secrets.token_urlsafe(32)
        session["csrf"] = token
    return token


# --------------------------------------------------------------------------- #
# Logins
# --------------------------------------------------------------------------- #


@dataclass(frozen=True)
class Login:
    """One logged-in browser: who, with which role, what it may still do."""

    sid: str
    username: str
    role: str
    created_at: datetime
    must_change_password: bool = False
    """Logged in with a one-time password: it may only change it."""
    run_only: bool = False
    """Ended by a password change while its run goes on: it keeps only that run."""

    @property
    def is_engineer(self) -> bool:
        return self.role == ENGINEER


@dataclass
class _Entry:
    """A login as this process knows it: the row's id, the value, its last request."""

    row_id: int
    login: Login
    last_seen_at: datetime
    written_at: datetime
    """The ``last_seen_at`` the database holds."""
    read_monotonic_s: float
    ended: LoginEnd | None = None
    end_written: bool = False
    """The database holds the end (``ended_at``); until it does, only :meth:`LoginRegistry.get`
    may answer for this login, and it writes the end first."""


_STALE = object()
_SID = re.compile(r"^[A-Za-z0-9_-]{20,100}$")


def _digest(sid: str) -> str:
    return hashlib.sha256(sid.encode("ascii")).hexdigest()


class LoginRegistry:
    """The console's logins, kept in the database's ``console_logins`` (module docstring).

    Args:
        db: the console's database.
        idle_s: a login ends after this long without a request, s.
        lifetime_s: and this long after it began, s.
        clock: the present time (UTC, aware): tests move it on.

    :attr:`run_holder` (set by the application) names the login whose run goes on: it
    neither idles out nor reaches its lifetime, and the run counts as its activity.
    Reads go to the database at most every :data:`CACHE_S` per login, and the last request
    is written at most every :data:`TOUCH_WRITE_S`; :meth:`cached` never touches the
    database (the event loop's fast path), :meth:`get` may (call it from a thread).
    Thread-safe.
    """

    def __init__(
        self,
        db: Database,
        *,
        idle_s: float,
        lifetime_s: float,
        clock: Callable[[], datetime] = utc_now,
    ) -> None:
        self.db = db
        self.idle = timedelta(seconds=float(idle_s))
        self.lifetime = timedelta(seconds=float(lifetime_s))
        self.clock = clock
        self.run_holder: Callable[[], str | None] = lambda: None
        self._cache: dict[str, _Entry] = {}
        self._lock = threading.Lock()

    # -- opening and ending ------------------------------------------------------------

    def open(
        self, username: str, role: str, *, must_change_password: bool, remote: str | None
    ) -> Login:
        """A new login for an account that has just proved its password."""
        if role not in ROLES:
            raise ValueError(f"role: expected one of {', '.join(ROLES)}, got {role!r}")
        sid = secrets.token_urlsafe(32)
        now = self.clock()
        with self.db.session() as session:
            session.execute(  # the ended logins of last week are of no more use
                ConsoleLogin.__table__.delete().where(
                    ConsoleLogin.ended_at.is_not(None), ConsoleLogin.ended_at < now - PURGE_AFTER
                )
            )
            row = ConsoleLogin(
                token_sha256=_digest(sid), username=username, role=role,
                remote=(remote or "")[:64] or None, created_at=now, last_seen_at=now,
                must_change_password=must_change_password, run_only=False,
            )  # fmt: skip
            session.add(row)
            session.flush()
            row_id = row.id
        login = Login(sid, username, role, now, must_change_password=must_change_password)
        with self._lock:
            self._cache[sid] = _Entry(row_id, login, now, now, time.monotonic())
        return login

    def close(self, sid: object, reason: LoginEnd = LoginEnd.LOGOUT) -> None:
        """End the login ``sid`` (nothing if there is none)."""
        if not isinstance(sid, str) or not _SID.match(sid):
            return
        now = self.clock()
        with self.db.session() as session:
            session.execute(
                update(ConsoleLogin)
                .where(ConsoleLogin.token_sha256 == _digest(sid), ConsoleLogin.ended_at.is_(None))
                .values(ended_at=now, ended_reason=reason.value)
            )
        with self._lock:
            entry = self._cache.get(sid)
            if entry is not None:
                entry.ended = entry.ended or reason
                entry.end_written = True

    def close_user(
        self, username: str, *, reason: LoginEnd, keep: str | None = None
    ) -> tuple[int, int]:
        """End every login of ``username`` but ``keep`` (its password was changed there);
        returns ``(ended, kept for their run)``.

        The login whose run goes on (:attr:`run_holder`) is not ended but keeps only that
        run (``run_only``): its therapist can still watch and stop it.
        """
        holder = self.run_holder()
        spared = None if holder is None or holder == keep else _digest(holder)
        kept_digest = None if keep is None else _digest(keep)
        now = self.clock()
        with self.db.session() as session:
            rows = session.scalars(
                select(ConsoleLogin).where(
                    ConsoleLogin.username == username, ConsoleLogin.ended_at.is_(None)
                )
            ).all()
            ended = kept = 0
            for row in rows:
                if row.token_sha256 == kept_digest:
                    continue
                if row.token_sha256 == spared:
                    row.run_only = True
                    kept += 1
                else:
                    row.ended_at, row.ended_reason = now, reason.value
                    ended += 1
        with self._lock:
            for sid, entry in self._cache.items():
                if entry.login.username != username or sid == keep:
                    continue
                if holder == sid:
                    entry.login = replace(entry.login, run_only=True)
                else:
                    entry.ended = entry.ended or reason
                    entry.end_written = True
        return ended, kept

    def password_changed(self, sid: str) -> None:
        """The login ``sid`` has changed its one-time password: it may do everything."""
        with self.db.session() as session:
            session.execute(
                update(ConsoleLogin)
                .where(ConsoleLogin.token_sha256 == _digest(sid))
                .values(must_change_password=False)
            )
        with self._lock:
            entry = self._cache.get(sid)
            if entry is not None:
                entry.login = replace(entry.login, must_change_password=False)

    # -- looking up ----------------------------------------------------------------------

    def cached(self, sid: object, *, stale_ok: bool = False) -> Login | object | None:
        """The login ``sid`` from memory, never from the database: a :class:`Login`, None
        (no such login, or it ended), or ``_STALE`` (ask :meth:`get`). ``stale_ok``: a
        login read longer than :data:`CACHE_S` ago is still taken (the stop button must
        not wait for the database)."""
        if not isinstance(sid, str) or not _SID.match(sid):
            return None
        with self._lock:
            entry = self._cache.get(sid)
            if entry is None:
                return _STALE
            if not stale_ok and time.monotonic() - entry.read_monotonic_s > CACHE_S:
                return _STALE
            login = self._judge(sid, entry)
            if login is None and not entry.end_written:
                # It ends now (idle, lifetime, its run over) and the database does not say
                # so yet: get() writes that down first, so that a password change, another
                # process or a restart never takes it for a live login.
                return _STALE
            return login

    def get(self, sid: object) -> Login | None:
        """The login ``sid`` if it exists and has not ended (idle, lifetime, logout,
        password change); may read and write the database."""
        found = self.cached(sid)
        if found is not _STALE:
            return found  # type: ignore[return-value]
        assert isinstance(sid, str)
        with self.db.session() as session:
            row = session.scalar(
                select(ConsoleLogin).where(ConsoleLogin.token_sha256 == _digest(sid))
            )
            if row is None:
                with self._lock:
                    self._cache.pop(sid, None)
                return None
            with self._lock:
                entry = self._cache.get(sid)
                last_seen = row.last_seen_at
                if entry is not None and entry.last_seen_at > last_seen:
                    last_seen = entry.last_seen_at
                login = Login(
                    sid, row.username, row.role, row.created_at,
                    must_change_password=row.must_change_password, run_only=row.run_only,
                )  # fmt: skip
                ended = LoginEnd(row.ended_reason) if row.ended_at is not None else None
                if entry is not None and entry.ended is not None:
                    ended = ended or entry.ended
                entry = _Entry(row.id, login, last_seen, row.last_seen_at, time.monotonic(), ended,
                               end_written=row.ended_at is not None)  # fmt: skip
                self._cache[sid] = entry
                result = self._judge(sid, entry)
                ending = entry.ended if result is None and row.ended_at is None else None
                write_seen = (
                    result is not None and entry.last_seen_at - entry.written_at
                    >= timedelta(seconds=TOUCH_WRITE_S)
                )  # fmt: skip
            if ending is not None:
                row.ended_at, row.ended_reason = self.clock(), ending.value
                entry.end_written = True
            elif write_seen:
                row.last_seen_at = entry.last_seen_at
                entry.written_at = entry.last_seen_at
        return result

    def touch(self, login: Login) -> None:
        """``login`` made a request now (in memory; :meth:`get` writes it later)."""
        with self._lock:
            entry = self._cache.get(login.sid)
            if entry is not None:
                entry.last_seen_at = max(entry.last_seen_at, self.clock())

    def ended(self, sid: object) -> LoginEnd | None:
        """Why the login ``sid`` ended (None: it did not, or there is no such login)."""
        if not isinstance(sid, str) or not _SID.match(sid):
            return None
        if self.get(sid) is not None:
            return None
        with self._lock:
            entry = self._cache.get(sid)
            return None if entry is None else entry.ended

    def _judge(self, sid: str, entry: _Entry) -> Login | None:
        """``entry``'s login if it may go on (the lock held); marks an idle or old one."""
        if entry.ended is not None:
            return None
        now = self.clock()
        if self.run_holder() == sid:
            entry.last_seen_at = max(entry.last_seen_at, now)  # the run is its activity
            return entry.login
        if entry.login.run_only:
            entry.ended = LoginEnd.PASSWORD_CHANGED  # its run is over
        elif now - entry.last_seen_at > self.idle:
            entry.ended = LoginEnd.IDLE
        elif now - entry.login.created_at > self.lifetime:
            entry.ended = LoginEnd.LIFETIME
        return None if entry.ended is not None else entry.login


class AttemptGate:
    """One password check at a time per account name and per client address.

    The throttle counts a failure once its check is over: guesses sent in parallel would
    all pass its test before the first is counted. A second attempt for the same name
    or address while one is checked is refused at once (the caller answers 429), never
    made to wait: no thread of the server waits for another's password check.
    """

    def __init__(self) -> None:
        self._busy: set[tuple[str, str]] = set()
        self._lock = threading.Lock()

    @contextlib.contextmanager
    def claim(self, username: str | None, address: str | None) -> Iterator[bool]:
        """``with gate.claim(name, address) as claimed:``; ``claimed`` False: refuse."""
        keys = {("account", username or ""), ("address", address or "")}
        with self._lock:
            claimed = not (keys & self._busy)
            if claimed:
                self._busy |= keys
        try:
            yield claimed
        finally:
            if claimed:
                with self._lock:
                    self._busy -= keys


def require_role(login: Login, role: str) -> None:
    """Raise 403 (FastAPI's HTTPException) unless ``login`` has ``role`` (an engineer has
    every role)."""
    from fastapi import HTTPException

    if has_role(login.role, role):
        return
    raise HTTPException(status_code=403, detail=f"only an {role} may do this")


# --------------------------------------------------------------------------- #
# The door
# --------------------------------------------------------------------------- #


def _same_origin(connection: HTTPConnection, scheme: str) -> bool:
    """Whether the request's ``Origin`` (if any) is this server's."""
    origin = connection.headers.get("origin")
    if origin is None:
        return True  # not a browser's cross-site request (those always say where they come from)
    host = connection.headers.get("host", "")
    parts = urlsplit(origin)
    return parts.scheme == scheme and parts.netloc == host


class AccessGuard:
    """The console's door: an ASGI middleware inside the session middleware (module doc).

    Sets ``scope["state"]["login"]`` (``request.state.login``) to the :class:`Login`
    of an authenticated request.
    """

    def __init__(self, app: ASGIApp, *, registry: LoginRegistry, secure: bool) -> None:
        self.app = app
        self.registry = registry
        self.scheme = "https" if secure else "http"

    async def _login(self, sid: object, route: tuple[str, str]) -> Login | None:
        found = self.registry.cached(sid)
        if found is _STALE and route in RUN_CONTROLS:
            # The stop must not wait for the database: a login this process knows is taken
            # as it was (read again at the next request).
            found = self.registry.cached(sid, stale_ok=True)
        if found is _STALE:
            found = await run_in_threadpool(self.registry.get, sid)
        return found  # type: ignore[return-value]

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        connection = HTTPConnection(scope)
        session = scope["session"]
        method = scope.get("method", "GET") if scope["type"] == "http" else "WEBSOCKET"
        path = scope["path"]
        route = (method, path)
        sid = session.get("sid")
        login = None if sid is None else await self._login(sid, route)
        if scope["type"] == "websocket":
            if login is None:
                await self._deny_websocket(scope, receive, send, 401, "not logged in")
                return
            if login.must_change_password:
                await self._deny_websocket(scope, receive, send, 403, _ONE_TIME_DETAIL)
                return
            # A browser always sends Origin with a WebSocket: require it to be ours.
            if "origin" not in connection.headers or not _same_origin(connection, self.scheme):
                await self._deny_websocket(scope, receive, send, 403, "wrong origin")
                return
            scope.setdefault("state", {})["login"] = login
            await self.app(scope, receive, send)
            return
        api = path.startswith("/api/") or path.startswith("/static/") or method != "GET"
        refusal: Response | None = None
        if route in PUBLIC_ROUTES:
            pass
        elif login is None:
            refusal = (
                JSONResponse({"detail": "not logged in"}, status_code=401)
                if api
                else RedirectResponse("/login", status_code=303)
            )
        elif (
            login.must_change_password
            and route not in ONE_TIME_ROUTES
            and not path.startswith("/static/")
        ):
            refusal = (
                JSONResponse({"detail": _ONE_TIME_DETAIL}, status_code=403)
                if api
                else RedirectResponse(PASSWORD_PAGE, status_code=303)
            )
        elif (
            login.run_only
            and method not in SAFE_METHODS
            and route not in RUN_CONTROLS
            and route != ("POST", "/logout")
        ):
            refusal = JSONResponse({"detail": _RUN_ONLY_DETAIL}, status_code=403)
        if refusal is not None:
            await refusal(scope, receive, send)
            return
        if method not in SAFE_METHODS:
            if not _same_origin(connection, self.scheme):
                await JSONResponse({"detail": "wrong origin"}, status_code=403)(
                    scope, receive, send
                )
                return
            expected = session.get("csrf")
            given = connection.headers.get(CSRF_HEADER.lower())
            content_type = connection.headers.get("content-type", "")
            if given is None and content_type.startswith("application/x-www-form-urlencoded"):
                body = await _read_body(receive)
                if body is None:
                    await _too_large(scope, receive, send)
                    return
                values = parse_qs(body.decode("latin-1"), keep_blank_values=True)
                given = (values.get(CSRF_FIELD) or [None])[0]
                receive = _replay(body, receive)
            if not expected or not given or not hmac.compare_digest(str(expected), str(given)):
                detail = "missing or wrong CSRF token (reload the page)"
                await JSONResponse({"detail": detail}, status_code=403)(scope, receive, send)
                return
        if login is not None:
            self.registry.touch(login)
        scope.setdefault("state", {})["login"] = login
        await self.app(scope, receive, send)

    @staticmethod
    async def _deny_websocket(
        scope: Scope, receive: Receive, send: Send, status: int, detail: str
    ) -> None:
        if "websocket.http.response" in scope.get("extensions", {}):
            await JSONResponse({"detail": detail}, status_code=status)(scope, receive, send)
        else:  # the server cannot answer a handshake with a status: refuse it
            await send({"type": "websocket.close", "code": 1008, "reason": detail})


_ONE_TIME_DETAIL = "change the one-time password first (POST /api/account/password)"
_RUN_ONLY_DETAIL = (
    "this login was ended by a password change; it keeps only its run's controls until "
    "the run ends (log in again)"
)


async def _read_body(receive: Receive) -> bytes | None:
    """The whole request body, or None past :data:`MAX_BODY_BYTES`."""
    chunks = []
    size = 0
    while True:
        message = await receive()
        if message["type"] != "http.request":
            break
        chunk = message.get("body", b"")
        size += len(chunk)
        if size > MAX_BODY_BYTES:
            return None
        chunks.append(chunk)
        if not message.get("more_body", False):
            break
    return b"".join(chunks)


def _replay(body: bytes, then: Receive) -> Receive:
    """A ``receive`` that hands the app the body already read, then the server's messages."""
    sent = False

    async def receive() -> Message:
        nonlocal sent
        if not sent:
            sent = True
            return {"type": "http.request", "body": body, "more_body": False}
        return await then()

    return receive


async def _too_large(scope: Scope, receive: Receive, send: Send) -> None:
    detail = f"body: larger than {MAX_BODY_BYTES // 1024} KiB"
    await JSONResponse({"detail": detail}, status_code=413)(scope, receive, send)


# --------------------------------------------------------------------------- #
# Limits and headers
# --------------------------------------------------------------------------- #

_JSON_STRING = re.compile(rb'"(?:[^"\\]|\\.)*"', re.DOTALL)
_NOT_BRACKET = re.compile(rb"[^\[\]{}]+")


def json_depth(body: bytes, *, limit: int | None = None) -> int:
    """How deeply ``body`` (JSON text) nests arrays and objects (0: a scalar); stops
    counting past ``limit``. Brackets inside strings do not count."""
    brackets = _NOT_BRACKET.sub(b"", _JSON_STRING.sub(b"", body))
    depth = deepest = 0
    for byte in brackets:
        if byte in b"[{":
            depth += 1
            if depth > deepest:
                deepest = depth
                if limit is not None and deepest > limit:
                    return deepest
        else:
            depth -= 1
    return deepest


class BodyLimit:
    """Bounds every request body (module docstring): 413 past :data:`MAX_BODY_BYTES`, 400
    for a JSON body nested deeper than :data:`MAX_JSON_DEPTH`; the app gets the body
    read once, replayed."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope.get("method", "GET") in SAFE_METHODS:
            await self.app(scope, receive, send)
            return
        connection = HTTPConnection(scope)
        declared = connection.headers.get("content-length")
        if declared is not None and (not declared.isdigit() or int(declared) > MAX_BODY_BYTES):
            await _too_large(scope, receive, send)
            return
        body = await _read_body(receive)
        if body is None:
            await _too_large(scope, receive, send)
            return
        if "json" in connection.headers.get("content-type", "") and (
            json_depth(body, limit=MAX_JSON_DEPTH) > MAX_JSON_DEPTH
        ):
            detail = f"body: JSON nested deeper than {MAX_JSON_DEPTH} levels"
            await JSONResponse({"detail": detail}, status_code=400)(scope, receive, send)
            return
        await self.app(scope, _replay(body, receive), send)


class SecurityHeaders:
    """Adds the security headers (:data:`SECURITY_HEADERS`) to every answer: a page's, an
    error's, a refused WebSocket's, and a server error's (an exception that no handler
    took becomes a 500 with the headers here, then goes on to be logged)."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        started = False

        async def send_with_headers(message: Message) -> None:
            nonlocal started
            if message["type"] in ("http.response.start", "websocket.http.response.start"):
                started = True
                message = {
                    **message, "headers": [*message.get("headers", []), *SECURITY_HEADERS]
                }  # fmt: skip
            await send(message)

        try:
            await self.app(scope, receive, send_with_headers)
        except Exception:
            if scope["type"] == "http" and not started:
                detail = "internal error (the server's log says what went wrong)"
                await JSONResponse({"detail": detail}, status_code=500)(
                    scope, receive, send_with_headers
                )
            raise
