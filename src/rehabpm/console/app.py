"""The console's web application: pages, the JSON API, the live feed (docs/console.md).

:func:`create_app` makes the FastAPI application for one database. Every route
but ``/login`` needs a login (:mod:`.security`); state-changing requests need the
session's CSRF token; every body is validated by a pydantic model (422 with the
field and the reason) and the sessions' errors become 400 with their message.

Pages (Jinja2, ``templates/``; the page's logic in ``static/app.js``):

=============================  ===========================================================
``GET /login``, ``POST``       the login form; a wrong password: 401 and ``login-error``
``POST /logout``               ends the login
``GET /``                      the therapist's view: patient, calibration, program, run
                               controls and stop, the 3D view, live plots, events, history
``GET /patient-view``          the patient's view: target and actual effort as big bars
``GET /settings``              the engineer's settings and accounts (a therapist: 403)
``GET /sessions/{id}/report``  the session's report (``rehabpm.sessions.session_report``)
=============================  ===========================================================

The API (JSON) is listed in docs/console.md; ``/ws/live`` sends at 40 Hz during a
run (5 Hz otherwise) one message per frame: the run's state, the samples since the
last message (time, knee angle, interaction force, tracking error), the latest
values, the scene (:mod:`.scene`), the safety events and the effort.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import re
from collections.abc import Callable
from datetime import datetime
from pathlib import Path
from typing import Annotated, Any, Literal

from fastapi import (
    FastAPI,
    Form,
    HTTPException,
    Query,
    Request,
    WebSocket,
    WebSocketDisconnect,
)
from fastapi import Path as PathParam
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.utils import get_openapi
from fastapi.responses import HTMLResponse, JSONResponse, RedirectResponse, Response
from fastapi.staticfiles import StaticFiles
from fastapi.templating import Jinja2Templates
from pydantic import BaseModel, ConfigDict, Field
from starlette.concurrency import run_in_threadpool
from starlette.middleware.sessions import SessionMiddleware

from rehabpm.console.config import ConsoleConfig
from rehabpm.console.runs import NoRunError, RunBusyError, RunManager
from rehabpm.console.security import (
    CONTENT_SECURITY_POLICY,
    ENGINEER,
    THERAPIST,
    AccessGuard,
    AttemptGate,
    BodyLimit,
    Login,
    LoginRegistry,
    SecurityHeaders,
    csrf_token,
    require_role,
    session_secret,
)
from rehabpm.geometry import GeometryFileError
from rehabpm.paths import PATIENTS
from rehabpm.sessions.db import Database, SessionsError
from rehabpm.sessions.models import LoginEnd, utc_now

__all__ = [
    "CONTENT_SECURITY_POLICY",
    "COOKIE",
    "LIVE_PERIOD_IDLE_S",
    "LIVE_PERIOD_S",
    "MAX_ID",
    "PAGE_LIMIT",
    "create_app",
]

HERE = Path(__file__).resolve().parent
COOKIE = "rehabpm_session"
LIVE_PERIOD_S = 0.025
"""The live feed's period during a run (40 Hz; the loop publishes at 50 Hz)."""
LIVE_PERIOD_IDLE_S = 0.2
CODE_PATTERN = r"^[A-Z]{1,4}-[0-9]{3,6}$"
PROGRAM_PATTERN = r"^[a-z0-9][a-z0-9_-]{1,63}$"
USERNAME_PATTERN = r"^[a-z][a-z0-9_.-]{2,31}$"
MAX_ID = 2**63 - 1
"""The largest id a path may name (SQLite's and PostgreSQL's 64-bit integers): a larger one
is a 422, not an overflow in the database driver."""
PAGE_LIMIT = 100
"""A list's default page (``?limit=``, at most :data:`PAGE_LIMIT_MAX`; ``?offset=``); the
answer's ``X-Total-Count`` header says how many there are in all."""
PAGE_LIMIT_MAX = 500
LIVE_MESSAGE_MAX_CHARS = 256
"""The largest message the live feed takes from a page (``{"patient": CODE}``)."""
BUSY_LOGIN = (
    "Another login for this account or from this computer is being checked: try again in 1 s."
)
LOGIN_CHECK_S = 1.0
"""How often the live feed checks that its login still holds, s."""

Id = Annotated[int, PathParam(ge=1, le=MAX_ID)]
Limit = Annotated[int, Query(ge=1, le=PAGE_LIMIT_MAX, description="page size")]
Offset = Annotated[int, Query(ge=0, le=MAX_ID, description="items skipped")]
Code = Annotated[str, PathParam(pattern=CODE_PATTERN)]


# --------------------------------------------------------------------------- #
# Inputs
# --------------------------------------------------------------------------- #


class _Input(BaseModel):
    model_config = ConfigDict(extra="forbid", str_strip_whitespace=True)


class PatientIn(_Input):
    """A new patient: a pseudonymised code, never a name."""

    code: str = Field(pattern=CODE_PATTERN, description="e.g. P-0004")
    base: str = Field(default="healthy_adult", pattern=r"^[a-z0-9_]{1,64}$")
    body_mass_kg: float | None = Field(default=None, gt=20.0, lt=300.0)
    height_m: float | None = Field(default=None, gt=0.9, lt=2.5)
    sex: Literal["female", "male"] | None = None
    consent: bool
    notes: str = Field(default="", max_length=2000)


class NotesIn(_Input):
    """A session's notes: free text (no names: patients are codes)."""

    notes: str = Field(max_length=4000)


class SessionIn(_Input):
    """Start a program for a patient (``duration_s`` caps each exercise: tests, demos; a
    whole number of the loop's 1 ms periods, 1 s at least)."""

    patient: str = Field(pattern=CODE_PATTERN)
    program: str = Field(pattern=PROGRAM_PATTERN)
    duration_s: float | None = Field(default=None, ge=1.0, le=3600.0, multiple_of=0.001)
    seed: int | None = Field(default=None, ge=0, lt=2**32)
    fit_to_patient: bool = Field(
        default=False,
        description="Run the program fitted to the patient's knee range (the fitting the "
        "refusal offered): its knee angles scaled linearly into the usable range.",
    )


class SettingsIn(_Input):
    """The engineer's settings; a field left out is left as it is."""

    robot: str | None = Field(default=None, pattern=r"^[a-z0-9_]{1,64}$")
    seed: int | None = Field(default=None, ge=0, lt=2**32)
    realtime: bool | None = None
    force_limit_scale: float | None = Field(default=None, gt=0.0, le=1.0)


class AccountIn(_Input):
    username: str = Field(pattern=USERNAME_PATTERN)
    role: Literal["therapist", "engineer"] = THERAPIST


class PasswordIn(_Input):
    """A password change; the new one's rules (``rehabpm.sessions.accounts.check_password``)
    are checked there: 400 with the rule broken."""

    current: str = Field(min_length=1, max_length=256)
    new: str = Field(min_length=1, max_length=256)


class ErrorOut(BaseModel):
    """Every refusal's body: what was wrong and where."""

    detail: str


class FieldErrorOut(BaseModel):
    field: str
    message: str


class InvalidOut(BaseModel):
    """A 422's body: ``detail`` in one line, and each field's error."""

    detail: str
    errors: list[FieldErrorOut]


ERROR_RESPONSES: dict[int | str, dict[str, Any]] = {
    400: {"model": ErrorOut, "description": "Refused: the message says what and where"},
    401: {"model": ErrorOut, "description": "Not logged in, or the login ended"},
    403: {"model": ErrorOut, "description": "Not allowed (role, CSRF, origin, one-time password)"},
    404: {"model": ErrorOut, "description": "No such thing"},
    409: {"model": ErrorOut, "description": "A run goes, or none does"},
    413: {"model": ErrorOut, "description": "Body too large"},
    422: {"model": InvalidOut, "description": "Invalid input: the fields and the reasons"},
    429: {"model": ErrorOut, "description": "Too many failed logins: wait (Retry-After)"},
}
"""The refusals every route may answer, in its OpenAPI description (one error shape)."""
REDIRECT: dict[int | str, dict[str, Any]] = {
    303: {"description": "A page elsewhere: /login without a login, /password before the "
          "one-time password is changed, / once logged in"},
}  # fmt: skip
LOGIN_REFUSED: dict[int | str, dict[str, Any]] = {
    401: {"description": "The login page again: wrong user name or password",
          "content": {"text/html": {"schema": {"type": "string"}}}},
    429: {"description": "The login page again: too many failed logins, wait (Retry-After)",
          "content": {"text/html": {"schema": {"type": "string"}}}},
}  # fmt: skip
FORBIDDEN_PAGE: dict[int | str, dict[str, Any]] = {
    403: {"description": "A page saying only an engineer may", "content": {
        "text/html": {"schema": {"type": "string"}}}},
}  # fmt: skip


SETTING_KEYS = {
    "robot": "robot",
    "seed": "seed",
    "realtime": "realtime",
    "force_limit_scale": "deployment.patient_safety.force_limit_scale",
}
"""The settings' form fields and their keys in the database (``rehabpm.sessions.settings``)."""


# --------------------------------------------------------------------------- #
# Helpers
# --------------------------------------------------------------------------- #


def _login(request: Request) -> Login:
    login = getattr(request.state, "login", None)
    if login is None:  # the guard lets no such request through; never answer with data
        raise HTTPException(status_code=401, detail="not logged in")
    return login


def _remote(request: Request) -> str | None:
    return request.client.host if request.client is not None else None


def _iso(value: datetime | None) -> str | None:
    return None if value is None else value.isoformat()


def _bases() -> list[str]:
    return sorted(p.stem for p in PATIENTS.glob("*.toml"))


def _robots() -> list[str]:
    from rehabpm.geometry import robot_file

    return sorted(p.stem for p in robot_file("paper").parent.glob("*.toml"))


def _patient_json(record: Any) -> dict:
    return {
        "code": record.code, "base": record.base, "body_mass_kg": record.body_mass_kg,
        "height_m": record.height_m, "sex": record.sex, "consent": record.consent,
        "consent_at": _iso(record.consent_at), "created_by": record.created_by,
        "notes": record.notes,
    }  # fmt: skip


def _calibration_json(calibration: Any) -> dict:
    return {
        "id": calibration.id, "measured_min_deg": calibration.measured_min_deg,
        "measured_max_deg": calibration.measured_max_deg, "accepted": calibration.accepted,
        "created_at": _iso(calibration.created_at), "created_by": calibration.created_by,
        "accepted_by": calibration.accepted_by,
    }  # fmt: skip


def _program_json(program: Any) -> dict:
    return {
        "name": program.name, "description": program.description, "robot": program.robot,
        "exercises": [
            {"exercise": e.exercise, "mode": e.mode, "parameters": e.parameters,
             "progression": e.progression}
            for e in program.exercises
        ],
    }  # fmt: skip


def _count(db: Database, query: Any) -> int:
    """How many rows ``query`` (a ``select``) finds."""
    from sqlalchemy import func, select

    with db.session() as session:
        return int(session.scalar(select(func.count()).select_from(query.subquery())) or 0)


def _paged(response: Response, total: int) -> None:
    response.headers["X-Total-Count"] = str(total)


def _sessions(
    db: Database, code: str | None = None, session_id: int | None = None, *, full: bool = False,
    limit: int = 200, offset: int = 0, response: Response | None = None,
) -> list:  # fmt: skip
    """The sessions (newest first, ``limit`` of them from ``offset``) as the history lists
    them; ``full`` adds their settings, exercises (metrics, parameters) and safety events;
    ``response`` gets the ``X-Total-Count`` header."""
    from sqlalchemy import select
    from sqlalchemy.orm import joinedload, selectinload

    from rehabpm.sessions.models import PatientRecord, SessionRecord

    with db.session() as session:
        query = (
            select(SessionRecord)
            .options(joinedload(SessionRecord.patient), joinedload(SessionRecord.program))
            .order_by(SessionRecord.id.desc())
        )
        if full:
            query = query.options(
                selectinload(SessionRecord.exercises), selectinload(SessionRecord.events)
            )
        if code is not None:
            query = query.join(PatientRecord).where(PatientRecord.code == code)
        if session_id is not None:
            query = query.where(SessionRecord.id == session_id)
        if response is not None:
            _paged(response, _count(db, query.with_only_columns(SessionRecord.id)))
        out = []
        for record in session.scalars(query.limit(limit).offset(offset)):
            item = {
                "id": record.id, "patient": record.patient.code,
                "program": record.program.name, "operator": record.operator,
                "started_at": _iso(record.started_at), "ended_at": _iso(record.ended_at),
                "status": record.status, "stop_reason": record.stop_reason,
                "notes": record.notes, "report": f"/sessions/{record.id}/report",
            }  # fmt: skip
            if full:
                item["settings"] = record.settings
                item["exercises"] = [
                    {"position": e.position, "exercise": e.exercise, "mode": e.mode,
                     "status": e.status, "metrics": e.metrics, "parameters": e.parameters}
                    for e in record.exercises
                ]  # fmt: skip
                item["events"] = [
                    {"code": e.code, "reaction": e.reaction, "stop_category": e.stop_category,
                     "message": e.message, "time_s": e.time_s,
                     "wall_time_s": e.wall_time.timestamp() if e.wall_time else None}
                    for e in record.events
                ]  # fmt: skip
            out.append(item)
        return out


REPORT_TIMEOUT_S = 180.0


def _report(db: Database, session: dict) -> Path:
    """The session's report (``rehabpm session report``), made in a process of its own.

    Its figures take seconds of matplotlib: in the console's process they would hold the
    GIL from the heartbeat's thread (gaps of 0.23 s measured, the loop's timeout is 0.5 s).
    The report is kept and served again while the session stays as it was (its status,
    end and notes; the report of a session is the same bytes for the same session).

    Raises:
        HTTPException: 500 with the command's last output line when it fails.
    """
    import hashlib
    import os
    import subprocess
    import sys

    key = json.dumps([session["status"], session["ended_at"], session["notes"]])
    digest = hashlib.sha256(key.encode()).hexdigest()[:16]
    folder = Path(db.data_dir) / "console_reports"
    path = folder / f"session_{session['id']:06d}_{digest}.html"
    if path.is_file() and session["status"] != "running":
        return path
    folder.mkdir(parents=True, exist_ok=True)
    done = subprocess.run(
        [sys.executable, "-m", "rehabpm.cli", "session", "report", str(session["id"]),
         "--out", str(path)],
        env={**os.environ, "REHABPM_DB": db.url}, capture_output=True, text=True,
        timeout=REPORT_TIMEOUT_S, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    if done.returncode != 0 or not path.is_file():
        last = (done.stderr or done.stdout).strip().splitlines()[-1:] or ["no output"]
        raise HTTPException(status_code=500, detail=f"the report failed: {last[0]}")
    return path


# --------------------------------------------------------------------------- #
# The application
# --------------------------------------------------------------------------- #


def create_app(
    db: Database,
    *,
    config: ConsoleConfig | None = None,
    runs: RunManager | None = None,
    clock: Callable[[], datetime] = utc_now,
) -> FastAPI:
    """The console for ``db`` (an open :class:`rehabpm.sessions.Database`).

    ``config``: where it is served matters for its cookies (``Secure`` under TLS), the
    login's lifetime and idle time. ``runs``: the run manager (default: a new one for
    ``db``). ``clock``: the present time (UTC) the logins and the login throttle go by
    (tests move it on).
    """
    from rehabpm.sessions import accounts, calibration, patients, programs, runner, settings
    from rehabpm.sessions.audit import audit
    from rehabpm.sessions.fitting import ProgramDoesNotFitError

    config = config or ConsoleConfig()
    registry = LoginRegistry(
        db, idle_s=config.idle_timeout_s, lifetime_s=config.session_lifetime_s, clock=clock
    )
    runs = runs or RunManager(db)
    # The login that started the run that goes on (runner pid, login id): it neither idles
    # out nor ends with a password change made elsewhere before its run ends.
    run_login: dict[str, Any] = {"pid": None, "sid": None}

    def run_holder() -> str | None:
        pid = run_login["pid"]
        if pid is None or not runs.active or runs.describe().get("runner_pid") != pid:
            return None
        return run_login["sid"]

    registry.run_holder = run_holder
    attempts = AttemptGate()

    def hold_run(login: Login, run: dict) -> dict:
        run_login.update(pid=run.get("runner_pid"), sid=login.sid)
        return run

    @contextlib.asynccontextmanager
    async def lifespan(_app: FastAPI):
        yield
        runs.close()

    app = FastAPI(
        title="rehabpm console", docs_url=None, redoc_url=None, openapi_url=None,
        lifespan=lifespan, responses=ERROR_RESPONSES,
    )  # fmt: skip
    app.state.db = db
    app.state.runs = runs
    app.state.registry = registry
    app.state.config = config
    # Outermost last: the session's cookie is read before the guard asks for the login; a
    # body is bounded before anything parses it; every answer gets the headers.
    app.add_middleware(AccessGuard, registry=registry, secure=config.secure)
    app.add_middleware(BodyLimit)
    app.add_middleware(
        SessionMiddleware, secret_key=session_secret(db.data_dir), session_cookie=COOKIE,
        max_age=int(config.session_lifetime_s), same_site="strict", https_only=config.secure,
    )  # fmt: skip
    app.add_middleware(SecurityHeaders)
    app.mount("/static", StaticFiles(directory=HERE / "static"), name="static")
    templates = Jinja2Templates(directory=HERE / "templates")

    def note(request: Request, action: str, target: str = "", detail: dict | None = None):
        login = getattr(request.state, "login", None)
        user = login.username if login is not None else "(anonymous)"
        audit(db, user, action, target, detail, remote=_remote(request))

    stylesheet = (HERE / "static" / "style.css").read_text(encoding="utf-8")

    def page(request: Request, name: str, status_code: int = 200, **context: Any) -> Response:
        login = getattr(request.state, "login", None)
        data = json.dumps(runner.json_safe(context.pop("data", {})))
        # Inside <script type="application/json">: no "</script>" may close it early.
        data = data.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")
        return templates.TemplateResponse(
            request, name, {
                "login": login, "csrf": csrf_token(request.session), "page_data": data,
                # The login page gets its style inline: /static is closed without a login.
                "inline_style": None if login is not None else stylesheet, **context,
            }, status_code=status_code,
        )  # fmt: skip

    # -- errors ------------------------------------------------------------------------

    @app.exception_handler(RequestValidationError)
    async def invalid_input(_request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = []
        for item in exc.errors():
            where = ".".join(str(part) for part in item.get("loc", ()) if part != "body")
            errors.append({"field": where, "message": item.get("msg", "invalid")})
        text = "; ".join(f"{e['field']}: {e['message']}" for e in errors) or "invalid input"
        return JSONResponse({"detail": text, "errors": errors}, status_code=422)

    @app.exception_handler(SessionsError)
    async def refused(_request: Request, exc: SessionsError) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=400)

    @app.exception_handler(ProgramDoesNotFitError)
    async def does_not_fit(_request: Request, exc: ProgramDoesNotFitError) -> JSONResponse:
        # A 400 like any refusal, with the fit: the page shows the three ranges and the
        # fitting offered (docs/console.md, "Starting a session").
        body = {"detail": str(exc), "fit": exc.fit.to_dict()}
        return JSONResponse(runner.json_safe(body), status_code=400)

    @app.exception_handler(RunBusyError)
    async def busy(_request: Request, exc: RunBusyError) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=409)

    @app.exception_handler(NoRunError)
    async def no_run(_request: Request, exc: NoRunError) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=409)

    @app.exception_handler(GeometryFileError)
    async def bad_robot(_request: Request, exc: GeometryFileError) -> JSONResponse:
        # A robot named by a program or a setting that is not a bundled robot file (a
        # database written before names were checked): the input's fault, not the server's.
        return JSONResponse({"detail": f"robot: {exc}"}, status_code=400)

    # -- login ------------------------------------------------------------------------

    ended_notice = {
        LoginEnd.IDLE: f"Your login ended after {config.idle_timeout_s / 60:.0f} min without "
        "activity. Log in again.",
        LoginEnd.LIFETIME: f"Your login ended after {config.session_lifetime_s / 3600:.0f} h. "
        "Log in again.",
        LoginEnd.PASSWORD_CHANGED: "Your login ended: the account's password was changed. "
        "Log in again with the new one.",
    }

    @app.get("/login", response_class=HTMLResponse, responses=REDIRECT)
    def login_page(request: Request) -> Response:
        sid = request.session.get("sid")
        if registry.get(sid) is not None:
            return RedirectResponse("/", status_code=303)
        notice = ended_notice.get(registry.ended(sid)) if sid is not None else None
        request.session.pop("sid", None)  # said once
        return page(request, "login.html", error=None, notice=notice)

    @app.post("/login", response_class=HTMLResponse, responses={**REDIRECT, **LOGIN_REFUSED})
    def login_submit(
        request: Request,
        username: Annotated[str, Form(max_length=64)] = "",
        password: Annotated[str, Form(max_length=256)] = "",
    ) -> Response:
        username = username.strip()
        name = username if re.fullmatch(USERNAME_PATTERN, username) else None
        address = _remote(request)
        with attempts.claim(name, address) as claimed:
            if not claimed:  # parallel guesses would all pass the throttle's check at once
                answer = page(request, "login.html", status_code=429, error=BUSY_LOGIN)
                answer.headers["Retry-After"] = "1"
                return answer
            return check_login(request, username, name, password, address)

    def check_login(
        request: Request, username: str, name: str | None, password: str, address: str | None
    ) -> Response:
        now = clock()
        blocked = accounts.login_blocked(db, name, address, now=now)  # audited there, once
        if blocked is not None:
            answer = page(request, "login.html", status_code=429, error=blocked.message)
            answer.headers["Retry-After"] = str(max(1, math.ceil(blocked.retry_after_s)))
            return answer
        account = None
        if name is not None and password:
            account = accounts.authenticate(db, name, password)
        if account is None:
            counts = accounts.record_login_failure(db, name, address, now=now)
            audit(db, username[:32] or "(none)", "login.refused", username[:64],
                  {"failures": counts}, remote=address)  # fmt: skip
            return page(request, "login.html", status_code=401,
                        error="Wrong user name or password.")  # fmt: skip
        accounts.record_login_success(db, account.username)
        login = registry.open(account.username, account.role, remote=address,
                              must_change_password=account.must_change_password)  # fmt: skip
        request.session.clear()
        request.session["sid"] = login.sid
        request.session["csrf"] = None  # a new token for the logged-in session
        csrf_token(request.session)
        audit(db, account.username, "login", account.username, {"role": account.role},
              remote=address)  # fmt: skip
        return RedirectResponse("/password" if login.must_change_password else "/",
                                status_code=303)  # fmt: skip

    @app.post("/logout", responses=REDIRECT)
    def logout(request: Request) -> Response:
        login = _login(request)
        registry.close(login.sid)
        request.session.clear()
        note(request, "logout", login.username)
        return RedirectResponse("/login", status_code=303)

    @app.get("/password", response_class=HTMLResponse, responses=REDIRECT)
    def password_page(request: Request) -> Response:
        login = _login(request)
        from rehabpm.sessions.accounts import MIN_PASSWORD_LENGTH

        return page(request, "password.html", min_length=MIN_PASSWORD_LENGTH,
                    data={"user": login.username, "role": login.role,
                          "must_change_password": login.must_change_password})  # fmt: skip

    # -- pages -------------------------------------------------------------------------

    @app.get("/", response_class=HTMLResponse, responses=REDIRECT)
    def therapist_view(request: Request) -> Response:
        login = _login(request)
        # The history is in the page itself (shown before any script runs); the script
        # refreshes it when a run ends.
        return page(request, "index.html", bases=_bases(), history=_sessions(db), data={
            "user": login.username, "role": login.role,
        })  # fmt: skip

    @app.get("/patient-view", response_class=HTMLResponse, responses=REDIRECT)
    def patient_view(request: Request) -> Response:
        login = _login(request)
        return page(request, "patient.html", data={"user": login.username, "role": login.role})

    @app.get("/settings", response_class=HTMLResponse, responses={**REDIRECT, **FORBIDDEN_PAGE})
    def settings_page(request: Request) -> Response:
        login = _login(request)
        if login.role != ENGINEER:
            return page(request, "forbidden.html", status_code=403,
                        message="Only an engineer may change the robot's settings.")  # fmt: skip
        return page(request, "settings.html", robots=_robots(),
                    data={"user": login.username, "role": login.role})  # fmt: skip

    @app.get("/sessions/{session_id}/report", response_class=HTMLResponse)
    def report_page(request: Request, session_id: Id) -> Response:
        _login(request)
        found = _sessions(db, session_id=session_id)
        if not found:
            raise HTTPException(status_code=404, detail=f"no session {session_id}")
        return HTMLResponse(_report(db, found[0]).read_text(encoding="utf-8"))

    # -- the API: who, patients, programs ------------------------------------------------

    @app.get("/api/me")
    def me(request: Request) -> dict:
        login = _login(request)
        return {"username": login.username, "role": login.role,
                "csrf": csrf_token(request.session)}  # fmt: skip

    @app.post("/api/account/password")
    def change_password(request: Request, body: PasswordIn) -> dict:
        login = _login(request)
        address = _remote(request)
        with attempts.claim(login.username, address) as claimed:
            if not claimed:
                raise HTTPException(status_code=429, detail=BUSY_LOGIN,
                                    headers={"Retry-After": "1"})  # fmt: skip
            return password_change(request, login, body, address)

    def password_change(
        request: Request, login: Login, body: PasswordIn, address: str | None
    ) -> dict:
        # A wrong current password is a failed login: a copied cookie is no oracle.
        blocked = accounts.login_blocked(db, login.username, address, now=clock())
        if blocked is not None:
            raise HTTPException(
                status_code=429,
                detail=blocked.message,
                headers={"Retry-After": str(max(1, math.ceil(blocked.retry_after_s)))},
            )
        if accounts.authenticate(db, login.username, body.current) is None:
            accounts.record_login_failure(db, login.username, address, now=clock())
            raise HTTPException(status_code=400, detail="current: wrong password")
        accounts.set_password(db, login.username, body.new)  # the rules; audited there
        registry.password_changed(login.sid)
        ended, kept = registry.close_user(login.username, reason=LoginEnd.PASSWORD_CHANGED,
                                          keep=login.sid)  # fmt: skip
        note(request, "account.logins_ended", login.username,
             {"ended": ended, "kept_for_their_run": kept})  # fmt: skip
        return {"changed": True, "other_logins_ended": ended, "kept_for_their_run": kept}

    def page_of(model: Any, order: Any, limit: int, offset: int, response: Response) -> list:
        from sqlalchemy import select

        query = select(model).order_by(order)
        _paged(response, _count(db, query))
        with db.session() as session:
            return list(session.scalars(query.limit(limit).offset(offset)))

    @app.get("/api/patients")
    def patient_list(
        request: Request, response: Response, limit: Limit = PAGE_LIMIT, offset: Offset = 0
    ) -> list[dict]:
        _login(request)
        from rehabpm.sessions.models import PatientRecord

        found = page_of(PatientRecord, PatientRecord.code, limit, offset, response)
        return [_patient_json(p) for p in found]

    @app.post("/api/patients", status_code=201)
    def patient_add(request: Request, body: PatientIn) -> dict:
        login = _login(request)
        # Audited by add_patient ("patient.add"), as every change of the sessions' API is.
        record = patients.add_patient(
            db, body.code, base=body.base, body_mass_kg=body.body_mass_kg,
            height_m=body.height_m, sex=body.sex, consent=body.consent, by=login.username,
            notes=body.notes,
        )  # fmt: skip
        return _patient_json(record)

    @app.get("/api/patients/{code}")
    def patient_get(request: Request, code: Code) -> dict:
        _login(request)
        record = patients.get_patient(db, code)
        return {
            **_patient_json(record),
            "calibrations": [_calibration_json(c) for c in calibration.list_calibrations(db, code)],
        }

    @app.get("/api/patients/{code}/progress")
    def patient_progress(request: Request, code: Code) -> list[dict]:
        _login(request)
        from rehabpm.sessions.report import progress

        patients.get_patient(db, code)
        return runner.json_safe(progress(db, code))

    @app.post("/api/patients/{code}/calibrate", status_code=202)
    def calibrate(request: Request, code: Code) -> dict:
        login = _login(request)
        require_role(login, THERAPIST)
        run = hold_run(login, runs.start_calibration(code, operator=login.username))
        note(request, "rom.calibrate.start", code, {"runner_pid": run["runner_pid"]})
        return run

    @app.post("/api/calibrations/{calibration_id}/accept")
    def calibration_accept(request: Request, calibration_id: Id) -> dict:
        login = _login(request)
        accepted = calibration.accept_calibration(db, calibration_id, by=login.username)
        return _calibration_json(accepted)

    @app.get("/api/programs")
    def program_list(
        request: Request, response: Response, limit: Limit = PAGE_LIMIT, offset: Offset = 0
    ) -> list[dict]:
        _login(request)
        from rehabpm.sessions.models import Program

        return [_program_json(p) for p in page_of(Program, Program.name, limit, offset, response)]

    @app.post("/api/programs", status_code=201, openapi_extra=PROGRAM_BODY)
    async def program_add(request: Request) -> dict:
        login = _login(request)
        try:
            raw = await request.json()
        except ValueError:
            raise HTTPException(status_code=400, detail="body: not JSON") from None
        if not isinstance(raw, dict):
            raise HTTPException(status_code=400, detail="body: expected a program (an object)")
        spec = programs.ProgramSpec.from_mapping(raw)  # SessionsError: 400, naming the place
        program = await run_in_threadpool(programs.add_program, db, spec, by=login.username)
        return _program_json(programs.get_program(db, program.name))

    # -- the API: sessions and the run ------------------------------------------------

    @app.get("/api/sessions")
    def session_list(
        request: Request,
        response: Response,
        patient: Annotated[str | None, Query(pattern=CODE_PATTERN)] = None,
        limit: Limit = PAGE_LIMIT,
        offset: Offset = 0,
    ) -> list[dict]:
        _login(request)
        found = _sessions(db, code=patient, limit=limit, offset=offset, response=response)
        return runner.json_safe(found)

    @app.get("/api/sessions/{session_id}")
    def session_get(request: Request, session_id: Id) -> dict:
        _login(request)
        found = _sessions(db, session_id=session_id, full=True)
        if not found:
            raise HTTPException(status_code=404, detail=f"no session {session_id}")
        return runner.json_safe(found[0])

    @app.post("/api/sessions/{session_id}/notes")
    def session_notes(request: Request, session_id: Id, body: NotesIn) -> dict:
        login = _login(request)
        require_role(login, THERAPIST)
        # SessionsError (no such session): 400; audited by set_session_notes ("session.notes").
        runner.set_session_notes(db, session_id, body.notes, by=login.username)
        return {"session_id": session_id, "notes": body.notes}

    @app.post("/api/sessions", status_code=202)
    def session_start(request: Request, body: SessionIn) -> dict:
        login = _login(request)
        require_role(login, THERAPIST)
        try:
            run = runs.start_session(
                body.patient, body.program, operator=login.username,
                duration_s=body.duration_s, seed=body.seed, fit_to_patient=body.fit_to_patient,
            )  # fmt: skip
        except ProgramDoesNotFitError as exc:
            note(request, "session.refused", body.patient,
                 {"program": body.program, "reason": str(exc)})  # fmt: skip
            raise
        # Audited by the runner's run_session ("session.start"; "session.fit" when fitted).
        return hold_run(login, run)

    @app.get("/api/run")
    def run_state(request: Request) -> dict:
        _login(request)
        return runner.json_safe({**runs.describe(), "events": runs.events()})

    @app.post("/api/run/pause")
    def run_pause(request: Request) -> dict:
        _login(request)
        run = runs.pause(True)
        note(request, "session.pause", run["patient"], {"session_id": run["session_id"]})
        return run

    @app.post("/api/run/resume")
    def run_resume(request: Request) -> dict:
        _login(request)
        run = runs.pause(False)
        note(request, "session.resume", run["patient"], {"session_id": run["session_id"]})
        return run

    @app.post("/api/run/stop")
    def run_stop(request: Request) -> dict:
        _login(request)
        run = runs.end()
        note(request, "session.stop", run["patient"], {"session_id": run["session_id"]})
        return run

    @app.post("/api/run/estop")
    async def run_estop(request: Request) -> dict:
        # On the event loop itself, not the thread pool: the stop is a write into shared
        # memory, and a hand-over to a worker thread costs two thread wake-ups on a
        # loaded machine. First the stop, then the record of it (a database write).
        _login(request)
        requested = runs.estop()
        run = runs.describe()
        await run_in_threadpool(
            note, request, "session.estop", run.get("patient") or "",
            {"session_id": run.get("session_id"), "requested_monotonic_s": requested},
        )  # fmt: skip
        return runner.json_safe({**run, "requested_monotonic_s": requested})

    # -- the API: the engineer's --------------------------------------------------------

    @app.get("/api/settings")
    def settings_get(request: Request) -> dict:
        require_role(_login(request), ENGINEER)
        stored = settings.get_settings(db)
        return {field: stored[key] for field, key in SETTING_KEYS.items()} | {"robots": _robots()}

    @app.post("/api/settings")
    def settings_set(request: Request, body: SettingsIn) -> dict:
        login = _login(request)
        require_role(login, ENGINEER)
        for field, value in body.model_dump(exclude_unset=True).items():
            if value is None and field != "robot":
                continue
            settings.set_setting(  # audited there ("setting.change")
                db, SETTING_KEYS[field], value, by=login.username, remote=_remote(request)
            )
        return settings_get(request)

    @app.get("/api/accounts")
    def account_list(
        request: Request, response: Response, limit: Limit = PAGE_LIMIT, offset: Offset = 0
    ) -> list[dict]:
        require_role(_login(request), ENGINEER)
        from rehabpm.sessions.models import Account

        throttled = accounts.throttle_states(db, now=clock())
        out = []
        for a in page_of(Account, Account.username, limit, offset, response):
            state = throttled.get(a.username)
            out.append({
                "username": a.username, "role": a.role, "active": a.active,
                "must_change_password": a.must_change_password, "created_at": _iso(a.created_at),
                "failed_logins": 0 if state is None else state.failures,
                "locked_until": None if state is None else _iso(state.blocked_until),
            })  # fmt: skip
        return out

    @app.post("/api/accounts/{username}/unlock")
    def account_unlock(
        request: Request, username: Annotated[str, PathParam(pattern=USERNAME_PATTERN)]
    ) -> dict:
        login = _login(request)
        require_role(login, ENGINEER)
        failures = accounts.unlock_account(
            db, username, by=login.username, remote=_remote(request)
        )  # audited there
        return {"username": username, "failed_logins_cleared": failures}

    @app.post("/api/accounts", status_code=201)
    def account_add(request: Request, body: AccountIn) -> dict:
        login = _login(request)
        require_role(login, ENGINEER)
        account, password = accounts.create_account(db, body.username, body.role,
                                                     by=login.username)  # fmt: skip
        return {"username": account.username, "role": account.role, "password": password}

    # -- the live feed -------------------------------------------------------------------

    @app.websocket("/ws/live")
    async def live(websocket: WebSocket) -> None:
        login: Login = websocket.scope["state"]["login"]
        await websocket.accept()
        wanted: dict[str, Any] = {"patient": None, "builder": None}

        async def listen() -> None:
            while True:
                message = await websocket.receive()
                if message["type"] == "websocket.disconnect":
                    raise WebSocketDisconnect(message.get("code", 1000))
                code, problem = _live_request(message.get("text"))
                if problem is not None:  # a page of ours never sends one: say so and end
                    await websocket.close(code=1003, reason=f"message: {problem}"[:120])
                    return
                wanted["patient"] = code
                wanted["builder"] = await run_in_threadpool(_idle_scene, code)

        def _idle_scene(code: str | None):
            try:
                return runs.scene_builder(runs.settings_robot(), code)
            except (SessionsError, ValueError):
                return runs.scene_builder(runs.settings_robot(), None)

        wanted["builder"] = await run_in_threadpool(_idle_scene, None)
        listener = asyncio.create_task(listen())
        seq = 0
        loop = asyncio.get_running_loop()
        due = checked = loop.time()
        try:
            while not listener.done():
                if loop.time() - checked >= LOGIN_CHECK_S:  # logged out, idle, ... meanwhile
                    checked = loop.time()
                    if await run_in_threadpool(registry.get, login.sid) is None:
                        await websocket.close(code=4401, reason="login ended")
                        return
                message = runs.live_message(seq, idle_scene=wanted["builder"])
                seq = message["seq"]
                await websocket.send_text(json.dumps(runner.json_safe(message), allow_nan=False))
                # On a fixed schedule (the work of a message does not slow the rate);
                # late by more than a period: start again from now.
                due = max(due + (LIVE_PERIOD_S if runs.active else LIVE_PERIOD_IDLE_S),
                          loop.time())  # fmt: skip
                await asyncio.sleep(due - loop.time())
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            listener.cancel()
            with contextlib.suppress(asyncio.CancelledError, WebSocketDisconnect, RuntimeError):
                await listener

    def openapi() -> dict[str, Any]:
        # Served nowhere (openapi_url=None): the tests fuzz the API from it. The programs'
        # body is read by hand (its errors name the exercise), so its schema is added here.
        if app.openapi_schema is None:
            schema = get_openapi(title=app.title, version=app.version, routes=app.routes)
            program = programs.ProgramSpec.model_json_schema(
                ref_template="#/components/schemas/{model}"
            )
            found = schema.setdefault("components", {}).setdefault("schemas", {})
            found.update(program.pop("$defs", {}))
            found["ProgramSpec"] = program
            # A page's refusals are JSON like every other (FastAPI gives them the page's
            # media type): say so.
            for operation in (o for item in schema["paths"].values() for o in item.values()):
                for answer in operation.get("responses", {}).values():
                    content = answer.get("content", {})
                    html = content.get("text/html", {}).get("schema", {})
                    if "$ref" in html and "application/json" not in content:
                        content["application/json"] = content.pop("text/html")
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
    return app


PROGRAM_BODY = {
    "requestBody": {
        "required": True,
        "content": {"application/json": {"schema": {"$ref": "#/components/schemas/ProgramSpec"}}},
    }
}


def _live_request(text: str | None) -> tuple[str | None, str | None]:
    """A page's message to the live feed, ``{"patient": CODE or null}``: ``(code, None)``,
    or ``(None, what is wrong)``."""
    if text is None:
        return None, "expected text (JSON), got binary data"
    if len(text) > LIVE_MESSAGE_MAX_CHARS:
        return None, f"longer than {LIVE_MESSAGE_MAX_CHARS} characters"
    try:
        parsed = json.loads(text)
    except (ValueError, RecursionError):
        return None, "not JSON"
    if not isinstance(parsed, dict) or set(parsed) != {"patient"}:
        return None, 'expected {"patient": CODE or null}'
    code = parsed["patient"]
    if code is not None and not (isinstance(code, str) and re.fullmatch(CODE_PATTERN, code)):
        return None, f"patient: not a patient's code ({CODE_PATTERN})"
    return code, None
