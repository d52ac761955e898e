"""The safety layer, proven by the fault-injection campaign on the twin (docs/safety.md).

The campaign judges each case itself (``passed``); the tests below also re-check
the criteria from what it recorded (``faults.json``'s events, run and twin state,
and each case's trace of the true joints), with their own arithmetic and their
own table of limits.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rehabpm.components.safety_events import FaultCode, Reaction, SafetyMode
from rehabpm.experiments.faults import CASES, CaseReaction, run_campaign
from rehabpm.paths import PAPER_DEPLOYMENT
from rehabpm.recording.reader import read_bag
from rehabpm.rt import FaultKind, RunStatus
from rehabpm.run import RunHooks, movement_properties, run_deployment
from test_patient_faults import FAST as PATIENT_FAST
from test_patient_faults import PATIENT_CASES

REQUIRED = {
    "id", "description", "injected_at_s", "detected_after_s", "reaction", "max_overshoot_m",
    "final_brakes_engaged", "final_dac_volts", "passed",
}  # fmt: skip
COUNT_M = 1.0 / 50000.0  # one x1 count on limbs 1-3
LONGEST_CONTROLLED_STOP_S = 0.3  # then drives off and brakes on (docs/safety.md)
F = FaultCode
AT_LEAST_CAT_1 = {Reaction.CONTROLLED, Reaction.IMMEDIATE}

# case: (injected at s, codes that detect it, reactions allowed, detection limit s,
#        joint travel after detection m, holds with power (a protective stop))
INJECTED = {
    "estop_during_motion": (4.0, {F.EMERGENCY_STOP}, {Reaction.CONTROLLED}, 0.002, 0.005, False),
    "estop_reset_no_restart": (
        4.0, {F.EMERGENCY_STOP}, {Reaction.CONTROLLED}, 0.002, 0.005, False),
    "protective_stop_push": (
        6.0, {F.STANDSTILL_VIOLATED, F.OVERLOAD, F.FOLLOWING_ERROR}, AT_LEAST_CAT_1, 0.5, 0.02,
        False),
    "encoder_frozen": (
        4.0, {F.ENCODER_FROZEN, F.FOLLOWING_ERROR, F.OVERLOAD}, AT_LEAST_CAT_1, 0.5, 0.01, False),
    "encoder_jump": (4.0, {F.ENCODER_JUMP}, {Reaction.IMMEDIATE}, 0.002, 0.005, False),
    "motor_runaway": (
        4.0, {F.MOTOR_RUNAWAY, F.FOLLOWING_ERROR, F.VELOCITY_LIMIT, F.ENCODER_JUMP, F.OVERLOAD},
        AT_LEAST_CAT_1, 0.2, 0.02, False),
    "following_error": (4.0, {F.FOLLOWING_ERROR, F.SATURATION}, AT_LEAST_CAT_1, 1.0, 0.02, False),
    "nan_reference": (4.0, {F.REFERENCE_NOT_FINITE}, {Reaction.PROTECTIVE}, 0.002, 0.002, True),
    "nan_sensor": (4.0, {F.SENSOR_NOT_FINITE}, {Reaction.IMMEDIATE}, 0.002, 0.005, False),
    "power_loss_restart": (4.0, {F.DRIVE_POWER_LOST}, {Reaction.IMMEDIATE}, 0.002, 0.005, False),
    "external_overload": (
        4.0, {F.OVERLOAD, F.FOLLOWING_ERROR, F.SATURATION}, AT_LEAST_CAT_1, 0.2, 0.02, False),
    "two_faults_at_once": (
        4.0, {F.EMERGENCY_STOP, F.ENCODER_JUMP}, {Reaction.IMMEDIATE}, 0.002, 0.005, False),
    "fault_during_stop": (4.0, {F.EMERGENCY_STOP}, {Reaction.IMMEDIATE}, 0.002, 0.01, False),
}  # fmt: skip

# case: (exception, stage, refusing component, the file's key, what is wrong with it)
REFUSED = {
    "nan_gain": ("DeploymentError", "LOAD", "pid", ["kp_v_per_m", 0], "finite_number"),
    "target_outside_workspace": ("RunError", "CONFIGURE", "reference", None, None),
    "trajectory_too_fast": ("RunError", "CONFIGURE", "reference", None, None),
    "near_singular_path": ("RunError", "CONFIGURE", "reference", None, None),
    "self_test_estop": ("RunError", "CONFIGURE", "safety", None, None),
    "self_test_dac": ("RunError", "CONFIGURE", "safety", None, None),
    "self_test_counters": ("RunError", "CONFIGURE", "safety", None, None),
    "self_test_config": ("RunError", "CONFIGURE", "safety", None, None),
    "motion_before_homing": ("RunError", "START", "safety", None, None),
    "config_missing_key": (
        "RobotFileError", "LOAD", None, ["drives", "motor", "torque_constant_nm_per_a"], "missing"),
    "config_wrong_range": (
        "RobotFileError", "LOAD", None, ["drives", "screw_lead_m", 0], "greater_than"),
    "config_nan": (
        "RobotFileError", "LOAD", None, ["amplifier", "supply_voltage_v"], "finite_number"),
    "config_limit_wider": ("RobotFileError", "LOAD", None, ["geometry", "limits"], "value_error"),
}  # fmt: skip


FAST_HERE = [c.id for c in CASES if c.fast and c.id not in PATIENT_CASES]
"""The fast cases this module runs: the patient's are run, and checked from what they
recorded, by tests/test_patient_faults.py (running them twice cost 30 s of the suite)."""


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    out = tmp_path_factory.mktemp("faults")
    return run_campaign(out, ids=FAST_HERE), out


@pytest.fixture(scope="module")
def by_id(campaign):
    """The entries as ``faults.json`` holds them."""
    _, out = campaign
    return {r["id"]: r for r in json.loads((out / "faults.json").read_text())}


def _events(entry: dict) -> list[tuple[float, FaultCode, Reaction]]:
    return [(e["time_s"], FaultCode[e["code"]], Reaction[e["reaction"]]) for e in entry["events"]]


def _trace(out, entry: dict):
    data = np.load(out / entry["trace"])
    return data["time_s"], data["q_true_m"], data["powered"], data["braked"]


def _travel(t: np.ndarray, q: np.ndarray, from_s: float) -> float:
    """The largest distance any joint moved from the first sample at or after ``from_s``."""
    k = int(np.searchsorted(t, from_s))
    assert k < len(t), from_s
    return float(np.max(np.abs(q[k:] - q[k])))


def _ends_safe(entry: dict) -> None:
    twin = entry["twin"]
    assert twin["brakes_engaged"] == [True] * 4, entry["id"]
    assert twin["amplifier_enabled"] is False, entry["id"]
    assert max(abs(v) for v in entry["final_dac_volts"]) == 0.0, entry["id"]
    if entry["run"] is not None:
        final = entry["run"]["twin_final"]
        assert final["brakes_engaged"] == [True] * 4, entry["id"]
        assert final["amplifier_enabled"] is False, entry["id"]
        assert max(abs(v) for v in final["dac_volts"]) == 0.0, entry["id"]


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
        # the patient's safety (tests/test_patient_faults.py re-checks them)
        "patient_force_limit", "reverse_on_load", "spasm_compliant_stop", "range_of_motion",
        "patient_stop_button", "force_sensor_silent", "force_sensor_saturated",
        "force_sensor_frozen", "force_sensor_drift",
    ):  # fmt: skip
        assert required in ids, required


def test_every_fast_case_passes(campaign):
    results, out = campaign
    stored = json.loads((out / "faults.json").read_text())
    assert stored == json.loads(json.dumps(results, default=str))
    assert len(results) == len(FAST_HERE) == sum(c.fast for c in CASES) - len(PATIENT_FAST)
    failed = {r["id"]: r["measured"] for r in results if not r["passed"]}
    assert not failed, failed
    for r in results:
        assert REQUIRED <= set(r), r["id"]
        # Every case ends safe: brakes on, nothing on the DAC (a protective hold is
        # checked while it holds; the run's end then stops it like any other).
        assert r["final_brakes_engaged"], r["id"]
        assert max(abs(v) for v in r["final_dac_volts"]) == 0.0, r["id"]


def test_faults_are_detected_within_their_limits(by_id):
    for case, limit_s in (("estop_during_motion", 0.002), ("encoder_jump", 0.002),
                          ("nan_sensor", 0.002), ("power_loss_restart", 0.002),
                          ("motor_runaway", 0.2), ("external_overload", 0.2)):  # fmt: skip
        assert by_id[case]["detected_after_s"] <= limit_s, case
    assert Reaction[by_id["estop_during_motion"]["reaction"]] is Reaction.CONTROLLED
    assert Reaction[by_id["encoder_jump"]["reaction"]] is Reaction.IMMEDIATE
    assert Reaction[by_id["nan_reference"]["reaction"]] is Reaction.PROTECTIVE
    assert by_id["estop_during_motion"]["max_overshoot_m"] <= 0.005
    assert by_id["power_loss_restart"]["measured"]["restart_refused_not_homed"] is True
    for refused in ("nan_gain", "self_test_dac", "motion_before_homing", "config_nan"):
        assert CaseReaction[by_id[refused]["reaction"]] is CaseReaction.REFUSED_BEFORE_START
        assert by_id[refused]["max_overshoot_m"] == 0.0


@pytest.mark.parametrize("case", sorted(INJECTED))
def test_injected_faults_recheck_from_the_recorded_data(campaign, by_id, case):
    _, out = campaign
    at, codes, reactions, max_detect_s, max_travel_m, holds = INJECTED[case]
    entry = by_id[case]
    assert entry["injected_at_s"] == at
    after = [e for e in _events(entry) if e[0] >= at - 1e-9]
    detections = [t for t, code, _ in after if code in codes]
    assert detections, entry["events"]
    t_detect = min(detections)
    delay = t_detect - at
    assert 0.0 <= delay <= max_detect_s, delay
    assert entry["detected_after_s"] == pytest.approx(delay, abs=1e-12)
    worst = max(reaction for _, _, reaction in after)
    assert worst in reactions, worst
    assert Reaction[entry["reaction"]] is worst
    t, q, powered, braked = _trace(out, entry)
    np.testing.assert_allclose(np.diff(t), 1e-3, atol=1e-9)  # every period, from the start
    assert t[0] == 0.0 and t[-1] > t_detect + 1.0
    travel = _travel(t, q, t_detect)
    assert travel <= max_travel_m, travel
    assert entry["max_overshoot_m"] == pytest.approx(travel, rel=1e-12, abs=1e-15)
    k = int(np.searchsorted(t, t_detect + 0.01))
    if holds:  # a protective stop holds with power on, brakes off, until the run ends
        assert powered[k:].all() and not braked[k:].any()
    else:  # stopped during the run: drives off and brakes on from the stop's end on
        k = int(np.searchsorted(t, t_detect + LONGEST_CONTROLLED_STOP_S + 0.01))
        assert braked[k:].all() and not powered[k:].any()
    _ends_safe(entry)


def test_two_faults_are_both_logged_and_a_fault_during_a_stop_escalates(by_id):
    two = {code for t, code, _ in _events(by_id["two_faults_at_once"]) if t >= 4.0}
    assert {F.EMERGENCY_STOP, F.ENCODER_JUMP} <= two
    during = _events(by_id["fault_during_stop"])
    estop = min(t for t, code, _ in during if code is F.EMERGENCY_STOP)
    jump = [(t, r) for t, code, r in during if code is F.ENCODER_JUMP]
    assert jump and jump[0][0] > estop and jump[0][1] is Reaction.IMMEDIATE


def test_nothing_moves_after_a_stop_is_released(campaign, by_id):
    _, out = campaign
    for case, release_s, mode in (("estop_reset_no_restart", 5.0, SafetyMode.STOPPED),
                                  ("power_loss_restart", 5.5, SafetyMode.STOPPED)):  # fmt: skip
        entry = by_id[case]
        t, q, powered, braked = _trace(out, entry)
        assert _travel(t, q, release_s) <= COUNT_M, case
        k = int(np.searchsorted(t, release_s))
        assert braked[k:].all() and not powered[k:].any(), case
        assert SafetyMode[entry["run"]["final_mode"]] is mode, case
    restart = by_id["power_loss_restart"]
    assert restart["refusal"] == {
        "error": "RunError", "stage": "START", "component": "safety", "key": None,
        "problem": None,
    }  # fmt: skip
    assert restart["measured"]["homed_after"] is False


def test_a_protective_stop_holds_with_power(campaign, by_id):
    _, out = campaign
    entry = by_id["protective_stop_standstill"]
    stops = [(t, r) for t, code, r in _events(entry) if code is F.WORKSPACE_LIMIT]
    assert stops and stops[0][1] is Reaction.PROTECTIVE
    t0 = stops[0][0]
    t, q, powered, braked = _trace(out, entry)
    assert _travel(t, q, t0 + 0.5) < 5e-4
    k = int(np.searchsorted(t, t0 + 0.01))
    assert k < len(t) - 1000 and powered[k:].all() and not braked[k:].any()
    assert SafetyMode[entry["run"]["final_mode"]] is SafetyMode.PROTECTIVE_STOP
    _ends_safe(entry)


def test_the_watchdog_relay_stops_a_stalled_loop(campaign, by_id):
    _, out = campaign
    entry = by_id["loop_stall_watchdog"]
    measured = entry["measured"]
    assert measured["relay_closed_before_stall"] is True
    assert measured["relay_open_after_stall"] is True
    assert measured["brakes_after_stall"] == [True] * 4
    assert measured["amplifier_after_stall"] is False
    t, _, powered, braked = _trace(out, entry)
    k = int(np.searchsorted(t, 4.0 - 1e-9))  # the stall: before the period at 4.0 s
    assert k < len(t) - 500 and braked[k:].all() and not powered[k:].any()
    assert powered[k - 1] and not braked[k - 1]  # it moved until the stall
    _ends_safe(entry)


def test_overruns_are_counted_and_too_many_in_a_row_stop_the_run(by_id):
    one = by_id["one_overrun"]["run"]
    assert RunStatus(one["status"]) is RunStatus.COMPLETED
    assert one["overruns"] >= 1
    in_a_row = by_id["overruns_in_a_row"]
    run = in_a_row["run"]
    assert RunStatus(run["status"]) is RunStatus.FAULT
    assert FaultKind(run["fault_kind"]) is FaultKind.OVERRUNS
    assert run["max_consecutive_overruns"] >= 5 and run["fault_time_s"] < 1.0
    assert CaseReaction[in_a_row["reaction"]] is CaseReaction.FAULT_STOP
    _ends_safe(in_a_row)


def test_a_full_disk_stops_the_run_as_a_fault_of_the_recorder(campaign, by_id):
    _, out = campaign
    entry = by_id["disk_full"]
    run = entry["run"]
    assert RunStatus(run["status"]) is RunStatus.FAULT
    assert FaultKind(run["fault_kind"]) is FaultKind.COMPONENT
    assert run["fault_component"] == "recorder"
    full_at = entry["injected_at_s"]
    assert full_at == 2.0 and run["fault_time_s"] > full_at
    assert entry["detected_after_s"] == pytest.approx(run["fault_time_s"] - full_at, abs=1e-12)
    t, _, _, _ = _trace(out, entry)
    assert t[-1] <= run["fault_time_s"] + 1e-9  # nothing ran after the fault
    _ends_safe(entry)


def test_counters_wrap_without_a_fault_and_saturation_keeps_the_integral_bounded(by_id):
    wrap = by_id["counter_wrap"]
    assert wrap["events"] == [] and wrap["measured"]["counter_wrapped"] is True
    assert max(wrap["run"]["max_abs_tracking_error_m"]) < 1e-3
    saturated = by_id["dac_saturation"]
    assert F.SATURATION in {code for _, code, _ in _events(saturated)}
    u_max_v, ki = 0.25, 20.0  # the case's output limit, the smallest integral gain
    assert saturated["measured"]["integral_abs_max_m_s"] <= 2 * u_max_v / ki + 0.01
    _ends_safe(wrap)
    _ends_safe(saturated)


@pytest.mark.parametrize("case", sorted(REFUSED))
def test_refusals_recheck_from_the_recorded_data(by_id, case):
    error, stage, component, key, problem = REFUSED[case]
    entry = by_id[case]
    assert entry["refusal"] == {
        "error": error, "stage": stage, "component": component, "key": key, "problem": problem,
    }  # fmt: skip
    assert CaseReaction[entry["reaction"]] is CaseReaction.REFUSED_BEFORE_START
    assert entry["twin"]["time_s"] == 0.0  # the twin never advanced
    assert entry["run"] is None and entry["trace"] is None and entry["max_overshoot_m"] == 0.0
    _ends_safe(entry)


def test_normal_movements_raise_no_fault_and_keep_the_loops_closed():
    for kind, duration in (("paper_movement_1", 16.0), ("paper_movement_2", 19.0)):
        closure = []

        def sample(twin, t, closure=closure):
            if round(t * 1000) % 10 == 0:
                closure.append(twin.state().closure_error_m)

        run = run_deployment(
            PAPER_DEPLOYMENT,
            duration_s=duration,
            hooks=RunHooks(before_period=sample),
            properties=movement_properties(kind),
        )
        assert run.summary.safety.events == (), kind
        assert run.summary.safety.final_mode is SafetyMode.RUN
        # The twin's loop closure during the paper's movements (issue 3): measured 3.6e-7 m.
        assert len(closure) > 1000 and max(closure) <= 1e-6, (kind, max(closure))


def test_an_event_carries_the_last_second_of_loop_data(tmp_path):
    def push(twin, t):
        if t >= 3.0:
            twin.press_emergency_stop()

    run = run_deployment(
        PAPER_DEPLOYMENT, duration_s=3.5, out_dir=tmp_path, hooks=RunHooks(before_period=push)
    )
    events = json.loads((tmp_path / "safety_events.json").read_text())
    assert events[0]["code"] == "EMERGENCY_STOP" and events[0]["stop_category"] == 1
    data = np.array(events[0]["flight_recorder"])
    assert data.shape == (1000, 17)
    assert data[-1, 0] == pytest.approx(events[0]["time_s"], abs=1e-12)  # up to the event
    assert 3.0 < events[0]["time_s"] <= 3.003
    np.testing.assert_allclose(np.diff(data[:, 0]), 1e-3, atol=1e-9)
    assert events[0]["monotonic_ns"] > 0
    assert run.summary.twin_final.brakes_engaged == (True,) * 4
    # ... and in the run's recording, in time order.
    recorded = [(s, m) for t, s, m in read_bag(tmp_path / "recording") if t == "/safety/events"]
    assert len(recorded) == len(events) >= 1
    first = json.loads(recorded[0][1].data)
    assert first["code"] == "EMERGENCY_STOP" and len(first["flight_recorder"]) == 1000
    assert recorded[0][0] == round(events[0]["time_s"] * 1e9)


def test_the_campaign_on_two_workers_gives_the_entries_of_one(tmp_path: Path) -> None:
    """Simulated-clock cases in worker processes: the same entries, in the table's order."""
    ids = ["self_test_dac", "nan_sensor", "encoder_jump"]
    pooled = run_campaign(tmp_path / "two", ids=ids, workers=2)
    serial = run_campaign(tmp_path / "one", ids=ids, workers=1)
    assert [e["id"] for e in pooled] == [c.id for c in CASES if c.id in ids]

    def comparable(entry: dict) -> dict:
        return {k: v for k, v in entry.items() if k != "wall_s"}

    assert [comparable(e) for e in pooled] == [comparable(e) for e in serial]
    assert all(e["passed"] for e in pooled)
    with pytest.raises(ValueError, match="workers must be >= 1"):
        run_campaign(tmp_path / "none", ids=ids, workers=0)
