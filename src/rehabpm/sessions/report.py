"""A session's report (one self-contained HTML file) and a patient's progress over sessions.

:func:`session_report` is made from the database and the exercises'
recordings alone: the session (patient code, program, operator, times,
status, settings), each exercise's parameters, metrics and figures (made
again from its recording by :func:`rehabpm.reports.exercise.write_exercise_figures`),
the safety events, the notes, and the patient's progress up to that session
(knee range reached, peak interaction force). Metrics, parameters and
settings are written as a person reads them (:mod:`rehabpm.reports.readable`:
labels, units, rounded values, never JSON); a session fitted to the patient's
range says what was scaled, a refused one why, with the three knee ranges. It
holds no time of its own making and reads no clock, so the same database gives
the same bytes: a report after a restart equals the one before.

The patient appears by code only: no file paths, no host or user names.
"""

from __future__ import annotations

import base64
import html
import io
import math
import tempfile
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from sqlalchemy import select

from rehabpm.recording.reader import read_arrays
from rehabpm.reports.exercise import EXERCISE_FIGURES, metrics_table_html, write_exercise_figures
from rehabpm.reports.readable import key_label, readable_html, span_text
from rehabpm.sessions.db import Database
from rehabpm.sessions.models import SessionRecord
from rehabpm.sessions.patients import get_patient
from rehabpm.sessions.runner import REFUSED_EXERCISE, get_session

__all__ = ["progress", "progress_figure", "session_report"]

PROGRESS_FIGURE = "Progress: the knee's range reached and the peak interaction force per session"
_PNG_METADATA = {"Software": None}  # no version string: the bytes depend on the data only


def _session_progress(row: SessionRecord) -> dict[str, Any]:
    lows, highs, forces = [], [], []
    for exercise in row.exercises:
        knee = (exercise.metrics.get("range_of_motion_deg") or {}).get("knee_flexion")
        if knee and None not in knee:
            lows.append(knee[0])
            highs.append(knee[1])
        force = (exercise.metrics.get("interaction_force") or {}).get("force_peak_n")
        if force is not None:
            forces.append(force)
    return {
        "id": row.id,
        "started_at": row.started_at.isoformat(),
        "program": row.program.name,
        "status": row.status,
        "knee_min_deg": min(lows) if lows else None,
        "knee_max_deg": max(highs) if highs else None,
        "force_peak_n": max(forces) if forces else None,
    }


def progress(db: Database, code: str, *, until_session: int | None = None) -> list[dict]:
    """One dict per session of the patient (oldest first; up to ``until_session``'s id):
    ``id``, ``started_at`` (ISO 8601, UTC), ``program``, ``status``, ``knee_min_deg`` and
    ``knee_max_deg`` (the knee flexion reached over its exercises, deg, from the leg model
    on the measured pose) and ``force_peak_n`` (the largest interaction force, N); ``None``
    where no exercise recorded it.

    Raises:
        SessionsError: no such patient.
    """
    patient = get_patient(db, code)
    query = select(SessionRecord).where(SessionRecord.patient_id == patient.id)
    if until_session is not None:
        query = query.where(SessionRecord.id <= until_session)
    with db.session() as session:
        rows = list(session.scalars(query.order_by(SessionRecord.id)))
        return [_session_progress(row) for row in rows]


def _png(fig) -> bytes:
    buffer = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buffer, format="png", dpi=90, metadata=_PNG_METADATA)
    plt.close(fig)
    return buffer.getvalue()


def progress_figure(points: list[dict]) -> bytes:
    """PNG of :func:`progress`'s points: the knee range per session (bars from the least to
    the most flexion) and the peak interaction force per session."""
    fig, (knee_ax, force_ax) = plt.subplots(1, 2, figsize=(9, 3.2))
    labels = [str(p["id"]) for p in points]
    x = list(range(len(points)))
    for k, p in enumerate(points):
        if p["knee_min_deg"] is not None:
            knee_ax.bar(k, p["knee_max_deg"] - p["knee_min_deg"], bottom=p["knee_min_deg"],
                        color="tab:blue", width=0.6)  # fmt: skip
    knee_ax.set_ylabel("knee flexion reached (deg)")
    forces = [(k, p["force_peak_n"]) for k, p in enumerate(points) if p["force_peak_n"] is not None]
    if forces:
        force_ax.plot([k for k, _ in forces], [f for _, f in forces], "o-", color="tab:red")
    force_ax.set_ylabel("peak interaction force (N)")
    for ax in (knee_ax, force_ax):
        ax.set_xticks(x, labels)
        ax.set_xlabel("session")
        ax.set_xlim(-0.6, max(len(points), 1) - 0.4)
        ax.grid(alpha=0.3)
    return _png(fig)


def _cell(value: Any) -> str:
    if isinstance(value, float):
        return "nan" if math.isnan(value) else f"{value:.4g}"
    if isinstance(value, dict | list):
        return readable_html(value)  # a person reads it: never JSON
    return html.escape("" if value is None else str(value))


def _table(rows: list[tuple[Any, ...]], header: tuple[str, ...] = ()) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{_cell(v)}</td>" for v in row) + "</tr>" for row in rows)
    return f"<table>{f'<tr>{head}</tr>' if head else ''}{body}</table>"


def _fit_section(fit: dict | None) -> str:
    """The fit of the program to the patient: refused (why, the three ranges, the fitting
    offered) or fitted (what was scaled); empty for a program that fitted as it was."""
    if not fit:
        return ""
    rows = [
        ("the patient's knee range",
         f"{span_text(*fit['knee_range_deg'], 'deg', 1)} ({fit['range_source']})"),
        ("usable (the path keeps the margin inside it)", span_text(*fit["usable_deg"], "deg", 1)),
        ("why the program does not fit as prescribed", fit["reason"]),
    ]  # fmt: skip
    if fit.get("applied"):
        title = "Fitted to the patient"
        rows += [(f"exercise {c['index']} ({c['exercise']}), {c['parameter']}",
                  f"{c['prescribed_deg']:g} -> {c['fitted_deg']:g} deg")
                 for c in fit["scaled"]]  # fmt: skip
        rows.append(("how", fit["offer"]))
    else:
        title = "Refused before motion"
        rows.append(("fitting", f"offered: {fit['offer']}" if fit.get("offer")
                     else f"none ({fit.get('not_fittable') or 'no fitting found'})"))  # fmt: skip
    return f"<h2>{title}</h2>" + _table(rows)


def _img(png: bytes, caption: str) -> str:
    data = base64.b64encode(png).decode()
    return (f"<figure><img alt='{html.escape(caption)}' src='data:image/png;base64,{data}'>"
            f"<figcaption>{html.escape(caption)}</figcaption></figure>")  # fmt: skip


def _exercise_figures(db: Database, folder: str, title: str) -> tuple[str, str]:
    """The exercise's figures as ``<img>`` tags, made again from its recording; and a note
    when the recording cannot be read."""
    recording = db.path_of(folder) / "recording"
    try:
        arrays = read_arrays(recording)
    except (OSError, ValueError) as exc:
        return "", f"the recording in {folder}/recording cannot be read ({type(exc).__name__})"
    if "/wrench" not in arrays:
        return "", f"the recording in {folder}/recording holds no interaction wrench"
    with tempfile.TemporaryDirectory() as scratch:
        figures = write_exercise_figures(arrays, scratch, title=title)
        return "".join(_img(p.read_bytes(), EXERCISE_FIGURES[p.name]) for p in figures), ""


_STYLE = (
    "body{font-family:sans-serif;margin:2em;max-width:70em}td,th{padding:2px 8px;"
    "border-bottom:1px solid #ddd;text-align:left;vertical-align:top}img{max-width:100%}"
    "pre{background:#f6f6f6;padding:0.5em;overflow:auto}"
)


def session_report(db: Database, session_id: int, out: Path | str | None = None) -> Path:
    """Write the session's HTML report (see the module doc); returns its path.

    ``out`` defaults to ``report.html`` in the session's folder.

    Raises:
        SessionsError: no such session.
    """
    row = get_session(db, session_id)
    code, program = row.patient.code, row.program.name
    title = f"Session {row.id}: patient {code}, program {program}"
    summary = [
        ("patient", code), ("program", program), ("operator", row.operator),
        ("started (UTC)", row.started_at.isoformat()),
        ("ended (UTC)", row.ended_at.isoformat() if row.ended_at else "not ended"),
        ("status", row.status), ("stop reason", row.stop_reason or ""), ("folder", row.folder),
    ]  # fmt: skip
    # The machine's, not the session's; the fit has its own section.
    hidden = ("runner_pid", "runner_host", "fit")
    settings = [(key_label(key), row.settings[key]) for key in sorted(row.settings)
                if key not in hidden]  # fmt: skip
    parts = [
        f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
        f"<style>{_STYLE}</style></head><body><h1>{html.escape(title)}</h1>",
        _table(summary),
        _fit_section(row.settings.get("fit")),
        "<h2>Settings</h2>",
        _table(settings),
        "<h2>Exercises</h2>",
    ]
    for exercise in row.exercises:
        heading = f"{exercise.position}. {exercise.exercise} ({exercise.mode})"
        parts.append(f"<h3>{html.escape(heading)}</h3>")
        parts.append(_table([
            ("status", exercise.status), ("parameters", exercise.parameters),
            ("started (UTC)", exercise.started_at.isoformat()),
            ("ended (UTC)", exercise.ended_at.isoformat() if exercise.ended_at else ""),
            ("folder", exercise.folder),
        ]))  # fmt: skip
        if exercise.status == REFUSED_EXERCISE:
            parts.append(f"<p>Refused before motion: {_cell(exercise.experiment.get('error'))}</p>")
            continue
        parts.append("<h4>Metrics</h4>")
        parts.append(metrics_table_html(exercise.metrics))
        images, problem = _exercise_figures(db, exercise.folder, f"{heading}, patient {code}")
        parts.append(f"<h4>Figures</h4>{images}" + (f"<p>{html.escape(problem)}</p>" if problem
                                                     else ""))  # fmt: skip
    parts.append("<h2>Safety events</h2>")
    positions = {e.id: e.position for e in row.exercises}
    events = [
        (positions.get(e.session_exercise_id, ""), f"{e.time_s:.3f}", e.wall_time.isoformat(),
         e.code, e.reaction, e.stop_category, e.message)
        for e in row.events
    ]  # fmt: skip
    header = ("exercise", "time (s)", "wall time (UTC)", "code", "reaction", "category", "message")
    parts.append(_table(events, header) if events else "<p>None.</p>")
    parts.append(f"<h2>Notes</h2><pre>{html.escape(row.notes or '')}</pre>")
    points = progress(db, code, until_session=row.id)
    parts.append("<h2>Progress</h2>")
    parts.append(_img(progress_figure(points), PROGRESS_FIGURE))
    parts.append(_table(
        [(p["id"], p["started_at"], p["program"], p["status"], p["knee_min_deg"],
          p["knee_max_deg"], p["force_peak_n"]) for p in points],
        ("session", "started (UTC)", "program", "status", "knee min (deg)", "knee max (deg)",
         "peak force (N)"),
    ))  # fmt: skip
    parts.append("</body></html>\n")
    path = db.path_of(row.folder) / "report.html" if out is None else Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(parts), encoding="utf-8")
    return path
