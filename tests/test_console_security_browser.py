"""The console's security where a person meets it: headless Chromium through Playwright.

A console (uvicorn in a thread, a temporary database) whose logins and login throttle go
by a clock the tests move on (no test waits for an idle time or a delay), and whose runs
are held by a stand-in runner process until the test stops them (``console_stub_runner``:
no twin). In file order: a therapist's one-time password is changed on its own page
before anything else, the page saying the password rules; a throttled login says how
long to wait; the engineer unlocks the account in *Settings*; a login left idle for
30 min is sent back to the login page, which says why; the therapist who started a run
keeps its STOP button through two idle hours and a password change made elsewhere, and
is sent to the login page once the run is over.

``REHABPM_SCREENSHOTS=docs/console`` also writes ``password.png`` and
``login-throttled.png`` of docs/console.md.
"""

from __future__ import annotations

import re
from collections.abc import Iterator

import pytest
from playwright.sync_api import Browser, BrowserContext, Page, expect

from console_browser_helpers import VIEWPORT, headless_chromium, screenshot
from test_console_security import ENGINEER_PASSWORD, THERAPIST, Clock, Server, make_console

expect.set_options(timeout=30_000)  # bounds a hang only: nothing here is timed
NEW_THERAPIST = "bea.t"
NEW_PASSWORD = "hip-and-ankle-2025"


@pytest.fixture(scope="module")
def console(tmp_path_factory) -> Iterator[tuple[Server, Clock, object]]:
    clock = Clock()
    db, app = make_console(tmp_path_factory.mktemp("browser"), hold=True, clock=clock)
    with Server(app) as server:
        yield server, clock, app
        app.state.runs.close()
    db.close()


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    """Debian's Chromium, headless."""
    with headless_chromium() as launched:
        yield launched


@pytest.fixture
def context(browser: Browser, console) -> Iterator[BrowserContext]:
    """A browser of its own (its cookies), closed after the test."""
    made = browser.new_context(viewport=VIEWPORT, base_url=console[0].url)
    yield made
    made.close()


def log_in(page: Page, user: str, password: str) -> None:
    page.goto("/login")
    page.get_by_test_id("login-user").fill(user)
    page.get_by_test_id("login-password").fill(password)
    page.get_by_test_id("login-submit").click()


def new_page(browser: Browser, console) -> Page:
    return browser.new_context(viewport=VIEWPORT, base_url=console[0].url).new_page()


def test_a_one_time_password_is_changed_on_its_own_page_before_anything_else(
    browser: Browser, console
) -> None:
    engineer = new_page(browser, console)
    log_in(engineer, "engineer", ENGINEER_PASSWORD)
    engineer.goto("/settings")
    engineer.get_by_test_id("account-username").fill(NEW_THERAPIST)
    engineer.get_by_test_id("account-role").select_option("therapist")
    engineer.get_by_test_id("account-create").click()
    status = engineer.get_by_test_id("account-status")
    expect(status).to_contain_text("one-time password: ")
    one_time = status.inner_text().rsplit("one-time password: ", 1)[1].strip()
    engineer.context.close()

    page = new_page(browser, console)
    log_in(page, NEW_THERAPIST, one_time)
    expect(page).to_have_url(re.compile(r"/password$"))
    expect(page.get_by_test_id("password-required")).to_contain_text("before anything else")
    page.goto("/")  # the therapist's view is not there yet
    expect(page).to_have_url(re.compile(r"/password$"))
    assert page.get_by_test_id("session-start").count() == 0
    rules = page.get_by_test_id("password-rules")
    expect(rules).to_contain_text("At least 12 characters")
    for weak, why in (("short-pw", "password: at least 12 characters"),
                      ("Password2024!", "password: too common"),
                      ("bea.t-knee-2025", "password: must not contain the user name")):  # fmt: skip
        page.get_by_test_id("password-current").fill(one_time)
        page.get_by_test_id("password-new").fill(weak)
        page.get_by_test_id("password-save").click()
        expect(page.get_by_test_id("password-status")).to_contain_text(why)
    screenshot(page, "password")
    page.get_by_test_id("password-current").fill(one_time)
    page.get_by_test_id("password-new").fill(NEW_PASSWORD)
    page.get_by_test_id("password-save").click()
    expect(page.get_by_test_id("password-status")).to_have_text("Changed.")
    page.get_by_test_id("password-continue").click()
    expect(page.get_by_test_id("session-start")).to_be_visible()  # the therapist's view
    expect(page.get_by_test_id("user")).to_contain_text(f"{NEW_THERAPIST} (therapist)")
    page.context.close()


def test_a_throttled_login_says_how_long_to_wait(context: BrowserContext, console) -> None:
    _, clock, _ = console
    page = context.new_page()
    for _ in range(5):  # the fifth failure makes the next attempt wait 1 s
        log_in(page, NEW_THERAPIST, "not-the-password")
        expect(page.get_by_test_id("login-error")).to_have_text("Wrong user name or password.")
    log_in(page, NEW_THERAPIST, NEW_PASSWORD)
    error = page.get_by_test_id("login-error")
    expect(error).to_contain_text("Too many failed logins for this account: try again in 1 s")
    expect(error).to_contain_text("an engineer can unlock it now")
    assert page.get_by_test_id("view-therapist").count() == 0
    screenshot(page, "login-throttled")
    clock.advance(1.0)
    for _ in range(3):  # the sixth and later failures: 2 s, 4 s, 8 s
        log_in(page, NEW_THERAPIST, "not-the-password")
        clock.advance(0.5)
        log_in(page, NEW_THERAPIST, NEW_PASSWORD)
        expect(page.get_by_test_id("login-error")).to_contain_text("Too many failed logins")
        clock.advance(8.0)


def test_the_engineer_unlocks_the_account_in_settings(
    context: BrowserContext, browser: Browser, console
) -> None:
    page = context.new_page()
    log_in(page, NEW_THERAPIST, "not-the-password")  # 9 failures in a row: 16 s to wait
    log_in(page, NEW_THERAPIST, NEW_PASSWORD)
    expect(page.get_by_test_id("login-error")).to_contain_text("try again in 16 s")
    engineer = new_page(browser, console)
    log_in(engineer, "engineer", ENGINEER_PASSWORD)
    engineer.goto("/settings")
    row = engineer.locator(f'[data-testid="account-row"][data-username="{NEW_THERAPIST}"]')
    expect(row.get_by_test_id("account-logins")).to_contain_text("locked until")
    expect(row.get_by_test_id("account-logins")).to_contain_text("(9 failed)")
    row.get_by_test_id("account-unlock").click()
    expect(engineer.get_by_test_id("account-status")).to_have_text(f"Unlocked {NEW_THERAPIST}.")
    expect(row.get_by_test_id("account-logins")).to_have_text("")
    assert row.get_by_test_id("account-unlock").count() == 0
    engineer.context.close()
    log_in(page, NEW_THERAPIST, NEW_PASSWORD)  # at once, no wait
    expect(page.get_by_test_id("session-start")).to_be_visible()


def test_an_idle_login_is_sent_back_to_the_login_page_saying_why(
    context: BrowserContext, console
) -> None:
    _, clock, _ = console
    page = context.new_page()
    log_in(page, *THERAPIST)
    expect(page.get_by_test_id("session-start")).to_be_visible()
    page.wait_for_function("() => window.rehabpm.messages > 0")  # the live feed is open
    clock.advance(29 * 60.0)
    page.reload()  # a request: the idle time starts again
    expect(page.get_by_test_id("session-start")).to_be_visible()
    clock.advance(31 * 60.0)  # nobody touches the page; its live feed is no activity
    expect(page).to_have_url(re.compile(r"/login$"))
    expect(page.get_by_test_id("login-notice")).to_have_text(
        "Your login ended after 30 min without activity. Log in again."
    )


def test_the_login_that_started_a_run_keeps_stop_through_idle_time_and_a_password_change(
    context: BrowserContext, browser: Browser, console
) -> None:
    _, clock, app = console
    page = context.new_page()
    log_in(page, *THERAPIST)
    page.get_by_test_id("patient-select").select_option("P-0001")
    page.get_by_test_id("program-select").select_option("knee_passive_short")
    page.get_by_test_id("session-start").click()
    expect(page.get_by_test_id("run-state")).to_have_text("running")
    clock.advance(2 * 3600.0)  # two hours: the run's login does not idle out
    elsewhere = new_page(browser, console)
    log_in(elsewhere, *THERAPIST)
    elsewhere.goto("/password")
    elsewhere.get_by_test_id("password-current").fill(THERAPIST[1])
    elsewhere.get_by_test_id("password-new").fill("knee-ankle-hip-9")
    elsewhere.get_by_test_id("password-save").click()
    expect(elsewhere.get_by_test_id("password-status")).to_have_text("Changed.")
    elsewhere.context.close()
    # The run's page still follows the run and its STOP still stops it.
    expect(page.get_by_test_id("run-state")).to_have_text("running")
    assert page.url.endswith("/")
    page.get_by_test_id("estop").click()
    expect(page).to_have_url(re.compile(r"/login$"))  # the run is over: so is the login
    expect(page.get_by_test_id("login-notice")).to_contain_text("password was changed")
    run = app.state.runs.describe()
    assert (run["state"], run["result"]["ended_by"]) == ("finished", "stop")
