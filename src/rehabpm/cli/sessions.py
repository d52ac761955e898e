"""``rehabpm patient | program | session ...``: the therapy sessions' database (docs/sessions.md).

Every command takes ``--db`` (a SQLite file or a SQLAlchemy URL; default
``$REHABPM_DB``, else :func:`rehabpm.sessions.default_database_path`) and
``--as USER``, who is recorded as having done it (default: the OS user's
name if it is a valid username, else ``engineer``). The commands parse and
print; what they do is :mod:`rehabpm.sessions`'s. A database opened here for
the first time gets the schema and the bundled programs (its accounts are
made by ``rehabpm console --init``).
"""

from __future__ import annotations

import getpass
import re
import time
from pathlib import Path
from typing import Annotated

import typer

from rehabpm.cli.format import (
    DEPLOYMENT_ERRORS,
    EXIT_ERROR,
    EXIT_NOT_CONVERGED,
    errors_to_exit,
    print_error,
    stdout,
    table,
)

__all__ = ["patient_app", "program_app", "session_app"]

patient_app = typer.Typer(
    help="Pseudonymised patients: add, list, show, calibrate the knee's range, accept it.",
    no_args_is_help=True,
)
program_app = typer.Typer(help="Therapy programs: list, show, add.", no_args_is_help=True)
session_app = typer.Typer(
    help="Therapy sessions: run a program for a patient on the twin, list, report.",
    no_args_is_help=True,
)


def _default_user() -> str:
    from rehabpm.sessions.accounts import USERNAME_PATTERN

    try:
        name = getpass.getuser().lower()
    except (OSError, KeyError):
        return "engineer"
    return name if re.fullmatch(USERNAME_PATTERN, name) else "engineer"


DbOption = Annotated[
    str | None,
    typer.Option(
        "--db", metavar="PATH", envvar="REHABPM_DB", show_default=False,
        help="The database: a SQLite file or a SQLAlchemy URL (default: $REHABPM_DB, else "
        "rehabpm.db in the user's data folder).",
    ),
]  # fmt: skip
AsOption = Annotated[
    str | None,
    typer.Option(
        "--as", metavar="USER", show_default=False,
        help="Who is recorded as doing it (default: the OS user, else engineer).",
    ),
]  # fmt: skip


def _errors():
    """The sessions', exercises', patient files' and runs' expected errors as ``error:``."""
    from rehabpm.exercises import ExerciseError
    from rehabpm.patient.model import PatientFileError
    from rehabpm.sessions import DatabaseError, SessionsError

    return errors_to_exit(SessionsError, DatabaseError, ExerciseError, PatientFileError,
                          *DEPLOYMENT_ERRORS)  # fmt: skip


def _open(db: str | None):
    """The database (closed by a ``with`` block), with the bundled programs imported."""
    from rehabpm.sessions import import_bundled_programs, open_database

    database = open_database(db)
    import_bundled_programs(database, by="rehabpm")
    return database


def _table(title: str, *columns: str):
    """A table whose cells wrap instead of being cut (names, codes: never cut)."""
    result = table(title, *columns)
    for column in result.columns:
        column.overflow = "fold"
    result.columns[0].no_wrap = True
    return result


def _deg(value: float | None) -> str:
    return "" if value is None else f"{value:.1f}"


def _range(lo: float | None, hi: float | None) -> str:
    return "" if lo is None or hi is None else f"{lo:.1f} .. {hi:.1f} deg"


# --------------------------------------------------------------------------- #
# patient
# --------------------------------------------------------------------------- #


@patient_app.command("add")
def patient_add(
    code: Annotated[str, typer.Argument(metavar="CODE", help="A pseudonym, e.g. P-0004.")],
    consent: Annotated[
        bool, typer.Option("--consent", help="The patient's consent was given (required).")
    ] = False,
    base: Annotated[
        str, typer.Option("--base", help="The bundled patient preset it starts from.")
    ] = "healthy_adult",
    mass: Annotated[
        float | None, typer.Option("--mass", metavar="KG", help="Body mass (default: the base's).")
    ] = None,
    height: Annotated[
        float | None, typer.Option("--height", metavar="M", help="Height (default: the base's).")
    ] = None,
    sex: Annotated[
        str | None, typer.Option("--sex", help="female or male (default: the base's).")
    ] = None,
    notes: Annotated[str, typer.Option("--notes", help="Free text; no names.")] = "",
    db: DbOption = None,
    user: AsOption = None,
) -> None:
    """Add a patient (a code, never a name), from a bundled preset."""
    from rehabpm.sessions import add_patient

    with _errors():
        with _open(db) as database:
            patient = add_patient(
                database, code, base=base, body_mass_kg=mass, height_m=height, sex=sex,
                consent=consent, by=user or _default_user(), notes=notes,
            )  # fmt: skip
    stdout.print(f"added patient {patient.code} ({patient.base}, {patient.body_mass_kg:g} kg, "
                 f"{patient.height_m:g} m, {patient.sex})")  # fmt: skip


@patient_app.command("list")
def patient_list(db: DbOption = None) -> None:
    """The patients, their accepted knee range and their number of sessions."""
    from rehabpm.sessions import accepted_calibration, list_patients, list_sessions

    with _errors():
        with _open(db) as database:
            rows = []
            for p in list_patients(database):
                rom = accepted_calibration(database, p.code)
                rows.append((
                    p.code, p.base, f"{p.body_mass_kg:g}", f"{p.height_m:g}", p.sex,
                    "" if rom is None else _range(rom.measured_min_deg, rom.measured_max_deg),
                    str(len(list_sessions(database, p.code))),
                ))  # fmt: skip
    listing = _table("patients", "code", "base", "kg", "m", "sex", "accepted knee range",
                    "sessions")  # fmt: skip
    for row in rows:
        listing.add_row(*row)
    stdout.print(listing)


@patient_app.command("show")
def patient_show(code: Annotated[str, typer.Argument(metavar="CODE")], db: DbOption = None) -> None:
    """A patient: the record, the calibrations, the sessions and the progress."""
    from rehabpm.sessions import get_patient, list_calibrations, progress

    with _errors():
        with _open(db) as database:
            p = get_patient(database, code)
            calibrations = list_calibrations(database, code)
            points = progress(database, code)
    info = _table(f"patient {p.code}", "field", "value")
    for field, value in (
        ("base", p.base), ("body mass", f"{p.body_mass_kg:g} kg"), ("height", f"{p.height_m:g} m"),
        ("sex", p.sex), ("consent", f"{p.consent_at:%Y-%m-%d %H:%M} UTC by {p.consent_by}"),
        ("created", f"{p.created_at:%Y-%m-%d %H:%M} UTC by {p.created_by}"), ("notes", p.notes),
    ):  # fmt: skip
        info.add_row(field, value)
    stdout.print(info)
    cal = _table("range-of-motion calibrations", "id", "when (UTC)", "by", "knee range",
                "accepted")  # fmt: skip
    for c in calibrations:
        accepted = f"{c.accepted_at:%Y-%m-%d %H:%M} by {c.accepted_by}" if c.accepted else "no"
        cal.add_row(str(c.id), f"{c.created_at:%Y-%m-%d %H:%M}", c.created_by,
                    _range(c.measured_min_deg, c.measured_max_deg), accepted)  # fmt: skip
    stdout.print(cal)
    history = _table("sessions", "id", "started (UTC)", "program", "status", "knee range",
                    "peak force (N)")  # fmt: skip
    for s in points:
        history.add_row(str(s["id"]), s["started_at"][:16].replace("T", " "), s["program"],
                        s["status"], _range(s["knee_min_deg"], s["knee_max_deg"]),
                        _deg(s["force_peak_n"]))  # fmt: skip
    stdout.print(history)


@patient_app.command("calibrate")
def patient_calibrate(
    code: Annotated[str, typer.Argument(metavar="CODE")],
    robot: Annotated[
        str | None, typer.Option("--robot", help="A bundled robot (default: the setting's).")
    ] = None,
    duration: Annotated[
        float | None, typer.Option("--duration", metavar="S", help="Default 9.5 s.")
    ] = None,
    db: DbOption = None,
    user: AsOption = None,
) -> None:
    """Measure the knee's range of motion on the twin (the robot compliant, the therapist
    moving the leg); the result is stored, not accepted."""
    from rehabpm.sessions import calibrate_range

    start = time.perf_counter()
    with _errors():
        with _open(db) as database:
            c = calibrate_range(database, code, by=user or _default_user(), robot=robot,
                                duration_s=duration)  # fmt: skip
    took = time.perf_counter() - start
    stdout.print(f"calibration {c.id} of {code}: knee flexion "
                 f"{_range(c.measured_min_deg, c.measured_max_deg)} (started at "
                 f"{c.details['start_deg']:.1f} deg; {took:.1f} s)")  # fmt: skip
    stdout.print(f"accept it with: rehabpm patient accept-rom {c.id}")


@patient_app.command("accept-rom")
def patient_accept_rom(
    calibration: Annotated[int, typer.Argument(metavar="ID", help="The calibration's id.")],
    db: DbOption = None,
    user: AsOption = None,
) -> None:
    """Accept a calibration: its knee range is enforced in every later exercise."""
    from rehabpm.sessions import accept_calibration

    with _errors():
        with _open(db) as database:
            c = accept_calibration(database, calibration, by=user or _default_user())
    stdout.print(f"accepted calibration {c.id}: knee flexion "
                 f"{_range(c.measured_min_deg, c.measured_max_deg)}")  # fmt: skip


# --------------------------------------------------------------------------- #
# program
# --------------------------------------------------------------------------- #


@program_app.command("list")
def program_list(db: DbOption = None) -> None:
    """The programs and their exercises."""
    from rehabpm.sessions import list_programs

    with _errors():
        with _open(db) as database:
            programs = list_programs(database)
    listing = _table("programs", "name", "robot", "exercises", "description")
    for p in programs:
        exercises = ", ".join(f"{e.exercise} ({e.mode})" for e in p.exercises)
        listing.add_row(p.name, p.robot, exercises, p.description)
    stdout.print(listing)


@program_app.command("show")
def program_show(name: Annotated[str, typer.Argument(metavar="NAME")], db: DbOption = None) -> None:
    """A program's exercises, parameters and progression."""
    from rehabpm.sessions import get_program

    with _errors():
        with _open(db) as database:
            p = get_program(database, name)
    stdout.print(f"{p.name}: {p.description} (robot {p.robot})", soft_wrap=True)
    for e in p.exercises:
        stdout.print(f"{e.position}. {e.exercise} ({e.mode})")
        given = ", ".join(f"{k}={v}" for k, v in e.parameters.items()) or "defaults"
        stdout.print(f"   parameters: {given}", soft_wrap=True)
        if e.progression:
            steps = "; ".join(f"{k} {s['step']:+g} per session, up to {s['max']:g}"
                              for k, s in e.progression.items())  # fmt: skip
            stdout.print(f"   progression: {steps}", soft_wrap=True)


@program_app.command("add")
def program_add(
    file: Annotated[Path, typer.Argument(metavar="FILE", help="A program file (TOML).")],
    db: DbOption = None,
    user: AsOption = None,
) -> None:
    """Add a program from a TOML file (docs/sessions.md); it is checked against the
    exercises' catalogue."""
    from rehabpm.sessions import add_program, load_program_file

    with _errors():
        spec = load_program_file(file)
        with _open(db) as database:
            add_program(database, spec, by=user or _default_user())
    stdout.print(f"added program {spec.name} ({len(spec.exercises)} exercises)")


# --------------------------------------------------------------------------- #
# session
# --------------------------------------------------------------------------- #


@session_app.command("run")
def session_run(
    patient: Annotated[str, typer.Option("--patient", metavar="CODE", help="The patient.")],
    program: Annotated[str, typer.Option("--program", metavar="NAME", help="The program.")],
    duration: Annotated[
        float | None,
        typer.Option("--duration", metavar="S", help="Cap each exercise at S seconds."),
    ] = None,
    seed: Annotated[
        int | None, typer.Option("--seed", help="The twin's seed (default: the setting's).")
    ] = None,
    realtime: Annotated[
        bool, typer.Option("--realtime", help="Run on the wall clock (default: lockstep).")
    ] = False,
    fit_to_patient: Annotated[
        bool,
        typer.Option(
            "--fit-to-patient",
            help="If the program's knee angles leave the patient's usable range, run it with "
            "them scaled linearly into the part of that range the robot reaches (the fitting "
            "is recorded in the session and the audit).",
        ),
    ] = False,
    db: DbOption = None,
    user: AsOption = None,
) -> None:
    """Run a program for a patient on the twin; each exercise is recorded and stored.

    The robot is the "robot" setting's, else the program's own (the bundled programs name
    upv_lab_config1, the default of "rehabpm exercise run", on which every exercise runs in
    every mode with every bundled patient).

    A program that does not fit the patient is refused before anything moves (stored as
    "refused", exit code 2), with the reason in the patient's terms and the fitting that
    --fit-to-patient would run, if there is one."""
    from rehabpm.sessions import get_session, run_session
    from rehabpm.sessions.fitting import program_fit
    from rehabpm.sessions.runner import SessionStatus

    start = time.perf_counter()

    def show(kind: str, data: dict) -> None:
        if kind == "exercise_started":
            stdout.print(f"{data['index']}. {data['exercise']} ({data['mode']}): "
                         f"{data['plan']['duration_s']:.1f} s ...")  # fmt: skip
        elif kind == "exercise_finished" and data["status"] == "refused":
            stdout.print(f"{data['index']}. {data['exercise']} ({data['mode']}): refused before "
                         "motion")  # fmt: skip
        elif kind == "exercise_finished":
            knee = (data["metrics"].get("range_of_motion_deg") or {}).get("knee_flexion")
            events = ", ".join(e["code"] for e in data["events"]) or "no safety event"
            reached = f", knee {_range(*knee)}" if knee else ""
            stdout.print(f"   {data['status']}{reached}, {events}")

    with _errors():
        with _open(db) as database:
            fit = program_fit(database, program, patient)
            if fit_to_patient and fit.can_be_fitted:
                stdout.print(f"fitted to the patient's range: {fit.offer}", soft_wrap=True)
            session_id = run_session(
                database, patient, program, operator=user or _default_user(), seed=seed,
                realtime=realtime, duration_s=duration, on_event=show,
                fit_to_patient=fit_to_patient,
            )  # fmt: skip
            row = get_session(database, session_id)
    if row.status == SessionStatus.REFUSED:
        if fit.can_be_fitted and not fit_to_patient:
            stdout.print(f"it can be fitted with --fit-to-patient: {fit.offer}", soft_wrap=True)
        elif not fit.fits and fit.not_fittable:
            stdout.print(f"no fitting: {fit.not_fittable}", soft_wrap=True)
        print_error(f"session {session_id} refused: {row.stop_reason}")
        raise typer.Exit(EXIT_ERROR)
    reason = f" ({row.stop_reason})" if row.stop_reason else ""
    stdout.print(f"session {session_id}: {row.status}{reason}; "
                 f"{time.perf_counter() - start:.1f} s", soft_wrap=True)  # fmt: skip
    stdout.print(f"report: rehabpm session report {session_id}")
    if row.status == "fault":
        raise typer.Exit(EXIT_NOT_CONVERGED)


@session_app.command("list")
def session_list(
    patient: Annotated[
        str | None, typer.Option("--patient", metavar="CODE", help="Only this patient's.")
    ] = None,
    db: DbOption = None,
) -> None:
    """The sessions, newest first."""
    from rehabpm.sessions import list_sessions

    with _errors():
        with _open(db) as database:
            sessions = list_sessions(database, patient)
    listing = _table("sessions", "id", "started (UTC)", "patient", "program", "operator",
                    "status", "stop reason")  # fmt: skip
    for s in sessions:
        listing.add_row(str(s.id), f"{s.started_at:%Y-%m-%d %H:%M:%S}", s.patient.code,
                        s.program.name, s.operator, s.status, s.stop_reason or "")  # fmt: skip
    stdout.print(listing)


@session_app.command("report")
def session_report_command(
    session: Annotated[int, typer.Argument(metavar="ID", help="The session's id.")],
    out: Annotated[
        Path | None,
        typer.Option("--out", metavar="FILE", help="Default: report.html in its folder."),
    ] = None,
    db: DbOption = None,
) -> None:
    """Write a session's HTML report (self-contained: figures inline)."""
    from rehabpm.sessions import session_report

    with _errors():
        with _open(db) as database:
            path = session_report(database, session, out)
    stdout.print(f"wrote {path}")
