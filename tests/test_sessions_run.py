"""Sessions run on the twin: what is stored, when they end early, a killed runner, reports.

A temporary SQLite file per module; every session is a real (short, lockstep) run.
"""

from __future__ import annotations

import json
import re
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rehabpm.recording.reader import read_arrays
from rehabpm.sessions import (
    add_patient,
    add_program,
    audit_entries,
    get_session,
    initialise,
    list_sessions,
    open_database,
    planned_exercises,
    progress,
    recover_sessions,
    run_session,
    session_report,
    set_setting,
)

SHORT_S = 3.0
"""The cap of each exercise's run here, s (1 s settle, then 2 s of motion)."""
SHORT_KNEE = {"knee_min_deg": 60.0, "knee_max_deg": 80.0, "speed_deg_s": 10.0,
              "repetitions": 1, "warmup_repetitions": 0, "settle_s": 1.0}  # fmt: skip


@pytest.fixture(scope="module")
def clinic(tmp_path_factory):
    folder = tmp_path_factory.mktemp("clinic")
    db = open_database(folder / "clinic.db")
    initialise(db)
    for code in ("P-0401", "P-0402", "P-0403", "P-0404"):
        add_patient(db, code, consent=True, by="engineer")
    events: list[tuple[str, dict]] = []
    session_id = run_session(db, "P-0401", "knee_passive_short", operator="engineer",
                             duration_s=SHORT_S,
                             on_event=lambda kind, data: events.append((kind, data)))  # fmt: skip
    yield db, session_id, events, folder
    db.close()


def test_a_session_stores_its_exercise_recording_metrics_and_settings(clinic):
    db, session_id, _, _ = clinic
    row = get_session(db, session_id)
    assert (row.status, row.stop_reason, row.operator) == ("completed", None, "engineer")
    assert row.patient.code == "P-0401" and row.program.name == "knee_passive_short"
    assert row.started_at < row.ended_at
    settings = row.settings
    assert (settings["robot"], settings["seed"], settings["realtime"]) == (
        "upv_lab_config1", 0, False)  # fmt: skip
    assert settings["program"]["name"] == "knee_passive_short"
    assert settings["software"]["rehabpm"] and settings["duration_cap_s"] == SHORT_S
    [exercise] = row.exercises
    assert (exercise.exercise, exercise.mode, exercise.status) == (
        "knee_flexion_extension", "passive", "completed")  # fmt: skip
    [planned] = planned_exercises(db, "knee_passive_short", "P-0401")
    assert exercise.parameters == planned.parameters
    folder = db.path_of(exercise.folder)
    assert folder.parent == db.path_of(row.folder) and folder.is_dir()
    # The metrics stored are the run's metrics.json; the recording is there and readable.
    assert exercise.metrics == json.loads((folder / "metrics.json").read_text())
    assert exercise.experiment["exercise"] == "knee_flexion_extension"
    assert exercise.experiment["patient"] == {"code": "P-0401", "source": "database:P-0401"}
    wrench = read_arrays(folder / "recording", topics=["/wrench"])["/wrench"]
    assert (wrench.stamp_ns[-1] - wrench.stamp_ns[0]) * 1e-9 == pytest.approx(SHORT_S, abs=0.05)
    knee = exercise.metrics["range_of_motion_deg"]["knee_flexion"]
    assert knee[0] == pytest.approx(60.0, abs=1.0)
    assert knee[1] - knee[0] > 12.0  # 2 s of motion at 10 deg/s, less the acceleration
    assert row.events == []  # a relaxed leg within the limits
    actions = [(e.action, e.target) for e in audit_entries(db)]
    assert ("session.start", f"session {session_id}") in actions
    assert ("session.end", f"session {session_id}") in actions


def test_on_event_reports_the_exercise_and_the_session(clinic):
    _, session_id, events, _ = clinic
    assert [kind for kind, _ in events] == [
        "exercise_started", "exercise_finished", "session_finished"]  # fmt: skip
    started, finished, ended = (data for _, data in events)
    assert {started["session_id"], finished["session_id"], ended["session_id"]} == {session_id}
    assert (started["index"], started["count"], started["exercise"]) == (
        0, 1, "knee_flexion_extension")  # fmt: skip
    assert started["plan"]["duration_s"] == SHORT_S
    assert started["plan"]["target"] is None
    assert finished["status"] == "completed" and finished["events"] == []
    assert "range_of_motion_deg" in finished["metrics"]
    assert ended == {"session_id": session_id, "status": "completed", "stop_reason": None}


def test_safety_events_are_stored_and_the_operator_ends_the_session_after_one_exercise(clinic):
    db, _, _, _ = clinic
    add_program(db, {"name": "two_short", "exercises": [
        {"exercise": "knee_flexion_extension", "parameters": SHORT_KNEE},
        {"exercise": "knee_flexion_extension", "parameters": SHORT_KNEE},
    ]}, by="engineer")  # fmt: skip
    # The engineer lowers the patient's force limit to 5 % (7.5 N in the passive mode):
    # the passive motion's interaction force (15-20 N) passes it, a protective stop.
    set_setting(db, "deployment.patient_safety.force_limit_scale", 0.05, by="engineer")
    asked = []
    try:
        session_id = run_session(db, "P-0403", "two_short", operator="engineer", duration_s=2.0,
                                 should_continue=lambda: asked.append(1) or False)  # fmt: skip
    finally:
        set_setting(db, "deployment.patient_safety.force_limit_scale", 1.0, by="engineer")
    row = get_session(db, session_id)
    assert asked == [1]
    assert row.status == "stopped"
    assert row.stop_reason == "ended by the operator before exercise 1"
    assert row.settings["force_limit_scale"] == 0.05
    [exercise] = row.exercises
    assert exercise.status == "completed"  # a category 2 stop holds; the run goes on
    assert row.events, "no safety event stored"
    first = row.events[0]
    assert (first.code, first.reaction, first.stop_category) == (
        "PATIENT_FORCE_LIMIT", "PROTECTIVE", 2)  # fmt: skip
    assert first.session_exercise_id == exercise.id
    # The scaled limits were the ones applied: the wrench first exceeds 7.5 N or 0.75 N m
    # (PatientSafety turns compliant then) at most 0.5 s (its compliant time) before the event.
    wrench = read_arrays(db.path_of(exercise.folder) / "recording", topics=["/wrench"])["/wrench"]
    t = (wrench.stamp_ns - wrench.stamp_ns[0]) * 1e-9
    force = np.linalg.norm(wrench.fields["force"], axis=1)
    moment = np.linalg.norm(wrench.fields["torque"], axis=1)
    over = np.flatnonzero((force > 0.05 * 150.0) | (moment > 0.05 * 15.0))
    assert over.size and 0.95 <= t[over[0]] <= first.time_s <= t[over[0]] + 0.5 + 0.01
    assert force.max() < 150.0 and moment.max() < 15.0  # the unscaled limits: never reached
    assert exercise.started_at <= first.wall_time <= exercise.ended_at
    assert exercise.metrics["safety_events"][0] == "PATIENT_FORCE_LIMIT"


def test_an_exercise_refused_before_motion_makes_the_session_refused(clinic):
    db, _, _, _ = clinic
    add_program(db, {"name": "out_of_reach", "exercises": [
        {"exercise": "knee_flexion_extension",
         "parameters": {"knee_min_deg": 20.0, "knee_max_deg": 40.0}},
    ]}, by="engineer")  # fmt: skip
    events = []
    session_id = run_session(db, "P-0403", "out_of_reach", operator="engineer",
                             on_event=lambda kind, data: events.append(kind))  # fmt: skip
    row = get_session(db, session_id)
    assert row.status == "refused"  # a status of its own (issue 25), "stopped" before
    assert row.stop_reason.startswith("exercise 0 (knee_flexion_extension) refused: ")
    assert "STROKE_LIMIT" in row.stop_reason
    [exercise] = row.exercises
    assert exercise.status == "refused" and "STROKE_LIMIT" in exercise.experiment["error"]
    assert events == ["exercise_finished", "session_finished"]
    assert not db.path_of(exercise.folder).exists()  # nothing ran


RUNNER = """
import sys
from rehabpm.sessions import open_database, run_session
db = open_database(sys.argv[1], create=False)
run_session(db, "P-0404", "knee_passive_short", operator="engineer")
"""


def test_a_killed_runner_leaves_its_session_running_until_it_is_recovered(clinic):
    db, _, _, folder = clinic
    child = subprocess.Popen([sys.executable, "-c", RUNNER, str(folder / "clinic.db")],
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)  # fmt: skip
    try:
        deadline = time.monotonic() + 60.0
        row = None
        while time.monotonic() < deadline and child.poll() is None:
            rows = [s for s in list_sessions(db, "P-0404") if s.status == "running"]
            if rows and any(db.path_of(rows[0].folder).glob("*/recording/metadata.yaml")):
                row = rows[0]
                break
            time.sleep(0.05)
        assert row is not None, child.stderr.read().decode() if child.poll() is not None else ""
        assert row.settings["runner_pid"] == child.pid
        assert recover_sessions(db) == []  # its runner is alive
    finally:
        child.kill()
        child.wait()
    child.stderr.close()
    assert get_session(db, row.id).status == "running"  # nothing marked it: the process died
    assert recover_sessions(db) == [row.id]
    recovered = get_session(db, row.id)
    assert recovered.status == "aborted"
    assert f"pid {child.pid}" in recovered.stop_reason
    assert recover_sessions(db) == []


# --------------------------------------------------------------------------- #
# Reports and progress
# --------------------------------------------------------------------------- #


def test_the_report_is_the_same_bytes_before_and_after_a_restart(clinic, tmp_path):
    db, session_id, _, folder = clinic
    # Made twice, the second time from a database opened again (a restart).
    first = session_report(db, session_id, tmp_path / "first.html").read_bytes()
    with open_database(folder / "clinic.db", create=False) as again:
        default = session_report(again, session_id)
        assert default == again.path_of(get_session(again, session_id).folder) / "report.html"
        assert default.read_bytes() == first


def test_the_report_holds_the_session_its_metrics_and_figures_and_only_the_code(clinic, tmp_path):
    db, session_id, _, folder = clinic
    page = session_report(db, session_id, tmp_path / "report.html").read_text()
    row = get_session(db, session_id)
    [exercise] = row.exercises
    for text in ("P-0401", "knee_passive_short", "engineer", "completed",
                 row.started_at.isoformat(), "knee_flexion_extension (passive)"):  # fmt: skip
        assert text in page, text
    # The metrics as a therapist reads them (issue 25): labels, units, rounded values.
    knee = exercise.metrics["range_of_motion_deg"]["knee_flexion"]
    assert f"<td>knee flexion reached</td><td>{knee[0]:.0f}-{knee[1]:.0f} deg</td>" in page
    force = exercise.metrics["interaction_force"]
    assert (f"<td>interaction force</td><td>peak {force['force_peak_n']:.1f} N, "
            f"RMS {force['force_rms_n']:.1f} N</td>") in page  # fmt: skip
    load = exercise.metrics["knee_load"]
    assert (f"<td>knee load, force</td><td>peak {load['force_peak_n']:.1f} N, "
            f"RMS {load['force_rms_n']:.1f} N</td>") in page  # fmt: skip
    metrics_table = page.split("<h4>Metrics</h4>", 1)[1].split("</table>", 1)[0]
    assert "{" not in metrics_table and "[" not in metrics_table  # no JSON
    assert "force_peak_n" not in metrics_table  # no keys
    assert page.count("<img") == 4  # knee angle, interaction force, knee load; progress
    text = re.sub(r"data:image/png;base64,[A-Za-z0-9+/=]+", "", page)
    codes = set(re.findall(r"\b[A-Z]{1,4}-[0-9]{3,6}\b", text))
    assert codes == {"P-0401"}  # no other patient's code
    for private in (str(folder), str(Path.home()), "runner_pid", "runner_host"):
        assert private not in text, private
    host = socket.gethostname()
    assert len(host) < 4 or host not in text


def test_progress_gives_the_knee_range_and_the_peak_force_of_each_session(clinic):
    db, session_id, _, _ = clinic
    [point] = progress(db, "P-0401")
    exercise = get_session(db, session_id).exercises[0]
    knee = exercise.metrics["range_of_motion_deg"]["knee_flexion"]
    assert point["id"] == session_id and point["status"] == "completed"
    assert (point["knee_min_deg"], point["knee_max_deg"]) == (knee[0], knee[1])
    assert point["force_peak_n"] == exercise.metrics["interaction_force"]["force_peak_n"]
    assert 5.0 < point["force_peak_n"] < 150.0
    assert progress(db, "P-0402") == []
