"""What the console's browser tests share: a console server in a subprocess, Chromium, screenshots.

The console (``rehabpm console``) runs as its own process, as a user starts it,
on a free loopback port and a temporary SQLite database; its runs are spawned by
it in their own process sessions (they outlive a killed console), so stopping the
server ends its children too. Debian's Chromium is driven headless through
Playwright's sync API (a browser cannot be downloaded at run time).

``REHABPM_SCREENSHOTS=DIR`` makes :func:`screenshot` write the documentation's
pictures (docs/console.md) into ``DIR``; without it the calls do nothing.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import pytest
from PIL import Image  # matplotlib's dependency: the documentation's pictures
from playwright.sync_api import Browser, sync_playwright

LONG_PROGRAM = {
    "name": "knee_passive_twenty",
    "description": "Twenty passive knee flexion-extensions, 60-80 deg, about 100 s",
    "robot": "upv_lab_config1",
    "exercises": [{
        "exercise": "knee_flexion_extension", "mode": "passive",
        "parameters": {"knee_min_deg": 60.0, "knee_max_deg": 80.0, "speed_deg_s": 10.0,
                       "repetitions": 20, "warmup_repetitions": 0, "pause_s": 0.5,
                       "settle_s": 1.0},
        "progression": {"knee_max_deg": {"step": 5.0, "max": 90.0}},
    }],
}  # fmt: skip
"""A program a test adds (as a therapist would, ``POST /api/programs``) for every run it
looks at while the run goes: far longer than a test looks at it, so the run is still
going whenever the test looks, however slow the machine; the test ends each one itself
(stop, end, a kill). The bundled ``knee_passive_short`` is over in about 8 s."""

CHROMIUM = Path("/usr/bin/chromium")
VIEWPORT = {"width": 1280, "height": 800}
SCREENSHOTS_ENV = "REHABPM_SCREENSHOTS"


def chromium_executable() -> str:
    """The path of Debian's Chromium; fails the test (no skip: CI installs it) when missing."""
    if not CHROMIUM.is_file():
        pytest.fail(
            f"Chromium not found at {CHROMIUM}: the console's browser tests need Debian's "
            "chromium package (run .ci/run, which installs it, or `apt-get install chromium`)",
            pytrace=False,
        )
    return str(CHROMIUM)


@contextlib.contextmanager
def headless_chromium() -> Iterator[Browser]:
    """Debian's Chromium, headless, through Playwright (its own browser is never fetched)."""
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(
            executable_path=chromium_executable(), args=["--no-sandbox"]
        )
        try:
            yield browser
        finally:
            browser.close()


def free_port() -> int:
    """A TCP port free on 127.0.0.1 at the time of the call (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def rehabpm_command(*args: str) -> list[str]:
    """The ``rehabpm`` command line run with this interpreter (``python -m rehabpm.cli``)."""
    return [sys.executable, "-m", "rehabpm.cli", *args]


# ``rehabpm console --init`` prints them one a line: "  username: engineer", "  password: ...".
_USER = re.compile(r"^\s*username:\s*(\S+)\s*$", re.MULTILINE)
_PASSWORD = re.compile(r"^\s*password:\s*(\S+)\s*$", re.MULTILINE)


def initialise_console(db: Path) -> tuple[str, str]:
    """Run ``rehabpm console --init --db DB``; return the engineer's user name and password.

    Raises AssertionError (with the command's output) when it fails or prints no password.
    """
    done = subprocess.run(
        rehabpm_command("console", "--init", "--db", str(db)),
        capture_output=True,
        text=True,
        timeout=60,
    )
    out = done.stdout + done.stderr
    assert done.returncode == 0, f"rehabpm console --init failed ({done.returncode}):\n{out}"
    user, password = _USER.search(done.stdout), _PASSWORD.search(done.stdout)
    assert user and password, f"rehabpm console --init printed no account and password:\n{out}"
    return user.group(1), password.group(1)


def _children(pid: int) -> list[int]:
    """The ids of the processes whose parent is ``pid`` (from /proc)."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
        except OSError:
            continue
        # The command name (field 2) is in parentheses and may hold spaces.
        fields = text[text.rfind(")") + 2 :].split()
        if int(fields[1]) == pid:
            found.append(int(stat.parent.name))
    return found


@dataclass
class ConsoleServer:
    """A ``rehabpm console`` serving a database on a loopback port, as a subprocess."""

    db: Path
    port: int
    log: Path
    user: str
    password: str
    process: subprocess.Popen | None = None
    runners: set[int] = field(default_factory=set)

    @property
    def url(self) -> str:
        """The console's base URL, ``http://127.0.0.1:PORT``."""
        return f"http://127.0.0.1:{self.port}"

    def start(self, *, timeout_s: float = 30.0) -> None:
        """Start the server and wait until its login page answers (AssertionError otherwise)."""
        with self.log.open("wb") as out:
            self.process = subprocess.Popen(
                rehabpm_command("console", "--db", str(self.db), "--port", str(self.port)),
                stdout=out,
                stderr=subprocess.STDOUT,
            )
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise AssertionError(f"rehabpm console exited:\n{self.log.read_text()}")
            try:
                if httpx.get(f"{self.url}/login", timeout=1.0).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            time.sleep(0.1)
        raise AssertionError(f"rehabpm console did not answer in {timeout_s} s:\n{self.output()}")

    def output(self) -> str:
        """What the server printed so far."""
        return self.log.read_text(errors="replace") if self.log.exists() else ""

    def note_runners(self) -> None:
        """Remember the server's child processes (its runs), to end them with the server."""
        if self.process is not None:
            self.runners.update(_children(self.process.pid))

    def stop(self) -> None:
        """Stop the server (SIGTERM: it stops a run that goes) and wait for its runs to end;
        SIGKILL what is left after 10 s."""
        if self.process is None:
            return
        self.note_runners()
        self.process.send_signal(signal.SIGTERM)
        try:
            self.process.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait(timeout=5.0)
        deadline = time.monotonic() + 10.0
        for pid in self.runners:
            while _alive(pid) and time.monotonic() < deadline:
                time.sleep(0.05)
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)


def _alive(pid: int) -> bool:
    """Whether process ``pid`` exists and is not a zombie."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


def screenshot(target, name: str) -> Path | None:
    """Write the picture of ``target`` (a Playwright page or locator) as ``$DIR/name.png``.

    ``DIR`` is ``$REHABPM_SCREENSHOTS``; without it this does nothing (returns None). The PNG
    is reduced to a 256-colour palette (the console's flat colours survive it)
    to keep the documentation small.
    """
    folder = os.environ.get(SCREENSHOTS_ENV)
    if not folder:
        return None
    path = Path(folder) / f"{name}.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    image = Image.open(io.BytesIO(target.screenshot())).convert("RGB")
    image.quantize(colors=256, method=Image.Quantize.MEDIANCUT).save(path, optimize=True)
    return path
