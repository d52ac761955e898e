"""The safety layer, proven by the fault-injection campaign on the twin (docs/safety.md)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rehabpm.experiments.faults import CASES, run_campaign
from rehabpm.run import movement_properties, run_deployment
from tests_paths import PAPER_PID

REQUIRED = {
    "id", "description", "injected_at_s", "detected_after_s", "reaction", "max_overshoot_m",
    "final_brakes_engaged", "final_dac_volts", "passed",
}  # fmt: skip


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    out = tmp_path_factory.mktemp("faults")
    return run_campaign(out, only_fast=True), out


def test_the_campaign_has_every_required_case():
    ids = {c.id for c in CASES}
    assert len(CASES) >= 25
    for required in (
        "estop_during_motion", "protective_stop_standstill", "loop_stall_watchdog", "one_overrun",
        "overruns_in_a_row", "encoder_frozen", "encoder_jump", "counter_wrap", "motor_runaway",
        "following_error", "dac_saturation", "nan_reference", "nan_gain", "nan_sensor",
        "target_outside_workspace", "trajectory_too_fast", "near_singular_path",
        "power_loss_restart", "self_test_estop", "self_test_dac", "self_test_counters",
        "self_test_config", "motion_before_homing", "external_overload", "two_faults_at_once",
        "fault_during_stop", "config_missing_key", "config_wrong_range", "config_nan",
        "config_limit_wider", "recording_killed", "disk_full",
    ):  # fmt: skip
        assert required in ids, required


def test_every_fast_case_passes(campaign):
    results, out = campaign
    stored = json.loads((out / "faults.json").read_text())
    assert stored == json.loads(json.dumps(results, default=str))
    assert len(results) == sum(c.fast for c in CASES)
    failed = {r["id"]: r["measured"] for r in results if not r["passed"]}
    assert not failed, failed
    for r in results:
        assert REQUIRED <= set(r), r["id"]
        # Every case ends safe: brakes on, nothing on the DAC (a protective hold is
        # checked while it holds; the run's end then stops it like any other).
        assert r["final_brakes_engaged"], r["id"]
        assert max(abs(v) for v in r["final_dac_volts"]) == 0.0, r["id"]


def test_faults_are_detected_within_their_limits(campaign):
    results, _ = campaign
    by_id = {r["id"]: r for r in results}
    for case, limit_s in (("estop_during_motion", 0.002), ("encoder_jump", 0.002),
                          ("nan_sensor", 0.002), ("power_loss_restart", 0.002),
                          ("motor_runaway", 0.2), ("external_overload", 0.2)):  # fmt: skip
        assert by_id[case]["detected_after_s"] <= limit_s, case
    assert by_id["estop_during_motion"]["reaction"] == "CONTROLLED"
    assert by_id["encoder_jump"]["reaction"] == "IMMEDIATE"
    assert by_id["nan_reference"]["reaction"] == "PROTECTIVE"
    assert by_id["estop_during_motion"]["max_overshoot_m"] <= 0.005
    assert by_id["power_loss_restart"]["measured"]["restart_refused_not_homed"] is True
    for refused in ("nan_gain", "self_test_dac", "motion_before_homing", "config_nan"):
        assert by_id[refused]["reaction"] == "REFUSED_BEFORE_START", refused
        assert by_id[refused]["max_overshoot_m"] == 0.0


def test_normal_movements_raise_no_fault_and_keep_the_loops_closed():
    for kind, duration in (("paper_movement_1", 16.0), ("paper_movement_2", 19.0)):
        closure = []

        def sample(twin, t, closure=closure):
            if round(t * 1000) % 10 == 0:
                closure.append(twin.state().closure_error_m)

        run = run_deployment(
            PAPER_PID, duration_s=duration, plant_hook=sample, properties=movement_properties(kind)
        )
        assert run.summary["safety"]["events"] == [], kind
        assert run.summary["safety"]["final_mode"] == "RUN"
        # The twin's loop closure during the paper's movements (issue 3): measured 3.6e-7 m.
        assert len(closure) > 1000 and max(closure) <= 1e-6, (kind, max(closure))


def test_an_event_carries_the_last_second_of_loop_data(tmp_path):
    def push(twin, t):
        if t >= 3.0:
            twin.press_emergency_stop()

    run = run_deployment(PAPER_PID, duration_s=3.5, out_dir=tmp_path, plant_hook=push)
    events = json.loads((tmp_path / "safety_events.json").read_text())
    assert events[0]["code"] == "EMERGENCY_STOP" and events[0]["stop_category"] == 1
    data = np.array(events[0]["flight_recorder"])
    assert data.shape == (1000, 17)
    assert data[-1, 0] == pytest.approx(events[0]["time_s"], abs=1e-12)  # up to the event
    assert 3.0 < events[0]["time_s"] <= 3.003
    np.testing.assert_allclose(np.diff(data[:, 0]), 1e-3, atol=1e-9)
    assert events[0]["monotonic_ns"] > 0
    assert run.summary["twin_final"]["brakes_engaged"] == [True] * 4
    # ... and in the run's recording, in time order.
    from rehabpm.recording.mcap import read_bag

    recorded = [(s, m) for t, s, m in read_bag(tmp_path / "recording") if t == "/safety/events"]
    assert len(recorded) == len(events) >= 1
    first = json.loads(recorded[0][1].data)
    assert first["code"] == "EMERGENCY_STOP" and len(first["flight_recorder"]) == 1000
    assert recorded[0][0] == round(events[0]["time_s"] * 1e9)
