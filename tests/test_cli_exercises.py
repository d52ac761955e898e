"""``rehabpm exercise list | run``: the exercises from the command line."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from rehabpm.cli import app
from rehabpm.exercises import EXERCISES
from rehabpm.paths import PATIENTS


def run(*args: str):
    return CliRunner().invoke(app, [str(a) for a in args])


def test_exercise_list_names_every_exercise_and_its_modes():
    result = run("exercise", "list")
    assert result.exit_code == 0, result.output
    for name, exercise in EXERCISES.items():
        assert name in result.stdout
        assert exercise.default_mode.value in result.stdout


def test_exercise_run_writes_the_recording_the_settings_and_the_metrics(tmp_path):
    out = tmp_path / "squat"
    result = run(
        "exercise", "run", "wall_squat", "--patient", "patients/healthy_adult.toml",
        "--robot", "upv_lab_config1", "--duration", "4", "--set", '{"repetitions": 1}',
        "--out", out,
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "wall_squat (isometric), patient P-0001" in result.stdout
    experiment = json.loads((out / "experiment.json").read_text())
    assert experiment["mode"] == "isometric"
    assert experiment["parameters"]["repetitions"] == 1
    assert experiment["duration_s"] == 4.0
    assert experiment["limits"] == {"force_n": 250.0, "torque_nm": 25.0}
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["force_tracking"]["target"] == 60.0
    assert (out / "recording" / "metadata.yaml").is_file()
    assert (out / "report.html").is_file()
    # rehabpm report recomputes the same metrics from the recording and experiment.json.
    (out / "report.html").unlink()
    result = run("report", out)
    assert result.exit_code == 0, result.output
    assert json.loads((out / "metrics.json").read_text()) == metrics
    assert (out / "report.html").is_file()


def test_a_refused_exercise_is_one_line_and_nothing_moves(tmp_path):
    result = run(
        "exercise", "run", "knee_torque", "--patient", "patients/healthy_active.toml",
        "--robot", "paper", "--out", tmp_path / "x",
    )  # fmt: skip
    assert result.exit_code == 2
    assert result.stderr.startswith("error: knee_torque: at pose")
    assert "brake" in result.stderr
    assert not (tmp_path / "x").exists()


def test_bad_input_is_one_line(tmp_path):
    for args, fragment in (
        (("--mode", "floating"), "no mode 'floating'"),
        (("--set", "[1, 2]"), "--set: expected a JSON object"),
        (("--set", '{"speed_deg_s": -1}'), "speed_deg_s"),
    ):
        result = run(
            "exercise", "run", "knee_flexion_extension", "--patient", "healthy_adult",
            "--out", tmp_path / "y", *args,
        )  # fmt: skip
        assert result.exit_code == 2, result.output
        assert fragment in result.stderr
    result = run("exercise", "run", "knee_flexion_extension", "--patient", "nobody",
                 "--out", tmp_path / "z")  # fmt: skip
    assert result.exit_code == 2
    assert "nobody" in result.stderr


def test_the_default_robot_is_stated_and_is_the_bundled_programs_and_the_consoles():
    import re

    from rehabpm.console.runs import DEFAULT_ROBOT as CONSOLE_ROBOT
    from rehabpm.exercises import DEFAULT_ROBOT
    from rehabpm.paths import PROGRAMS
    from rehabpm.sessions.calibration import DEFAULT_ROBOT as CALIBRATION_ROBOT
    from rehabpm.sessions.programs import load_program_file

    assert DEFAULT_ROBOT == "upv_lab_config1"
    for command in (("exercise", "run", "--help"), ("session", "run", "--help")):
        result = run(*command)
        assert result.exit_code == 0, result.output
        text = re.sub(r"[\s│]+", " ", result.stdout)
        assert "upv_lab_config1" in text, command
        assert "every exercise in every mode with every bundled patient" in text.replace(
            "every exercise runs in", "every exercise in"
        )
    assert "[default: upv_lab_config1]" in re.sub(
        r"[\s│]+", " ", run("exercise", "run", "--help").stdout
    )
    programs = sorted(PROGRAMS.glob("*.toml"))
    assert programs
    assert {load_program_file(p).robot for p in programs} == {DEFAULT_ROBOT}
    assert CONSOLE_ROBOT == CALIBRATION_ROBOT == DEFAULT_ROBOT
    # The kinematics commands keep the paper's robot.
    assert "Default: the paper's robot" in re.sub(r"[\s│]+", " ", run("ik", "--help").stdout)


def test_a_pusher_the_papers_robot_cannot_take_is_refused_in_one_line(tmp_path):
    text = (PATIENTS / "healthy_adult.toml").read_text()
    patient = tmp_path / "pusher.toml"
    patient.write_text(f"{text}\n[voluntary]\nknee_extension_torque_nm = [[0, 0], [3, 0], "
                       "[4, 12], [8, 12], [9, 0]]\n")  # fmt: skip
    result = run(
        "exercise", "run", "knee_flexion_extension", "--patient", patient, "--mode", "active",
        "--robot", "paper", "--out", tmp_path / "x",
    )  # fmt: skip
    assert result.exit_code == 2
    assert result.stderr.count("\n") == 1
    assert "voluntary knee extension of 12 N m" in result.stderr
    assert not (tmp_path / "x").exists()
