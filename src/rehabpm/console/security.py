"""Who may use the console, and how a request proves it (docs/console.md, "Security").

- **Logins.** The login form checks the user name and password against the
  database's accounts (argon2 hashes, :mod:`rehabpm.sessions.accounts`). A login
  is a random id kept in this process (:class:`LoginRegistry`, so that logging out
  ends it on the server, not only in the browser) and in the browser's session
  cookie: signed (Starlette's ``SessionMiddleware``, itsdangerous), ``HttpOnly``,
  ``SameSite=Strict``, ``Secure`` under TLS, expiring after the configured
  lifetime. The signing key is made once per database and kept in a file readable
  by its owner only (:func:`session_secret`).
- **Every route but the login page is closed** to a request without a login
  (:class:`AccessGuard`, an ASGI middleware in front of every route, static files
  included): an API or WebSocket request gets 401, a page a redirect to
  ``/login``, never data.
- **CSRF.** Each browser session holds a random token (made when the login page is
  first shown, replaced at login). A request that changes state (POST, PUT, PATCH,
  DELETE) must carry it: the ``X-CSRF-Token`` header (the page's JavaScript) or the
  ``csrf_token`` field of a form (the login and logout forms); otherwise 403. Such a
  request, and every WebSocket, must also come from the console's own origin when
  the browser says where it comes from (``Origin``).
- **Roles.** ``therapist``: patients, programs, calibration, sessions.
  ``engineer``: also the robot's and deployment's settings and the accounts
  (:func:`require_role`).
"""

from __future__ import annotations

import hmac
import os
import secrets
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

from starlette.requests import HTTPConnection
from starlette.responses import JSONResponse, RedirectResponse, Response
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from rehabpm.sessions.accounts import ENGINEER, ROLES, THERAPIST, has_role

__all__ = [
    "CSRF_FIELD",
    "CSRF_HEADER",
    "ENGINEER",
    "PUBLIC_ROUTES",
    "ROLES",
    "THERAPIST",
    "AccessGuard",
    "Login",
    "LoginRegistry",
    "csrf_token",
    "require_role",
    "session_secret",
]

CSRF_HEADER = "X-CSRF-Token"
CSRF_FIELD = "csrf_token"

PUBLIC_ROUTES = frozenset({("GET", "/login"), ("HEAD", "/login"), ("POST", "/login")})
"""What a request without a login may reach."""

SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
MAX_FORM_BYTES = 64 * 1024
"""A form larger than this is refused before it is parsed (the console's forms are small)."""

SECRET_FILE = "console_secret"


def session_secret(folder: Path) -> str:
    """The key that signs the console's cookies, made once in ``folder / console_secret``.

    The file is created with mode 0600 (its owner only); a later start reads it,
    so a restart keeps the browsers' cookies valid (their logins end anyway: they
    live in the process, :class:`LoginRegistry`).

    Raises:
        OSError: the folder cannot be created or the file read.
        ValueError: the file exists but holds no usable key.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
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


def csrf_token(session: dict) -> str:
    """The CSRF token of a browser session, made if it has none."""
    token = session.get("csrf")
    if not token:
        token = secrets.token_urlsafe(32)
        session["csrf"] = token
    return token


@dataclass(frozen=True)
class Login:
    """One logged-in browser: who, with which role, until when (``time.monotonic``, s)."""

    sid: str
    username: str
    role: str
    expires_monotonic_s: float

    @property
    def is_engineer(self) -> bool:
        return self.role == ENGINEER


class LoginRegistry:
    """The logins of this console process (thread-safe)."""

    def __init__(self, lifetime_s: float) -> None:
        self.lifetime_s = float(lifetime_s)
        self._logins: dict[str, Login] = {}
        self._lock = threading.Lock()

    def open(self, username: str, role: str) -> Login:
        """A new login for an account that has just proved its password."""
        if role not in ROLES:
            raise ValueError(f"role: expected one of {', '.join(ROLES)}, got {role!r}")
        login = Login(secrets.token_urlsafe(32), username, role, time.monotonic() + self.lifetime_s)
        with self._lock:
            self._logins[login.sid] = login
        return login

    def get(self, sid: object) -> Login | None:
        """The login of ``sid`` if it exists and has not expired."""
        if not isinstance(sid, str):
            return None
        with self._lock:
            login = self._logins.get(sid)
            if login is not None and login.expires_monotonic_s < time.monotonic():
                del self._logins[sid]
                login = None
        return login

    def close(self, sid: object) -> None:
        with self._lock:
            self._logins.pop(sid, None)  # type: ignore[arg-type]

    def close_user(self, username: str) -> int:
        """End every login of ``username`` (its account was disabled); how many there were."""
        with self._lock:
            ended = [sid for sid, login in self._logins.items() if login.username == username]
            for sid in ended:
                del self._logins[sid]
        return len(ended)


def require_role(login: Login, role: str) -> None:
    """Raise 403 (FastAPI's HTTPException) unless ``login`` has ``role`` (an engineer has
    every role)."""
    from fastapi import HTTPException

    if has_role(login.role, role):
        return
    raise HTTPException(status_code=403, detail=f"only an {role} may do this")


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

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        connection = HTTPConnection(scope)
        session = scope["session"]
        method = scope.get("method", "GET") if scope["type"] == "http" else "WEBSOCKET"
        path = scope["path"]
        login = self.registry.get(session.get("sid"))
        if scope["type"] == "websocket":
            if login is None:
                await self._deny_websocket(scope, receive, send, 401, "not logged in")
                return
            # A browser always sends Origin with a WebSocket: require it to be ours.
            ws_scheme = "https" if self.scheme == "https" else "http"
            if "origin" not in connection.headers or not _same_origin(connection, ws_scheme):
                await self._deny_websocket(scope, receive, send, 403, "wrong origin")
                return
        elif (method, path) not in PUBLIC_ROUTES and login is None:
            if path.startswith("/api/") or path.startswith("/static/") or method not in ("GET",):
                response: Response = JSONResponse({"detail": "not logged in"}, status_code=401)
            else:
                response = RedirectResponse("/login", status_code=303)
            await response(scope, receive, send)
            return
        if scope["type"] == "http" and method not in SAFE_METHODS:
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
                    await JSONResponse({"detail": "form too large"}, status_code=413)(
                        scope, receive, send
                    )
                    return
                values = parse_qs(body.decode("latin-1"), keep_blank_values=True)
                given = (values.get(CSRF_FIELD) or [None])[0]
                receive = _replay(body, receive)
            if not expected or not given or not hmac.compare_digest(str(expected), str(given)):
                detail = "missing or wrong CSRF token (reload the page)"
                await JSONResponse({"detail": detail}, status_code=403)(scope, receive, send)
                return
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


async def _read_body(receive: Receive) -> bytes | None:
    """The whole request body, or None past :data:`MAX_FORM_BYTES`."""
    chunks = []
    size = 0
    while True:
        message = await receive()
        if message["type"] != "http.request":
            break
        chunk = message.get("body", b"")
        size += len(chunk)
        if size > MAX_FORM_BYTES:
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
