"""The console's door: logins, roles, CSRF, the live feed's origin, validated and bounded
inputs, the login throttle, one-time passwords, idle logins, and a run's login kept.

A real server (uvicorn, in a thread, on a free loopback port) serves a real SQLite
database in a temporary folder; httpx and the websockets client talk to it as a
browser would. Runs are held by a stand-in runner process (``console_stub_runner``:
no twin); the logins' and the throttle's time is a clock the tests move on, so that no
test waits for a real delay or idle time.
"""

from __future__ import annotations

import json
import re
import socket
import subprocess
import threading
import time
from datetime import timedelta

import httpx
import pytest
import sqlalchemy as sa
import uvicorn
from fastapi.routing import APIRoute, APIWebSocketRoute
from starlette.routing import Mount
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from console_stub_runner import stub_python
from rehabpm.components.operator import OperatorLink
from rehabpm.console.app import COOKIE, create_app
from rehabpm.console.config import ConsoleConfig, TlsConfig
from rehabpm.console.runs import RunManager
from rehabpm.console.security import (
    MAX_BODY_BYTES,
    MAX_JSON_DEPTH,
    AttemptGate,
    LoginEnd,
    LoginRegistry,
    json_depth,
)
from rehabpm.paths import REPO, ROBOTS
from rehabpm.sessions.accounts import (
    ACCOUNT_SCHEDULE,
    ADDRESS_SCHEDULE,
    create_account,
    initialise,
    set_password,
)
from rehabpm.sessions.audit import audit_entries
from rehabpm.sessions.db import open_database
from rehabpm.sessions.models import ConsoleLogin, Program, ProgramExercise, utc_now
from rehabpm.sessions.patients import add_patient, list_patients

THERAPIST = ("thera", "knee-ankle-hip-1")
ENGINEER_PASSWORD = "calibrated-brakes-77"
SAMPLE_PARAMETERS = {"code": "P-0001", "session_id": "1", "calibration_id": "1",
                     "username": "thera"}  # fmt: skip
RENEWED = "-Renewed-1"
"""What :func:`log_in` appends to a one-time password it has to change."""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Server:
    """uvicorn serving ``app`` on 127.0.0.1 in a thread (``ssl``: uvicorn's TLS options)."""

    def __init__(self, app, **ssl) -> None:
        self.port = free_port()
        self.scheme = "https" if ssl else "http"
        config = uvicorn.Config(app, host="127.0.0.1", port=self.port, log_level="warning",
                                ws="websockets-sansio", timeout_graceful_shutdown=2,
                                ws_max_size=4096, **ssl)  # fmt: skip
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    @property
    def url(self) -> str:
        return f"{self.scheme}://127.0.0.1:{self.port}"

    @property
    def ws_url(self) -> str:
        return self.url.replace("http", "ws", 1) + "/ws/live"

    def __enter__(self) -> Server:
        self.thread.start()
        deadline = time.monotonic() + 20
        while not self.server.started:
            assert time.monotonic() < deadline, "the console did not start"
            time.sleep(0.02)
        return self

    def __exit__(self, *exc) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=10)


class Clock:
    """The time the console's logins and throttle go by: now, until a test moves it on."""

    def __init__(self) -> None:
        self.now = utc_now()

    def __call__(self):
        return self.now

    def advance(self, seconds: float) -> None:
        self.now += timedelta(seconds=seconds)


OPEN: list[httpx.Client] = []


def client(url: str, **options) -> httpx.Client:
    """An HTTP client of ``url`` that does not follow redirects, closed after the test."""
    http = httpx.Client(base_url=url, follow_redirects=False, timeout=20, **options)
    OPEN.append(http)
    return http


@pytest.fixture(autouse=True)
def _close_clients():
    yield
    while OPEN:
        OPEN.pop().close()


def login_form(http: httpx.Client, user: str, password: str) -> httpx.Response:
    """Send the login form as a browser does (its CSRF field from the login page)."""
    token = re.search(r'name="csrf_token" value="([^"]+)"', http.get("/login").text).group(1)
    return http.post("/login", data={"username": user, "password": password,
                                     "csrf_token": token})  # fmt: skip


def log_in(url: str, user: str, password: str, **options) -> httpx.Client:
    """A client logged in as ``user``, its CSRF header set (AssertionError on refusal).

    A one-time password is changed first (to ``password + RENEWED``), as the console
    asks: nothing else is allowed before.
    """
    http = client(url, **options)
    answer = login_form(http, user, password)
    assert answer.status_code == 303, answer.text
    http.headers["X-CSRF-Token"] = http.get("/api/me").json()["csrf"]
    if answer.headers["location"] == "/password":
        changed = http.post("/api/account/password",
                            json={"current": password, "new": password + RENEWED})  # fmt: skip
        assert changed.status_code == 200, changed.text
    return http


def ws_cookie(http: httpx.Client) -> dict:
    return {"Cookie": f"{COOKIE}={http.cookies[COOKIE]}"}


def make_console(folder, *, hold: bool = False, clock: Clock | None = None, **config):
    """A database with an engineer (its password set), a therapist and a patient, and the
    console's app for it; runs go to the stand-in runner."""
    db = open_database(folder / "clinic.db")
    initialise(db)
    set_password(db, "engineer", ENGINEER_PASSWORD)
    create_account(db, THERAPIST[0], "therapist", THERAPIST[1], by="engineer")
    add_patient(db, "P-0001", consent=True, by="engineer")
    runs = RunManager(db, python=stub_python(folder, hold=hold))
    app = create_app(db, runs=runs, clock=clock or Clock(), config=ConsoleConfig(**config))
    return db, app


@pytest.fixture(scope="module")
def console(tmp_path_factory):
    db, app = make_console(tmp_path_factory.mktemp("console"))
    with Server(app) as server:
        yield server, app, db, ("engineer", ENGINEER_PASSWORD)
    db.close()


@pytest.fixture
def fresh(tmp_path):
    """A console of its own (its throttle counts start at nothing), with a clock the test
    moves on and a runner that holds its run until the test stops it."""
    clock = Clock()
    db, app = make_console(tmp_path, hold=True, clock=clock)
    with Server(app) as server:
        yield server, app, db, clock
    app.state.runs.close()
    db.close()


def _routes(app):
    """Every route the app registered: ``(kind, method, path)``, paths with sample values."""
    found = []
    for route in app.routes:
        path = getattr(route, "path", "")
        for name, value in SAMPLE_PARAMETERS.items():
            path = path.replace("{" + name + "}", value)
        if isinstance(route, APIRoute):
            found += [("http", method, path) for method in sorted(route.methods)]
        elif isinstance(route, APIWebSocketRoute):
            found.append(("ws", "GET", path))
        elif isinstance(route, Mount):
            found += [("http", "GET", f"{path}/app.js"), ("http", "GET", f"{path}/style.css")]
        else:  # a route type this test does not know: fail rather than skip it
            raise AssertionError(f"unknown route {route!r}")
    return found


# --------------------------------------------------------------------------- #
# The door
# --------------------------------------------------------------------------- #


def test_every_route_but_the_login_refuses_a_request_without_a_login(console):
    server, app, _, _ = console
    routes = _routes(app)
    assert len(routes) >= 33  # the pages, the API, the live feed, the static files
    anonymous = client(server.url)
    forged = client(server.url, cookies={COOKIE: "eyJzaWQiOiAiYWJjIn0=.forged.signature"})
    checked = 0
    for kind, method, path in routes:
        if path == "/login" or method == "HEAD":
            continue
        for visitor in (anonymous, forged):
            if kind == "ws":
                with pytest.raises(InvalidStatus) as refused:
                    headers = {"Cookie": f"{COOKIE}={visitor.cookies.get(COOKIE, '')}"}
                    connect(server.ws_url, origin=server.url,
                            additional_headers=headers, open_timeout=10)  # fmt: skip
                assert refused.value.response.status_code == 401, path
                continue
            answer = visitor.request(method, path, json={} if method == "POST" else None)
            page = method == "GET" and not path.startswith(("/api/", "/static/"))
            if page:
                assert (answer.status_code, answer.headers["location"]) == (303, "/login"), path
                assert answer.content == b"", path
            else:
                assert answer.status_code == 401, (method, path, answer.status_code)
                assert answer.json() == {"detail": "not logged in"}, path
            checked += 1
    assert checked >= 2 * 31


def test_a_wrong_password_is_refused_and_audited(console):
    server, _, db, (user, password) = console
    http = client(server.url)
    wrong = login_form(http, user, password + "x")
    assert wrong.status_code == 401
    assert 'data-testid="login-error"' in wrong.text and "Wrong user name or password" in wrong.text
    assert http.get("/api/me").status_code == 401  # no login came of it
    entries = [e for e in audit_entries(db, limit=20) if e.action.startswith("login")]
    assert (entries[0].action, entries[0].target, entries[0].remote) == (
        "login.refused", user, "127.0.0.1",
    )  # fmt: skip
    assert entries[0].detail["failures"]["account"] >= 1
    right = login_form(http, user, password)
    assert (right.status_code, right.headers["location"]) == (303, "/")
    entry = next(e for e in audit_entries(db, limit=20) if e.action.startswith("login"))
    assert (entry.action, entry.username, entry.detail) == ("login", user, {"role": "engineer"})


def test_the_login_cookie_is_httponly_and_same_site_strict(console):
    server, _, _, (user, password) = console
    http = client(server.url)
    first = http.get("/login")
    token = re.search(r'name="csrf_token" value="([^"]+)"', first.text).group(1)
    answer = http.post("/login", data={"username": user, "password": password,
                                       "csrf_token": token})  # fmt: skip
    cookie = answer.headers["set-cookie"].lower()
    assert cookie.startswith(f"{COOKIE}=")
    assert "httponly" in cookie and "samesite=strict" in cookie and "max-age=28800" in cookie
    assert "secure" not in cookie  # plain HTTP on the loopback
    # The login gets a new CSRF token: the one of the login page no longer works.
    assert http.get("/api/me").json()["csrf"] != token
    assert "default-src 'self'" in answer.headers["content-security-policy"]


def test_a_state_change_without_the_csrf_token_is_refused(console):
    server, app, db, (user, password) = console
    http = log_in(server.url, user, password)
    token = http.headers.pop("X-CSRF-Token")
    posts = [path for kind, method, path in _routes(app) if method == "POST" and kind == "http"]
    assert len(posts) >= 14
    for path in posts:
        if path == "/login":
            continue
        for headers in ({}, {"X-CSRF-Token": "not-the-token"}):
            answer = http.post(path, json={"code": "P-0099", "consent": True}, headers=headers)
            assert answer.status_code == 403, (path, answer.status_code, answer.text)
            assert "CSRF" in answer.json()["detail"]
    assert "P-0099" not in {p.code for p in list_patients(db)}  # nothing was made
    # A form without the token (the logout form's field left out) is refused too ...
    assert http.post("/logout", data={"x": "1"}).status_code == 403
    # ... and so is the login form without its field.
    anonymous = client(server.url)
    anonymous.get("/login")
    refused = anonymous.post("/login", data={"username": user, "password": password})
    assert refused.status_code == 403
    # With the token, from the console's own origin only.
    http.headers["X-CSRF-Token"] = token
    cross = http.post("/api/patients", json={"code": "P-0098", "consent": True},
                      headers={"Origin": "http://evil.example"})  # fmt: skip
    assert cross.status_code == 403 and cross.json()["detail"] == "wrong origin"
    made = http.post("/api/patients", json={"code": "P-0098", "consent": True})
    assert made.status_code == 201, made.text


def test_a_therapist_cannot_change_the_settings_an_engineer_can(console):
    server, _, db, (user, password) = console
    therapist = log_in(server.url, *THERAPIST)
    page = therapist.get("/settings")
    assert page.status_code == 403
    assert "settings-robot" not in page.text and "settings-save" not in page.text
    assert 'data-testid="view-settings"' not in therapist.get("/").text
    assert therapist.get("/api/settings").status_code == 403
    refused = therapist.post("/api/settings", json={"seed": 7})
    assert refused.status_code == 403 and "engineer" in refused.json()["detail"]
    assert therapist.post("/api/accounts", json={"username": "mallory"}).status_code == 403
    assert therapist.post("/api/accounts/thera/unlock").status_code == 403
    engineer = log_in(server.url, user, password)
    assert 'data-testid="settings-robot"' in engineer.get("/settings").text
    saved = engineer.post("/api/settings", json={"seed": 7, "robot": "paper"})
    assert saved.status_code == 200, saved.text
    assert (saved.json()["seed"], saved.json()["robot"]) == (7, "paper")
    changes = [e for e in audit_entries(db, limit=20) if e.action == "setting.change"]
    assert {(e.target, e.username, e.remote, e.detail["to"]) for e in changes[:2]} == {
        ("seed", user, "127.0.0.1", 7), ("robot", user, "127.0.0.1", "paper"),
    }  # fmt: skip
    engineer.post("/api/settings", json={"seed": 0, "robot": None})  # as it was


def test_inputs_are_validated_with_the_field_named(console):
    server, _, _, (user, password) = console
    http = log_in(server.url, user, password)
    name = http.post("/api/patients", json={"code": "Jane Doe", "consent": True})
    assert name.status_code == 422
    assert name.json()["detail"].startswith("code: String should match pattern")
    extra = http.post("/api/patients", json={"code": "P-0002", "consent": True, "name": "Jane"})
    assert extra.status_code == 422 and "name: Extra inputs are not permitted" in extra.text
    mass = http.post("/api/patients", json={"code": "P-0002", "consent": True,
                                            "body_mass_kg": 900})  # fmt: skip
    assert mass.status_code == 422 and mass.json()["errors"][0]["field"] == "body_mass_kg"
    consent = http.post("/api/patients", json={"code": "P-0002", "consent": False})
    assert consent.status_code == 400 and consent.json()["detail"].startswith("consent:")
    program = http.post("/api/programs", json={
        "name": "bad-one", "exercises": [{"exercise": "knee_flexion_extension",
                                          "parameters": {"speed_deg_s": -3}}],
    })  # fmt: skip
    assert program.status_code == 400
    assert "exercises[0].parameters.speed_deg_s" in program.json()["detail"]
    scale = http.post("/api/settings", json={"force_limit_scale": 1.5})
    assert scale.status_code == 422 and scale.json()["errors"][0]["field"] == "force_limit_scale"
    robot = http.post("/api/settings", json={"robot": "mars"})
    assert robot.status_code == 400 and robot.json()["detail"].startswith("robot:")
    assert http.post("/api/run/estop").status_code == 409  # nothing to stop


def test_the_live_feed_needs_a_login_and_the_consoles_origin(console):
    server, _, _, (user, password) = console
    http = log_in(server.url, user, password)
    for origin in ("http://evil.example", None):
        with pytest.raises(InvalidStatus) as refused:
            connect(server.ws_url, origin=origin, additional_headers=ws_cookie(http),
                    open_timeout=10)  # fmt: skip
        assert refused.value.response.status_code == 403
    with connect(server.ws_url, origin=server.url, additional_headers=ws_cookie(http),
                 open_timeout=10) as ws:  # fmt: skip
        message = json.loads(ws.recv(timeout=10))
        assert message["run"] == {"state": "idle"}
        assert len(message["scene"]["segments"]) == 17  # the robot alone at home
        ws.send(json.dumps({"patient": "P-0001"}))
        deadline = time.monotonic() + 10
        while len(message["scene"]["segments"]) != 22:  # ... then with the patient's leg
            assert time.monotonic() < deadline
            message = json.loads(ws.recv(timeout=10))


def test_logging_out_ends_the_login_on_the_server(console):
    server, _, db, (user, password) = console
    http = log_in(server.url, user, password)
    stolen = http.cookies[COOKIE]
    out = http.post("/logout", headers={"X-CSRF-Token": http.headers["X-CSRF-Token"]})
    assert (out.status_code, out.headers["location"]) == (303, "/login")
    replay = client(server.url, cookies={COOKIE: stolen}).get("/api/patients")
    assert replay.status_code == 401  # the cookie is still signed, the login is gone
    assert audit_entries(db, limit=1)[0].action == "logout"


def test_a_login_is_kept_in_the_database_across_a_restart(tmp_path):
    db, app = make_console(tmp_path)
    with Server(app) as server:
        http = log_in(server.url, *THERAPIST)
        assert http.get("/api/patients").status_code == 200
    with db.session() as session:
        [(token_sha256, username, ended)] = session.execute(
            sa.text("SELECT token_sha256, username, ended_at FROM console_logins")
        ).all()
    assert (len(token_sha256), username, ended) == (64, THERAPIST[0], None)
    assert http.cookies[COOKIE] not in token_sha256  # the digest, never the id
    again = create_app(db, runs=RunManager(db, python=stub_python(tmp_path, hold=False)))
    with Server(again) as restarted:
        replay = client(restarted.url, cookies={COOKIE: http.cookies[COOKIE]})
        assert replay.get("/api/patients").status_code == 200
    db.close()


def test_under_tls_the_cookie_is_secure(tmp_path):
    cert, key = tmp_path / "cert.pem", tmp_path / "key.pem"
    subprocess.run(
        ["openssl", "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1",
         "-nodes", "-days", "1", "-subj",
         "/CN=127.0.0.1", "-keyout", str(key), "-out", str(cert)],
        check=True, capture_output=True, timeout=60,
    )  # fmt: skip
    config = ConsoleConfig(tls=TlsConfig(certfile=cert, keyfile=key))
    with open_database(tmp_path / "tls.db") as db:
        user, password = initialise(db)
        app = create_app(db, config=config)
        with Server(app, ssl_certfile=str(cert), ssl_keyfile=str(key)) as server:
            assert server.url.startswith("https://")
            http = client(server.url, verify=False)
            answer = login_form(http, user, password)
            assert answer.status_code == 303
            assert "; secure" in answer.headers["set-cookie"].lower()
            http.close()


# --------------------------------------------------------------------------- #
# Bad input: a 4xx, never a 500
# --------------------------------------------------------------------------- #


def test_a_programs_robot_is_a_bundled_name_and_no_file_is_probed(console):
    server, _, _, (user, password) = console
    http = log_in(server.url, user, password)
    program = {"name": "robot-probe", "exercises": [{"exercise": "knee_flexion_extension"}]}
    existing = [str(ROBOTS / "paper"), str(REPO / "pyproject"), "../pyproject", "paper.toml"]
    missing = ["/some/dir/evil_robot", str(ROBOTS / "nowhere"), "../nowhere"]
    answers = {}
    for robot in existing + missing:
        answer = http.post("/api/programs", json={**program, "robot": robot})
        answers[robot] = (answer.status_code, answer.json()["detail"].replace(repr(robot), "X"))
    # The same answer whether the path names a file or not: nothing is probed.
    assert set(answers.values()) == {
        (400, "robot: String should match pattern '^[a-z0-9_]{1,64}$'")
    }, answers
    unknown = http.post("/api/programs", json={**program, "robot": "evil_robot"})
    assert unknown.status_code == 400 and "no bundled robot 'evil_robot'" in unknown.text
    made = http.post("/api/programs", json={**program, "robot": "paper"})
    assert made.status_code == 201 and made.json()["robot"] == "paper"


def test_a_stored_program_whose_robot_is_no_robot_file_is_refused_before_a_run(console):
    server, app, db, (user, password) = console
    http = log_in(server.url, user, password)
    # As a database written before robots were names may hold it.
    with db.session() as session:
        exercise = ProgramExercise(position=0, exercise="knee_flexion_extension",
                                   mode="passive", parameters={}, progression={})  # fmt: skip
        session.add(Program(name="old-path-robot", robot="../pyproject", created_by="old",
                            exercises=[exercise]))  # fmt: skip
    answer = http.post("/api/sessions", json={"patient": "P-0001", "program": "old-path-robot"})
    assert answer.status_code == 400, answer.text
    assert answer.json()["detail"].startswith("robot: no bundled robot")
    assert app.state.runs.describe() == {"state": "idle"}  # no runner was started


def test_bodies_and_programs_are_bounded(console):
    server, _, _, (user, password) = console
    http = log_in(server.url, user, password)
    exercise = {"exercise": "knee_flexion_extension"}
    huge = http.post("/api/programs", json={"name": "huge", "description": "x" * (20 << 20),
                                            "exercises": [exercise]})  # fmt: skip
    assert huge.status_code == 413 and huge.json()["detail"] == "body: larger than 64 KiB"
    just = http.post("/api/notes-nowhere", content=b"x" * (MAX_BODY_BYTES + 1),
                     headers={"Content-Type": "application/json"})  # fmt: skip
    assert just.status_code == 413
    long_text = http.post("/api/programs", json={"name": "long-text", "description": "x" * 2001,
                                                 "exercises": [exercise]})  # fmt: skip
    assert long_text.status_code == 400
    assert long_text.json()["detail"].startswith("description: String should have at most 2000")
    many = http.post("/api/programs", json={"name": "many", "exercises": [exercise] * 21})
    assert many.status_code == 400
    assert many.json()["detail"].startswith("exercises: List should have at most 20 items")
    twenty = http.post("/api/programs", json={"name": "twenty", "exercises": [exercise] * 20})
    assert twenty.status_code == 201, twenty.text
    notes = http.post("/api/sessions/1/notes", json={"notes": "n" * 4001})
    assert notes.status_code == 422 and notes.json()["errors"][0]["field"] == "notes"


def test_lists_are_paginated(console):
    server, _, _, (user, password) = console
    http = log_in(server.url, user, password)
    for k in range(3):
        http.post("/api/programs", json={"name": f"page-{k}", "exercises": [
            {"exercise": "knee_flexion_extension"}]})  # fmt: skip
    everything = http.get("/api/programs", params={"limit": 500})
    total = int(everything.headers["x-total-count"])
    assert total == len(everything.json()) >= 5  # two bundled, three here (and others)
    names = [p["name"] for p in everything.json()]
    assert names == sorted(names)
    second = http.get("/api/programs", params={"limit": 2, "offset": 2})
    assert [p["name"] for p in second.json()] == names[2:4]
    assert int(second.headers["x-total-count"]) == total
    assert len(http.get("/api/programs").json()) == min(total, 100)  # the default page
    for path in ("/api/programs", "/api/patients", "/api/sessions", "/api/accounts"):
        answer = http.get(path, params={"limit": 1})
        assert answer.status_code == 200 and len(answer.json()) <= 1, path
        assert "x-total-count" in answer.headers, path
        for bad in ({"limit": 0}, {"limit": 501}, {"offset": -1}, {"offset": 2**63}):
            assert http.get(path, params=bad).status_code == 422, (path, bad)
    accounts = http.get("/api/accounts", params={"limit": 1, "offset": 1}).json()
    assert [a["username"] for a in accounts] == ["thera"]  # "engineer", then "thera"


def test_ids_beyond_64_bits_and_odd_paths_are_a_422(console):
    server, _, _, (user, password) = console
    http = log_in(server.url, user, password)
    for value in (str(2**63), str(2**64 + 5), "-1", "0", "abc"):
        for method, path in (("GET", f"/api/sessions/{value}"),
                             ("GET", f"/sessions/{value}/report"),
                             ("POST", f"/api/calibrations/{value}/accept"),
                             ("POST", f"/api/sessions/{value}/notes")):  # fmt: skip
            answer = http.request(method, path, json={"notes": "x"} if method == "POST" else None)
            assert answer.status_code == 422, (method, path, answer.status_code, answer.text)
            assert answer.json()["errors"][0]["field"].endswith("_id"), answer.text
    assert http.get(f"/api/sessions/{2**63 - 1}").status_code == 404  # the largest id: none
    assert http.get("/api/patients/Jane%20Doe").status_code == 422
    assert http.get("/api/sessions", params={"patient": "x" * 5000}).status_code == 422


def test_a_deeply_nested_body_is_a_400(console):
    server, _, _, (user, password) = console
    http = log_in(server.url, user, password)
    assert json_depth(b'{"a": [1, {"b": "[[[[["}]}') == 3  # brackets in strings do not count
    deep = b"[" * 30_000 + b"]" * 30_000  # 60 kB: within the size limit
    for path in ("/api/programs", "/api/patients", "/api/settings"):
        answer = http.post(path, content=deep, headers={"Content-Type": "application/json"})
        assert answer.status_code == 400, (path, answer.status_code)
        assert answer.json()["detail"] == f"body: JSON nested deeper than {MAX_JSON_DEPTH} levels"
    not_json = http.post("/api/programs", content=b"{nope", headers={
        "Content-Type": "application/json"})  # fmt: skip
    assert not_json.status_code == 400 and not_json.json()["detail"] == "body: not JSON"


def test_a_run_duration_must_be_a_whole_number_of_loop_periods(console):
    server, app, _, (user, password) = console
    http = log_in(server.url, user, password)
    for duration_s in (0.000001, 0.5, 1.0005, 3601):
        answer = http.post("/api/sessions", json={"patient": "P-0001",
                                                  "program": "knee_passive_short",
                                                  "duration_s": duration_s})  # fmt: skip
        assert answer.status_code == 422, (duration_s, answer.text)
        assert answer.json()["errors"][0]["field"] == "duration_s"
    assert app.state.runs.describe() == {"state": "idle"}
    started = http.post("/api/sessions", json={"patient": "P-0001",
                                               "program": "knee_passive_short",
                                               "duration_s": 2.5})  # fmt: skip
    assert started.status_code == 202, started.text  # the stand-in runner exits at once
    assert app.state.runs.active or app.state.runs.describe()["state"] == "failed"


def test_the_operator_links_report_survives_a_run_that_failed_before_configure():
    # run_deployment reads every attachment's report while it handles the run's failure
    # (a duration that is no multiple of the period): it raised AttributeError there.
    report = OperatorLink("operator", {}).report
    assert report == {"rows_published": 0, "rows_dropped": 0, "last_command": None,
                      "faults": []}  # fmt: skip


def test_a_live_feed_message_that_is_not_a_request_closes_the_socket_cleanly(console):
    server, _, _, (user, password) = console
    http = log_in(server.url, user, password)
    for sent, reason in (
        ("not json", "message: not JSON"),
        (b"\x00\x01", "message: expected text (JSON), got binary data"),
        (json.dumps({"patient": "Jane Doe"}), "message: patient: not a patient's code"),
        (json.dumps({"patient": "P-0001", "x": 1}), 'message: expected {"patient"'),
        (json.dumps({"patient": "P" * 300}), "message: longer than 256 characters"),
        ("[" * 3000, "message: longer than 256 characters"),
    ):
        with connect(server.ws_url, origin=server.url, additional_headers=ws_cookie(http),
                     open_timeout=10) as ws:  # fmt: skip
            ws.recv(timeout=10)
            ws.send(sent)
            with pytest.raises(ConnectionClosed) as closed:
                while True:
                    ws.recv(timeout=10)
            assert closed.value.rcvd.code == 1003, (sent, closed.value.rcvd)
            assert closed.value.rcvd.reason.startswith(reason), closed.value.rcvd.reason
    # Larger than the server's frame limit (4 KiB): refused by the server itself.
    with connect(server.ws_url, origin=server.url, additional_headers=ws_cookie(http),
                 open_timeout=10) as ws:  # fmt: skip
        ws.recv(timeout=10)
        ws.send("x" * 5000)
        with pytest.raises(ConnectionClosed) as closed:
            while True:
                ws.recv(timeout=10)
        assert closed.value.rcvd.code == 1009
    with connect(server.ws_url, origin=server.url, additional_headers=ws_cookie(http),
                 open_timeout=10) as ws:  # fmt: skip
        assert json.loads(ws.recv(timeout=10))["type"] == "live"  # the feed goes on


def test_error_answers_carry_the_security_headers(tmp_path):
    db, app = make_console(tmp_path)

    def boom():
        raise RuntimeError("a bug in a route")

    app.add_api_route("/api/boom", boom)
    with Server(app) as server:
        http = log_in(server.url, *THERAPIST)
        answers = {
            401: client(server.url).get("/api/patients"),
            403: http.get("/api/settings"),
            404: http.get("/api/sessions/5"),
            409: http.post("/api/run/stop"),
            413: http.post("/api/programs", content=b"x" * (MAX_BODY_BYTES + 1)),
            422: http.get("/api/sessions/x"),
            500: http.get("/api/boom"),
        }
        for status, answer in answers.items():
            assert answer.status_code == status, (status, answer.text)
            assert "default-src 'self'" in answer.headers.get("content-security-policy", ""), status
            assert answer.headers.get("x-frame-options") == "DENY", status
            assert answer.headers.get("x-content-type-options") == "nosniff", status
        assert answers[500].json() == {
            "detail": "internal error (the server's log says what went wrong)"
        }
    db.close()


def test_the_422_answer_is_what_the_openapi_schema_says(console):
    server, app, _, (user, password) = console
    schema = app.openapi()
    operation = schema["paths"]["/api/patients"]["post"]
    ref = operation["responses"]["422"]["content"]["application/json"]["schema"]["$ref"]
    invalid = schema["components"]["schemas"][ref.rsplit("/", 1)[1]]
    assert invalid["properties"]["detail"]["type"] == "string"
    program_body = schema["paths"]["/api/programs"]["post"]["requestBody"]
    assert program_body["content"]["application/json"]["schema"]["$ref"].endswith("ProgramSpec")
    http = log_in(server.url, user, password)
    answer = http.post("/api/patients", json={"code": "Jane Doe", "consent": True})
    assert answer.status_code == 422
    body = answer.json()
    assert set(body) == set(invalid["properties"]) == set(invalid["required"])
    assert isinstance(body["detail"], str) and invalid["properties"]["errors"]["type"] == "array"
    item = schema["components"]["schemas"]["FieldErrorOut"]
    assert [set(e) for e in body["errors"]] == [set(item["required"])]
    assert all(isinstance(v, str) for e in body["errors"] for v in e.values())


# --------------------------------------------------------------------------- #
# Passwords and logins
# --------------------------------------------------------------------------- #


def test_a_one_time_password_must_be_changed_before_anything_else(fresh):
    server, _, db, _ = fresh
    engineer = log_in(server.url, "engineer", ENGINEER_PASSWORD)
    made = engineer.post("/api/accounts", json={"username": "ana.t", "role": "therapist"})
    assert made.status_code == 201
    one_time = made.json()["password"]
    http = client(server.url)
    answer = login_form(http, "ana.t", one_time)
    assert (answer.status_code, answer.headers["location"]) == (303, "/password")
    http.headers["X-CSRF-Token"] = http.get("/api/me").json()["csrf"]
    page = http.get("/password")
    assert page.status_code == 200 and "Change the one-time password" in page.text
    assert (http.get("/").status_code, http.get("/").headers["location"]) == (303, "/password")
    for method, path, body in (
        ("GET", "/api/patients", None), ("GET", "/api/programs", None),
        ("POST", "/api/patients", {"code": "P-0102", "consent": True}),
        ("POST", "/api/sessions", {"patient": "P-0001", "program": "knee_passive_short"}),
        ("POST", "/api/run/estop", None),
    ):  # fmt: skip
        refused = http.request(method, path, json=body)
        assert refused.status_code == 403, (path, refused.text)
        assert refused.json()["detail"].startswith("change the one-time password first"), path
    with pytest.raises(InvalidStatus) as refused_ws:
        connect(server.ws_url, origin=server.url, additional_headers=ws_cookie(http),
                open_timeout=10)  # fmt: skip
    assert refused_ws.value.response.status_code == 403
    assert http.get("/static/app.js").status_code == 200  # the password page's script
    assert "P-0102" not in {p.code for p in list_patients(db)}
    weak = http.post("/api/account/password", json={"current": one_time, "new": "short-pw"})
    assert weak.status_code == 400 and weak.json()["detail"] == "password: at least 12 characters"
    assert http.get("/api/patients").status_code == 403  # still the one-time password
    changed = http.post("/api/account/password",
                        json={"current": one_time, "new": "ankle-and-hip-42"})  # fmt: skip
    assert changed.status_code == 200, changed.text
    assert http.get("/api/patients").status_code == 200
    assert http.get("/").status_code == 200
    assert engineer.get("/api/accounts").json()[0]["must_change_password"] is False


@pytest.mark.parametrize(("new", "why"), [
    ("eleven-char", "password: at least 12 characters"),
    ("Password2024!", "password: too common"),
    ("p@ssw0rd-2024", "password: too common"),
    ("qwertyqwertyqwerty", "password: too common"),
    ("123456789012", "password: too simple"),
    ("aaaaaaaaaaaaaaaa", "password: too simple"),
    ("my-thera-pass-99", "password: must not contain the user name"),
])  # fmt: skip
def test_a_new_password_follows_the_rules(console, new, why):
    server, _, _, _ = console
    http = log_in(server.url, *THERAPIST)
    answer = http.post("/api/account/password", json={"current": THERAPIST[1], "new": new})
    assert answer.status_code == 400 and answer.json()["detail"].startswith(why), answer.text
    assert log_in(server.url, *THERAPIST)  # the password is as it was


def test_a_password_change_ends_the_accounts_other_logins(fresh):
    server, _, db, _ = fresh
    here, there = log_in(server.url, *THERAPIST), log_in(server.url, *THERAPIST)
    other_account = log_in(server.url, "engineer", ENGINEER_PASSWORD)
    new = "knee-ankle-hip-2"
    answer = here.post("/api/account/password", json={"current": THERAPIST[1], "new": new})
    assert answer.status_code == 200
    assert answer.json() == {"changed": True, "other_logins_ended": 1, "kept_for_their_run": 0}
    assert there.get("/api/patients").status_code == 401
    assert here.get("/api/patients").status_code == 200
    assert other_account.get("/api/patients").status_code == 200
    notice = there.get("/login").text
    assert "password was changed" in notice
    entry = next(e for e in audit_entries(db, limit=10) if e.action == "account.logins_ended")
    assert (entry.username, entry.detail) == ("thera", {"ended": 1, "kept_for_their_run": 0})
    assert login_form(client(server.url), THERAPIST[0], new).status_code == 303


def test_failed_logins_of_an_account_wait_longer_and_longer(fresh):
    server, _, db, clock = fresh
    http = client(server.url)
    statuses = []
    for _ in range(ACCOUNT_SCHEDULE.free_failures + 1):  # four free, the fifth blocks 1 s
        statuses.append(login_form(http, "thera", "wrong-password-x").status_code)
    assert statuses == [401] * 5
    blocked = login_form(http, *THERAPIST)  # even the right password, before the second
    assert blocked.status_code == 429 and blocked.headers["retry-after"] == "1"
    assert "Too many failed logins for this account: try again in 1 s" in blocked.text
    assert 'data-testid="login-error"' in blocked.text
    again = login_form(http, *THERAPIST)
    assert again.status_code == 429  # the same block: audited once
    throttled = [e for e in audit_entries(db, limit=50) if e.action == "login.throttled"]
    assert [(e.target, e.detail["failures"]) for e in throttled] == [("thera", 5)]
    other = log_in(server.url, "engineer", ENGINEER_PASSWORD)  # another account is not
    waits = []
    for failures in range(6, 11):
        clock.advance(waits[-1] if waits else 1.0)
        assert login_form(http, "thera", "wrong-password-x").status_code == 401
        refused = login_form(http, *THERAPIST)
        assert refused.status_code == 429
        waits.append(float(refused.headers["retry-after"]))
        assert waits[-1] == ACCOUNT_SCHEDULE.delay_s(failures)
    assert waits == [2.0, 4.0, 8.0, 16.0, 32.0]  # doubling
    assert ACCOUNT_SCHEDULE.delay_s(40) == 900.0  # up to 15 min
    clock.advance(32.0)
    assert login_form(http, *THERAPIST).status_code == 303  # the owner, after the wait
    for _ in range(4):  # the success cleared the count: four mistakes are free again
        assert login_form(client(server.url), "thera", "wrong-password-x").status_code == 401
    accounts = {a["username"]: a for a in other.get("/api/accounts").json()}
    assert accounts["thera"]["failed_logins"] == 4 and accounts["thera"]["locked_until"] is None


def test_25_wrong_passwords_at_once_are_mostly_refused_unchecked(fresh):
    server, _, db, _ = fresh
    http = client(server.url)
    statuses = [login_form(http, "thera", f"guess-number-{k:02d}").status_code for k in range(25)]
    # The measured case of the issue: 25 in about 4 s, each answered after a password check.
    assert statuses == [401] * 5 + [429] * 20
    checked = [e for e in audit_entries(db, limit=100) if e.action == "login.refused"]
    assert len(checked) == 5  # only those were compared with the hash


def test_parallel_guesses_get_no_more_password_checks_than_one_after_the_other(fresh):
    server, _, db, _ = fresh
    statuses: list[int] = []

    def guess(k: int) -> None:
        statuses.append(login_form(client(server.url), "thera", f"parallel-guess-{k}").status_code)

    threads = [threading.Thread(target=guess, args=(k,)) for k in range(20)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=120)
    # However they interleave: one check at a time per account (the others 429 at once),
    # so the throttle has counted each failure before the next check begins.
    assert sorted(set(statuses)) <= [401, 429] and len(statuses) == 20
    checked = [e for e in audit_entries(db, limit=100) if e.action == "login.refused"]
    assert len(checked) == statuses.count(401) <= ACCOUNT_SCHEDULE.free_failures + 1


def test_the_attempt_gate_lets_one_check_per_name_and_address():
    gate = AttemptGate()
    with gate.claim("ana.t", "10.0.0.1") as first:
        with (
            gate.claim("ana.t", "10.0.0.2") as same_name,
            gate.claim("bea.t", "10.0.0.1") as same_address,
        ):
            assert (first, same_name, same_address) == (True, False, False)
        with gate.claim("bea.t", "10.0.0.2") as other:
            assert other
    with gate.claim("ana.t", "10.0.0.1") as again:
        assert again  # released


def test_failed_logins_from_one_address_are_throttled_across_accounts(fresh):
    server, _, _, clock = fresh
    http = client(server.url)
    free = ADDRESS_SCHEDULE.free_failures
    for k in range(free + 1):  # a different name each time: no account's count grows much
        assert login_form(http, f"user{k:03d}", "wrong-password-x").status_code == 401
    refused = login_form(http, *THERAPIST)
    assert refused.status_code == 429
    assert "Too many failed logins from this computer: try again in 1 s" in refused.text
    clock.advance(1.0)
    assert login_form(http, *THERAPIST).status_code == 303
    clock.advance(ADDRESS_SCHEDULE.forget_after_s + 1.0)  # an hour without a failure
    assert login_form(client(server.url), "nobody", "wrong-password-x").status_code == 401
    assert login_form(client(server.url), *THERAPIST).status_code == 303  # forgotten


def test_a_wrong_current_password_counts_as_a_failed_login(fresh):
    server, _, _, _ = fresh
    http = log_in(server.url, *THERAPIST)
    for _ in range(ACCOUNT_SCHEDULE.free_failures + 1):
        wrong = http.post(
            "/api/account/password", json={"current": "not-it-at-all", "new": "knee-ankle-hip-3"}
        )
        assert wrong.status_code == 400 and wrong.json()["detail"] == "current: wrong password"
    blocked = http.post("/api/account/password",
                        json={"current": THERAPIST[1], "new": "knee-ankle-hip-3"})  # fmt: skip
    assert blocked.status_code == 429 and "try again in 1 s" in blocked.json()["detail"]
    assert http.get("/api/patients").status_code == 200  # the login itself holds


def test_the_engineer_unlocks_an_account(fresh):
    server, _, db, _ = fresh
    for _ in range(ACCOUNT_SCHEDULE.free_failures + 3):
        login_form(client(server.url), "thera", "wrong-password-x")
    assert login_form(client(server.url), *THERAPIST).status_code == 429
    engineer = log_in(server.url, "engineer", ENGINEER_PASSWORD)
    listed = {a["username"]: a for a in engineer.get("/api/accounts").json()}["thera"]
    assert listed["failed_logins"] == 5 and listed["locked_until"] is not None
    assert engineer.post("/api/accounts/nobody/unlock").status_code == 400
    unlocked = engineer.post("/api/accounts/thera/unlock")
    assert unlocked.json() == {"username": "thera", "failed_logins_cleared": 5}
    assert login_form(client(server.url), *THERAPIST).status_code == 303
    entry = next(e for e in audit_entries(db, limit=10) if e.action == "account.unlock")
    assert (entry.username, entry.target, entry.detail) == ("engineer", "thera", {"failures": 5})


def test_a_login_ends_after_the_idle_time_and_the_login_page_says_why(fresh):
    server, _, _, clock = fresh
    http = log_in(server.url, *THERAPIST)
    idle_s = ConsoleConfig().idle_timeout_s
    assert idle_s == 1800.0
    for _ in range(3):  # each request starts the idle time again: 87 min in all
        clock.advance(idle_s - 60.0)
        assert http.get("/api/patients").status_code == 200
    with connect(server.ws_url, origin=server.url, additional_headers=ws_cookie(http),
                 open_timeout=10) as ws:  # fmt: skip
        ws.recv(timeout=10)
        clock.advance(idle_s + 1.0)  # the live feed's frames are no activity
        with pytest.raises(ConnectionClosed) as closed:
            while True:
                ws.recv(timeout=10)
        assert (closed.value.rcvd.code, closed.value.rcvd.reason) == (4401, "login ended")
    assert http.get("/api/patients").status_code == 401
    page = http.get("/")
    assert (page.status_code, page.headers["location"]) == (303, "/login")
    notice = http.get("/login")
    assert "Your login ended after 30 min without activity" in notice.text
    assert "login-notice" not in http.get("/login").text  # said once


def test_a_login_ends_after_its_lifetime(tmp_path):
    clock = Clock()
    db, app = make_console(tmp_path, clock=clock, session_lifetime_s=3600.0)
    with Server(app) as server:
        http = log_in(server.url, *THERAPIST)
        for _ in range(3):
            clock.advance(1190.0)
            assert http.get("/api/patients").status_code == 200
        clock.advance(40.0)  # 3610 s after the login: past its hour
        assert http.get("/api/patients").status_code == 401
        assert "Your login ended after 1 h" in http.get("/login").text
    db.close()


def wait_for_run(http: httpx.Client, state: str, timeout_s: float = 60.0) -> dict:
    """Poll ``/api/run`` until its state is ``state`` (the stand-in runner's process)."""
    deadline = time.monotonic() + timeout_s
    while True:
        run = http.get("/api/run").json()
        if run["state"] == state:
            return run
        assert time.monotonic() < deadline, run
        time.sleep(0.05)


def test_a_login_that_idles_out_is_ended_in_the_database_before_it_is_refused(tmp_path):
    """An idle login is written down as ended when it is refused, however soon after it was
    read: a password change then finds no other live login to end, and another process
    none to admit. (The registry's cache once refused it from memory only when it had been
    read less than a second before, and a password change counted it as ended by itself.)"""
    clock = Clock()
    with open_database(tmp_path / "clinic.db") as db:
        registry = LoginRegistry(db, idle_s=60.0, lifetime_s=3600.0, clock=clock)
        idle = registry.open("ana", "therapist", must_change_password=False, remote=None)
        changing = registry.open("ana", "therapist", must_change_password=False, remote=None)
        clock.advance(61.0)
        registry.touch(changing)  # only the idle login has been quiet for 61 s
        # As the console's door asks: its fast path first (from memory), then the database's.
        assert registry.cached(idle.sid) is not None  # not an answer: "ask the database"
        assert registry.get(idle.sid) is None  # at once: its cached copy is fresh
        assert registry.ended(idle.sid) is LoginEnd.IDLE
        with db.session() as session:
            ended = {row.id: row.ended_reason for row in session.scalars(sa.select(ConsoleLogin))}
        assert sorted(ended.values(), key=str) == [None, LoginEnd.IDLE.value]
        assert registry.close_user("ana", reason=LoginEnd.PASSWORD_CHANGED,
                                   keep=changing.sid) == (0, 0)  # fmt: skip
        assert LoginRegistry(db, idle_s=60.0, lifetime_s=3600.0, clock=clock).get(idle.sid) is None


def test_the_login_that_started_a_run_keeps_its_stop_through_idle_time_and_a_password_change(
    fresh,
):
    server, _, db, clock = fresh
    runner_login = log_in(server.url, *THERAPIST)
    bystander = log_in(server.url, *THERAPIST)  # the same account, idle in another room
    started = runner_login.post("/api/sessions", json={"patient": "P-0001",
                                                      "program": "knee_passive_short"})  # fmt: skip
    assert started.status_code == 202, started.text
    wait_for_run(runner_login, "running")
    clock.advance(2 * 3600.0)  # two hours without a request: the run goes on
    assert runner_login.get("/api/run").json()["state"] == "running"
    assert bystander.get("/api/run").status_code == 401  # idle: ended
    # The password is changed from a third login: every other login ends but the run's,
    # which keeps the run's controls, its pages and the live feed.
    third = log_in(server.url, *THERAPIST)
    changed = third.post("/api/account/password",
                         json={"current": THERAPIST[1], "new": "knee-ankle-hip-4"})  # fmt: skip
    assert changed.json() == {"changed": True, "other_logins_ended": 0, "kept_for_their_run": 1}
    assert runner_login.get("/").status_code == 200
    assert runner_login.get("/api/patients").status_code == 200
    kept_out = runner_login.post("/api/patients", json={"code": "P-0103", "consent": True})
    assert kept_out.status_code == 403 and "keeps only its run" in kept_out.json()["detail"]
    with connect(server.ws_url, origin=server.url, additional_headers=ws_cookie(runner_login),
                 open_timeout=10) as ws:  # fmt: skip
        assert json.loads(ws.recv(timeout=10))["run"]["state"] == "running"
    stopped = runner_login.post("/api/run/estop")
    assert stopped.status_code == 200, stopped.text
    run = wait_for_run(third, "finished")
    assert run["result"]["ended_by"] == "stop"  # the stop reached the run's process
    # The run is over: the kept login ends, and its login page says why.
    assert runner_login.get("/api/run").status_code == 401
    assert "password was changed" in runner_login.get("/login").text
    estops = [e for e in audit_entries(db, limit=20) if e.action == "session.estop"]
    assert estops and estops[0].username == "thera"


def test_the_database_keeps_the_logins_and_the_throttle_in_migration_0003(tmp_path):
    from alembic import command
    from alembic.config import Config

    from rehabpm.sessions.db import MIGRATIONS

    db = open_database(tmp_path / "m.db")
    tables = set(sa.inspect(db.engine).get_table_names())
    assert {"console_logins", "login_throttle"} <= tables
    config = Config()
    config.set_main_option("script_location", str(MIGRATIONS))
    with db.engine.begin() as connection:
        config.attributes["connection"] = connection
        command.downgrade(config, "0002")
    assert {"console_logins", "login_throttle"}.isdisjoint(sa.inspect(db.engine).get_table_names())
    with db.engine.begin() as connection:
        config.attributes["connection"] = connection
        command.upgrade(config, "head")
    assert {"console_logins", "login_throttle"} <= set(sa.inspect(db.engine).get_table_names())
    db.close()
