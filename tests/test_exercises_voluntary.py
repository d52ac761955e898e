"""A pushing patient (issue 25): no exercise ends in a component's exception, and the
pre-motion check refuses, in the patient's terms, a robot and mode that cannot take the
patient's voluntary knee torque within its limits and brakes.

The patients are written by the tests: a preset with the ``[voluntary]`` profile the issue
describes (docs/patient.md): a weak push of 12 N m, and a heavier patient (80 kg, 1.80 m)
pushing 25 N m.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from rehabpm.exercises import ExerciseError, run_exercise
from rehabpm.paths import PATIENTS

PUSH_12_NM = [[0.0, 0.0], [3.0, 0.0], [4.0, 12.0], [8.0, 12.0], [9.0, 0.0]]
PUSH_25_NM = [[0.0, 0.0], [3.0, 0.0], [4.0, 25.0], [8.0, 25.0], [9.0, 0.0]]


def pushing_patient(
    folder: Path, code: str, profile: list[list[float]], *, mass_kg: float = 70.0,
    height_m: float = 1.75,
) -> Path:  # fmt: skip
    """``healthy_adult`` with another code, body and a ``[voluntary]`` knee profile."""
    text = (PATIENTS / "healthy_adult.toml").read_text()
    text = re.sub(r'(?m)^code = ".*"$', f'code = "{code}"', text)
    text = re.sub(r"(?m)^body_mass_kg = .*$", f"body_mass_kg = {mass_kg}", text)
    text = re.sub(r"(?m)^height_m = .*$", f"height_m = {height_m}", text)
    rows = ", ".join(f"[{t:g}, {m:g}]" for t, m in profile)
    path = folder / f"{code}.toml"
    path.write_text(f"{text}\n[voluntary]\nknee_extension_torque_nm = [{rows}]\n")
    return path


def test_a_weak_pusher_on_the_papers_robot_is_refused_before_motion_in_the_patients_terms(
    tmp_path,
):
    # On today's main this ran, overloaded limb 4 (842 N) and ended in the knee-load
    # component's LegUnreachableError: run status "fault".
    patient = pushing_patient(tmp_path, "P-0912", PUSH_12_NM)
    with pytest.raises(ExerciseError) as refused:
        run_exercise(
            "knee_flexion_extension", patient, robot="paper", mode="active",
            out_dir=tmp_path / "run",
        )  # fmt: skip
    reason = str(refused.value)
    assert "voluntary knee extension of 12 N m" in reason
    assert "[voluntary]" in reason  # where the number comes from
    assert re.search(r"joint \d needs -?\d+ N", reason)
    assert not (tmp_path / "run").exists()  # nothing ran


def test_a_heavier_pusher_on_the_papers_robot_is_refused_and_not_by_the_deployment(tmp_path):
    # On today's main the plan built an admittance box of zero width in pitch and the
    # deployment's validation refused it ("pose_min[2] = 0.0 must be below pose_max[2]").
    patient = pushing_patient(tmp_path, "P-0925", PUSH_25_NM, mass_kg=80.0, height_m=1.80)
    with pytest.raises(ExerciseError) as refused:
        run_exercise(
            "knee_flexion_extension", patient, robot="paper", mode="active",
            out_dir=tmp_path / "run",
        )  # fmt: skip
    reason = str(refused.value)
    assert "voluntary knee extension of 25 N m" in reason
    assert "pose_min" not in reason and "deployment" not in reason


@pytest.mark.parametrize(
    ("code", "profile", "body"),
    [("P-0912", PUSH_12_NM, (70.0, 1.75)), ("P-0925", PUSH_25_NM, (80.0, 1.80))],
)
def test_both_pushers_complete_on_the_labs_configuration(tmp_path, code, profile, body):
    patient = pushing_patient(tmp_path, code, profile, mass_kg=body[0], height_m=body[1])
    result = run_exercise(
        "knee_flexion_extension", patient, robot="upv_lab_config1", mode="active",
        duration_s=11.0, out_dir=tmp_path / "run", report=False,
    )  # fmt: skip
    summary = result.run.summary
    assert summary.status.value == "completed"
    assert summary.fault_component is None
    assert summary.safety.events == ()
    knee = result.metrics["range_of_motion_deg"]["knee_flexion"]
    assert knee[1] - knee[0] > 10.0  # the push moved the knee
