"""Range-of-motion calibration: the robot goes compliant, the therapist moves the leg
through its range, the measured extremes are shown and accepted (docs/sessions.md).

The robot is made transparent by the ``active`` mode of
``knee_flexion_extension`` (the lab's active admittance set, no stiffness:
the reference holds the path's middle, where the twin starts, and the
platform follows the force on it within the path's box). The therapist's
hands are, on the twin, a knee torque acting on the leg
(:data:`THERAPIST_PROFILE`: flex slowly, hold, extend, hold), given as the
patient's voluntary torque of a copy of the patient. The safety envelope is
the patient *file's* range of motion, not an earlier calibration's, so that
a range can grow. The measured extremes are those of the *estimated* knee
flexion (``/patient/joint_states``, the leg model on the measured pose) in
the run's recording: what a real robot would measure too. On the twin the
recording also holds the truth (``/twin/patient/joint_states``), kept in the
calibration's details.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

import numpy as np
from sqlalchemy import select

from rehabpm.exercises import run_exercise
from rehabpm.patient.model import VoluntaryTorque
from rehabpm.recording.reader import read_arrays
from rehabpm.run import Attachment
from rehabpm.sessions.audit import record
from rehabpm.sessions.db import Database, SessionsError
from rehabpm.sessions.models import RomCalibration, utc_now
from rehabpm.sessions.patients import KNEE, file_model, get_patient
from rehabpm.sessions.settings import get_setting

__all__ = [
    "CALIBRATION_DURATION_S",
    "CALIBRATION_EXERCISE",
    "DEFAULT_ROBOT",
    "MIN_SPAN_DEG",
    "THERAPIST_PROFILE",
    "accept_calibration",
    "calibrate_range",
    "list_calibrations",
]

CALIBRATION_EXERCISE = ("knee_flexion_extension", "active")
"""The exercise and mode the calibration runs: transparent, holding its start."""
DEFAULT_ROBOT = "upv_lab_config1"
THERAPIST_TORQUE_NM = 10.0
_T = THERAPIST_TORQUE_NM
THERAPIST_PROFILE = VoluntaryTorque(
    times_s=(0.0, 1.5, 2.0, 4.5, 5.0, 5.5, 6.0, 8.5, 9.0),
    torques_nm=(0.0, 0.0, -_T, -_T, 0.0, 0.0, _T, _T, 0.0),
)
"""The therapist's hands on the twin: a knee *extension* torque in time (N m; negative
flexes). Still for the force sensor's tare (1 s) and 0.5 s more, flex with 10 N m for
2.5 s, let go, extend with 10 N m for 2.5 s, let go. Through the active set's damping
(894 N s/m) that moves the knee at about 8 deg/s."""
CALIBRATION_DURATION_S = 9.5
MIN_SPAN_DEG = 2.0
"""A narrower range cannot be accepted (every exercise keeps 1 deg inside it)."""


def _knee_extremes(arrays: dict, topic: str) -> tuple[float, float, float] | None:
    """``(min, max, first)`` knee flexion in ``topic``'s recording, deg."""
    legs = arrays.get(topic)
    if legs is None:
        return None
    knee = np.degrees(legs.fields["position"][:, legs.names.index("knee_flexion")])
    return float(knee.min()), float(knee.max()), float(knee[0])


def calibrate_range(
    db: Database,
    code: str,
    *,
    by: str,
    robot: str | None = None,
    realtime: bool = False,
    attachments: Sequence[Attachment] = (),
    duration_s: float | None = None,
) -> RomCalibration:
    """Measure the patient's knee range of motion on the robot; store it, not accepted.

    ``robot``: a bundled robot's name (default: the ``robot`` setting, else
    ``upv_lab_config1``). ``duration_s`` shortens the run (default 9.5 s: the therapist's
    profile). ``attachments`` join the run (the console's operator link). The run's
    folder is ``data_dir/calibrations/<code>_<UTC time>``.

    Raises:
        SessionsError: no such patient.
        rehabpm.exercises.ExerciseError: the calibration's exercise is refused for this
            patient and robot (the reason in the message).
    """
    patient_record = get_patient(db, code)
    robot = robot or get_setting(db, "robot") or DEFAULT_ROBOT
    hands = replace(file_model(patient_record), voluntary=THERAPIST_PROFILE)
    started = utc_now()
    folder = db.new_folder(f"calibrations/{code}_{started:%Y%m%dT%H%M%S}")
    name, mode = CALIBRATION_EXERCISE
    duration = CALIBRATION_DURATION_S if duration_s is None else float(duration_s)
    result = run_exercise(
        name, hands, robot=robot, mode=mode, parameters={"settle_s": 1.0}, duration_s=duration,
        out_dir=db.path_of(folder), realtime=realtime, attachments=attachments, report=False,
    )  # fmt: skip
    topics = ["/patient/joint_states", "/twin/patient/joint_states"]
    arrays = read_arrays(db.path_of(folder) / "recording", topics=topics)
    measured = _knee_extremes(arrays, topics[0])
    if measured is None:
        raise SessionsError(f"calibration of {code}: the recording holds no knee angle")
    truth = _knee_extremes(arrays, topics[1])
    summary = result.run.summary
    details = {
        "robot": result.leg.robot.name,
        "exercise": name,
        "mode": mode,
        "status": summary.status.value,
        "duration_s": duration,
        "start_deg": measured[2],
        "file_range_deg": [
            math.degrees(float(hands.range_of_motion.min_rad[KNEE])),
            math.degrees(float(hands.range_of_motion.max_rad[KNEE])),
        ],
        "therapist_torque_nm": [
            list(THERAPIST_PROFILE.times_s),
            list(THERAPIST_PROFILE.torques_nm),
        ],
        "safety_events": [
            {"code": e.code.name, "time_s": e.time_s, "message": e.message}
            for e in summary.safety.events
        ],
        "truth_min_deg": None if truth is None else truth[0],
        "truth_max_deg": None if truth is None else truth[1],
    }
    with db.session() as session:
        calibration = RomCalibration(
            patient_id=patient_record.id, created_at=started, created_by=by, folder=folder,
            measured_min_deg=measured[0], measured_max_deg=measured[1], accepted=False,
            details=details,
        )  # fmt: skip
        session.add(calibration)
        session.flush()
        record(session, by, "rom.calibrate", code, {
            "calibration": calibration.id, "min_deg": measured[0], "max_deg": measured[1],
        })  # fmt: skip
    return calibration


def accept_calibration(db: Database, calibration_id: int, *, by: str) -> RomCalibration:
    """Accept a calibration: from now on its knee range is the patient's in every exercise.

    Raises:
        SessionsError: no such calibration, its run faulted, or its range is narrower than
            :data:`MIN_SPAN_DEG`.
    """
    with db.session() as session:
        calibration = session.get(RomCalibration, calibration_id)
        if calibration is None:
            raise SessionsError(f"calibration: no calibration {calibration_id}")
        if (calibration.details or {}).get("status") == "fault":
            raise SessionsError(f"calibration {calibration_id}: its run faulted; calibrate again")
        span = calibration.measured_max_deg - calibration.measured_min_deg
        if span < MIN_SPAN_DEG:
            raise SessionsError(
                f"calibration {calibration_id}: a range of {span:.1f} deg is too narrow "
                f"(at least {MIN_SPAN_DEG} deg)"
            )
        calibration.accepted = True
        calibration.accepted_at = utc_now()
        calibration.accepted_by = by
        code = calibration.patient.code
        record(session, by, "rom.accept", code, {
            "calibration": calibration_id, "min_deg": calibration.measured_min_deg,
            "max_deg": calibration.measured_max_deg,
        })  # fmt: skip
    return calibration


def list_calibrations(db: Database, code: str) -> list[RomCalibration]:
    """The patient's calibrations, oldest first."""
    patient = get_patient(db, code)
    with db.session() as session:
        query = select(RomCalibration).where(RomCalibration.patient_id == patient.id)
        return list(session.scalars(query.order_by(RomCalibration.id)))
