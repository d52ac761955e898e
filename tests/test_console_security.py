"""The console's door: logins, roles, CSRF, the live feed's origin, validated inputs.

A real server (uvicorn, in a thread, on a free loopback port) serves a real SQLite
database in a temporary folder; httpx and the websockets client talk to it as a
browser would.
"""

from __future__ import annotations

import re
import socket
import subprocess
import threading
import time

import httpx
import pytest
import uvicorn
from fastapi.routing import APIRoute, APIWebSocketRoute
from starlette.routing import Mount
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from rehabpm.console.app import COOKIE, create_app
from rehabpm.console.config import ConsoleConfig, TlsConfig
from rehabpm.sessions.accounts import create_account, initialise
from rehabpm.sessions.audit import audit_entries
from rehabpm.sessions.db import open_database
from rehabpm.sessions.patients import add_patient, list_patients

THERAPIST = ("thera", "therapist-pw-1")
SAMPLE_PARAMETERS = {"code": "P-0001", "session_id": "1", "calibration_id": "1"}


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
                                **ssl)  # fmt: skip
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    @property
    def url(self) -> str:
        return f"{self.scheme}://127.0.0.1:{self.port}"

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


def log_in(url: str, user: str, password: str, **options) -> httpx.Client:
    """A client logged in as ``user``, its CSRF header set (AssertionError on refusal)."""
    http = client(url, **options)
    token = re.search(r'name="csrf_token" value="([^"]+)"', http.get("/login").text).group(1)
    answer = http.post("/login", data={"username": user, "password": password,
                                       "csrf_token": token})  # fmt: skip
    assert answer.status_code == 303, answer.text
    http.headers["X-CSRF-Token"] = http.get("/api/me").json()["csrf"]
    return http


@pytest.fixture(scope="module")
def console(tmp_path_factory):
    folder = tmp_path_factory.mktemp("console")
    db = open_database(folder / "clinic.db")
    engineer = initialise(db)
    create_account(db, THERAPIST[0], "therapist", THERAPIST[1], by="engineer")
    add_patient(db, "P-0001", consent=True, by="engineer")
    app = create_app(db)
    with Server(app) as server:
        yield server, app, db, engineer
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


def test_every_route_but_the_login_refuses_a_request_without_a_login(console):
    server, app, _, _ = console
    routes = _routes(app)
    assert len(routes) >= 30  # the pages, the API, the live feed, the static files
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
                    connect(server.url.replace("http", "ws") + path, origin=server.url,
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
    assert checked >= 2 * 28


def test_a_wrong_password_is_refused_and_audited(console):
    server, _, db, (user, password) = console
    http = client(server.url)
    token = re.search(r'name="csrf_token" value="([^"]+)"', http.get("/login").text).group(1)
    wrong = http.post("/login", data={"username": user, "password": password + "x",
                                      "csrf_token": token})  # fmt: skip
    assert wrong.status_code == 401
    assert 'data-testid="login-error"' in wrong.text and "Wrong user name or password" in wrong.text
    assert http.get("/api/me").status_code == 401  # no login came of it
    entries = [e for e in audit_entries(db, limit=20) if e.action.startswith("login")]
    assert (entries[0].action, entries[0].target, entries[0].remote) == (
        "login.refused", user, "127.0.0.1",
    )  # fmt: skip
    right = http.post("/login", data={"username": user, "password": password,
                                      "csrf_token": token})  # fmt: skip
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
    assert len(posts) >= 12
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
    assert http.post("/api/run/estop").status_code == 409  # nothing to stop


def test_the_live_feed_needs_a_login_and_the_consoles_origin(console):
    server, _, _, (user, password) = console
    http = log_in(server.url, user, password)
    cookie = {"Cookie": f"{COOKIE}={http.cookies[COOKIE]}"}
    ws_url = server.url.replace("http", "ws") + "/ws/live"
    for origin in ("http://evil.example", None):
        with pytest.raises(InvalidStatus) as refused:
            connect(ws_url, origin=origin, additional_headers=cookie, open_timeout=10)
        assert refused.value.response.status_code == 403
    with connect(ws_url, origin=server.url, additional_headers=cookie, open_timeout=10) as ws:
        import json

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
            token = re.search(r'name="csrf_token" value="([^"]+)"',
                              http.get("/login").text).group(1)  # fmt: skip
            answer = http.post("/login", data={"username": user, "password": password,
                                               "csrf_token": token})  # fmt: skip
            assert answer.status_code == 303
            assert "; secure" in answer.headers["set-cookie"].lower()
            http.close()
