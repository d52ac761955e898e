"""The default robot runs every exercise, in every mode, with every bundled patient (issue 25).

48 runs: the 12 exercise-mode pairs of ``rehabpm exercise list`` times the 4 presets of
``patients/``, on :data:`~rehabpm.exercises.DEFAULT_ROBOT` (what ``rehabpm exercise run``,
``rehabpm session run`` and the bundled programs use). Each is planned, checked before
motion (the patient's voluntary knee torque included: the presets without a
``[voluntary]`` profile at the stated default) and run on the twin to its end, as short
as its parameters allow (one repetition, no warm-up, no pauses, short holds, no
recording). Each must complete with no safety event; one is refused before motion
(:data:`REFUSED`, marked as an expected failure so that it is seen, and fails the suite once
it runs).
"""

from __future__ import annotations

import pytest

from rehabpm.exercises import DEFAULT_ROBOT, EXERCISES, ExerciseError, run_exercise
from rehabpm.exercises.session import END_S
from rehabpm.paths import PATIENTS

PRESETS = sorted(p.stem for p in PATIENTS.glob("*.toml"))
SHORT = {
    "knee_flexion_extension": {"repetitions": 1, "warmup_repetitions": 0, "pause_s": 0.0,
                               "settle_s": 1.0},
    "wall_squat": {"repetitions": 1, "settle_s": 1.0, "hold_s": 1.0, "rest_s": 0.0},
    "decline_eccentric_squat": {"repetitions": 1, "settle_s": 1.0, "pause_s": 0.0},
    "anteroposterior_force": {"repetitions": 1, "settle_s": 1.0, "hold_s": 1.0, "rest_s": 0.0},
    "knee_torque": {"repetitions": 1, "settle_s": 1.0, "pause_s": 0.0, "speed_deg_s": 8.0},
}  # fmt: skip
"""The shortest programs (``settle_s`` 1 s: the force sensor's tare). The knee's speeds stay
the exercises' own (6 and 4 deg/s): the spastic preset's catch (above 5 deg/s) stretched
faster is the spasm case of the fault campaign, not a run of the exercise; the knee
torque's yaw does not stretch the knee and runs at 8 deg/s."""
REFUSED = {
    ("knee_torque", "passive", "post_surgery_knee"): (
        "the knee held within 0-60 deg less the margin: the platform's yaw axis cannot be "
        "put within 2 deg of the shank there (18 deg), and the twin's leg cannot follow the "
        "rest of a yaw (no hip rotation or ab/adduction): refused before motion"
    ),
}
"""The one case the default robot does not run: refused before motion, with its reason (the
leg model's limit, not the robot's: docs/interaction.md). Strict: it fails once it runs."""
CASES = [
    pytest.param(
        name, mode.value, preset,
        marks=[pytest.mark.xfail(strict=True, raises=ExerciseError,
                                 reason=REFUSED[(name, mode.value, preset)])]
        if (name, mode.value, preset) in REFUSED else [],
    )
    for name, exercise in sorted(EXERCISES.items())
    for mode in exercise.modes
    for preset in PRESETS
]  # fmt: skip


def test_the_matrix_is_every_exercise_mode_and_preset():
    assert len({tuple(case.values[:2]) for case in CASES}) == 12
    assert PRESETS == ["healthy_active", "healthy_adult", "post_surgery_knee", "spastic_knee"]
    assert set(SHORT) == set(EXERCISES)
    assert len(CASES) == 48


@pytest.mark.parametrize(("name", "mode", "preset"), CASES)
def test_every_exercise_runs_on_the_default_robot(name, mode, preset):
    result = run_exercise(name, preset, mode=mode, parameters=SHORT[name], report=False)
    summary = result.run.summary
    assert result.leg.robot.name == DEFAULT_ROBOT
    assert summary.status.value == "completed", summary.fault_component
    assert [e.code.name for e in summary.safety.events] == []
    assert summary.duration_s == pytest.approx(result.check.duration_s + END_S, abs=2e-3)
