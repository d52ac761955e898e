"""The exercises' plans and their checks before motion (no motion: rehabpm.exercises)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rehabpm.exercises import EXERCISES, ExerciseError, Mode, prepare_exercise
from rehabpm.exercises.feasibility import (
    BRAKE_USE,
    ROM_MARGIN_DEG,
    STROKE_ROOM_M,
    largest_effort,
)
from rehabpm.patient import LEG_JOINT_NAMES
from rehabpm.patient.loop import LegModel
from rehabpm.patient.model import Patient
from rehabpm.robot import Robot
from rehabpm.statics import holding_forces

PRESETS = ("healthy_adult", "post_surgery_knee", "spastic_knee")


REFUSED_ON_THE_LAB = {
    ("knee_torque", "post_surgery_knee"): "knee_torque's yaw axis stays 18 deg from the "
    "shank within the patient's 0-54 deg (tests/test_exercises_matrix.py, REFUSED)",
}


@pytest.mark.parametrize(
    ("name", "preset"),
    [
        pytest.param(name, preset, marks=pytest.mark.xfail(
            strict=True, raises=ExerciseError, reason=REFUSED_ON_THE_LAB[(name, preset)]))
        if (name, preset) in REFUSED_ON_THE_LAB else (name, preset)
        for preset in PRESETS for name in sorted(EXERCISES)
    ],
)  # fmt: skip
def test_every_exercise_passes_its_checks_on_the_labs_configuration(name, preset):
    leg, plan, check = prepare_exercise(name, f"patients/{preset}.toml", robot="upv_lab_config1")
    assert plan.mode is EXERCISES[name].default_mode
    assert check.brake_use <= BRAKE_USE
    assert min(check.rom_margin_deg.values()) >= ROM_MARGIN_DEG
    assert check.min_det_ratio >= 0.5
    # Every pose of the path keeps the leg inside the patient's range of motion.
    low, high = np.asarray(leg.min_rad), np.asarray(leg.max_rad)
    assert np.all(plan.path_angles >= low) and np.all(plan.path_angles <= high)
    assert 5.0 < check.duration_s < 120.0


def test_knee_flexion_extension_takes_the_knee_through_the_range_asked():
    leg, plan, _ = prepare_exercise(
        "knee_flexion_extension", "patients/healthy_adult.toml", robot="upv_lab_config1",
        parameters={"knee_min_deg": 55.0, "knee_max_deg": 80.0},
    )  # fmt: skip
    knee = np.degrees(plan.path_angles[:, LEG_JOINT_NAMES.index("knee_flexion")])
    assert knee[0] == pytest.approx(55.0, abs=1e-6)
    assert knee[-1] == pytest.approx(80.0, abs=1e-6)
    assert np.all(np.diff(knee) > 0.0)
    # The footplate keeps its pitch and yaw; the ankle stays on the hip's line.
    assert np.allclose(plan.path[:, 2:], 0.0)
    ankles = np.array([leg.ankle_f(p) for p in plan.path]) - leg.hip_f
    directions = ankles / np.linalg.norm(ankles, axis=1)[:, None]
    assert np.allclose(directions, directions[0], atol=1e-12)


def test_a_fitted_range_is_the_widest_feasible_and_said_so():
    # On the lab's configuration (the paper's robot takes no default push: below): from
    # where limb 1 is 5 mm inside its stroke (53 deg; at home, 50 deg, it is 3.9 mm) to
    # where the path would leave the safety monitor's workspace (x = -0.10 m).
    _, plan, check = prepare_exercise(
        "knee_flexion_extension", "patients/healthy_adult.toml", robot="upv_lab_config1"
    )
    knee = np.degrees(plan.path_angles[:, 1])
    assert knee[0] == pytest.approx(53.0) and knee[-1] == pytest.approx(82.0)
    assert plan.path[:, 0].min() >= -0.10
    assert check.q_min_margin_m >= STROKE_ROOM_M
    assert any("widest" in note for note in plan.notes)


def test_a_range_beyond_the_patients_is_refused_before_motion():
    with pytest.raises(ExerciseError, match=r"knee_flexion.*outside the patient's range"):
        prepare_exercise(
            "knee_flexion_extension", "patients/post_surgery_knee.toml", robot="upv_lab_config1",
            parameters={"knee_min_deg": 55.0, "knee_max_deg": 75.0},
        )  # fmt: skip


def test_the_papers_geometry_refuses_what_its_brakes_cannot_hold():
    # The paper geometry's yaw is weakly held (docs/interaction.md): a yawed platform
    # with a leg on it needs more than the brakes' 251 N on limb 3. (The healthy pusher's
    # 4 N m: a patient with the default 10 N m is refused by that push already.)
    with pytest.raises(ExerciseError, match=r"at rest with the leg on the platform.*brake"):
        prepare_exercise("knee_torque", "patients/healthy_active.toml", robot="paper")
    with pytest.raises(ExerciseError, match=r"no knee angle .* that this robot can hold"):
        prepare_exercise("decline_eccentric_squat", "patients/healthy_active.toml", robot="paper")


def test_an_effort_the_brakes_cannot_hold_is_refused_and_a_default_one_is_capped():
    # The healthy pusher (4 N m): the paper's robot takes that push where it holds the knee.
    robot = Robot.load("paper")
    with pytest.raises(ExerciseError, match="brake"):
        prepare_exercise(
            "anteroposterior_force", "patients/healthy_active.toml", robot=robot,
            parameters={"force_n": 60.0},
        )  # fmt: skip
    leg, plan, check = prepare_exercise(
        "anteroposterior_force", "patients/healthy_active.toml", robot=robot
    )
    level = float(np.linalg.norm(plan.target))
    assert level < 40.0  # the nominal 40 N capped
    largest = largest_effort(leg, plan.path[0], plan.target / level)
    assert level == pytest.approx(0.6 * largest, rel=1e-9)
    assert check.brake_use <= BRAKE_USE


def test_largest_effort_is_where_a_brake_reaches_its_share():
    robot = Robot.load("upv_lab_config1")
    leg = LegModel.default(Patient.load("patients/healthy_adult.toml"), robot)
    pose = robot.geometry.home_pose + np.array([0.0, 0.02, 0.0, 0.0])
    direction = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    e = largest_effort(leg, pose, direction)
    from rehabpm.exercises.feasibility import effort_load

    use = np.abs(holding_forces(robot, pose, load_f=effort_load(leg, pose, e * direction)))
    assert np.max(use / robot.drives.brake_holding_force_n) == pytest.approx(BRAKE_USE, rel=1e-6)


def test_modes_and_parameters_are_validated():
    with pytest.raises(ExerciseError, match="no mode 'sleepy'"):
        prepare_exercise("wall_squat", "patients/healthy_adult.toml", mode="sleepy")
    with pytest.raises(ExerciseError, match="not one of this exercise's"):
        prepare_exercise("wall_squat", "patients/healthy_adult.toml", mode=Mode.PASSIVE)
    with pytest.raises(ExerciseError, match="repetitions"):
        prepare_exercise("wall_squat", "patients/healthy_adult.toml", parameters={"repetitions": 0})
    with pytest.raises(ExerciseError, match="no exercise 'jump'"):
        prepare_exercise("jump", "patients/healthy_adult.toml")
    with pytest.raises(ExerciseError, match="knee_min_deg must be below"):
        prepare_exercise(
            "knee_flexion_extension", "patients/healthy_adult.toml", robot="upv_lab_config1",
            parameters={"knee_min_deg": 60.0, "knee_max_deg": 55.0},
        )  # fmt: skip


def test_the_wall_squat_effort_is_along_the_shank():
    leg, plan, _ = prepare_exercise("wall_squat", "patients/healthy_adult.toml",
                                    robot="upv_lab_config1")  # fmt: skip
    force = plan.target[:3]
    axis = leg.shank_axis_f(plan.path[0])
    assert np.dot(force, -axis) == pytest.approx(np.linalg.norm(force), rel=1e-12)
    assert np.linalg.norm(force) == pytest.approx(60.0)
    assert math.isclose(plan.target_windows_s[0, 0], plan.program["settle_s"])
