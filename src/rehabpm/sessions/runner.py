"""Run a therapy session: a program's exercises for a patient, one after the other, recorded.

:func:`run_session` stores the session first (status ``running``), then each
exercise as soon as it ends: its parameters (after progression), its folder
(the recording, ``experiment.json``, ``metrics.json``), its metrics and its
safety events. Before anything is stored or moves, the program is checked
against the patient (:func:`rehabpm.sessions.fitting.program_fit`): a program
that does not fit is stored ``refused`` with the reason in the patient's terms,
unless ``fit_to_patient`` asks for the fitting offered. It ends the session early
after a stop of category 0 or 1 or an operator's event (``OPERATOR_*``), when
``should_continue()`` says so, or when an exercise is refused before motion
(``refused``). A runner that dies leaves its session ``running``;
:func:`recover_sessions` marks such sessions ``aborted``.
"""

from __future__ import annotations

import json
import math
import os
import socket
import time
from collections.abc import Callable, Sequence
from datetime import UTC, datetime, timedelta
from enum import StrEnum
from pathlib import Path
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import joinedload, selectinload

from rehabpm.exercises import ExerciseError, prepare_exercise, run_exercise
from rehabpm.exercises.modes import LIMITS, Mode
from rehabpm.exercises.session import END_S
from rehabpm.patient.model import Patient
from rehabpm.rt import RunStatus
from rehabpm.rt.sidecar import process_alive
from rehabpm.run import Attachment, software_version
from rehabpm.sessions.audit import record
from rehabpm.sessions.db import Database, SessionsError
from rehabpm.sessions.fitting import FitStatus, ProgramFit, program_fit
from rehabpm.sessions.models import SafetyEventRecord, SessionExercise, SessionRecord, utc_now
from rehabpm.sessions.patients import get_patient, patient_model
from rehabpm.sessions.programs import PlannedExercise, get_program, program_spec
from rehabpm.sessions.settings import get_settings

__all__ = [
    "REFUSED_EXERCISE",
    "SESSION_STATUSES",
    "EventCallback",
    "SessionStatus",
    "get_session",
    "json_safe",
    "list_sessions",
    "recover_sessions",
    "run_session",
    "set_session_notes",
]



class SessionStatus(StrEnum):
    """A session's status (``SessionRecord.status`` holds its value)."""

    RUNNING = "running"
    COMPLETED = "completed"
    STOPPED = "stopped"
    """Ended early: a stop of category 0 or 1, an operator's event or the operator's end."""
    REFUSED = "refused"
    """Refused before motion: the program does not fit the patient, or an exercise's checks
    refused it (migration 0002 gave this status to such sessions stored as ``stopped``)."""
    FAULT = "fault"
    ABORTED = "aborted"
    """Its runner ended without finishing it (:func:`recover_sessions`) or was interrupted."""


SESSION_STATUSES = tuple(status.value for status in SessionStatus)
REFUSED_EXERCISE = "refused"
"""An exercise's status when its checks refused it before motion (else its run's)."""
EventCallback = Callable[[str, dict[str, Any]], None]
"""``on_event(kind, data)``: ``exercise_started``, ``exercise_finished``, ``session_finished``."""


def json_safe(value: Any) -> Any:
    """``value`` with every non-finite float as ``None`` (PostgreSQL's JSON has no NaN)."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _read_json(path: Path) -> dict:
    return json.loads(path.read_text()) if path.is_file() else {}


def _event_dict(event: SafetyEventRecord) -> dict[str, Any]:
    return {
        "code": event.code, "reaction": event.reaction, "category": event.stop_category,
        "message": event.message, "time_s": event.time_s,
        "wall_time": event.wall_time.isoformat(),
    }  # fmt: skip


def _limit_properties(mode: str, scale: float) -> dict:
    """The patient-safety limits of ``mode`` scaled by the engineer's setting."""
    if scale == 1.0:
        return {}
    limits = LIMITS[Mode(mode)]
    return {"patient_safety": {"force_limit_n": scale * limits.force_n,
                               "torque_limit_nm": scale * limits.torque_nm}}  # fmt: skip


class _Session:
    """What one run of :func:`run_session` shares between its exercises."""

    def __init__(self, db: Database, session_id: int, folder: str, patient: Patient,
                 robot: str, seed: int, realtime: bool, scale: float, emit: EventCallback,
                 count: int) -> None:  # fmt: skip
        self.db, self.id, self.folder, self.patient = db, session_id, folder, patient
        self.robot, self.seed, self.realtime, self.scale = robot, seed, realtime, scale
        self.emit, self.count = emit, count
        # Safety events carry time.monotonic_ns; this turns them into wall-clock times.
        self.wall_offset_ns = time.time_ns() - time.monotonic_ns()

    def wall_time(self, monotonic_ns: int | None, started: datetime, time_s: float) -> datetime:
        if monotonic_ns is None:
            return started + timedelta(seconds=time_s)
        return datetime.fromtimestamp((monotonic_ns + self.wall_offset_ns) * 1e-9, UTC)

    def run(
        self, k: int, planned: PlannedExercise, duration_s: float | None,
        attachments_for: Callable[[int, PlannedExercise], Sequence[Attachment]] | None,
    ) -> tuple[SessionStatus | None, str | None]:  # fmt: skip
        """Run exercise ``k`` and store it; ``(session status, reason)`` if the session
        must end after it, else ``(None, None)``."""
        folder = f"{self.folder}/{k:02d}_{planned.exercise}"
        started = utc_now()
        base = {"session_id": self.id, "index": k, "count": self.count,
                "exercise": planned.exercise, "mode": planned.mode,
                "parameters": planned.parameters, "folder": folder}  # fmt: skip
        try:
            _, plan, check = prepare_exercise(
                planned.exercise, self.patient, robot=self.robot, mode=planned.mode,
                parameters=planned.parameters,
            )  # fmt: skip
        except ExerciseError as exc:
            self.refuse(k, planned, str(exc))
            return SessionStatus.REFUSED, f"exercise {k} ({planned.exercise}) refused: {exc}"
        duration = check.duration_s + END_S
        if duration_s is not None:
            duration = min(duration, float(duration_s))
        self.emit("exercise_started", {**base, "plan": {
            "duration_s": duration,
            "target": None if plan.target is None else plan.target.tolist(),
            "target_windows_s": plan.target_windows_s.tolist(),
        }})  # fmt: skip
        attachments = attachments_for(k, planned) if attachments_for is not None else ()
        out = self.db.path_of(folder)
        result = run_exercise(
            planned.exercise, self.patient, robot=self.robot, mode=planned.mode,
            parameters=planned.parameters, duration_s=duration, out_dir=out, seed=self.seed,
            realtime=self.realtime, attachments=attachments, report=False,
            properties=_limit_properties(planned.mode, self.scale),
        )  # fmt: skip
        summary = result.run.summary
        metrics = json_safe(_read_json(out / "metrics.json"))
        experiment = json_safe(_read_json(out / "experiment.json"))
        events = [
            SafetyEventRecord(
                session_id=self.id, time_s=e.time_s,
                wall_time=self.wall_time(e.monotonic_ns, started, e.time_s), code=e.code.name,
                reaction=e.reaction.name, stop_category=e.reaction.category, message=e.message,
            )
            for e in summary.safety.events
        ]  # fmt: skip
        status = summary.status.value
        self._store(k, planned, folder, status, metrics, experiment, started, events)
        self.emit("exercise_finished", {**base, "status": status, "metrics": metrics,
                                        "events": [_event_dict(e) for e in events]})  # fmt: skip
        if summary.status is RunStatus.FAULT:
            first = summary.safety.events[0] if summary.safety.events else None
            why = summary.fault or (f"{first.code.name}: {first.message}" if first else "fault")
            return SessionStatus.FAULT, f"exercise {k} ({planned.exercise}): {why}"
        for e in summary.safety.events:
            if e.reaction.category in (0, 1) or e.code.name.startswith("OPERATOR_"):
                return SessionStatus.STOPPED, f"{e.code.name}: {e.message}"
        if summary.status is RunStatus.STOPPED:
            return (SessionStatus.STOPPED,
                    f"exercise {k} ({planned.exercise}): the run was asked to end")  # fmt: skip
        return None, None

    def refuse(self, k: int, planned: PlannedExercise, error: str) -> None:
        """Store exercise ``k`` as refused before motion (nothing ran: no folder)."""
        folder = f"{self.folder}/{k:02d}_{planned.exercise}"
        self._store(k, planned, folder, REFUSED_EXERCISE, {}, {"error": error}, utc_now(), [])
        self.emit("exercise_finished", {
            "session_id": self.id, "index": k, "count": self.count,
            "exercise": planned.exercise, "mode": planned.mode,
            "parameters": planned.parameters, "folder": folder,
            "status": REFUSED_EXERCISE, "error": error, "metrics": {}, "events": [],
        })  # fmt: skip

    def _store(self, k, planned, folder, status, metrics, experiment, started, events) -> None:
        with self.db.session() as session:
            exercise = SessionExercise(
                session_id=self.id, position=k, exercise=planned.exercise, mode=planned.mode,
                parameters=planned.parameters, folder=folder, status=status, metrics=metrics,
                experiment=experiment, started_at=started, ended_at=utc_now(),
            )  # fmt: skip
            session.add(exercise)
            session.flush()
            for event in events:
                event.session_exercise_id = exercise.id
                session.add(event)


def _finish(
    db: Database, session_id: int, status: SessionStatus, reason: str | None, by: str
) -> None:
    with db.session() as session:
        row = session.get(SessionRecord, session_id)
        row.status, row.stop_reason, row.ended_at = status.value, reason, utc_now()
        record(session, by, "session.end", f"session {session_id}",
               {"status": status.value, "stop_reason": reason})  # fmt: skip


def run_session(
    db: Database,
    patient_code: str,
    program_name: str,
    *,
    operator: str,
    seed: int | None = None,
    realtime: bool | None = None,
    duration_s: float | None = None,
    attachments_for: Callable[[int, PlannedExercise], Sequence[Attachment]] | None = None,
    on_event: EventCallback | None = None,
    should_continue: Callable[[], bool] | None = None,
    fit_to_patient: bool = False,
) -> int:
    """Run the program ``program_name`` for the patient ``patient_code``; returns the
    session's id (see the module doc).

    First the program is checked against the patient
    (:func:`~rehabpm.sessions.fitting.program_fit`, on the session's robot). One that does
    not fit is stored ``refused`` (each exercise that does not fit ``refused``, with its
    reason; nothing moves), unless ``fit_to_patient`` and a fitting is offered: then the
    fitted program runs, and the settings (``fit``) and the audit (``session.fit``) say
    what was scaled. The settings' ``fit`` is ``None`` for a program that fits.

    ``seed``, ``realtime``: default the settings' (``rehabpm.sessions.settings``); the
    robot is the ``robot`` setting, else the program's. ``duration_s`` caps each exercise
    (s). ``attachments_for(k, planned)`` gives the attachments of exercise ``k``'s run (a
    new set per run: the console's operator link). ``on_event(kind, data)`` is called
    with ``exercise_started`` (``plan``: its duration, target and target windows),
    ``exercise_finished`` (``status``, ``metrics``, ``events``) and ``session_finished``
    (``status``, ``stop_reason``); every ``data`` has ``session_id``.
    ``should_continue()`` is asked before each exercise after the first.

    Raises:
        SessionsError: no such patient or program.
        Exception: what a run raised (e.g. ``rehabpm.rt.RunError``); the session is then
            stored as ``fault`` (``aborted`` for an interrupt) before it propagates.
    """
    patient_record = get_patient(db, patient_code)
    program = get_program(db, program_name)
    patient = patient_model(db, patient_code)
    settings = get_settings(db)
    robot = settings["robot"] or program.robot
    fit: ProgramFit = program_fit(db, program_name, patient_code, robot=robot)
    fitted = not fit.fits and fit_to_patient and fit.fitted is not None
    planned = list(fit.fitted if fitted else fit.planned)
    seed = int(settings["seed"] if seed is None else seed)
    realtime = bool(settings["realtime"] if realtime is None else realtime)
    scale = float(settings["deployment.patient_safety.force_limit_scale"])
    emit = on_event or (lambda kind, data: None)
    started = utc_now()
    with db.session() as session:
        row = SessionRecord(
            patient_id=patient_record.id, program_id=program.id, operator=operator,
            started_at=started, status=SessionStatus.RUNNING.value, folder="", notes="",
            settings={
                "robot": robot, "seed": seed, "realtime": realtime,
                "force_limit_scale": scale, "duration_cap_s": duration_s,
                "knee_range_of_motion_deg": list(fit.knee_range_deg),
                "fit": None if fit.fits else {**fit.to_dict(), "applied": fitted},
                "program": program_spec(program).model_dump(mode="json"),
                "planned": [p.to_dict() for p in planned],
                "software": software_version(),
                "runner_pid": os.getpid(), "runner_host": socket.gethostname(),
            },
        )  # fmt: skip
        session.add(row)
        session.flush()
        session_id = row.id
        row.folder = db.new_folder(f"sessions/{session_id:06d}_{started:%Y%m%dT%H%M%S}")
        record(session, operator, "session.start", f"session {session_id}",
               {"patient": patient_code, "program": program_name})  # fmt: skip
        if fitted:
            record(session, operator, "session.fit", f"session {session_id}", {
                "patient": patient_code, "program": program_name, "offer": fit.offer,
                "scaled": fit.scaled(), "knee_range_deg": list(fit.knee_range_deg),
                "usable_deg": list(fit.usable_deg),
            })  # fmt: skip
        folder = row.folder
    runner = _Session(db, session_id, folder, patient, robot, seed, realtime, scale, emit,
                      len(planned))  # fmt: skip
    status, reason = SessionStatus.COMPLETED, None
    try:
        if not fit.fits and not fitted:
            for refused in fit.refused:
                # What was refused: as prescribed when its knee angles leave the range.
                outside = refused.status is FitStatus.OUTSIDE_RANGE
                exercise = (fit.prescribed if outside else fit.planned)[refused.index]
                runner.refuse(refused.index, exercise, refused.reason or "")
            status, reason = SessionStatus.REFUSED, fit.reason
            planned = []
        for k, exercise in enumerate(planned):
            if k > 0 and should_continue is not None and not should_continue():
                status = SessionStatus.STOPPED
                reason = f"ended by the operator before exercise {k}"
                break
            ended, why = runner.run(k, exercise, duration_s, attachments_for)
            if ended is not None:
                status, reason = ended, why
                break
    except BaseException as exc:
        status = SessionStatus.FAULT if isinstance(exc, Exception) else SessionStatus.ABORTED
        reason = f"{type(exc).__name__}: {exc}"
        raise
    finally:
        _finish(db, session_id, status, reason, operator)
        emit("session_finished", {"session_id": session_id, "status": status.value,
                                  "stop_reason": reason})  # fmt: skip
    return session_id


def recover_sessions(db: Database) -> list[int]:
    """Mark ``aborted`` the sessions still ``running`` whose runner process (on this host)
    is gone; returns their ids."""
    host = socket.gethostname()
    aborted = []
    with db.session() as session:
        running = session.scalars(
            select(SessionRecord).where(SessionRecord.status == SessionStatus.RUNNING.value)
        )
        for row in running:
            pid, where = row.settings.get("runner_pid"), row.settings.get("runner_host")
            if where not in (None, host):
                continue  # another machine's runner: not ours to judge
            if isinstance(pid, int) and process_alive(pid):
                continue
            row.status, row.ended_at = SessionStatus.ABORTED.value, utc_now()
            row.stop_reason = f"the runner (pid {pid}) ended without finishing the session"
            record(session, "rehabpm", "session.aborted", f"session {row.id}", {"pid": pid})
            aborted.append(row.id)
    return aborted


def get_session(db: Database, session_id: int) -> SessionRecord:
    """The session with its patient, program, exercises and events loaded.

    Raises:
        SessionsError: no such session.
    """
    with db.session() as session:
        query = (
            select(SessionRecord)
            .where(SessionRecord.id == session_id)
            .options(
                joinedload(SessionRecord.patient), joinedload(SessionRecord.program),
                selectinload(SessionRecord.exercises), selectinload(SessionRecord.events),
            )
        )  # fmt: skip
        row = session.scalar(query)
    if row is None:
        raise SessionsError(f"session: no session {session_id}")
    return row


def list_sessions(db: Database, patient_code: str | None = None) -> list[SessionRecord]:
    """Every session (of one patient), newest first, with patient and program loaded.

    Raises:
        SessionsError: no such patient.
    """
    query = select(SessionRecord).options(
        joinedload(SessionRecord.patient), joinedload(SessionRecord.program)
    )
    if patient_code is not None:
        patient = get_patient(db, patient_code)
        query = query.where(SessionRecord.patient_id == patient.id)
    with db.session() as session:
        return list(session.scalars(query.order_by(SessionRecord.id.desc())))


def set_session_notes(db: Database, session_id: int, notes: str, *, by: str) -> None:
    """Replace a session's notes (free text: write no names in it)."""
    with db.session() as session:
        row = session.get(SessionRecord, session_id)
        if row is None:
            raise SessionsError(f"session: no session {session_id}")
        row.notes = notes
        record(session, by, "session.notes", f"session {session_id}")
