"""Example 5: the operator console, driven through a browser by a script.

A new clinic's first start: ``rehabpm console`` on an empty database creates the
schema, the engineer account and the bundled programs, prints the engineer's
one-time password and serves on 127.0.0.1. A headless Chromium (Debian's
``chromium``, through Playwright) then does what the engineer would do by hand:
logs in, changes the one-time password (nothing else is allowed before), adds a
pseudonymised patient with consent, runs the short passive knee
program on the twin and waits for its end; the session's metrics come from the
console's API, as the history's report shows them.

Run: .venv/bin/python examples/05_console_session.py   (needs ``apt-get install chromium``)
"""

import re
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
from playwright.sync_api import expect, sync_playwright

CHROMIUM = Path("/usr/bin/chromium")  # Debian's: a browser cannot be downloaded at run time
if not CHROMIUM.is_file():
    raise SystemExit(f"{CHROMIUM} not found: apt-get install chromium (or run .ci/run)")

with tempfile.TemporaryDirectory() as folder:
    log = Path(folder) / "console.log"
    with socket.socket() as probe:  # a free loopback port
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    command = [sys.executable, "-m", "rehabpm.cli", "console",
               "--db", str(Path(folder) / "clinic.db"), "--port", str(port)]  # fmt: skip
    with log.open("w") as out:
        console = subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT)
    try:
        url = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + 60.0
        while True:  # until it serves (it has printed the account by then)
            assert console.poll() is None and time.monotonic() < deadline, log.read_text()
            try:
                httpx.get(f"{url}/login", timeout=1.0)
                break
            except httpx.TransportError:
                time.sleep(0.1)
        password = re.search(r"^\s*password:\s*(\S+)", log.read_text(), re.MULTILINE).group(1)

        with sync_playwright() as playwright:
            browser = playwright.chromium.launch(
                executable_path=str(CHROMIUM), args=["--no-sandbox"]
            )
            page = browser.new_page(base_url=url)
            page.goto("/login")
            page.get_by_test_id("login-user").fill("engineer")
            page.get_by_test_id("login-password").fill(password)
            page.get_by_test_id("login-submit").click()
            # A one-time password is changed before anything else (the console asks).
            page.get_by_test_id("password-current").fill(password)
            page.get_by_test_id("password-new").fill("ankle-and-knee-2027")
            page.get_by_test_id("password-save").click()
            expect(page.get_by_test_id("password-status")).to_have_text("Changed.")
            page.get_by_test_id("password-continue").click()

            page.get_by_test_id("patient-new").click()
            page.get_by_test_id("patient-code").fill("P-0004")
            page.get_by_test_id("patient-consent").check()
            page.get_by_test_id("patient-save").click()
            expect(page.get_by_test_id("patient-select")).to_have_value("P-0004")

            page.get_by_test_id("program-select").select_option("knee_passive_short")
            page.get_by_test_id("session-start").click()
            expect(page.get_by_test_id("run-state")).to_have_text("running", timeout=60_000)
            frames = page.evaluate("window.rehabpm.frames3d")
            expect(page.get_by_test_id("run-state")).to_have_text("finished", timeout=60_000)
            frames = page.evaluate("window.rehabpm.frames3d") - frames
            session_id = page.evaluate("window.rehabpm.live.run.session_id")
            session = page.evaluate(
                "async (id) => (await fetch(`/api/sessions/${id}`)).json()", session_id
            )
            browser.close()
    finally:
        console.terminate()
        console.wait(timeout=10)

exercise = session["exercises"][0]
knee = exercise["metrics"]["range_of_motion_deg"]["knee_flexion"]
force = exercise["metrics"]["interaction_force"]["force_peak_n"]
print(f"session {session_id} of {session['patient']}: {session['program']}, "
      f"run by {session['operator']}, {session['status']}")  # fmt: skip
print(f"  {exercise['exercise']} ({exercise['mode']}): knee flexion {knee[0]:.1f} to "
      f"{knee[1]:.1f} deg, peak interaction force {force:.1f} N")  # fmt: skip
print(f"  the 3D view drew {frames} frames during the run")
assert session["status"] == "completed"
assert knee[0] < 62.0 and knee[1] > 78.0  # the program's 60 to 80 deg
