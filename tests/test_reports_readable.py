"""Reports a person can read (issue 25): the exercise's metrics table with labels, units and
rounded values, no nested value printed as JSON, the same rows in ``report.html`` and in
``rehabpm exercise run``; ``metrics.json`` keeps the full precision."""

from __future__ import annotations

import html
import json
import math
import re

import pytest
from typer.testing import CliRunner

from rehabpm.cli import app
from rehabpm.exercises import run_exercise
from rehabpm.reports.readable import (
    MISSING,
    key_label,
    metric_rows,
    readable_html,
    readable_text,
)

METRICS = {
    "range_of_motion_deg": {
        "hip_flexion": [49.97103423843587, 51.021275681060075],
        "knee_flexion": [57.96736163033739, 70.47862875796054],
        "knee_rotation": [-0.016813251316777116, 0.005871865558004487],
        "ankle_dorsiflexion": [-20.009270003824764, -19.08705482862977],
    },
    "interaction_force": {
        "force_peak_n": 18.36663429155296, "force_rms_n": 4.645851603494071,
        "moment_peak_nm": 4.674758317519687, "moment_rms_nm": 1.2082521693508497,
    },
    "knee_load": {
        "force_peak_n": 64.38037348542504, "force_rms_n": 46.04486222255747,
        "moment_peak_nm": 10.28208741441075, "moment_rms_nm": 3.1482280088254098,
        "flexion_moment_range_nm": [-8.41993330924994, 9.164134060296373],
        "force_error_rms_relative": 0.2223538599024995,
        "moment_error_rms_relative": 1.6866284625527415, "band_s": 0.05,
        "force_error_rms_relative_band": 0.01518956532640712,
        "moment_error_rms_relative_band": 0.4888608820705811,
        "flexion_moment_error_rms_nm_band": 0.15204601877875343,
    },
    "force_tracking": {
        "target": 30.0, "direction": [0.21, -0.0, -0.978, 0.0, 0.0, 0.0],
        "error_rms": 3.2145, "mean_effort": 28.861, "samples": 2000,
    },
    "admittance_fit": {
        "x": {"mass": 99.16, "damping": 441.9, "damping_configured": 447.0,
              "mass_configured": 100.0},
        "z": {"error": "fit_admittance: the motion is too small to fit mass and damping"},
    },
    "reversals": 1,
    "safety_events": ["PATIENT_FORCE_LIMIT", "PATIENT_FORCE_LIMIT", "PATIENT_SPASM"],
}  # fmt: skip
"""A knee exercise's metrics.json (a real run's numbers, with an effort and a failed fit)."""


def test_the_metrics_are_labelled_with_units_and_rounded():
    rows = {row.label: row.value for row in metric_rows(METRICS)}
    assert rows["knee flexion reached"] == "58-70 deg"  # the example
    assert rows["ankle dorsiflexion reached"] == "-20 to -19 deg"
    assert rows["knee rotation reached"] == "0 deg"  # -0.02 .. 0.01: no "-0"
    assert rows["interaction force"] == "peak 18.4 N, RMS 4.6 N"
    assert rows["interaction moment"] == "peak 4.7 N m, RMS 1.2 N m"
    assert rows["knee load, force"] == "peak 64.4 N, RMS 46.0 N"
    assert rows["knee flexion moment"] == "-8.4 to 9.2 N m"
    assert (
        rows["knee load estimate error, force"] == "RMS 22 % of the truth's (1.5 % in 50 ms means)"
    )
    assert rows["knee load estimate error, flexion moment"] == "RMS 0.15 N m in 50 ms means"
    assert rows["effort asked"] == "30.0 N"
    assert rows["mean effort given"] == "28.9 N"
    assert rows["effort error while asked"] == "RMS 3.2 N over 2000 samples"
    assert rows["admittance along x"] == (
        "mass 99 kg (set 100 kg), damping 442 N s/m (set 447 N s/m)")  # fmt: skip
    assert rows["admittance along z"] == (
        "not fitted: the motion is too small to fit mass and damping")  # fmt: skip
    assert rows["reversals on load"] == "1"
    assert rows["safety events"] == "PATIENT_FORCE_LIMIT (2 times), PATIENT_SPASM"
    for row in metric_rows(METRICS):
        for text in (row.label, row.value):
            # No JSON, no keys (the safety events keep their codes: PATIENT_SPASM).
            assert not re.search(r"[\[\]{}]|[a-z]_[a-z]", text), text


def test_a_moment_target_is_in_newton_metres_and_what_was_not_measured_is_a_dash():
    rows = {r.label: r.value for r in metric_rows({"force_tracking": {
        "target": 3.0, "direction": [0.0, 0.0, 0.0, 0.0, 0.0, 1.0], "error_rms": None,
        "mean_effort": math.nan, "samples": 0}})}  # fmt: skip
    assert rows["effort asked"] == "3.0 N m"
    assert rows["mean effort given"] == MISSING
    assert rows["effort error while asked"] == f"RMS {MISSING} over 0 samples"


def test_a_metric_not_known_yet_is_shown_in_words_with_the_unit_its_key_names():
    rows = [
        (r.group, r.label, r.value)
        for r in metric_rows(
            {"hold_time_s": 4.25, "smoothness": {"jerk_peak_n": 12.3456, "ratios": [0.5, 0.25]}}
        )
    ]
    assert rows == [
        ("Other", "hold time", "4.25 s"),
        ("Other", "smoothness, jerk peak", "12.35 N"),
        ("Other", "smoothness, ratios", "0.5, 0.25"),
    ]


def test_settings_are_written_out_as_words_not_json():
    program = {
        "name": "knee",
        "exercises": [{"exercise": "wall_squat", "parameters": {"knee_deg": 65.0, "hold_s": 4}}],
    }
    shown = readable_html(program)
    assert "{" not in shown and "[" not in shown and "&quot;" not in shown
    assert "<li>knee: 65 deg</li>" in shown and "<li>hold: 4 s</li>" in shown
    assert [key_label(k) for k in ("duration_cap_s", "force_limit_scale")] == [
        "duration cap (s)", "force limit scale"]  # fmt: skip
    assert readable_text({"speed_deg_s": 6.0, "on": True, "gain": None}) == (
        f"speed 6 deg/s; on yes; gain {MISSING}")  # fmt: skip


@pytest.fixture(scope="module")
def exercise_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("knee")
    result = run_exercise(
        "knee_flexion_extension", "healthy_adult", robot="upv_lab_config1", duration_s=2.0,
        parameters={"knee_min_deg": 60.0, "knee_max_deg": 70.0, "repetitions": 1,
                    "warmup_repetitions": 0, "settle_s": 1.0},
        out_dir=out,
    )  # fmt: skip
    return result, out


def test_the_exercise_report_shows_the_readable_rows_and_metrics_json_keeps_full_precision(
    exercise_run,
):
    result, out = exercise_run
    stored = json.loads((out / "metrics.json").read_text())
    assert stored == json.loads(json.dumps(result.metrics))  # what the run measured, whole
    peak = stored["interaction_force"]["force_peak_n"]
    assert peak != round(peak, 3)  # not rounded on disk
    page = (out / "report.html").read_text()
    table = page.split("<h2>Metrics</h2>", 1)[1].split("</table>", 1)[0]
    for row in metric_rows(stored):
        assert (
            f"<tr><td>{html.escape(row.label)}</td><td>{html.escape(row.value)}</td></tr>" in table
        )
    knee = stored["range_of_motion_deg"]["knee_flexion"]
    assert f"<td>knee flexion reached</td><td>{knee[0]:.0f}-{knee[1]:.0f} deg</td>" in table
    assert not re.search(r"[\[\]{}]|&quot;|range_of_motion|force_peak", table)
    settings = page.split("<h2>Settings</h2>", 1)[1]
    assert "{" not in settings and "&quot;" not in settings  # no JSON there either


def test_rehabpm_exercise_run_prints_the_same_rows(tmp_path, monkeypatch):
    from rehabpm.cli.format import stdout

    monkeypatch.setattr(stdout, "width", 200)  # one line per row, whatever the terminal
    result = CliRunner().invoke(app, [
        "exercise", "run", "knee_flexion_extension", "--patient", "healthy_adult",
        "--robot", "upv_lab_config1", "--duration", "2", "--out", str(tmp_path / "run"),
        "--set", json.dumps({"knee_min_deg": 60.0, "knee_max_deg": 70.0, "repetitions": 1,
                             "warmup_repetitions": 0, "settle_s": 1.0}),
    ])  # fmt: skip
    assert result.exit_code == 0, result.output
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    lines = result.stdout.splitlines()
    for row in metric_rows(metrics):
        assert any(row.label in line and row.value in line for line in lines), row
    assert "{" not in result.stdout and "[" not in result.stdout
