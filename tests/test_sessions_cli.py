"""``rehabpm patient | program | session``: the commands on a temporary database."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from rehabpm.cli import app
from rehabpm.sessions import get_session, list_patients, open_database


def run(*args, env=None):
    return CliRunner().invoke(app, [str(a) for a in args], env=env)


def one_error(result) -> str:
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    return lines[0]


@pytest.fixture
def db(tmp_path):
    return tmp_path / "clinic.db"


def test_patients_are_added_listed_and_shown(db):
    added = run("patient", "add", "P-0501", "--consent", "--mass", "80", "--height", "1.8",
                "--base", "post_surgery_knee", "--db", db, "--as", "ana.t")  # fmt: skip
    assert added.exit_code == 0, added.output
    assert "added patient P-0501 (post_surgery_knee, 80 kg, 1.8 m, male)" in added.stdout
    listing = run("patient", "list", "--db", db)
    assert listing.exit_code == 0 and "P-0501" in listing.stdout
    shown = run("patient", "show", "P-0501", "--db", db)
    assert shown.exit_code == 0 and "by ana.t" in shown.stdout and "80 kg" in shown.stdout
    with open_database(db, create=False) as database:
        [patient] = list_patients(database)
        assert (patient.code, patient.body_mass_kg, patient.created_by) == ("P-0501", 80.0,
                                                                           "ana.t")  # fmt: skip


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("patient", "add", "P-0502"), "error: consent: patient P-0502: the patient's consent"),
        (("patient", "add", "Maria", "--consent"), "error: code: 'Maria' is not a pseudonymised"),
        (("patient", "add", "P-0502", "--consent", "--sex", "x"), "error: sex: expected one of"),
        (("patient", "show", "P-0999"), "error: patient: no patient 'P-0999'"),
        (("patient", "accept-rom", "7"), "error: calibration: no calibration 7"),
        (("program", "show", "nothing"), "error: program: no program 'nothing'"),
        (("session", "report", "3"), "error: session: no session 3"),
        (("session", "run", "--patient", "P-0999", "--program", "knee_passive_short"),
         "error: patient: no patient 'P-0999'"),
    ],
)  # fmt: skip
def test_bad_input_is_one_error_line_and_exit_code_2(db, args, message):
    assert one_error(run(*args, "--db", db)).startswith(message)


def test_programs_are_listed_shown_and_added_from_a_file(db, tmp_path):
    listing = run("program", "list", "--db", db)
    assert listing.exit_code == 0
    assert "knee_passive_short" in listing.stdout and "knee_rehab_basic" in listing.stdout
    shown = run("program", "show", "knee_rehab_basic", "--db", db)
    assert "force_n +5 per session, up to 50" in shown.stdout
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\n[[exercises]]\nexercise = "wall_squat"\n'
                   "[exercises.parameters]\nxyz = 1\n")  # fmt: skip
    assert "exercises[0].parameters.xyz: Extra inputs" in one_error(
        run("program", "add", bad, "--db", db))  # fmt: skip
    good = tmp_path / "squats.toml"
    good.write_text('name = "squats"\n[[exercises]]\nexercise = "wall_squat"\n'
                    "[exercises.parameters]\nrepetitions = 1\n")  # fmt: skip
    added = run("program", "add", good, "--db", db)
    assert added.exit_code == 0 and "added program squats (1 exercises)" in added.stdout
    assert one_error(run("program", "add", good, "--db", db)).endswith("exists already")


def test_a_session_is_run_listed_and_reported_with_the_database_from_the_environment(db, tmp_path):
    env = {"REHABPM_DB": str(db)}
    assert run("patient", "add", "P-0503", "--consent", env=env).exit_code == 0
    ran = run("session", "run", "--patient", "P-0503", "--program", "knee_passive_short",
              "--duration", "1.5", "--as", "ana.t", env=env)  # fmt: skip
    assert ran.exit_code == 0, ran.output
    assert "0. knee_flexion_extension (passive): 1.5 s ..." in ran.stdout
    assert "session 1: completed" in ran.stdout
    listing = run("session", "list", "--patient", "P-0503", env=env)
    assert "P-0503" in listing.stdout and "ana.t" in listing.stdout
    out = tmp_path / "report.html"
    reported = run("session", "report", "1", "--out", out, env=env)
    assert reported.exit_code == 0 and out.is_file()
    assert "Session 1: patient P-0503, program knee_passive_short" in out.read_text()
    with open_database(db, create=False) as database:
        row = get_session(database, 1)
        assert (row.status, row.operator, row.settings["duration_cap_s"]) == (
            "completed", "ana.t", 1.5)  # fmt: skip


def test_a_session_that_does_not_fit_is_refused_with_the_reason_and_fitted_when_asked(db):
    # Issue 25: a post-surgery knee (0-60 deg) and the short program (60-80 deg).
    assert run("patient", "add", "P-0504", "--consent", "--base", "post_surgery_knee",
               "--db", db).exit_code == 0  # fmt: skip
    refused = run("session", "run", "--patient", "P-0504", "--program", "knee_passive_short",
                  "--db", db)  # fmt: skip
    assert one_error(refused) == (
        "error: session 1 refused: exercise 0 (knee_flexion_extension) refused: the program "
        "asks 60-80 deg of knee flexion; this patient's range is 0-60 deg (patient file), "
        "usable 6-54 deg (calibrate, or choose another program)"
    )
    assert "0. knee_flexion_extension (passive): refused before motion" in refused.stdout
    offer = "it can be fitted with --fit-to-patient: its knee angles scaled linearly from 60-80"
    assert offer in refused.stdout
    fitted = run("session", "run", "--patient", "P-0504", "--program", "knee_passive_short",
                 "--fit-to-patient", "--db", db)  # fmt: skip
    assert fitted.exit_code == 0, fitted.output
    assert "fitted to the patient's range: its knee angles scaled linearly" in fitted.stdout
    assert "session 2: completed" in fitted.stdout
    with open_database(db, create=False) as database:
        first, second = get_session(database, 1), get_session(database, 2)
        assert (first.status, second.status) == ("refused", "completed")
        assert second.settings["fit"]["applied"] is True
        [exercise] = second.exercises
        lo, hi = exercise.parameters["knee_min_deg"], exercise.parameters["knee_max_deg"]
        assert 6.0 <= lo < hi <= 54.0  # inside the usable range
