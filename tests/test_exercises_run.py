"""The exercises run on the twin with a patient: the issue's "done when", in numbers.

Each run is a real closed loop: the twin with the patient's leg strapped to the
footplate, the simulated force sensor, the interaction deployment.
"""

from __future__ import annotations

import html
import json
import math
from pathlib import Path

import numpy as np
import pytest

from rehabpm.components.safety_events import FaultCode, Reaction
from rehabpm.exercises import EXERCISES, run_exercise
from rehabpm.patient.model import Patient
from rehabpm.recording.reader import read_arrays
from rehabpm.reports.exercise import EXERCISE_FIGURES

ROBOT = "upv_lab_config1"


@pytest.fixture(scope="module")
def active_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("active")
    result = run_exercise(
        "knee_flexion_extension", "patients/healthy_active.toml", robot=ROBOT, mode="active",
        duration_s=17.0, out_dir=out,
    )  # fmt: skip
    return result, out


def test_in_active_mode_the_recording_satisfies_the_configured_admittance(active_run):
    result, _ = active_run
    assert result.run.summary.status.value == "completed"
    assert result.run.summary.safety.events == ()
    fit = result.metrics["admittance_fit"]
    for axis in ("x", "z"):
        assert fit[axis]["damping"] == pytest.approx(fit[axis]["damping_configured"], rel=0.10)
        assert fit[axis]["damping_configured"] == 894.0
    # The patient moved the robot: the knee went through more than 10 degrees.
    knee = result.metrics["range_of_motion_deg"]["knee_flexion"]
    assert knee[1] - knee[0] > 10.0


def test_the_recording_has_the_interaction_topics_and_the_settings(active_run):
    _, out = active_run
    arrays = read_arrays(out / "recording")
    for topic in ("/wrench", "/pose_reference", "/patient/joint_states", "/patient/knee_load",
                  "/joint_states", "/joint_command"):  # fmt: skip
        assert arrays[topic].stamp_ns.size == 17000
    assert arrays["/wrench"].frame_id == "base"
    experiment = json.loads((out / "experiment.json").read_text())
    assert experiment["admittance"] == {
        "mass": [200.0, 200.0, 5.0, 1000.0],
        "damping": [894.0, 894.0, 22.35, 4470.0],
        "stiffness": [0.0, 0.0, 0.0, 0.0],
    }
    assert experiment["limits"] == {"force_n": 200.0, "torque_nm": 20.0}
    assert experiment["patient"]["code"] == "P-0004"
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["interaction_force"]["force_peak_n"] > 20.0
    for figure in ("knee_angle.png", "interaction_force.png", "knee_load.png"):
        assert (out / "figures" / figure).stat().st_size > 10_000
    report = (out / "report.html").read_text()
    assert report.count("data:image/png;base64,") == 3
    for caption in EXERCISE_FIGURES.values():
        assert html.escape(caption) in report


def test_the_knee_load_estimate_agrees_with_the_twins_truth(active_run):
    result, _ = active_run
    knee = result.metrics["knee_load"]
    # In the band of the movement (50 ms means); sample by sample the platform's
    # vibration at the loop rate, which a 200 Hz sensor cannot see, is in the truth.
    assert knee["force_error_rms_relative_band"] < 0.10
    assert knee["moment_error_rms_relative_band"] < 0.10
    assert knee["moment_rms_nm"] > 2.0  # the knee was loaded: not a comparison of noise


@pytest.mark.parametrize("name", sorted(EXERCISES))
def test_the_post_surgery_knee_never_passes_its_flexion_limit(name, tmp_path):
    limit = math.degrees(Patient.load("patients/post_surgery_knee.toml").range_of_motion.max_rad[1])
    # The knee torque's sweep is refused for this knee (its yaw axis cannot be put along
    # the shank within 0-54 deg): its isometric hold.
    mode = "isometric" if name == "knee_torque" else None
    result = run_exercise(
        name, "patients/post_surgery_knee.toml", robot=ROBOT, out_dir=tmp_path, mode=mode,
        parameters={"repetitions": 1}, report=False,
    )  # fmt: skip
    knee_true = result.metrics["range_of_motion_true_deg"]["knee_flexion"]
    assert knee_true[1] <= limit + 2.0
    assert result.run.summary.status.value == "completed"


def test_a_post_surgery_patient_pushing_into_flexion_is_held_at_the_limit(tmp_path):
    # The post-surgery knee (0-60 deg) in the active mode, flexing with 4 N m for 10 s.
    text = Path("patients/post_surgery_knee.toml").read_text()
    text += "\n[voluntary]\nknee_extension_torque_nm = [[0.0, 0.0], [3.0, 0.0], [4.0, -4.0]]\n"
    patient = tmp_path / "pushing.toml"
    patient.write_text(text)
    limit = math.degrees(Patient.load(patient).range_of_motion.max_rad[1])
    result = run_exercise(
        "knee_flexion_extension", patient, robot=ROBOT, mode="active", duration_s=14.0,
        out_dir=tmp_path / "run", report=False,
    )  # fmt: skip
    knee_true = result.metrics["range_of_motion_true_deg"]["knee_flexion"]
    assert knee_true[1] <= limit + 2.0
    assert knee_true[1] > limit - 10.0  # it did push towards it


def test_passive_flexion_of_the_spastic_knee_ends_in_a_compliant_stop(tmp_path):
    result = run_exercise(
        "knee_flexion_extension", "patients/spastic_knee.toml", robot=ROBOT, mode="passive",
        duration_s=8.0, out_dir=tmp_path, properties={"reference": {"speed_per_s": 0.4}},
        report=False,
    )  # fmt: skip
    events = result.run.summary.safety.events
    assert [e.code for e in events] == [FaultCode.SPASM]
    assert events[0].reaction is Reaction.PROTECTIVE
    graph = {c.name: c for c in result.run.graph.order}
    assert graph["admittance"].compliant  # it yielded before it held
    limit = result.plan.limits.force_n
    peak = result.metrics["interaction_force"]["force_peak_n"]
    assert peak <= 1.1 * limit
    arrays = read_arrays(tmp_path / "recording", topics=["/wrench"])
    force = np.linalg.norm(arrays["/wrench"].fields["force"], axis=1)
    assert force.max() == pytest.approx(peak)


def test_the_papers_robot_takes_the_knee_through_its_fitted_range(tmp_path):
    # The paper geometry's fitted range (docs/interaction.md), one repetition, passive. With
    # the healthy pusher's 4 N m: the paper's robot takes no knee angle with the default
    # 10 N m, and only 57-60 deg with 4 N m (its brakes on limbs 1-3).
    result = run_exercise(
        "knee_flexion_extension", "patients/healthy_active.toml", robot="paper",
        out_dir=tmp_path, parameters={"repetitions": 1, "warmup_repetitions": 0},
        report=False,
    )  # fmt: skip
    assert result.run.summary.status.value == "completed"
    assert result.run.summary.safety.events == ()
    planned = np.degrees(result.plan.path_angles[[0, -1], 1])
    reached = result.metrics["range_of_motion_true_deg"]["knee_flexion"]
    assert reached[0] == pytest.approx(planned[0], abs=1.0)
    assert reached[1] == pytest.approx(planned[1], abs=1.0)
    assert planned.tolist() == pytest.approx([57.0, 60.0])


def test_active_assisted_takes_a_relaxed_leg_along_the_path(tmp_path):
    # The healthy adult does not push: the assistance (and the set's spring) moves the leg
    # through the first, warm-up stroke of the path.
    result = run_exercise(
        "knee_flexion_extension", "patients/healthy_adult.toml", robot=ROBOT,
        mode="active_assisted", duration_s=9.0, out_dir=tmp_path, report=False,
    )  # fmt: skip
    assert result.run.summary.safety.events == ()
    planned = np.degrees(result.plan.path_angles[:, 1])
    top = planned[0] + result.plan.program["warmup_start"] * (planned[-1] - planned[0])
    reached = result.metrics["range_of_motion_true_deg"]["knee_flexion"]
    assert reached[1] >= top - 3.0
    assert result.plan.admittance["assist_gain"] == [3.0 * d for d in [447.0, 447.0, 44.7, 44.7]]


def test_the_resistive_mode_resists_with_its_added_damping(tmp_path):
    result = run_exercise(
        "knee_flexion_extension", "patients/healthy_active.toml", robot=ROBOT, mode="resistive",
        duration_s=16.0, out_dir=tmp_path, report=False,
    )  # fmt: skip
    assert result.run.summary.safety.events == ()
    experiment = json.loads((tmp_path / "experiment.json").read_text())
    # The lab's stiff set with its damping doubled: what the admittance applies.
    assert experiment["admittance"]["damping"] == [894.0, 894.0, 89.4, 89.4]
    assert experiment["admittance"]["stiffness"] == [500.0, 500.0, 50.0, 50.0]
    fit = result.metrics["admittance_fit"]
    for axis in ("x", "z"):
        assert fit[axis]["damping"] == pytest.approx(894.0, rel=0.10)
