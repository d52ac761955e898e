"""Schemathesis against the console's own OpenAPI schema, logged in as the engineer.

Every operation of ``create_app(db).openapi()`` gets a fixed number of generated
requests (:data:`EXAMPLES`, valid and invalid ones, derandomized: the same requests on
every run) against a real server (uvicorn in a thread, a temporary database), with the
engineer's login cookie and CSRF token. Any 5xx, an answer whose status, content type
or body the schema does not describe, fails the test. Runs go to the stand-in runner
(``console_stub_runner``, ``hold=False``): a start is real up to the process, which
exits at once; no twin starts.

Excluded: ``POST /logout`` (it would end the login the other requests need; its tests
are in test_console_security). The time is bounded by the example count and the
request timeout (:data:`REQUEST_TIMEOUT_S`); the test prints the requests sent and the
time they took (``pytest -s``).
"""

from __future__ import annotations

import time
from collections import Counter

import pytest
import requests
import schemathesis
from hypothesis import HealthCheck, Phase, given, seed, settings
from hypothesis.errors import Unsatisfiable
from schemathesis import GenerationMode
from schemathesis.checks import (
    content_type_conformance,
    not_a_server_error,
    response_schema_conformance,
    status_code_conformance,
)

from test_console_security import ENGINEER_PASSWORD, Server, make_console

EXAMPLES = 20
"""Generated requests per operation and generation mode (valid, invalid)."""
SEED = 20260125
EXCLUDED = {("POST", "/logout")}
REQUEST_TIMEOUT_S = 20.0
CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance,
          response_schema_conformance]  # fmt: skip
SENT: Counter = Counter()
STARTED: list[float] = []


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    db, app = make_console(tmp_path_factory.mktemp("fuzz"), hold=False)
    with Server(app) as server:
        http = requests.Session()
        page = http.get(f"{server.url}/login", timeout=REQUEST_TIMEOUT_S).text
        token = page.split('name="csrf_token" value="', 1)[1].split('"', 1)[0]
        answer = http.post(f"{server.url}/login", timeout=REQUEST_TIMEOUT_S,
                           allow_redirects=False, data={"username": "engineer",
                           "password": ENGINEER_PASSWORD, "csrf_token": token})  # fmt: skip
        assert answer.status_code == 303, answer.text
        me = http.get(f"{server.url}/api/me", timeout=REQUEST_TIMEOUT_S).json()
        http.headers["X-CSRF-Token"] = me["csrf"]
        yield server, app, http
        http.close()
        app.state.runs.close()
    db.close()
    if STARTED:
        print(f"\nconsole fuzz: {sum(SENT.values())} requests in "
              f"{time.monotonic() - STARTED[0]:.1f} s; by status "
              + ", ".join(f"{k}: {v}" for k, v in sorted(SENT.items())))  # fmt: skip


def operations(app) -> list:
    """The schema's operations but the excluded ones."""
    schema = schemathesis.openapi.from_dict(app.openapi())
    found = [result.ok() for result in schema.get_all_operations()]
    return [op for op in found if (op.method.upper(), op.path) not in EXCLUDED]


@pytest.mark.parametrize("mode", [GenerationMode.POSITIVE, GenerationMode.NEGATIVE])
def test_no_request_gets_a_server_error_or_an_answer_the_schema_does_not_describe(served, mode):
    server, app, http = served
    found = operations(app)
    assert len(found) >= 30  # every route of the API and the pages
    if not STARTED:
        STARTED.append(time.monotonic())
    failures: dict[str, str] = {}
    unsatisfiable: list[str] = []
    for operation in found:
        # No shrinking: a failure is reported as generated (the time stays bounded).
        @seed(SEED)
        @settings(max_examples=EXAMPLES, derandomize=False, deadline=None, database=None,
                  phases=(Phase.explicit, Phase.generate),
                  suppress_health_check=list(HealthCheck))  # fmt: skip
        @given(case=operation.as_strategy(generation_mode=mode))
        def check(case) -> None:
            response = case.call(base_url=server.url, session=http, timeout=REQUEST_TIMEOUT_S,
                                 allow_redirects=False)  # fmt: skip
            SENT[response.status_code] += 1
            case.validate_response(response, checks=CHECKS)
            # The engineer's login holds throughout: nothing generated ended it.
            assert response.status_code != 401 or case.path == "/login", response.text

        try:
            check()
        except Unsatisfiable:
            # Nothing of it can be invalid (no parameter, no body): the valid pass covers it.
            assert mode is GenerationMode.NEGATIVE and not _has_inputs(operation), operation
            unsatisfiable.append(operation.label)
        except (Exception, BaseExceptionGroup) as exc:  # every operation is tried: all reported
            failures[operation.label] = f"{exc.__class__.__name__}: {exc}"[:2000]
    assert failures == {}
    assert len(unsatisfiable) < len(found) / 2


def _has_inputs(operation) -> bool:
    definition = operation.definition.raw
    return bool(definition.get("parameters") or definition.get("requestBody"))
