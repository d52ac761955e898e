"""Range-of-motion calibration on the twin: measured, stored, accepted, then enforced.

One calibration run (9.5 s simulated, lockstep) for the module.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rehabpm.exercises import ExerciseError, prepare_exercise
from rehabpm.exercises.check import ROM_MARGIN_DEG as CHECK_ROM_MARGIN_DEG
from rehabpm.recording.reader import read_arrays
from rehabpm.sessions import (
    SessionsError,
    accept_calibration,
    accepted_calibration,
    add_patient,
    calibrate_range,
    list_calibrations,
    open_database,
    patient_model,
)
from rehabpm.sessions.calibration import THERAPIST_PROFILE

ROBOT = "upv_lab_config1"
TRUTH_TOLERANCE_DEG = 0.5
"""The leg model on the measured pose against the twin's leg (measured: 0.19 deg)."""


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    db = open_database(tmp_path_factory.mktemp("calibration") / "clinic.db")
    add_patient(db, "P-0301", consent=True, by="ana")
    calibration = calibrate_range(db, "P-0301", by="ana", robot=ROBOT)
    yield db, calibration
    db.close()


def test_the_therapists_hands_move_the_knee_both_ways_and_the_extremes_match_the_truth(calibrated):
    db, calibration = calibrated
    details = calibration.details
    assert details["status"] == "completed" and details["safety_events"] == []
    assert details["file_range_deg"] == [0.0, 135.0]  # the file's range is the envelope
    start = details["start_deg"]
    lo, hi = calibration.measured_min_deg, calibration.measured_max_deg
    # The therapist's 10 N m moved the knee well away from where it started, both ways.
    assert hi - start > 12.0, (start, hi)
    assert start - lo > 6.0, (start, lo)
    assert details["truth_min_deg"] == pytest.approx(lo, abs=TRUTH_TOLERANCE_DEG)
    assert details["truth_max_deg"] == pytest.approx(hi, abs=TRUTH_TOLERANCE_DEG)
    # Recomputed from the recording itself: the estimate's extremes, and the truth's.
    topics = ["/patient/joint_states", "/twin/patient/joint_states"]
    arrays = read_arrays(db.path_of(calibration.folder) / "recording", topics=topics)
    estimate = arrays["/patient/joint_states"]
    truth = arrays["/twin/patient/joint_states"]
    knee = np.degrees(estimate.fields["position"][:, estimate.names.index("knee_flexion")])
    true_knee = np.degrees(truth.fields["position"][:, truth.names.index("knee_flexion")])
    assert (knee.min(), knee.max()) == (lo, hi)
    assert np.abs(true_knee.min() - lo) < TRUTH_TOLERANCE_DEG
    assert np.abs(true_knee.max() - hi) < TRUTH_TOLERANCE_DEG
    # It flexed while the profile flexed (negative extension torque), then extended. The
    # 10 N m takes the knee to the admittance box's flexed end (the exercise's knee range)
    # before the profile lets go, so the maximum comes while flexing, not at its end.
    t = (estimate.stamp_ns - estimate.stamp_ns[0]) * 1e-9
    flexing_starts, flexing_ends = THERAPIST_PROFILE.times_s[2], THERAPIST_PROFILE.times_s[4]
    assert flexing_starts < t[np.argmax(knee)] < flexing_ends + 0.6
    assert t[np.argmin(knee)] > THERAPIST_PROFILE.times_s[7]
    assert t[-1] == pytest.approx(9.5, abs=0.05)


def test_a_calibration_is_stored_unaccepted_and_enforced_once_accepted(calibrated):
    db, calibration = calibrated
    [stored] = list_calibrations(db, "P-0301")
    assert stored.id == calibration.id and not stored.accepted
    assert accepted_calibration(db, "P-0301") is None
    before = patient_model(db, "P-0301").range_of_motion
    assert math.degrees(before.max_rad[1]) == pytest.approx(135.0)
    # Beyond the measured range but inside the file's: allowed before the acceptance.
    beyond = calibration.measured_max_deg + 3.0
    parameters = {"knee_min_deg": 65.0, "knee_max_deg": beyond}
    prepare_exercise("knee_flexion_extension", patient_model(db, "P-0301"), robot=ROBOT,
                     parameters=parameters)  # fmt: skip
    accepted = accept_calibration(db, calibration.id, by="ben")
    assert accepted.accepted and accepted.accepted_by == "ben"
    after = patient_model(db, "P-0301").range_of_motion
    assert math.degrees(after.min_rad[1]) == pytest.approx(calibration.measured_min_deg)
    assert math.degrees(after.max_rad[1]) == pytest.approx(calibration.measured_max_deg)
    assert np.array_equal(np.delete(after.max_rad, 1), np.delete(before.max_rad, 1))
    # The same exercise is now refused before motion, by the exercise's check.
    with pytest.raises(ExerciseError) as refused:
        prepare_exercise("knee_flexion_extension", patient_model(db, "P-0301"), robot=ROBOT,
                         parameters=parameters)  # fmt: skip
    message = str(refused.value)
    assert f"takes knee_flexion to {beyond:.1f} deg" in message
    assert (f"outside the patient's range [{calibration.measured_min_deg:.1f}, "
            f"{calibration.measured_max_deg:.1f}] deg") in message  # fmt: skip
    # One inside it passes.
    inside = {
        "knee_min_deg": 65.0,
        "knee_max_deg": calibration.measured_max_deg - CHECK_ROM_MARGIN_DEG - 0.5,
    }
    prepare_exercise("knee_flexion_extension", patient_model(db, "P-0301"), robot=ROBOT,
                     parameters=inside)  # fmt: skip


def test_accepting_an_unknown_calibration_is_refused(calibrated):
    db, _ = calibrated
    with pytest.raises(SessionsError, match="no calibration 999"):
        accept_calibration(db, 999, by="ben")
