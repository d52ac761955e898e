"""The patient's safety cases of the fault-injection campaign (docs/safety.md).

The fast patient cases run once (a module fixture, two workers); each is re-checked
from what it recorded: the events, the harness's trace of the true joints and the
case's patient trace (the measured wrench, the admittance's ``compliant``, the
``hold`` and ``blocked`` of ``PatientSafety``, the twin's true leg angles).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from rehabpm.components.patient_safety import PatientSafety
from rehabpm.components.safety_events import FaultCode, Reaction, SafetyMode
from rehabpm.experiments.faults import CASES, run_campaign, run_case
from rehabpm.patient.loop import LegModel
from rehabpm.patient.model import Patient
from rehabpm.recording.reader import read_bag
from rehabpm.robot import Robot
from rehabpm.rt import Clock, OutputPort, PortSpec
from rehabpm.rt.ports import LatestConnection

PATIENT_CASES = [
    "patient_force_limit", "reverse_on_load", "spasm_compliant_stop", "range_of_motion",
    "patient_stop_button", "force_sensor_silent", "force_sensor_saturated",
    "force_sensor_frozen", "reference_unreachable", "leg_unreachable", "pose_estimate_lost",
    "force_sensor_drift",
]  # fmt: skip
FAST = [c.id for c in CASES if c.id in PATIENT_CASES and c.fast]


@pytest.fixture(scope="module")
def patient_campaign(tmp_path_factory):
    out = tmp_path_factory.mktemp("patient_faults")
    entries = run_campaign(out, ids=FAST, workers=2)
    return {e["id"]: e for e in entries}, out


def _trace(out, entry):
    return np.load(out / entry["measured"]["patient_trace"])


def _events(entry):
    return [(e["time_s"], FaultCode[e["code"]], Reaction[e["reaction"]]) for e in entry["events"]]


def _held_still_with_power(out, entry, from_s: float, max_travel_m: float) -> None:
    data = np.load(out / entry["trace"])
    t, q = data["time_s"], data["q_true_m"]
    k = int(np.searchsorted(t, from_s))
    assert k < len(t) - 500
    assert data["powered"][k:].all() and not data["braked"][k:].any()
    assert float(np.max(np.abs(q[k + 100 :] - q[k + 100]))) <= max_travel_m


def test_every_patient_case_is_in_the_table_and_the_fast_ones_pass(patient_campaign):
    entries, _ = patient_campaign
    assert set(PATIENT_CASES) <= {c.id for c in CASES}
    assert set(FAST) == {
        "patient_force_limit", "reverse_on_load", "spasm_compliant_stop", "range_of_motion",
        "patient_stop_button", "force_sensor_silent", "force_sensor_saturated",
        "force_sensor_frozen", "reference_unreachable", "leg_unreachable",
        "pose_estimate_lost",
    }  # fmt: skip
    failed = {i: e["measured"] for i, e in entries.items() if not e["passed"]}
    assert not failed, failed
    for entry in entries.values():  # every run ends safe: brakes on, 0 V
        assert entry["final_brakes_engaged"] and max(map(abs, entry["final_dac_volts"])) == 0.0


def test_a_push_past_the_limit_is_compliant_at_once_then_held(patient_campaign):
    entries, out = patient_campaign
    entry = entries["patient_force_limit"]
    data = _trace(out, entry)
    t, force = data["time_s"], np.linalg.norm(data["wrench_f"][:, :3], axis=1)
    over = float(t[np.argmax(force > 200.0)])
    compliant = float(t[np.argmax(data["compliant"])])
    assert 0.0 <= compliant - over <= 0.002
    (t_event, code, reaction), *rest = _events(entry)
    assert (code, reaction) == (FaultCode.PATIENT_FORCE_LIMIT, Reaction.PROTECTIVE) and not rest
    assert t_event - over == pytest.approx(0.5, abs=0.002)  # compliant_time_s
    assert force.max() <= 1.10 * 200.0  # measured 214 N
    assert force.max() > 200.0
    _held_still_with_power(out, entry, t_event + 0.01, 1e-3)
    assert entry["run"]["final_mode"] == SafetyMode.PROTECTIVE_STOP.name


def test_a_patient_resisting_the_flexion_reverses_it_without_a_stop(patient_campaign):
    entries, out = patient_campaign
    entry = entries["reverse_on_load"]
    assert entry["events"] == [] and entry["run"]["final_mode"] == SafetyMode.RUN.name
    assert entry["measured"]["reversals"] >= 1
    # 3.775 s before issue 25: the fitted range now starts 5 mm inside the strokes (53 deg)
    assert entry["measured"]["first_reversal_s"] == pytest.approx(3.885, abs=0.05)
    force = np.linalg.norm(_trace(out, entry)["wrench_f"][:, :3], axis=1)
    assert 30.0 < force.max() <= 150.0  # measured 34 N


def test_a_spasm_is_yielded_to_then_held(patient_campaign):
    entries, out = patient_campaign
    entry = entries["spasm_compliant_stop"]
    data = _trace(out, entry)
    t = data["time_s"]
    compliant = float(t[np.argmax(data["compliant"])])
    (t_event, code, reaction), *rest = _events(entry)
    assert (code, reaction) == (FaultCode.SPASM, Reaction.PROTECTIVE) and not rest
    assert compliant < t_event <= compliant + 0.502
    force = np.linalg.norm(data["wrench_f"][:, :3], axis=1)
    assert force.max() <= 1.10 * 150.0  # measured 45 N
    # Yielding: the 50 ms means of |F| fall after compliance (measured -17 N).
    n = 50
    m = t.size // n * n
    tb, fb = t[:m:n], force[:m].reshape(-1, n).mean(axis=1)
    k0, k1 = int(np.searchsorted(tb, compliant)), int(np.searchsorted(tb, t_event))
    assert fb[k0 : k1 + 1].max() - max(fb[k0 - 1], fb[k0]) <= 20.0
    _held_still_with_power(out, entry, t_event + 0.01, 1e-3)


def test_the_post_surgery_knee_is_blocked_before_its_limit(patient_campaign):
    entries, out = patient_campaign
    entry = entries["range_of_motion"]
    data = _trace(out, entry)
    knee_max_deg = math.degrees(float(data["leg_angles_true"][:, 1].max()))
    assert knee_max_deg <= 60.0 + 2.0  # measured 54.9 deg: stopped at the 5 deg margin
    assert knee_max_deg > 50.0
    assert np.any(data["blocked"] != 0.0)
    codes = {code for _, code, _ in _events(entry)}
    assert FaultCode.RANGE_OF_MOTION not in codes  # never beyond the 2 deg tolerance
    assert max((r for _, _, r in _events(entry)), default=Reaction.NONE) <= Reaction.PROTECTIVE


@pytest.mark.parametrize(
    ("case", "code", "max_detect_s"),
    [
        ("patient_stop_button", FaultCode.PATIENT_STOP, 0.002),
        ("force_sensor_silent", FaultCode.FORCE_SENSOR, 0.027),  # measured 26 ms
        ("force_sensor_saturated", FaultCode.FORCE_SENSOR, 0.007),  # measured 5 ms
    ],
)
def test_stops_of_category_1_end_braked_at_0_v(patient_campaign, case, code, max_detect_s):
    entries, out = patient_campaign
    entry = entries[case]
    at = entry["injected_at_s"]
    first = next(e for e in _events(entry) if e[1] is code)
    assert 0.0 <= first[0] - at <= max_detect_s and first[2] is Reaction.CONTROLLED
    assert max(r for _, _, r in _events(entry)) is Reaction.CONTROLLED
    data = np.load(out / entry["trace"])
    t, q = data["time_s"], data["q_true_m"]
    k = int(np.searchsorted(t, first[0]))
    assert float(np.max(np.abs(q[k:] - q[k]))) <= 0.005
    end = int(np.searchsorted(t, first[0] + 0.31))
    assert data["braked"][end:].all() and not data["powered"][end:].any()
    assert entry["run"]["final_mode"] == SafetyMode.STOPPED.name
    assert entry["twin"]["brakes_engaged"] == [True] * 4
    assert max(map(abs, entry["final_dac_volts"])) == 0.0


def test_a_frozen_force_sensor_is_found_while_moving(patient_campaign):
    # ForceSensing compares the sensor's own samples (FROZEN after 20 repeats at 200 Hz).
    entries, _ = patient_campaign
    entry = entries["force_sensor_frozen"]
    assert entry["passed"]
    assert 0.100 <= entry["detected_after_s"] <= 0.112
    assert [(c, r) for _, c, r in _events(entry)] == [(FaultCode.FORCE_SENSOR, Reaction.CONTROLLED)]


def test_a_drifting_force_sensor_is_found_at_rest(tmp_path):
    # At rest judged on the pose's speed filtered over 0.2 s (rest_filter_s).
    case = next(c for c in CASES if c.id == "force_sensor_drift")
    entry = run_case(case, tmp_path / case.id)
    assert entry["passed"]
    assert entry["detected_after_s"] <= 5.0


class _FlatLeg:
    """A leg whose angles stay mid-range whatever the pose (only the force checks act)."""

    min_rad = (-1.0, 0.0, -1.0, -1.0)
    max_rad = (1.0, 2.0, 1.0, 1.0)

    def angles(self, pose):
        return [0.0, 1.0, 0.0, 0.0]


def test_a_steady_assisting_push_is_no_spasm_when_the_platform_comes_to_rest():
    # Moving along +x at 50 mm/s with a 60 N push along the motion (assisting: its opposing
    # part is -60 N), then at rest (the opposing force is the norm, +60 N). Before the
    # fix the switch read as a rise of 120 N in 50 ms (2400 N/s): a SPASM.
    clock = Clock(1e-3)
    safety = PatientSafety("patient", {})
    sources = {}
    for name in ("wrench_f", "force_status", "pose"):
        port = safety.input_ports[name]
        spec = port.spec
        sources[name] = OutputPort(PortSpec(spec.name, spec.shape, spec.dtype, spec.unit), "t")
        port.connection = LatestConnection(sources[name])
    resources = {"clock": clock, "robot": Robot.paper(), "leg_model": _FlatLeg()}
    assert safety.configure(resources), safety.error_reason
    assert safety.start()
    rng = np.random.default_rng(3)
    x = 0.0
    for k in range(1, 3001):
        clock.now_s = k * 1e-3
        if 1000 <= k < 1500:
            x += 0.05e-3
        push = 60.0 * min(k / 1000.0, 1.0)  # 60 N/s: no spasm's rise (100 N/s)
        sources["wrench_f"].write([push + rng.normal(0.0, 0.5), 0.0, rng.normal(0.0, 0.5),
                                   0.0, 0.0, 0.0])  # fmt: skip
        sources["force_status"].write([0.0])
        sources["pose"].write([x, 0.7, 0.0, 0.0])
        safety.update()
    assert FaultCode.SPASM not in safety.fault_messages
    assert safety.output("compliant").value[0] == 0.0
    # A rise at rest is still one: 60 N more within 20 ms, compliant at once, SPASM 0.5 s on.
    for k in range(3001, 3601):
        clock.now_s = k * 1e-3
        push = 60.0 + min(k - 3000, 20) * 3.0
        sources["wrench_f"].write([push + rng.normal(0.0, 0.5), 0.0, rng.normal(0.0, 0.5),
                                   0.0, 0.0, 0.0])  # fmt: skip
        sources["force_status"].write([0.0])
        sources["pose"].write([x, 0.7, 0.0, 0.0])
        safety.update()
        if k == 3050:
            assert safety.output("compliant").value[0] == 1.0
    assert FaultCode.SPASM in safety.fault_messages


# -- no exercise ends in a component's exception (issue 25) ------------------------ #


def _run_files(out, entry):
    """The case's run folder: its summary.json and its recording's safety events."""
    run = out / entry["id"] / "run"
    summary = json.loads((run / "summary.json").read_text())
    recorded = [json.loads(message.data)["code"]
                for topic, _, message in read_bag(run / "recording")
                if topic == "/safety/events"]  # fmt: skip
    return summary, recorded


def test_a_reference_the_ik_refuses_is_a_protective_stop_not_an_exception(patient_campaign):
    entries, out = patient_campaign
    entry = entries["reference_unreachable"]
    (t_event, code, reaction), *rest = _events(entry)
    assert (code, reaction) == (FaultCode.REFERENCE_UNREACHABLE, Reaction.PROTECTIVE)
    assert not rest
    # The nominal reference leaves the reach at unreachable_from_s (the case computes it
    # from the reference's own generator and the batch IK, not from the loop).
    assert 0.0 <= t_event - entry["measured"]["unreachable_from_s"] <= 0.002
    assert "SPHERICAL_LIMIT" in entry["measured"]["message"]
    _held_still_with_power(out, entry, t_event + 0.01, 1e-3)
    summary, recorded = _run_files(out, entry)
    assert summary["status"] == "completed" and summary["fault_component"] is None
    assert set(summary["component_states"].values()) == {"Stopped"}
    assert recorded == ["REFERENCE_UNREACHABLE"]


def test_a_leg_pushed_out_of_reach_is_named_and_no_component_raises(patient_campaign):
    # The run ended in "knee: LegUnreachableError" (run status "fault").
    entries, out = patient_campaign
    entry = entries["leg_unreachable"]
    events = _events(entry)
    codes = [c for _, c, _ in events]
    assert codes[0] is FaultCode.PATIENT_STOP and FaultCode.LEG_UNREACHABLE in codes
    t_lost = next(t for t, c, _ in events if c is FaultCode.LEG_UNREACHABLE)
    summary, recorded = _run_files(out, entry)
    assert summary["status"] == "completed" and summary["fault_component"] is None
    assert "Exception" not in summary["component_states"].values()
    assert "LEG_UNREACHABLE" in [e["code"] for e in summary["safety"]["events"]]
    assert "LEG_UNREACHABLE" in recorded
    # The measured pose at the event is out of the leg model's reach (checked here with
    # the leg model itself), and the true knee was pushed straight.
    data = _trace(out, entry)
    k = int(np.searchsorted(data["time_s"], t_lost))
    leg = LegModel.default(Patient.load(out / entry["id"] / "patient_healthy_adult.toml"),
                           Robot.load("upv_lab_config1"))  # fmt: skip
    with pytest.raises(ValueError, match="from the hip"):
        leg.angles(data["pose"][k].tolist())
    assert math.degrees(float(data["leg_angles_true"][:, 1].min())) < 5.0
    assert entry["final_brakes_engaged"] and max(map(abs, entry["final_dac_volts"])) == 0.0


def test_a_pose_estimate_that_cannot_converge_is_named_and_stops(patient_campaign):
    entries, out = patient_campaign
    entry = entries["pose_estimate_lost"]
    at = entry["injected_at_s"]
    seen = {c: t for t, c, _ in reversed(_events(entry))}
    assert 0.0 <= seen[FaultCode.ESTIMATE_NOT_FINITE] - at <= 0.002
    assert 0.0 <= seen[FaultCode.ENCODER_JUMP] - at <= 0.002
    assert "did not converge" in entry["measured"]["message"]
    summary, recorded = _run_files(out, entry)
    assert summary["status"] == "completed" and summary["fault_component"] is None
    assert {"ENCODER_JUMP", "ESTIMATE_NOT_FINITE"} <= set(recorded)
    data = np.load(out / entry["trace"])
    t, q = data["time_s"], data["q_true_m"]
    k = int(np.searchsorted(t, seen[FaultCode.ESTIMATE_NOT_FINITE]))
    assert float(np.max(np.abs(q[k:] - q[k]))) <= 0.005
    assert data["braked"][k + 2 :].all() and not data["powered"][k + 2 :].any()
