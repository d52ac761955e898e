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
import re
from datetime import datetime
from pathlib import Path
from typing import Annotated, Any, Literal

from fastapi import FastAPI, Form, HTTPException, Request, WebSocket, WebSocketDisconnect
from fastapi.exceptions import RequestValidationError
from fastapi.responses import HTMLResponse, JSONResponse, RedirectResponse, Response
from fastapi.staticfiles import StaticFiles
from fastapi.templating import Jinja2Templates
from pydantic import BaseModel, ConfigDict, Field
from starlette.concurrency import run_in_threadpool
from starlette.middleware.sessions import SessionMiddleware
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from rehabpm.console.config import ConsoleConfig
from rehabpm.console.runs import NoRunError, RunBusyError, RunManager
from rehabpm.console.security import (
    ENGINEER,
    THERAPIST,
    AccessGuard,
    Login,
    LoginRegistry,
    csrf_token,
    require_role,
    session_secret,
)
from rehabpm.paths import PATIENTS
from rehabpm.sessions.db import Database, SessionsError

__all__ = ["COOKIE", "LIVE_PERIOD_IDLE_S", "LIVE_PERIOD_S", "create_app"]

HERE = Path(__file__).resolve().parent
COOKIE = "rehabpm_session"
LIVE_PERIOD_S = 0.025
"""The live feed's period during a run (40 Hz; the loop publishes at 50 Hz)."""
LIVE_PERIOD_IDLE_S = 0.2
CODE_PATTERN = r"^[A-Z]{1,4}-[0-9]{3,6}$"
PROGRAM_PATTERN = r"^[a-z0-9][a-z0-9_-]{1,63}$"
USERNAME_PATTERN = r"^[a-z][a-z0-9_.-]{2,31}$"

CONTENT_SECURITY_POLICY = (
    "default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; "
    "img-src 'self' data:; connect-src 'self'; frame-ancestors 'none'; base-uri 'none'; "
    "form-action 'self'"
)
"""Nothing from elsewhere, no inline script (the page's data comes as JSON elements);
inline styles and ``data:`` images for the session reports' figures."""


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
    """Start a program for a patient (``duration_s`` caps each exercise: tests, demos)."""

    patient: str = Field(pattern=CODE_PATTERN)
    program: str = Field(pattern=PROGRAM_PATTERN)
    duration_s: float | None = Field(default=None, gt=0.0, le=3600.0)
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
    current: str = Field(min_length=1, max_length=256)
    new: str = Field(min_length=8, max_length=256)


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


def _sessions(
    db: Database, code: str | None = None, session_id: int | None = None, *, full: bool = False
) -> list:
    """The sessions (newest first, at most 200) as the history lists them; ``full`` adds
    their settings, exercises (metrics, parameters) and safety events."""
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
        out = []
        for record in session.scalars(query.limit(200)):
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


class _SecurityHeaders:
    """Adds the pages' security headers (CSP, no sniffing, no framing, no referrer)."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def send_with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = list(message.get("headers", []))
                headers += [
                    (b"content-security-policy", CONTENT_SECURITY_POLICY.encode()),
                    (b"x-content-type-options", b"nosniff"),
                    (b"x-frame-options", b"DENY"),
                    # Not no-referrer: with it a browser sends "Origin: null" on a form's
                    # POST, which the CSRF guard refuses.
                    (b"referrer-policy", b"same-origin"),
                    (b"cache-control", b"no-store"),
                ]
                message = {**message, "headers": headers}
            await send(message)

        await self.app(scope, receive, send_with_headers)


# --------------------------------------------------------------------------- #
# The application
# --------------------------------------------------------------------------- #


def create_app(
    db: Database, *, config: ConsoleConfig | None = None, runs: RunManager | None = None
) -> FastAPI:
    """The console for ``db`` (an open :class:`rehabpm.sessions.Database`).

    ``config``: where it is served matters for its cookies (``Secure`` under TLS) and
    the login's lifetime. ``runs``: the run manager (default: a new one for ``db``).
    """
    from rehabpm.sessions import accounts, calibration, patients, programs, runner, settings
    from rehabpm.sessions.audit import audit
    from rehabpm.sessions.fitting import ProgramDoesNotFitError

    config = config or ConsoleConfig()
    registry = LoginRegistry(config.session_lifetime_s)
    runs = runs or RunManager(db)

    @contextlib.asynccontextmanager
    async def lifespan(_app: FastAPI):
        yield
        runs.close()

    app = FastAPI(
        title="rehabpm console", docs_url=None, redoc_url=None, openapi_url=None,
        lifespan=lifespan,
    )  # fmt: skip
    app.state.db = db
    app.state.runs = runs
    app.state.registry = registry
    app.state.config = config
    # Outermost last: the session's cookie is read before the guard asks for the login.
    app.add_middleware(AccessGuard, registry=registry, secure=config.secure)
    app.add_middleware(
        SessionMiddleware, secret_key=session_secret(db.data_dir), session_cookie=COOKIE,
        max_age=int(config.session_lifetime_s), same_site="strict", https_only=config.secure,
    )  # fmt: skip
    app.add_middleware(_SecurityHeaders)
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

    # -- login ------------------------------------------------------------------------

    @app.get("/login", response_class=HTMLResponse)
    def login_page(request: Request) -> Response:
        if registry.get(request.session.get("sid")) is not None:
            return RedirectResponse("/", status_code=303)
        return page(request, "login.html", error=None)

    @app.post("/login", response_class=HTMLResponse)
    def login_submit(
        request: Request,
        username: Annotated[str, Form(max_length=64)] = "",
        password: Annotated[str, Form(max_length=256)] = "",
    ) -> Response:
        username = username.strip()
        account = None
        if re.fullmatch(USERNAME_PATTERN, username) and password:
            account = accounts.authenticate(db, username, password)
        if account is None:
            audit(db, username[:32] or "(none)", "login.refused", username[:64],
                  None, remote=_remote(request))  # fmt: skip
            return page(request, "login.html", status_code=401,
                        error="Wrong user name or password.")  # fmt: skip
        login = registry.open(account.username, account.role)
        request.session.clear()
        request.session["sid"] = login.sid
        request.session["csrf"] = None  # a new token for the logged-in session
        csrf_token(request.session)
        audit(db, account.username, "login", account.username, {"role": account.role},
              remote=_remote(request))  # fmt: skip
        return RedirectResponse("/", status_code=303)

    @app.post("/logout")
    def logout(request: Request) -> Response:
        login = _login(request)
        registry.close(login.sid)
        request.session.clear()
        note(request, "logout", login.username)
        return RedirectResponse("/login", status_code=303)

    # -- pages -------------------------------------------------------------------------

    @app.get("/", response_class=HTMLResponse)
    def therapist_view(request: Request) -> Response:
        login = _login(request)
        account = accounts.get_account(db, login.username)
        # The history is in the page itself (shown before any script runs); the script
        # refreshes it when a run ends.
        return page(request, "index.html", bases=_bases(), history=_sessions(db), data={
            "user": login.username, "role": login.role,
            "must_change_password": bool(account and account.must_change_password),
        })  # fmt: skip

    @app.get("/patient-view", response_class=HTMLResponse)
    def patient_view(request: Request) -> Response:
        login = _login(request)
        return page(request, "patient.html", data={"user": login.username, "role": login.role})

    @app.get("/settings", response_class=HTMLResponse)
    def settings_page(request: Request) -> Response:
        login = _login(request)
        if login.role != ENGINEER:
            return page(request, "forbidden.html", status_code=403,
                        message="Only an engineer may change the robot's settings.")  # fmt: skip
        return page(request, "settings.html", robots=_robots(),
                    data={"user": login.username, "role": login.role})  # fmt: skip

    @app.get("/sessions/{session_id}/report", response_class=HTMLResponse)
    def report_page(request: Request, session_id: int) -> Response:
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
        if accounts.authenticate(db, login.username, body.current) is None:
            raise HTTPException(status_code=400, detail="current: wrong password")
        accounts.set_password(db, login.username, body.new)  # audited there
        return {"changed": True}

    @app.get("/api/patients")
    def patient_list(request: Request) -> list[dict]:
        _login(request)
        return [_patient_json(p) for p in patients.list_patients(db)]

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
    def patient_get(request: Request, code: str) -> dict:
        _login(request)
        record = patients.get_patient(db, code)
        return {
            **_patient_json(record),
            "calibrations": [_calibration_json(c) for c in calibration.list_calibrations(db, code)],
        }

    @app.get("/api/patients/{code}/progress")
    def patient_progress(request: Request, code: str) -> list[dict]:
        _login(request)
        from rehabpm.sessions.report import progress

        patients.get_patient(db, code)
        return runner.json_safe(progress(db, code))

    @app.post("/api/patients/{code}/calibrate", status_code=202)
    def calibrate(request: Request, code: str) -> dict:
        login = _login(request)
        require_role(login, THERAPIST)
        run = runs.start_calibration(code, operator=login.username)
        note(request, "rom.calibrate.start", code, {"runner_pid": run["runner_pid"]})
        return run

    @app.post("/api/calibrations/{calibration_id}/accept")
    def calibration_accept(request: Request, calibration_id: int) -> dict:
        login = _login(request)
        accepted = calibration.accept_calibration(db, calibration_id, by=login.username)
        return _calibration_json(accepted)

    @app.get("/api/programs")
    def program_list(request: Request) -> list[dict]:
        _login(request)
        return [_program_json(p) for p in programs.list_programs(db)]

    @app.post("/api/programs", status_code=201)
    async def program_add(request: Request) -> dict:
        login = _login(request)
        try:
            raw = await request.json()
        except ValueError:
            raise HTTPException(status_code=400, detail="body: not JSON") from None
        if not isinstance(raw, dict):
            raise HTTPException(status_code=422, detail="body: expected a program (an object)")
        spec = programs.ProgramSpec.from_mapping(raw)  # SessionsError: 400, naming the place
        program = await run_in_threadpool(programs.add_program, db, spec, by=login.username)
        return _program_json(programs.get_program(db, program.name))

    # -- the API: sessions and the run ------------------------------------------------

    @app.get("/api/sessions")
    def session_list(request: Request, patient: str | None = None) -> list[dict]:
        _login(request)
        return runner.json_safe(_sessions(db, code=patient))

    @app.get("/api/sessions/{session_id}")
    def session_get(request: Request, session_id: int) -> dict:
        _login(request)
        found = _sessions(db, session_id=session_id, full=True)
        if not found:
            raise HTTPException(status_code=404, detail=f"no session {session_id}")
        return runner.json_safe(found[0])

    @app.post("/api/sessions/{session_id}/notes")
    def session_notes(request: Request, session_id: int, body: NotesIn) -> dict:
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
        return run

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
    def account_list(request: Request) -> list[dict]:
        require_role(_login(request), ENGINEER)
        return [
            {"username": a.username, "role": a.role, "active": a.active,
             "must_change_password": a.must_change_password, "created_at": _iso(a.created_at)}
            for a in accounts.list_accounts(db)
        ]  # fmt: skip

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
                message = await websocket.receive_json()
                code = message.get("patient") if isinstance(message, dict) else None
                if code is None or re.fullmatch(CODE_PATTERN, str(code)):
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
        due = loop.time()
        try:
            while not listener.done():
                if registry.get(login.sid) is None:  # logged out meanwhile
                    await websocket.close(code=4401, reason="logged out")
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

    return app
