"""A program that does not fit the patient (issue 25, 4): refused before motion with the reason in
the patient's terms, fitted to the patient's range only when asked; a refused session has a
status of its own, ``refused``, and migration 0002 gives it to the sessions stored before as
``stopped``.

A temporary SQLite file per module; the sessions that run are real (short, lockstep) runs.
"""

from __future__ import annotations

import json
import math
from datetime import UTC, datetime

import numpy as np
import pytest
import sqlalchemy as sa
from alembic import command
from alembic.config import Config

from rehabpm.exercises.catalogue import allowed_knee_range, plan_exercise
from rehabpm.exercises.feasibility import ROM_MARGIN_DEG
from rehabpm.patient.loop import LegModel
from rehabpm.robot import Robot
from rehabpm.sessions import (
    accept_calibration,
    add_patient,
    add_program,
    audit_entries,
    get_patient,
    get_session,
    initialise,
    open_database,
    patient_model,
    run_session,
    session_report,
)
from rehabpm.sessions.db import MIGRATIONS
from rehabpm.sessions.fitting import FitStatus, check_planned, program_fit
from rehabpm.sessions.models import RomCalibration
from rehabpm.sessions.runner import SESSION_STATUSES, SessionStatus

ROBOT = "upv_lab_config1"
POST_SURGERY = "P-0601"  # post_surgery_knee: knee flexion 0-60 deg in its file
CALIBRATED = "P-0602"  # post_surgery_knee with an accepted calibration of 30-58 deg
HEALTHY = "P-0603"  # healthy_adult: 0-135 deg
SHORT_REFUSAL = (
    "exercise 0 (knee_flexion_extension) refused: the program asks 60-80 deg of knee flexion; "
    "this patient's range is 0-60 deg (patient file), usable 6-54 deg "
    "(calibrate, or choose another program)"
)
"""The issue's example, as the therapist reads it: the three ranges."""


@pytest.fixture(scope="module")
def db(tmp_path_factory):
    database = open_database(tmp_path_factory.mktemp("clinic") / "clinic.db")
    initialise(database)
    for code, base in ((POST_SURGERY, "post_surgery_knee"), (CALIBRATED, "post_surgery_knee"),
                       (HEALTHY, "healthy_adult")):  # fmt: skip
        add_patient(database, code, base=base, consent=True, by="ana")
    with database.session() as session:
        patient = get_patient(database, CALIBRATED)
        calibration = RomCalibration(
            patient_id=patient.id, created_by="ana", folder="calibrations/by_hand",
            measured_min_deg=30.0, measured_max_deg=58.0, details={"status": "completed"},
        )  # fmt: skip
        session.add(calibration)
        session.flush()
        calibration_id = calibration.id
    accept_calibration(database, calibration_id, by="ana")
    yield database
    database.close()


def test_the_short_program_is_refused_for_a_post_surgery_knee_before_anything_moves(db):
    events: list[tuple[str, dict]] = []
    session_id = run_session(db, POST_SURGERY, "knee_passive_short", operator="ana",
                             on_event=lambda kind, data: events.append((kind, data)))  # fmt: skip
    row = get_session(db, session_id)
    assert row.status == "refused"
    assert row.stop_reason == SHORT_REFUSAL
    [exercise] = row.exercises
    assert exercise.status == "refused"
    assert exercise.experiment == {"error": SHORT_REFUSAL.split(" refused: ", 1)[1]}
    # What was refused is what the program asks, not angles squeezed into the range.
    assert (exercise.parameters["knee_min_deg"], exercise.parameters["knee_max_deg"]) == (60, 80)
    assert exercise.metrics == {} and row.events == []
    assert not any(db.path_of(row.folder).iterdir())  # no recording: nothing ran
    assert [kind for kind, _ in events] == ["exercise_finished", "session_finished"]
    assert events[0][1]["status"] == "refused" and events[0][1]["error"] in SHORT_REFUSAL
    assert events[1][1] == {"session_id": session_id, "status": "refused",
                            "stop_reason": SHORT_REFUSAL}  # fmt: skip
    fit = row.settings["fit"]
    assert fit["applied"] is False
    assert fit["usable_deg"] == pytest.approx([6.0, 54.0])  # 60 deg through radians and back
    assert fit["knee_range_deg"] == pytest.approx([0.0, 60.0])
    ended = [e for e in audit_entries(db) if e.action == "session.end"
             and e.target == f"session {session_id}"]  # fmt: skip
    assert [e.detail["status"] for e in ended] == ["refused"]


def test_the_usable_range_keeps_the_exercises_check_margin_inside_the_patients():
    # The one definition of the margin (exercises/feasibility.py): 1 deg beyond the patient's
    # safety band; the refusal's "usable 6-54 deg" above is 0-60 less it at each end.
    from rehabpm.components.patient_safety import PatientSafetyProperties

    assert ROM_MARGIN_DEG == PatientSafetyProperties().rom_margin_deg + 1.0 == 6.0


def test_several_exercises_that_do_not_fit_are_each_named(db):
    # The first exercise fits: the knee range this robot takes the patient's leg through.
    leg = LegModel.default(patient_model(db, POST_SURGERY), Robot.load(ROBOT))
    lo, hi = (math.degrees(a) for a in allowed_knee_range("knee_flexion_extension", leg))
    add_program(db, {"name": "mixed_ranges", "robot": ROBOT, "exercises": [
        {"exercise": "knee_flexion_extension",
         "parameters": {"knee_min_deg": round(lo, 1), "knee_max_deg": round(hi, 1),
                        "repetitions": 1}},
        {"exercise": "knee_flexion_extension",
         "parameters": {"knee_min_deg": 60.0, "knee_max_deg": 80.0, "repetitions": 1}},
        {"exercise": "wall_squat", "parameters": {"knee_deg": 65.0, "force_n": 20.0}},
    ]}, by="ana")  # fmt: skip
    fit = program_fit(db, "mixed_ranges", POST_SURGERY)
    assert [e.status for e in fit.exercises] == [
        FitStatus.FITS, FitStatus.OUTSIDE_RANGE, FitStatus.OUTSIDE_RANGE]  # fmt: skip
    usable = "this patient's range is 0-60 deg (patient file), usable 6-54 deg"
    assert fit.reason == (
        f"exercise 1 (knee_flexion_extension) refused: the program asks 60-80 deg of knee "
        f"flexion; {usable} (calibrate, or choose another program); "
        f"exercise 2 (wall_squat) refused: the program asks 65 deg of knee flexion; "
        f"{usable} (calibrate, or choose another program)"
    )
    row = get_session(db, run_session(db, POST_SURGERY, "mixed_ranges", operator="ana"))
    assert (row.status, row.stop_reason) == ("refused", fit.reason)
    assert [(e.position, e.status) for e in row.exercises] == [(1, "refused"), (2, "refused")]


def test_the_accepted_calibration_is_the_patients_range(db):
    fit = program_fit(db, "knee_passive_short", CALIBRATED)
    assert fit.knee_range_deg == pytest.approx((30.0, 58.0))
    assert fit.usable_deg == pytest.approx((36.0, 52.0))
    assert fit.reason.endswith(
        "the program asks 60-80 deg of knee flexion; this patient's range is 30-58 deg "
        "(accepted calibration 1), usable 36-52 deg (calibrate, or choose another program)"
    )


def test_a_program_the_robot_refuses_is_refused_before_motion_and_not_fitted(db):
    # 20-40 deg is inside a healthy knee's range but beyond this robot's strokes.
    add_program(db, {"name": "too_straight", "robot": ROBOT, "exercises": [
        {"exercise": "knee_flexion_extension",
         "parameters": {"knee_min_deg": 20.0, "knee_max_deg": 40.0}},
    ]}, by="ana")  # fmt: skip
    fit = program_fit(db, "too_straight", HEALTHY)
    [exercise] = fit.exercises
    assert exercise.status is FitStatus.REFUSED and "STROKE_LIMIT" in exercise.reason
    assert not fit.can_be_fitted and fit.offer is None
    assert fit.not_fittable == "its knee angles fit the patient; the robot refuses it"


def _knee_path_deg(planned, leg) -> np.ndarray:
    plan = plan_exercise(planned.exercise, leg, mode=planned.mode, parameters=planned.parameters)
    return np.degrees(plan.path_angles[:, 1])


@pytest.mark.parametrize("program", ["knee_passive_short", "knee_rehab_basic"])
def test_fitting_scales_the_programs_knee_angles_linearly_into_the_usable_range(db, program):
    fit = program_fit(db, program, POST_SURGERY)
    assert fit.can_be_fitted, fit.not_fittable
    usable_lo, usable_hi = fit.usable_deg
    into_lo, into_hi = fit.scaled_into_deg
    assert usable_lo <= into_lo < into_hi <= usable_hi
    from_lo, from_hi = fit.scaled_from_deg
    assert (from_lo, from_hi) == ((60.0, 80.0) if program == "knee_passive_short" else (55.0, 80.0))
    leg = LegModel.default(patient_model(db, POST_SURGERY), Robot.load(ROBOT))
    changes = fit.scaled()
    assert changes, "nothing scaled"
    for change in changes:
        # Linear: the same fraction of the fitted span as of the prescribed one (0.1 deg).
        expected = into_lo + (change["prescribed_deg"] - from_lo) * (into_hi - into_lo) / (
            from_hi - from_lo)  # fmt: skip
        assert change["fitted_deg"] == pytest.approx(expected, abs=0.051)
    for planned in fit.fitted:
        check_planned(leg, planned)  # the exercise's own checks pass
        knee = _knee_path_deg(planned, leg)
        assert usable_lo <= knee.min() and knee.max() <= usable_hi
    assert fit.offer.startswith(f"its knee angles scaled linearly from {from_lo:g}-{from_hi:g} deg")


def test_a_fitted_session_runs_in_the_usable_range_and_records_what_was_scaled(db, tmp_path):
    fit = program_fit(db, "knee_passive_short", POST_SURGERY)
    into_lo, into_hi = fit.scaled_into_deg
    session_id = run_session(db, POST_SURGERY, "knee_passive_short", operator="ana",
                             fit_to_patient=True)  # fmt: skip
    row = get_session(db, session_id)
    assert (row.status, row.stop_reason) == ("completed", None)
    [exercise] = row.exercises
    assert exercise.status == "completed"
    assert (exercise.parameters["knee_min_deg"], exercise.parameters["knee_max_deg"]) == (
        into_lo, into_hi)  # fmt: skip
    # The knee went where it was fitted, never past the usable range (leg model, measured).
    knee = exercise.metrics["range_of_motion_deg"]["knee_flexion"]
    assert into_lo - 0.5 <= knee[0] and knee[1] <= into_hi + 0.5
    assert knee[1] - knee[0] > 0.5 * (into_hi - into_lo)  # it moved
    assert fit.usable_deg[0] <= knee[0] and knee[1] <= fit.usable_deg[1]
    recorded = row.settings["fit"]
    assert recorded["applied"] is True and recorded["reason"] == SHORT_REFUSAL
    assert [(c["parameter"], c["prescribed_deg"], c["fitted_deg"]) for c in recorded["scaled"]] == [
        ("knee_min_deg", 60.0, into_lo), ("knee_max_deg", 80.0, into_hi)]  # fmt: skip
    assert any("fitted to the patient" in note for note in row.settings["planned"][0]["notes"])
    [audited] = [e for e in audit_entries(db) if e.action == "session.fit"
                 and e.target == f"session {session_id}"]  # fmt: skip
    assert audited.detail["scaled"] == recorded["scaled"]
    assert audited.detail["offer"] == fit.offer
    page = session_report(db, session_id, tmp_path / "report.html").read_text()
    assert "Fitted to the patient" in page
    assert "knee_min_deg 60 -&gt; " in page  # the change, escaped, as the therapist accepted it


def test_fit_to_patient_changes_nothing_in_a_program_that_fits(db):
    session_id = run_session(db, HEALTHY, "knee_passive_short", operator="ana",
                             fit_to_patient=True, duration_s=0.3)  # fmt: skip
    row = get_session(db, session_id)
    assert row.status == "completed" and row.settings["fit"] is None
    [exercise] = row.exercises
    assert (exercise.parameters["knee_min_deg"], exercise.parameters["knee_max_deg"]) == (60, 80)
    assert not [e for e in audit_entries(db) if e.action == "session.fit"
                and e.target == f"session {session_id}"]  # fmt: skip


# --------------------------------------------------------------------------- #
# Migration 0002
# --------------------------------------------------------------------------- #


def _migrate(engine: sa.Engine, action: str, revision: str) -> None:
    config = Config()
    config.set_main_option("script_location", str(MIGRATIONS))
    with engine.begin() as connection:
        config.attributes["connection"] = connection
        getattr(command, action)(config, revision)


def _statuses(engine: sa.Engine) -> list[str]:
    with engine.connect() as connection:
        rows = connection.execute(sa.text("SELECT status FROM sessions ORDER BY id"))
        return list(rows.scalars())


def test_migration_0002_makes_a_session_refused_before_motion_refused_and_back(tmp_path):
    engine = sa.create_engine(f"sqlite:///{tmp_path / 'old.db'}")
    _migrate(engine, "upgrade", "0001")
    now = datetime(2026, 3, 1, 10, 0, tzinfo=UTC).isoformat()
    reasons = [
        "exercise 0 (knee_flexion_extension) refused: knee_flexion_extension: knee_min_deg "
        "must be below knee_max_deg",  # what the runner stored before: "stopped"
        "OPERATOR_STOP: the operator's stop button",  # a stop: stays "stopped"
        None,  # completed
    ]
    with engine.begin() as connection:
        connection.execute(sa.text(
            "INSERT INTO patients VALUES (1, 'P-0001', 'post_surgery_knee', '', 70.0, 1.7, "
            "'male', 1, :t, 'ana', :t, 'ana', '')"), {"t": now})  # fmt: skip
        connection.execute(sa.text(
            "INSERT INTO programs VALUES (1, 'knee_passive_short', '', 'upv_lab_config1', :t, "
            "'ana')"), {"t": now})  # fmt: skip
        for k, (status, reason) in enumerate(zip(("stopped", "stopped", "completed"), reasons,
                                                 strict=True)):  # fmt: skip
            connection.execute(sa.text(
                "INSERT INTO sessions VALUES (:id, 1, 1, 'ana', :t, :t, :status, :settings, "
                "'sessions/x', '', :reason)"),
                {"id": k + 1, "t": now, "status": status, "settings": json.dumps({}),
                 "reason": reason})  # fmt: skip
    assert _statuses(engine) == ["stopped", "stopped", "completed"]
    _migrate(engine, "upgrade", "0002")
    assert _statuses(engine) == ["refused", "stopped", "completed"]
    _migrate(engine, "downgrade", "0001")
    assert _statuses(engine) == ["stopped", "stopped", "completed"]
    engine.dispose()


def test_the_session_statuses_are_one_enum_whose_values_the_column_keeps():
    assert SESSION_STATUSES == ("running", "completed", "stopped", "refused", "fault", "aborted")
    assert SessionStatus("refused") is SessionStatus.REFUSED
    assert json.dumps({"status": SessionStatus.REFUSED}) == '{"status": "refused"}'
    assert max(map(len, SESSION_STATUSES)) <= 16  # the column is a String(16)
