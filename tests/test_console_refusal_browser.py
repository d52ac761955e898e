"""A program that does not fit the patient, in the console, in a real browser (issue 25, 4).

The therapist makes a patient from the ``post_surgery_knee`` preset (knee flexion 0-60 deg)
and starts the bundled ``knee_passive_short`` (60-80 deg): the page refuses it before any
run starts, "refused", with the three knee ranges (prescribed, the patient's, usable) and
the fitting offered; the therapist accepts the fitting and the session runs to its end,
"completed", with the angles scaled into the usable range and the fitting recorded.

Only final states are awaited (the refusal, the finished run), with bounds of minutes: the
test does not depend on the machine's speed. Headless Chromium (Debian's) through
Playwright, a ``rehabpm console`` process on a temporary database.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from playwright.sync_api import Page, expect

from console_browser_helpers import (
    VIEWPORT,
    ConsoleServer,
    free_port,
    headless_chromium,
    initialise_console,
    screenshot,
)
from rehabpm.sessions import (
    audit_entries,
    create_account,
    get_session,
    list_sessions,
    open_database,
)
from rehabpm.sessions.fitting import program_fit

PATIENT = "P-0801"
PROGRAM = "knee_passive_short"
THERAPIST = "therapist.rui"
PASSWORD = "Knee-Flexion-Range-60!"
RUN_TIMEOUT_MS = 180_000
"""A bound on the runner's start and the short run (about 4 s of motion), not a target."""


@pytest.fixture(scope="module")
def console(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ConsoleServer]:
    folder = tmp_path_factory.mktemp("console_refusal")
    db = folder / "clinic.db"
    user, password = initialise_console(db)
    with open_database(db, create=False) as database:  # a therapist with a chosen password
        create_account(database, THERAPIST, "therapist", PASSWORD, by=user)
    server = ConsoleServer(db=db, port=free_port(), log=folder / "console.log", user=user,
                           password=password)  # fmt: skip
    server.start()
    yield server
    server.stop()


@pytest.fixture(scope="module")
def page(console: ConsoleServer) -> Iterator[Page]:
    with headless_chromium() as browser:
        context = browser.new_context(viewport=VIEWPORT, base_url=console.url)
        tab = context.new_page()
        tab.goto("/login")
        tab.get_by_test_id("login-user").fill(THERAPIST)
        tab.get_by_test_id("login-password").fill(PASSWORD)
        tab.get_by_test_id("login-submit").click()
        expect(tab.get_by_test_id("user")).to_contain_text(f"{THERAPIST} (therapist)")
        yield tab
        context.close()


def test_the_short_program_is_refused_for_a_post_surgery_knee_then_fitted_and_run(
    page: Page, console: ConsoleServer
) -> None:
    page.get_by_test_id("patient-new").click()
    page.get_by_test_id("patient-code").fill(PATIENT)
    page.get_by_test_id("patient-base").select_option("post_surgery_knee")
    page.get_by_test_id("patient-consent").check()
    page.get_by_test_id("patient-save").click()
    expect(page.get_by_test_id("patient-select")).to_have_value(PATIENT)
    page.get_by_test_id("program-select").select_option(PROGRAM)
    page.get_by_test_id("session-start").click()

    # Refused before start, in the patient's terms: the three ranges.
    expect(page.get_by_test_id("run-state")).to_have_text("refused")
    refusal = page.get_by_test_id("run-refusal")
    expect(refusal).to_be_visible()
    expect(page.get_by_test_id("run-refusal-exercise")).to_have_text(
        "exercise 0 (knee_flexion_extension): prescribed 60-80 deg of knee flexion; the "
        "patient's range 0-60 deg (patient file); usable 6-54 deg"
    )
    expect(page.get_by_test_id("run-refusal-reason")).to_have_text(
        "exercise 0 (knee_flexion_extension) refused: the program asks 60-80 deg of knee "
        "flexion; this patient's range is 0-60 deg (patient file), usable 6-54 deg "
        "(calibrate, or choose another program)"
    )
    screenshot(page.get_by_test_id("run-refusal"), "refusal")
    # No run was started: no runner, no session stored; the live feed says so too.
    page.wait_for_function(
        "() => { const live = window.rehabpm.live; return live && live.run.state === 'refused'; }"
    )
    run = page.evaluate("() => window.rehabpm.live.run")
    assert run["refusal"]["reason"] == page.get_by_test_id("run-refusal-reason").inner_text()
    assert "runner_pid" not in run
    console.note_runners()
    assert console.runners == set()
    with open_database(console.db, create=False) as database:
        assert list_sessions(database, PATIENT) == []
        fit = program_fit(database, PROGRAM, PATIENT)
        [refused] = [e for e in audit_entries(database) if e.action == "session.refused"]
    assert (refused.username, refused.target) == (THERAPIST, PATIENT)
    assert refused.detail == {"program": PROGRAM, "reason": fit.reason}
    into_lo, into_hi = fit.scaled_into_deg
    assert 6.0 <= into_lo < into_hi <= 54.0  # inside the usable range
    expect(page.get_by_test_id("run-fit-offer")).to_have_text(f"It can be fitted: {fit.offer}.")

    # The therapist accepts the fitting: the session runs to its end.
    page.get_by_test_id("session-fit").click()
    page.wait_for_function(
        "() => { const run = window.rehabpm.live && window.rehabpm.live.run;"
        " return run && run.runner_pid; }", timeout=RUN_TIMEOUT_MS,
    )  # fmt: skip
    expect(refusal).to_be_hidden()
    expect(page.get_by_test_id("run-fitted")).to_have_text(
        f"Fitted to the patient's range: {fit.offer}."
    )
    expect(page.get_by_test_id("run-state")).to_have_text("finished", timeout=RUN_TIMEOUT_MS)
    expect(page.get_by_test_id("run-detail")).to_contain_text("session completed")
    row = page.get_by_test_id("history-row").first
    expect(row).to_contain_text(PROGRAM)
    expect(row.locator("td.outcome")).to_have_text("completed")
    with open_database(console.db, create=False) as database:
        [stored] = list_sessions(database, PATIENT)
        session = get_session(database, stored.id)
    assert session.status == "completed"
    assert session.settings["fit"]["applied"] is True
    [exercise] = session.exercises
    assert (exercise.parameters["knee_min_deg"], exercise.parameters["knee_max_deg"]) == (
        into_lo, into_hi)  # fmt: skip
    knee = exercise.metrics["range_of_motion_deg"]["knee_flexion"]
    assert 6.0 <= knee[0] and knee[1] <= 54.0  # the knee stayed in the usable range
    assert knee[1] - knee[0] > 0.5 * (into_hi - into_lo)  # and it moved
