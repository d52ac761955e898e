"""Therapy sessions: patients, calibrated ranges, programs, sessions and their reports.

A real database (SQLAlchemy 2, Alembic migrations; SQLite by default,
PostgreSQL by URL) holding pseudonymised patients, their range-of-motion
calibrations, prescribed programs, the sessions run (who, what, when, with
which settings, each exercise's recording folder and metrics, the safety
events), accounts and an audit log (docs/sessions.md).

``open_database`` opens (and migrates) one; ``run_session`` runs a program
for a patient on the twin; ``session_report`` writes its HTML report.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from rehabpm.lazy import lazy_names

if TYPE_CHECKING:
    from rehabpm.sessions.accounts import (
        authenticate,
        create_account,
        get_account,
        hash_password,
        initialise,
        list_accounts,
        require_role,
        set_password,
        verify_password,
    )
    from rehabpm.sessions.audit import audit, audit_entries
    from rehabpm.sessions.calibration import accept_calibration, calibrate_range, list_calibrations
    from rehabpm.sessions.db import (
        Database,
        DatabaseError,
        SessionsError,
        database_url,
        default_database_path,
        open_database,
    )
    from rehabpm.sessions.patients import (
        accepted_calibration,
        add_patient,
        get_patient,
        list_patients,
        patient_model,
        set_patient_notes,
    )
    from rehabpm.sessions.programs import (
        PlannedExercise,
        ProgramExerciseSpec,
        ProgramSpec,
        add_program,
        get_program,
        import_bundled_programs,
        list_programs,
        load_program_file,
        planned_exercises,
    )
    from rehabpm.sessions.report import progress, session_report
    from rehabpm.sessions.runner import (
        get_session,
        list_sessions,
        recover_sessions,
        run_session,
        set_session_notes,
    )
    from rehabpm.sessions.settings import get_setting, get_settings, set_setting

_HOMES = {
    "authenticate": "rehabpm.sessions.accounts",
    "create_account": "rehabpm.sessions.accounts",
    "get_account": "rehabpm.sessions.accounts",
    "hash_password": "rehabpm.sessions.accounts",
    "initialise": "rehabpm.sessions.accounts",
    "list_accounts": "rehabpm.sessions.accounts",
    "require_role": "rehabpm.sessions.accounts",
    "set_password": "rehabpm.sessions.accounts",
    "verify_password": "rehabpm.sessions.accounts",
    "audit": "rehabpm.sessions.audit",
    "audit_entries": "rehabpm.sessions.audit",
    "accept_calibration": "rehabpm.sessions.calibration",
    "calibrate_range": "rehabpm.sessions.calibration",
    "list_calibrations": "rehabpm.sessions.calibration",
    "Database": "rehabpm.sessions.db",
    "DatabaseError": "rehabpm.sessions.db",
    "SessionsError": "rehabpm.sessions.db",
    "database_url": "rehabpm.sessions.db",
    "default_database_path": "rehabpm.sessions.db",
    "open_database": "rehabpm.sessions.db",
    "accepted_calibration": "rehabpm.sessions.patients",
    "add_patient": "rehabpm.sessions.patients",
    "get_patient": "rehabpm.sessions.patients",
    "list_patients": "rehabpm.sessions.patients",
    "patient_model": "rehabpm.sessions.patients",
    "set_patient_notes": "rehabpm.sessions.patients",
    "PlannedExercise": "rehabpm.sessions.programs",
    "ProgramExerciseSpec": "rehabpm.sessions.programs",
    "ProgramSpec": "rehabpm.sessions.programs",
    "add_program": "rehabpm.sessions.programs",
    "get_program": "rehabpm.sessions.programs",
    "import_bundled_programs": "rehabpm.sessions.programs",
    "list_programs": "rehabpm.sessions.programs",
    "load_program_file": "rehabpm.sessions.programs",
    "planned_exercises": "rehabpm.sessions.programs",
    "progress": "rehabpm.sessions.report",
    "session_report": "rehabpm.sessions.report",
    "get_session": "rehabpm.sessions.runner",
    "list_sessions": "rehabpm.sessions.runner",
    "recover_sessions": "rehabpm.sessions.runner",
    "run_session": "rehabpm.sessions.runner",
    "set_session_notes": "rehabpm.sessions.runner",
    "get_setting": "rehabpm.sessions.settings",
    "get_settings": "rehabpm.sessions.settings",
    "set_setting": "rehabpm.sessions.settings",
}
__all__ = [
    "Database",
    "DatabaseError",
    "PlannedExercise",
    "ProgramExerciseSpec",
    "ProgramSpec",
    "SessionsError",
    "accept_calibration",
    "accepted_calibration",
    "add_patient",
    "add_program",
    "audit",
    "audit_entries",
    "authenticate",
    "calibrate_range",
    "create_account",
    "database_url",
    "default_database_path",
    "get_account",
    "get_patient",
    "get_program",
    "get_session",
    "get_setting",
    "get_settings",
    "hash_password",
    "import_bundled_programs",
    "initialise",
    "list_accounts",
    "list_calibrations",
    "list_patients",
    "list_programs",
    "list_sessions",
    "load_program_file",
    "open_database",
    "patient_model",
    "planned_exercises",
    "progress",
    "recover_sessions",
    "require_role",
    "run_session",
    "session_report",
    "set_password",
    "set_patient_notes",
    "set_session_notes",
    "set_setting",
    "verify_password",
]

__getattr__, __dir__ = lazy_names(__name__, globals(), _HOMES)
