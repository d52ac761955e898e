"""Sessions run from the console: the run process, the live feed, the stop, a killed console.

Real runs on the twin, on the real-time executor, in the console's runner process
(``python -m rehabpm.console.runner``), with a real SQLite database in a temporary
folder; the console is a ``rehabpm console`` process, talked to over HTTP and the
WebSocket as a browser would.

A run a test must catch while it goes (to pause it, stop it, kill its runner or its
console) is of a long program the test adds (``LONG_PROGRAM``, some 100 s), ended by
the test: nothing waits for a moment of a short run. The first test's short program is
watched from its start to its end, and what it asserts of the run's middle (>= 20 polls
and a live feed over > 5 s while "running") has the run's 8 s of wall clock for it.

Still timed (why the module runs alone, ``WALL_CLOCK_MODULES``), as the console's
promises, with what was measured here while other engineers loaded the machine (load
average 1-8 on its 2 cores): the API's median latency during a run (< 0.5 s; 9.8-12.8
ms), the live feed's rate (>= 25 messages/s; 40.0-40.1), the console's largest heartbeat
gap (< 0.4 s; 0.105-0.109 s), the stop's latency to the loop (< 50 ms; 5.6-14.5 ms, and
68 ms once while a browser test ran beside it) and OPERATOR_LOST 0.3-0.75 s after the
console is killed (0.401-0.409 s).
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from datetime import datetime
from pathlib import Path

import httpx
import numpy as np
import pytest
from websockets.sync.client import connect

from console_browser_helpers import LONG_PROGRAM
from rehabpm.console.app import COOKIE
from rehabpm.recording.reader import read_arrays
from rehabpm.sessions.audit import audit_entries
from rehabpm.sessions.db import open_database
from rehabpm.sessions.patients import patient_model
from rehabpm.sessions.runner import get_session
from test_console_security import free_port, log_in

PROGRAM = "knee_passive_short"  # one passive flexion-extension, 60-80 deg, about 8 s
LONG = LONG_PROGRAM["name"]  # some 100 s: every run a test must catch while it goes


class ConsoleProcess:
    """``rehabpm console`` on a new database and a free loopback port, as a user starts it.

    Its first start makes the engineer's account and prints the one-time password, which
    :meth:`start` reads back. The test's own requests then run in another process than
    the console's: they take none of its time.
    """

    def __init__(self, folder: Path) -> None:
        self.db_path = folder / "clinic.db"
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.log_path = folder / "console.log"
        self.process: subprocess.Popen | None = None

    def start(self, timeout_s: float = 60.0) -> str:
        """Start it and wait for its login page; the engineer's password."""
        with self.log_path.open("w") as log:
            self.process = subprocess.Popen(
                [sys.executable, "-m", "rehabpm.cli", "console", "--db", str(self.db_path),
                 "--port", str(self.port)], stdout=log, stderr=subprocess.STDOUT,
            )  # fmt: skip
        deadline = time.monotonic() + timeout_s
        while True:
            assert self.process.poll() is None, self.log_path.read_text()
            try:
                if httpx.get(f"{self.url}/login", timeout=1).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            assert time.monotonic() < deadline, self.log_path.read_text()
            time.sleep(0.1)
        return re.search(r"password: (\S+)", self.log_path.read_text()).group(1)

    def stop(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()


@pytest.fixture(scope="module")
def console(tmp_path_factory):
    served = ConsoleProcess(tmp_path_factory.mktemp("runs"))
    password = served.start()
    try:
        http = log_in(served.url, "engineer", password)
        assert http.post("/api/patients", json={"code": "P-0001", "consent": True}).is_success
        added = http.post("/api/programs", json=LONG_PROGRAM)
        assert added.status_code == 201, added.text
        with open_database(served.db_path, create=False) as db:
            yield served, db, http
        http.close()
    finally:
        served.stop()


class LiveFeed:
    """The live feed read in a thread: ``(monotonic s, message)`` as they arrive."""

    def __init__(self, url: str, http: httpx.Client) -> None:
        self.url = url.replace("http", "ws") + "/ws/live"
        self.origin = url
        self.cookie = f"{COOKIE}={http.cookies[COOKIE]}"
        self.messages: list[tuple[float, dict]] = []
        self.error: Exception | None = None
        self.socket = None
        self.ready = threading.Event()
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()
        assert self.ready.wait(10) and self.socket is not None, self.error

    def _read(self) -> None:
        try:
            with connect(self.url, origin=self.origin, open_timeout=10,
                         additional_headers={"Cookie": self.cookie}) as socket:  # fmt: skip
                self.socket = socket
                self.ready.set()
                for text in socket:
                    self.messages.append((time.monotonic(), json.loads(text)))
        except Exception as exc:  # the test reads the messages so far, and this
            self.error = exc
            self.ready.set()

    def close(self) -> None:
        self.socket.close()
        self.thread.join(timeout=5)
        assert self.error is None, self.error


def wait_for(http: httpx.Client, predicate, timeout_s: float = 60.0) -> dict:
    """Poll ``/api/run`` until ``predicate(run)``; the run's description."""
    deadline = time.monotonic() + timeout_s
    while True:
        run = http.get("/api/run").json()
        if predicate(run):
            return run
        assert time.monotonic() < deadline, f"run stuck: {run}"
        time.sleep(0.05)


def exercise_folder(db, session_id: int) -> Path:
    row = get_session(db, session_id)
    return db.path_of(row.exercises[0].folder)


def test_a_session_runs_through_the_api_is_recorded_and_the_console_keeps_answering(console):
    served, db, http = console
    feed = LiveFeed(served.url, http)
    started = http.post("/api/sessions", json={"patient": "P-0001", "program": PROGRAM})
    assert started.status_code == 202, started.text
    assert started.json()["state"] == "starting"
    busy = http.post("/api/sessions", json={"patient": "P-0001", "program": PROGRAM})
    assert busy.status_code == 409 and "is going" in busy.json()["detail"]
    latencies, states = [], []
    deadline = time.monotonic() + 90
    paths = ("/api/run", "/api/patients", "/api/sessions", "/api/programs")
    while True:
        for path in paths:
            before = time.perf_counter()
            answer = http.get(path)
            latencies.append(time.perf_counter() - before)
            assert answer.status_code == 200
            if path == "/api/run":
                run = answer.json()
                states.append(run["state"])
        if run["state"] in ("finished", "failed"):
            break
        assert time.monotonic() < deadline, run
        time.sleep(0.05)
    feed.close()
    print(f"heartbeat: largest gap {1000 * run['heartbeat_gap_max_s']:.0f} ms "
          f"({run['heartbeat_scheduling']})")  # fmt: skip
    assert run["heartbeat_gap_max_s"] < 0.4  # the loop's limit is 0.5 s
    assert run["state"] == "finished", run
    assert run["result"]["status"] == "completed"
    assert "running" in states
    # The requests of each round of polls whose /api/run said "running" (all four paths:
    # the sample is of requests answered while the loop ran, however many rounds that is).
    running = [latency for k, latency in enumerate(latencies)
               if k // 4 < len(states) and states[k // 4] == "running"]  # fmt: skip
    median = float(np.median(latencies))
    print(f"API latency during the run: median {1000 * median:.1f} ms, "
          f"max {1000 * max(latencies):.0f} ms over {len(latencies)} requests, "
          f"{len(running)} while running")  # fmt: skip
    assert len(running) >= 20
    assert median < 0.5 and float(np.median(running)) < 0.5
    # The live feed: >= 25 messages a second while the loop ran, each with the scene.
    during = [(t, m) for t, m in feed.messages if m["run"]["state"] == "running"]
    span = during[-1][0] - during[0][0]
    rate = (len(during) - 1) / span
    samples = sum(len(m["samples"]["t"]) for _, m in feed.messages)
    print(f"live feed: {rate:.1f} messages/s over {span:.1f} s; {samples} samples "
          f"of {run['rows']} rows")  # fmt: skip
    assert span > 5.0 and rate >= 25.0
    assert all(len(m["scene"]["segments"]) == 22 for _, m in during)  # robot and leg
    duration_s = get_session(db, run["session_id"]).exercises[0].experiment["duration_s"]
    assert samples == run["rows"] >= 0.97 * 50 * duration_s  # 50 Hz, none lost
    knee = [k for _, m in feed.messages for k in m["samples"]["knee_deg"] if k is not None]
    assert 59.0 < min(knee) < 62.0 and 78.0 < max(knee) < 81.0  # the program's 60-80 deg
    # The session, its exercise, its metrics and its recording are in the database.
    row = get_session(db, run["session_id"])
    assert (row.status, row.operator, row.patient.code, row.program.name) == (
        "completed", "engineer", "P-0001", PROGRAM,
    )  # fmt: skip
    assert row.settings["realtime"] is True and row.settings["robot"] == "upv_lab_config1"
    (exercise,) = row.exercises
    assert (exercise.exercise, exercise.mode, exercise.status) == (
        "knee_flexion_extension", "passive", "completed",
    )  # fmt: skip
    reached = exercise.metrics["range_of_motion_deg"]["knee_flexion"]
    assert 58.0 < reached[0] < 62.0 and 78.0 < reached[1] < 82.0
    assert row.events == []
    arrays = read_arrays(exercise_folder(db, row.id) / "recording")
    assert arrays["/patient/joint_states"].stamp_ns.size > 7000  # 1 kHz for > 7 s
    history = http.get("/api/sessions").json()
    assert history[0]["id"] == row.id and history[0]["status"] == "completed"
    # The therapist's notes on the session are kept, audited and shown in its report.
    noted = http.post(f"/api/sessions/{row.id}/notes", json={"notes": "tolerated well; knee warm"})
    assert noted.status_code == 200, noted.text
    assert get_session(db, row.id).notes == "tolerated well; knee warm"
    assert "tolerated well; knee warm" in http.get(f"/sessions/{row.id}/report").text
    assert http.post("/api/sessions/999/notes", json={"notes": "x"}).status_code == 400
    assert http.post(f"/api/sessions/{row.id}/notes", json={"notes": "x" * 4001}).status_code == 422


def test_pause_resume_and_the_stop_button(console):
    _, db, http = console
    assert http.post("/api/run/pause").status_code == 409  # no run
    started = http.post("/api/sessions", json={"patient": "P-0001", "program": LONG})
    assert started.status_code == 202, started.text
    wait_for(http, lambda r: r["state"] == "running" and r["rows"] >= 75)  # 1.5 s in
    paused = http.post("/api/run/pause")
    assert paused.status_code == 200 and paused.json()["paused"]
    run = wait_for(http, lambda r: r["state"] == "paused", 5.0)  # the loop says so
    assert run["safety_mode"] == "RUN"
    assert http.post("/api/run/resume").status_code == 200
    wait_for(http, lambda r: r["state"] == "running", 5.0)
    asked = time.time()
    stopped = http.post("/api/run/estop")
    answered = time.time()
    assert stopped.status_code == 200
    run = wait_for(http, lambda r: r["state"] in ("finished", "failed"))
    assert run["result"]["status"] == "stopped", run
    row = get_session(db, run["session_id"])
    assert row.status == "stopped" and row.stop_reason.startswith("OPERATOR_STOP")
    (event,) = [e for e in row.events if e.code == "OPERATOR_STOP"]
    assert (event.stop_category, event.reaction) == (1, "CONTROLLED")
    latency = event.wall_time.timestamp() - asked
    print(f"stop: the request's send to the loop's OPERATOR_STOP {1000 * latency:.1f} ms "
          f"(HTTP answered after {1000 * (answered - asked):.1f} ms)")  # fmt: skip
    assert 0.0 < latency < 0.05
    summary = json.loads((exercise_folder(db, row.id) / "summary.json").read_text())
    assert summary["twin_final"]["brakes_engaged"] == [True] * 4
    assert summary["twin_final"]["amplifier_enabled"] is False
    # The live events the page showed carry the same code and category.
    shown = [e for e in run["events"] if e["code"] == "OPERATOR_STOP"]
    assert shown and shown[0]["stop_category"] == 1
    actions = [e.action for e in audit_entries(db, limit=30)]
    assert {"session.pause", "session.resume", "session.estop", "session.start"} <= set(actions)


def test_a_killed_runner_leaves_no_shared_memory_and_its_session_aborted(console):
    _, db, http = console
    started = http.post("/api/sessions", json={"patient": "P-0001", "program": LONG})
    assert started.status_code == 202, started.text
    run = wait_for(http, lambda r: r["state"] == "running" and r["rows"] >= 50)  # 1 s in
    # The segments the runner maps: its operator channel's commands, live rows, events, status.
    maps = Path(f"/proc/{run['runner_pid']}/maps").read_text().split()
    made = {Path(w).name for w in maps if w.startswith("/dev/shm/rehabpm_op")}
    assert len(made) == 4, made
    os.kill(run["runner_pid"], signal.SIGKILL)
    run = wait_for(http, lambda r: r["state"] in ("finished", "failed"))
    assert run["state"] == "failed" and "-9" in run["error"], run
    assert not any((Path("/dev/shm") / name).exists() for name in made)
    assert get_session(db, run["session_id"]).status == "aborted"


def test_the_range_of_motion_is_calibrated_and_accepted_from_the_console(console):
    _, db, http = console
    # A healthy knee: the robot takes a post-surgery leg (0-60 deg) only through 51-54 deg.
    assert http.post("/api/patients", json={"code": "P-0003", "consent": True,
                                            "base": "healthy_adult"}).is_success  # fmt: skip
    started = http.post("/api/patients/P-0003/calibrate")
    assert started.status_code == 202 and started.json()["kind"] == "calibration"
    busy = http.post("/api/sessions", json={"patient": "P-0001", "program": PROGRAM})
    assert busy.status_code == 409  # one run at a time
    run = wait_for(http, lambda r: r["state"] in ("finished", "failed"))
    assert run["state"] == "finished", run
    measured = run["result"]["calibration"]
    low, high = measured["measured_min_deg"], measured["measured_max_deg"]
    print(f"calibration: knee {low:.1f} .. {high:.1f} deg measured from the console's run")
    assert measured["accepted"] is False and high - low > 10.0  # the therapist moved it
    accepted = http.post(f"/api/calibrations/{measured['id']}/accept")
    assert accepted.status_code == 200 and accepted.json()["accepted"] is True
    patient = http.get("/api/patients/P-0003").json()
    assert [(c["id"], c["accepted"]) for c in patient["calibrations"]] == [(measured["id"], True)]
    knee = patient_model(db, "P-0003").range_of_motion
    assert np.degrees([knee.min_rad[1], knee.max_rad[1]]) == pytest.approx([low, high])


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie, dead but not yet reaped, does not)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state not in ("Z", "X")


def test_killing_the_console_mid_run_stops_the_robot_and_keeps_the_recording(tmp_path):
    served = ConsoleProcess(tmp_path)
    password = served.start()
    runner = None
    try:
        http = log_in(served.url, "engineer", password)
        assert http.post("/api/patients", json={"code": "P-0002", "consent": True}).is_success
        added = http.post("/api/programs", json=LONG_PROGRAM)
        assert added.status_code == 201, added.text
        started = http.post("/api/sessions", json={"patient": "P-0002", "program": LONG})
        assert started.status_code == 202, started.text
        run = wait_for(http, lambda r: r["state"] == "running" and r["rows"] >= 100)  # 2 s in
        runner = run["runner_pid"]
        killed_wall_s = time.time()
        os.kill(served.process.pid, signal.SIGKILL)
        served.process.wait(timeout=10)
        http.close()
        deadline = time.monotonic() + 30
        while _alive(runner):  # the run stops by itself and its runner exits
            assert time.monotonic() < deadline, "the runner did not end without its console"
            time.sleep(0.05)
        ended_wall_s = time.time()
    finally:
        served.stop()
        if runner is not None and _alive(runner):
            os.kill(runner, signal.SIGKILL)
    db_path = served.db_path
    with open_database(db_path, create=False) as db:
        session = get_session(db, 1)
        assert session.status == "stopped", session.stop_reason
        assert session.stop_reason.startswith("OPERATOR_LOST")
        (lost,) = [e for e in session.events if e.code == "OPERATOR_LOST"]
        assert (lost.stop_category, lost.reaction) == (2, "PROTECTIVE")  # hold, power on
        # The loop saw no heartbeat for 0.5 s (the last one came up to a period, 0.1 s, and
        # the largest gap measured, 0.13 s, before the kill).
        after_kill_s = lost.wall_time.timestamp() - killed_wall_s
        assert 0.3 < after_kill_s < 0.75, after_kill_s
        folder = exercise_folder(db, session.id)
        summary = json.loads((folder / "summary.json").read_text())
        assert summary["twin_final"]["brakes_engaged"] == [True] * 4
        assert summary["twin_final"]["amplifier_enabled"] is False
        arrays = read_arrays(folder / "recording")
        last_s = arrays["/joint_states"].stamp_ns[-1] * 1e-9
        # The kill on the run's clock, from the event's time on both clocks.
        killed_run_s = lost.time_s - after_kill_s
        print(f"console killed at t = {killed_run_s:.2f} s; OPERATOR_LOST {after_kill_s:.3f} s "
              f"later; recording to t = {last_s:.2f} s; the runner ended "
              f"{ended_wall_s - killed_wall_s:.1f} s after the kill")  # fmt: skip
        assert last_s > killed_run_s - 1.0  # nothing lost beyond the last second (none at all)
        assert last_s > lost.time_s + 0.9  # it recorded the hold until the run ended
        assert isinstance(session.ended_at, datetime)
