"""The paper's scheme on the twin: `rehabpm run` and `rehabpm inspect`, lockstep and real time."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from rehabpm.cli import app
from rehabpm.run import load_deployment, run_deployment
from tests_paths import PAPER_PID

REPO = Path(__file__).resolve().parents[1]
runner = CliRunner()

# Fields that depend on the machine's speed, not on the run's values.
TIMING_KEYS = {"wall_s", "realtime_factor", "compute_us", "plant_us", "components_us", "software"}
# ... and the output folder, which differs between the two runs.
PLACE_KEYS = {"directory"}


def without_timings(value):
    if isinstance(value, dict):
        skip = TIMING_KEYS | PLACE_KEYS
        return {k: without_timings(v) for k, v in value.items() if k not in skip}
    return value


@pytest.fixture(scope="module")
def lockstep_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    return run_deployment(PAPER_PID, duration_s=4.0, out_dir=out), out


def test_the_deployment_wires_fig_7_in_data_flow_order():
    graph = load_deployment(PAPER_PID).build()
    assert [c.name for c in graph.order] == [
        "reference", "ik", "encoders", "velocity", "safety", "pid", "actuators"
    ]  # fmt: skip
    assert {type(c).__name__ for c in graph.order} == {
        "CartesianReference", "InverseKinematics", "EncoderCard", "VelocityEstimation",
        "SafetyMonitor", "PassivityPID", "ActuatorCard",
    }  # fmt: skip


def test_a_lockstep_run_tracks_and_ends_safe(lockstep_run):
    _, out = lockstep_run
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "completed" and s["fault"] is None
    assert s["cycle"]["cycles"] == 4000 and s["duration_s"] == pytest.approx(4.0)
    tracking = s["tracking"]
    assert tracking["joints"] == ["q13", "q23", "q33", "q42"]
    for key in ("mean_error_m", "rms_error_m", "max_abs_error_m"):
        assert len(tracking[key]) == 4
    # Gains of docs/control.md: about 0.65 mm rms, 1.2 mm worst on this movement.
    assert max(tracking["max_abs_error_m"]) < 2e-3
    assert max(tracking["rms_error_m"]) < 1e-3
    for key in ("median", "p99", "max"):
        assert s["cycle"]["compute_us"][key] > 0
    assert s["cycle"]["overruns"] == 0 and s["cycle"]["wakeup_latency_us"] is None
    assert s["executor"]["kind"] == "lockstep" and s["executor"]["period_s"] == 0.001
    assert set(s["executor"]["realtime"]) >= {"sched_fifo", "affinity", "locked_memory"}
    assert s["realtime_factor"] > 0 and s["software"]["rehabpm"]
    # The stop path: brakes engaged, amplifiers off, 0 V.
    assert s["twin_final"] == {**s["twin_final"], "brakes_engaged": [True] * 4,
                               "amplifier_enabled": False, "dac_volts": [0.0] * 4}  # fmt: skip
    assert s["twin_final"]["closure_error_m"] < 1e-6
    trace = np.load(out / "trace.npz")
    assert trace["pid__u"].shape == (4000, 4) and trace["time_s"][0] == pytest.approx(0.001)


def test_the_control_action_does_not_jump_at_start(lockstep_run):
    run, _ = lockstep_run
    u = run.result.trace["pid.u"]
    np.testing.assert_array_equal(u[0], np.zeros(4))
    assert np.max(np.abs(u[:3])) < 1e-3  # V, while the brakes let go


def test_two_lockstep_runs_are_identical(lockstep_run, tmp_path):
    from rehabpm.experiments.paper import load_recording

    first, first_dir = lockstep_run
    second = run_deployment(PAPER_PID, duration_s=4.0, out_dir=tmp_path)
    a, b = load_recording(first_dir / "recording"), load_recording(tmp_path / "recording")
    for field in ("time_s", "q", "v", "q_ref", "u", "pose_ref", "pose_measured", "q_true"):
        assert getattr(a, field).tobytes() == getattr(b, field).tobytes(), field
    assert without_timings(first.summary.to_dict()) == without_timings(second.summary.to_dict())
    assert first.result.trace.keys() == second.result.trace.keys()
    for name, values in first.result.trace.items():
        assert values.tobytes() == second.result.trace[name].tobytes(), name


def test_a_short_realtime_run_reports_its_statistics(tmp_path):
    result = runner.invoke(
        app, ["run", str(PAPER_PID), "--duration", "0.3", "--realtime", "--out", str(tmp_path)]
    )
    assert result.exit_code == 0, result.output
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["status"] == "completed" and s["executor"]["kind"] == "realtime"
    assert s["cycle"]["cycles"] + s["cycle"]["skipped_cycles"] == 300
    latency = s["cycle"]["wakeup_latency_us"]
    assert latency["samples"] == s["cycle"]["cycles"] and latency["max"] >= latency["median"] >= 0
    for key in ("absolute_sleep", "sched_fifo", "affinity", "locked_memory", "gc_frozen"):
        assert isinstance(s["executor"]["realtime"][key]["taken"], bool)
    assert "wake-up latency" in result.output
    assert s["twin_final"]["brakes_engaged"] == [True] * 4


def test_inspect_lists_ports_units_and_order():
    result = runner.invoke(app, ["inspect", str(PAPER_PID)])
    assert result.exit_code == 0, result.output
    assert (
        "execution order: reference -> ik -> encoders -> velocity -> safety -> pid -> actuators"
        in result.output
    )
    assert "m/s" in result.output and "m,m,rad,rad" in result.output
    dot = runner.invoke(app, ["inspect", str(PAPER_PID), "--dot"])
    assert dot.exit_code == 0
    assert dot.output.startswith('digraph "paper_pid"')
    assert "pid:u -> actuators:u" in dot.output and dot.output.count("->") == 12
    assert "pid:u -> safety:u" in dot.output and "style=dashed" in dot.output  # the delay


def test_run_and_inspect_report_a_broken_deployment(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(PAPER_PID.read_text().replace('to = "pid.v"', 'to = "pid.q"'))
    for command in (["inspect", str(bad)], ["run", str(bad), "--duration", "0.1"]):
        result = runner.invoke(app, command)
        assert result.exit_code == 2
        assert "pid.q has two connections" in result.output
        assert "unit differs" in result.output or "required input pid.v" in result.output
