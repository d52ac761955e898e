"""Therapy programs: validation against the catalogue, the bundled files, progression."""

from __future__ import annotations

import pytest

from rehabpm.exercises import prepare_exercise
from rehabpm.exercises.session import END_S
from rehabpm.paths import PROGRAMS, program_file
from rehabpm.sessions import (
    ProgramSpec,
    SessionsError,
    add_patient,
    add_program,
    get_program,
    load_program_file,
    open_database,
    patient_model,
    planned_exercises,
    run_session,
)
from rehabpm.sessions.programs import ROM_MARGIN_DEG

ROBOT = "upv_lab_config1"


def _program(*exercises: dict, name: str = "test_program") -> dict:
    return {"name": name, "robot": ROBOT, "exercises": list(exercises)}


KNEE = {"exercise": "knee_flexion_extension", "parameters": {"repetitions": 1}}


@pytest.mark.parametrize(
    ("second", "message"),
    [
        ({"exercise": "jumping"}, r"exercises\[1\]\.exercise: no exercise 'jumping'"),
        ({"exercise": "wall_squat", "mode": "passive"},
         r"exercises\[1\]\.mode: 'passive' is not a mode of wall_squat \(isometric, resistive\)"),
        ({"exercise": "wall_squat", "parameters": {"xyz": 1}},
         r"exercises\[1\]\.parameters\.xyz: Extra inputs are not permitted"),
        ({"exercise": "wall_squat", "parameters": {"hold_s": -1.0}},
         r"exercises\[1\]\.parameters\.hold_s: Input should be greater than 0"),
        ({"exercise": "knee_flexion_extension",
          "parameters": {"knee_min_deg": 70.0, "knee_max_deg": 60.0}},
         r"exercises\[1\]\.parameters\.knee_min_deg: 70\.0 must be below knee_max_deg"),
        ({"exercise": "wall_squat", "progression": {"force_n": {"step": 5.0, "max": 60.0}}},
         r"exercises\[1\]\.progression\.force_n: give force_n in parameters"),
        ({"exercise": "wall_squat", "parameters": {"force_n": 30.0},
          "progression": {"force_n": {"step": 5.0, "max": 900.0}}},
         r"exercises\[1\]\.parameters\.force_n: Input should be less than or equal to 400 "
         r"\(at the max of force_n\)"),
        ({"exercise": "wall_squat", "parameters": {"repetitions": 2},
          "progression": {"repetitions": {"step": 0.5, "max": 4}}},
         r"exercises\[1\]\.progression\.repetitions: repetitions is an integer"),
        ({"exercise": "wall_squat", "progression": {"hold_s": {"step": 1.0}}},
         r"exercises\[1\]\.progression\.hold_s\.max: Field required"),
    ],
)  # fmt: skip
def test_an_invalid_program_is_refused_naming_the_place(second, message):
    with pytest.raises(SessionsError, match=message):
        ProgramSpec.from_mapping(_program(KNEE, second))


def test_a_program_needs_a_valid_name_robot_and_exercises():
    with pytest.raises(SessionsError, match="name: String should match pattern"):
        ProgramSpec.from_mapping({**_program(KNEE), "name": "Knee Program"})
    with pytest.raises(SessionsError, match="robot: no bundled robot 'mars'"):
        ProgramSpec.from_mapping({**_program(KNEE), "robot": "mars"})
    with pytest.raises(SessionsError, match="exercises: List should have at least 1 item"):
        ProgramSpec.from_mapping(_program())
    spec = ProgramSpec.from_mapping(_program(KNEE))
    assert spec.exercises[0].mode == "passive"  # the exercise's default, written in


def test_a_program_file_that_is_not_valid_is_refused_naming_the_file(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text('name = "bad"\n[[exercises]]\nexercise = "wall_squat"\nmode = "active"\n')
    with pytest.raises(SessionsError, match=r"bad\.toml: exercises\[0\]\.mode: 'active'"):
        load_program_file(path)
    path.write_text("name = \n")
    with pytest.raises(SessionsError, match=r"bad\.toml: not valid TOML"):
        load_program_file(path)
    with pytest.raises(SessionsError, match="cannot read the program"):
        load_program_file(tmp_path / "missing.toml")


def test_the_bundled_programs_are_valid_and_the_short_one_takes_about_8_s():
    names = {p.stem for p in PROGRAMS.glob("*.toml")}
    assert {"knee_passive_short", "knee_rehab_basic"} <= names
    for name in names:
        assert load_program_file(program_file(name)).name == name
    short = load_program_file(program_file("knee_passive_short"))
    [exercise] = short.exercises
    assert (exercise.exercise, exercise.mode, exercise.parameters["repetitions"]) == (
        "knee_flexion_extension", "passive", 1)  # fmt: skip
    _, _, check = prepare_exercise(exercise.exercise, "healthy_adult", robot=short.robot,
                                   mode=exercise.mode, parameters=exercise.parameters)  # fmt: skip
    assert 7.0 <= check.duration_s + END_S <= 8.5  # the settle time and the end included
    basic = load_program_file(program_file("knee_rehab_basic"))
    assert 2 <= len(basic.exercises) <= 3
    assert any(e.progression for e in basic.exercises)


def test_the_basic_program_at_its_progressions_maxima_passes_its_checks():
    basic = load_program_file(program_file("knee_rehab_basic"))
    for exercise in basic.exercises:
        at_max = {**exercise.parameters,
                  **{name: step.max for name, step in exercise.progression.items()}}  # fmt: skip
        prepare_exercise(exercise.exercise, "healthy_adult", robot=basic.robot,
                         mode=exercise.mode, parameters=at_max)  # fmt: skip


def test_progression_after_two_completed_sessions_adds_two_steps_capped(tmp_path):
    db = open_database(tmp_path / "clinic.db")
    add_patient(db, "P-0101", consent=True, by="ana")
    add_program(db, _program({
        "exercise": "knee_flexion_extension", "mode": "passive",
        "parameters": {"knee_min_deg": 60.0, "knee_max_deg": 70.0, "repetitions": 1,
                       "warmup_repetitions": 0, "settle_s": 1.0},
        "progression": {"knee_max_deg": {"step": 3.0, "max": 80.0},
                        "repetitions": {"step": 1, "max": 2}},
    }), by="ana")  # fmt: skip
    assert get_program(db, "test_program").exercises[0].progression["repetitions"] == {
        "step": 1.0, "max": 2.0}  # fmt: skip
    [first] = planned_exercises(db, "test_program", "P-0101")
    assert (first.parameters["knee_max_deg"], first.parameters["repetitions"]) == (70.0, 1)
    assert first.notes == ()
    for _ in range(2):  # two real (short) sessions, each completed
        run_session(db, "P-0101", "test_program", operator="ana", duration_s=0.3)
    [third] = planned_exercises(db, "test_program", "P-0101")
    assert third.parameters["knee_max_deg"] == 70.0 + 2 * 3.0  # 76, below the max
    assert third.parameters["repetitions"] == 2  # 1 + 2 capped at 2
    assert isinstance(third.parameters["repetitions"], int)
    assert third.notes == ("knee_max_deg 70.0 -> 76.0 after 2 sessions",
                           "repetitions 1 -> 2 after 2 sessions")  # fmt: skip
    db.close()


def test_prescribed_knee_angles_are_kept_inside_the_patients_range(tmp_path):
    db = open_database(tmp_path / "clinic.db")
    add_patient(db, "P-0102", base="post_surgery_knee", consent=True, by="ana")  # knee 0-60
    add_program(db, _program({"exercise": "knee_flexion_extension",
                              "parameters": {"knee_min_deg": 52.0, "knee_max_deg": 80.0}}),
                by="ana")  # fmt: skip
    [planned] = planned_exercises(db, "test_program", "P-0102")
    assert planned.parameters["knee_max_deg"] == pytest.approx(60.0 - ROM_MARGIN_DEG)
    # 52 deg, not lower: the robot takes this leg no lower than 51 deg with 5 mm of stroke.
    assert planned.parameters["knee_min_deg"] == 52.0
    assert "inside the patient's knee range 0.0-60.0 deg" in planned.notes[0]
    prepare_exercise(planned.exercise, patient_model(db, "P-0102"), robot=ROBOT,
                     mode=planned.mode, parameters=planned.parameters)  # fmt: skip
    db.close()
