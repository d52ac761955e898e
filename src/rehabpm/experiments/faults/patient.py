"""The patient's safety cases: an exercise on the twin with a patient's leg strapped on.

Each case runs :func:`~rehabpm.exercises.run_exercise` on the lab's configuration 1
(:data:`ROBOT`: every exercise is feasible there) through the interaction
deployment, with a :class:`~.harness.Probe` that injects at chosen times and
follows, at every period, the true joints (the harness's trace) and what the
patient's safety acts on (:class:`PatientTrace`, ``<id>/patient_trace.npz``):
the measured wrench ``wrench_f`` (``{f}``), the admittance's ``compliant``,
``PatientSafety``'s ``hold`` and ``blocked``, the measured pose and the twin's
true leg angles. Verdicts come from typed data (the events' ``FaultCode`` and
``Reaction``, the final ``SafetyMode``, brakes, the DAC) and these numbers.

docs/safety.md, "The patient's safety", lists the cases and what they measured.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np

from rehabpm.components.exercise_reference import ExerciseReference
from rehabpm.components.safety_events import FaultCode, Reaction, SafetyMode
from rehabpm.exercises import prepare_exercise, run_exercise
from rehabpm.experiments.faults.harness import (
    PROTECTIVE,
    Action,
    Outcome,
    Probe,
    at_zero,
    ended_in,
    event_lines,
    final_state,
    first_event,
    injected_outcome,
)
from rehabpm.kinematics import Status, inverse
from rehabpm.paths import PATIENTS
from rehabpm.run import RunHooks
from rehabpm.twin import Twin

__all__ = [
    "CATEGORY_1",
    "EXERCISE",
    "PATIENT_TRACE_FILE",
    "ROBOT",
    "PatientTrace",
    "force_sensor",
    "leg_unreachable",
    "patient_force_limit",
    "patient_stop_button",
    "pose_estimate_lost",
    "range_of_motion",
    "reference_unreachable",
    "reverse_on_load",
    "spasm_compliant_stop",
]

ROBOT = "upv_lab_config1"
EXERCISE = "knee_flexion_extension"
PATIENT_TRACE_FILE = "patient_trace.npz"
CATEGORY_1 = frozenset({Reaction.CONTROLLED})
"""Exactly category 1: a controlled stop, not worse."""
OVER_LIMIT = 1.10
"""The interaction force may pass its limit by 10 % at most (the check's reaction time)."""
BAND_S = 0.05
"""Force means over 50 ms: the platform's vibration at the loop's rate averages out."""
INJECT_AT_S = 4.0
"""Sensor faults and the stop button: during the first flexion (motion from 2 s)."""


class PatientTrace:
    """What the patient's safety acts on, at every period (``before_period``).

    Arrays after the run: ``time_s`` (n,), ``wrench_f`` (n, 6) N and N m in ``{f}``,
    ``compliant`` (n,) bool (the admittance's latch), ``hold`` (n,) bool and
    ``blocked`` (n, 4) of ``PatientSafety``, ``pose`` (n, 4) the measured pose in
    ``{f}`` (m, m, rad, rad), ``leg_angles_true`` (n, 4) rad (the twin's truth).
    """

    def __init__(self) -> None:
        self._rows: list[list[float]] = []
        self._truth = np.zeros(10)
        self._ports = None
        self._admittance = None

    def __call__(self, twin: Twin, t: float, probe: Probe) -> None:
        if probe.graph is None:
            return
        if self._ports is None:
            by_name = {c.name: c for c in probe.graph.order}
            self._admittance = by_name["admittance"]
            safety = by_name["patient_safety"].output_ports
            self._ports = (
                by_name["force"].output_ports["wrench_f"],
                safety["hold"],
                safety["blocked"],
                by_name["pose"].output_ports["pose"],
            )
        wrench, hold, blocked, pose = self._ports
        twin.patient_truth(self._truth)
        self._rows.append([
            t, *wrench.value.tolist(), 1.0 if self._admittance.compliant else 0.0,
            float(hold.value[0]), *blocked.value.tolist(), *pose.value.tolist(),
            *self._truth[:4].tolist(),
        ])  # fmt: skip

    def arrays(self) -> dict[str, np.ndarray]:
        a = np.array(self._rows, dtype=float).reshape(-1, 21)
        return {
            "time_s": a[:, 0], "wrench_f": a[:, 1:7], "compliant": a[:, 7] > 0.5,
            "hold": a[:, 8] > 0.5, "blocked": a[:, 9:13], "pose": a[:, 13:17],
            "leg_angles_true": a[:, 17:21],
        }  # fmt: skip


# --------------------------------------------------------------------------- #
# Running an exercise with a probe
# --------------------------------------------------------------------------- #


def _patient_file(folder: Path, base: str, torque_profile: list[list[float]]) -> Path:
    """``base`` (a preset of ``patients/``) with a voluntary knee-extension torque profile
    (``[[t_s, N m], ...]``; negative: flexion), written into ``folder``."""
    text = (PATIENTS / base).read_text()
    rows = ", ".join(f"[{t:g}, {m:g}]" for t, m in torque_profile)
    path = folder / f"patient_{Path(base).stem}.toml"
    path.write_text(f"{text}\n[voluntary]\nknee_extension_torque_nm = [{rows}]\n")
    return path


def _exercise(
    folder: Path,
    patient: Path | str,
    *,
    mode: str,
    duration_s: float,
    injections: list[tuple[float, Action]] = (),
    parameters: dict | None = None,
    properties: dict | None = None,
):
    """Run :data:`EXERCISE` with ``patient`` on a twin of :data:`ROBOT` with a probe;
    ``(exercise run, probe, twin, trace arrays)``. The recording is in ``folder/run``."""
    leg, plan, _ = prepare_exercise(EXERCISE, patient, robot=ROBOT, mode=mode,
                                    parameters=parameters)  # fmt: skip
    twin = Twin(leg.robot, seed=0, patient=leg.patient, seat=leg.seat, placement=leg.placement)
    twin.reset(plan.reference_path[0])
    trace = PatientTrace()
    probe = Probe(injections, trace)
    result = run_exercise(
        EXERCISE, patient, robot=ROBOT, mode=mode, parameters=parameters,
        duration_s=duration_s, out_dir=folder / "run", properties=properties, report=False,
        hooks=RunHooks(twin=twin, before_period=probe, on_graph=probe.on_graph),
    )  # fmt: skip
    arrays = trace.arrays()
    np.savez_compressed(folder / PATIENT_TRACE_FILE, **arrays)
    return result, probe, twin, arrays


def _band_force(arrays: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """``(times, |F| means)`` over consecutive :data:`BAND_S` windows."""
    t, f = arrays["time_s"], np.linalg.norm(arrays["wrench_f"][:, :3], axis=1)
    n = max(1, round(BAND_S / float(np.median(np.diff(t)))))
    m = t.size // n * n
    return t[:m].reshape(-1, n)[:, 0], f[:m].reshape(-1, n).mean(axis=1)


def _first_time(t: np.ndarray, mask: np.ndarray) -> float | None:
    return float(t[int(np.argmax(mask))]) if mask.any() else None


def _run_outcome(result, probe: Probe, twin: Twin, *, since_s: float) -> Outcome:
    """An outcome with no injection to detect: the worst reaction of the run, the events,
    the final state; ``passed`` False until the case judges it."""
    summary = result.run.summary
    events = summary.safety.events
    brakes, dac, end = final_state(twin)
    mode = summary.safety.final_mode
    return Outcome(
        since_s, None, max((e.reaction for e in events), default=Reaction.NONE), 0.0, brakes,
        dac, False,
        {"events": event_lines(events), "final_mode": None if mode is None else mode.name,
         "status": summary.status.value},
        summary=summary, probe=probe, twin=end,
    )  # fmt: skip


def _common(out: Outcome, result, arrays: dict[str, np.ndarray], folder: Path) -> None:
    """What every patient case records beside the harness's verdict."""
    force = np.linalg.norm(arrays["wrench_f"][:, :3], axis=1)
    knee = arrays["leg_angles_true"][:, 1]
    out.measured.update(
        force_peak_n=float(force.max()),
        knee_true_deg=[math.degrees(float(knee.min())), math.degrees(float(knee.max()))],
        reversals=int(result.metrics.get("reversals", 0)),
        compliant_at_s=_first_time(arrays["time_s"], arrays["compliant"]),
        patient_trace=f"{folder.name}/{PATIENT_TRACE_FILE}",
        force_limit_n=result.plan.limits.force_n,
    )


def _protective_case(
    folder: Path,
    result,
    probe: Probe,
    twin: Twin,
    arrays: dict[str, np.ndarray],
    *,
    code: FaultCode,
    onset_s: float | None,
    max_detect_s: float,
    max_hold_travel_m: float = 1e-3,
) -> Outcome:
    """A patient check's sequence from ``onset_s`` (what tripped it): compliant within
    2 ms, then ``code`` (protective) within ``max_detect_s``, a hold with power on until the
    end (brakes off) that moves < ``max_hold_travel_m`` from 0.1 s after the event, the
    force never above 110 % of the mode's limit, and nothing worse than protective."""
    at = onset_s if onset_s is not None else 0.0
    out = injected_outcome(
        result.run, probe, twin, injected_at=at, expect={code}, reaction_ok=PROTECTIVE,
        max_detect_s=max_detect_s, max_overshoot_m=0.02, brakes_on=False,
    )  # fmt: skip
    _common(out, result, arrays, folder)
    events = result.run.summary.safety.events
    event = first_event(events, {code})
    limit = result.plan.limits.force_n
    compliant_at = out.measured["compliant_at_s"]
    compliant_delay = None if compliant_at is None or onset_s is None else compliant_at - at
    hold_travel = None if event is None else probe.travel(event.time_s + 0.1)
    out.measured.update(compliant_after_s=compliant_delay, hold_travel_m=hold_travel)
    out.limits.update(
        max_compliant_after_s=0.002, max_force_n=OVER_LIMIT * limit,
        max_hold_travel_m=max_hold_travel_m, final_mode=SafetyMode.PROTECTIVE_STOP.name,
    )  # fmt: skip
    out.passed = bool(
        out.passed
        and onset_s is not None
        and compliant_delay is not None
        and 0.0 <= compliant_delay <= 0.002
        and event is not None
        and compliant_at <= event.time_s
        and out.measured["force_peak_n"] <= OVER_LIMIT * limit
        and hold_travel <= max_hold_travel_m
        and ended_in(out, SafetyMode.PROTECTIVE_STOP)
    )
    return out


# --------------------------------------------------------------------------- #
# The cases
# --------------------------------------------------------------------------- #

PUSH_NM = [[0.0, 0.0], [3.0, 0.0], [5.0, 24.0], [8.0, 38.0], [9.0, 38.0], [10.0, 0.0]]
"""The healthy adult's knee-extension push in the active mode: to the end of the knee range
by 5 s, then slowly harder against it (about 5.4 N per N m at its 53 deg end) up to
38 N m, held 1 s. (The pre-motion check takes 38 N m there: limb 4 needs about 560 N, under
80 % of the monitor's 800 N.)"""


def patient_force_limit(folder: Path) -> Outcome:
    """Active mode; a push that ramps past the mode's 200 N: compliant at once, then a
    protective hold (``PATIENT_FORCE_LIMIT`` after ``compliant_time_s``)."""
    patient = _patient_file(folder, "healthy_adult.toml", PUSH_NM)
    result, probe, twin, arrays = _exercise(folder, patient, mode="active", duration_s=10.5)
    limit = result.plan.limits.force_n
    force = np.linalg.norm(arrays["wrench_f"][:, :3], axis=1)
    onset = _first_time(arrays["time_s"], force > limit)
    return _protective_case(
        folder, result, probe, twin, arrays, code=FaultCode.PATIENT_FORCE_LIMIT,
        onset_s=onset, max_detect_s=0.5 + 0.002,
    )  # fmt: skip


RESIST_NM = [[0.0, 0.0], [3.0, 0.0], [4.0, 6.0], [4.5, 0.0]]
"""The healthy adult resisting the first flexion with an extension effort rising to 6 N m
at 4 s (reversed at 4.6 N m, about 30 N along the path), relaxed by 4.5 s."""
REVERSE_FORCE_N = 30.0
"""Reverse on load's setting in this case (the catalogue's default is 60 N; see
docs/safety.md: with the twin's force fluctuation the spasm check, at 40 N, trips first)."""


def reverse_on_load(folder: Path) -> Outcome:
    """Passive CPM; the patient resists the flexion: the reference reverses, no stop."""
    patient = _patient_file(folder, "healthy_adult.toml", RESIST_NM)
    result, probe, twin, arrays = _exercise(
        folder, patient, mode="passive", duration_s=8.0,
        parameters={"reverse_force_n": REVERSE_FORCE_N},
    )  # fmt: skip
    graph = {c.name: c for c in result.run.graph.order}
    reference = graph["reference"]
    reversals = int(reference.reversals)
    first = reference.reversal_times_s[0] if reversals else None
    events = result.run.summary.safety.events
    limit = result.plan.limits.force_n
    out = _run_outcome(result, probe, twin, since_s=RESIST_NM[1][0])
    _common(out, result, arrays, folder)
    out.detected_after_s = None if first is None else first - RESIST_NM[1][0]
    out.measured.update(reversals=reversals, first_reversal_s=first)
    out.limits = {
        "min_reversals": 1, "max_force_n": limit, "events": [],
        "reverse_force_n": REVERSE_FORCE_N, "final_mode": SafetyMode.RUN.name,
    }  # fmt: skip
    out.passed = bool(
        reversals >= 1
        and not events
        and out.measured["force_peak_n"] <= limit
        and ended_in(out, SafetyMode.RUN)
        and out.final_brakes_engaged
    )
    return out


YIELD_RISE_N = 20.0
"""After compliance, the 50 ms means of |F| may rise at most this above their value at
compliance (a robot that stiffened against the spasm would load the leg further)."""


def spasm_compliant_stop(folder: Path) -> Outcome:
    """The spastic knee flexed passively at 0.4 /s (about 15 deg/s, over the catch's
    5 deg/s): ``SPASM``, compliant first, then a protective hold; the platform yields."""
    result, probe, twin, arrays = _exercise(
        folder, PATIENTS / "spastic_knee.toml", mode="passive", duration_s=8.0,
        properties={"reference": {"speed_per_s": 0.4}},
    )  # fmt: skip
    compliant_at = _first_time(arrays["time_s"], arrays["compliant"])
    out = _protective_case(
        folder, result, probe, twin, arrays, code=FaultCode.SPASM, onset_s=compliant_at,
        max_detect_s=0.5 + 0.002,
    )  # fmt: skip
    event = first_event(result.run.summary.safety.events, {FaultCode.SPASM})
    rise = None
    if compliant_at is not None and event is not None:
        tb, fb = _band_force(arrays)
        k0 = int(np.searchsorted(tb, compliant_at))
        k1 = int(np.searchsorted(tb, event.time_s))
        if k0 > 0:
            at_compliance = max(fb[k0 - 1], fb[k0])
            rise = float(fb[k0 : k1 + 1].max() - at_compliance)
    out.measured["force_rise_after_compliance_n"] = rise
    out.limits["max_force_rise_after_compliance_n"] = YIELD_RISE_N
    out.passed = bool(out.passed and rise is not None and rise <= YIELD_RISE_N)
    return out


FLEX_NM = [[0.0, 0.0], [3.0, 0.0], [4.0, -4.0]]
"""The post-surgery knee (0-60 deg) flexing with 4 N m from 4 s to the end."""
ROM_TOLERANCE_DEG = 2.0
WIDER_BOX_M = 0.02
"""The injection: the admittance's box set this much wider in x and z than the exercise's
knee range (which itself stops 6 deg inside the patient's range: the box alone would keep
the knee from the limit)."""


def range_of_motion(folder: Path) -> Outcome:
    """Active mode, the admittance's box set wider than the knee range (a setting wider
    than the plan); the post-surgery knee pushed into flexion: blocked at its 60 deg, the
    true knee never beyond it by 2 deg; ``RANGE_OF_MOTION`` only beyond that tolerance."""
    patient = _patient_file(folder, "post_surgery_knee.toml", FLEX_NM)
    _, plan, _ = prepare_exercise(EXERCISE, patient, robot=ROBOT, mode="active")
    wider = np.array([WIDER_BOX_M, WIDER_BOX_M, 0.0, 0.0])
    box = {"pose_min": (plan.box[0] - wider).tolist(), "pose_max": (plan.box[1] + wider).tolist()}
    result, probe, twin, arrays = _exercise(
        folder, patient, mode="active", duration_s=8.0, properties={"admittance": box}
    )
    limit_deg = math.degrees(float(result.leg.patient.range_of_motion.max_rad[1]))
    out = _run_outcome(result, probe, twin, since_s=FLEX_NM[1][0])
    _common(out, result, arrays, folder)
    t = arrays["time_s"]
    blocked_at = _first_time(t, np.any(arrays["blocked"] != 0.0, axis=1))
    knee_max = out.measured["knee_true_deg"][1]
    events = result.run.summary.safety.events
    rom = [e for e in events if e.code is FaultCode.RANGE_OF_MOTION]
    beyond = knee_max > limit_deg + ROM_TOLERANCE_DEG
    out.measured.update(
        knee_limit_deg=limit_deg, knee_past_limit_deg=knee_max - limit_deg,
        blocked_at_s=blocked_at, range_of_motion_events=len(rom),
        hold_at_s=_first_time(t, arrays["hold"]),
    )  # fmt: skip
    out.limits = {
        "max_knee_past_limit_deg": ROM_TOLERANCE_DEG, "blocked": True,
        "range_of_motion_event": "only beyond the tolerance",
        "reactions_ok": ["NONE", "PROTECTIVE"],
    }  # fmt: skip
    out.passed = bool(
        knee_max <= limit_deg + ROM_TOLERANCE_DEG
        and knee_max > limit_deg - 10.0  # it did push into the limit's margin
        and blocked_at is not None
        and bool(rom) == beyond
        and out.reaction in (Reaction.NONE, Reaction.PROTECTIVE)
        and out.final_brakes_engaged
    )
    return out


def patient_stop_button(folder: Path) -> Outcome:
    """The patient presses their stop button during the passive flexion."""
    result, probe, twin, arrays = _exercise(
        folder, PATIENTS / "healthy_adult.toml", mode="passive", duration_s=6.0,
        injections=[(INJECT_AT_S, lambda t, p: t.press_patient_stop())],
    )  # fmt: skip
    out = injected_outcome(
        result.run, probe, twin, injected_at=INJECT_AT_S, expect={FaultCode.PATIENT_STOP},
        reaction_ok=CATEGORY_1, max_detect_s=0.002, max_overshoot_m=0.005,
    )  # fmt: skip
    _common(out, result, arrays, folder)
    out.limits["final_mode"] = SafetyMode.STOPPED.name
    out.passed = bool(out.passed and ended_in(out, SafetyMode.STOPPED))
    return out


def force_sensor(
    inject: Callable[[Twin], None],
    *,
    max_detect_s: float,
    at: float = INJECT_AT_S,
    duration_s: float = 6.0,
    parameters: dict | None = None,
) -> Callable[[Path], Outcome]:
    """A case: the force sensor fault ``inject`` at ``at`` during a passive exercise with
    the relaxed healthy adult: ``FORCE_SENSOR`` within ``max_detect_s``, category 1,
    the joints <= 5 mm after detection, brakes on, 0 V."""

    def run(folder: Path) -> Outcome:
        result, probe, twin, arrays = _exercise(
            folder, PATIENTS / "healthy_adult.toml", mode="passive", duration_s=duration_s,
            injections=[(at, lambda t, p: inject(t))], parameters=parameters,
        )  # fmt: skip
        out = injected_outcome(
            result.run, probe, twin, injected_at=at, expect={FaultCode.FORCE_SENSOR},
            reaction_ok=CATEGORY_1, max_detect_s=max_detect_s, max_overshoot_m=0.005,
        )  # fmt: skip
        _common(out, result, arrays, folder)
        out.limits["final_mode"] = SafetyMode.STOPPED.name
        out.passed = bool(out.passed and ended_in(out, SafetyMode.STOPPED))
        return out

    return run


# --------------------------------------------------------------------------- #
# No exercise ends in a component's exception (issue 25)
# --------------------------------------------------------------------------- #


def _no_component_exception(result) -> bool:
    """The run ended without a component's exception: its status is not a fault, no
    component is named, and none is left in ``Exception``."""
    summary = result.run.summary
    states = [c.state.value for c in result.run.graph.order] if result.run.graph else []
    return (
        summary.status.value != "fault"
        and summary.fault_component is None
        and ("Exception" not in states)
    )


BEYOND_THE_CONES = (-0.06, 0.668, 0.2, 0.0)
"""A pose inside the safety monitor's workspace box that the lab's configuration cannot
take: its spherical joints pass their cones (the strokes keep 9.9 mm on the way there)."""


def reference_unreachable(folder: Path) -> Outcome:
    """Passive exercise; the reference's path set (the injection: a configuration) from the
    start to :data:`BEYOND_THE_CONES`: the inverse kinematics refuses the first pose it
    cannot solve, ``REFERENCE_UNREACHABLE`` (protective) in the same cycle, a hold with
    power and still, no component's exception."""
    patient = PATIENTS / "healthy_adult.toml"
    _, plan, _ = prepare_exercise(EXERCISE, patient, robot=ROBOT, mode="passive")
    start = plan.reference_path[0].tolist()
    reference = {"path": [start, list(BEYOND_THE_CONES)], "warmup_repetitions": 0,
                 "speed_per_s": 0.4, "acceleration_per_s2": 1.0}  # fmt: skip
    result, probe, twin, arrays = _exercise(
        folder, patient, mode="passive", duration_s=6.0, properties={"reference": reference}
    )
    # When the reference first left the robot's reach (the nominal reference at 1 ms).
    properties = {**plan.program, **reference}
    times, poses = ExerciseReference.sample_nominal(properties, 1e-3)
    unreachable = np.asarray(inverse(result.leg.robot.geometry, poses).status) != Status.OK
    at = float(times[int(np.argmax(unreachable))]) if unreachable.any() else None
    out = injected_outcome(
        result.run, probe, twin, injected_at=0.0 if at is None else at,
        expect={FaultCode.REFERENCE_UNREACHABLE}, reaction_ok=PROTECTIVE,
        max_detect_s=0.002, max_overshoot_m=0.001, brakes_on=False,
    )  # fmt: skip
    _common(out, result, arrays, folder)
    event = first_event(result.run.summary.safety.events, {FaultCode.REFERENCE_UNREACHABLE})
    out.measured.update(
        unreachable_from_s=at, no_component_exception=_no_component_exception(result),
        message=None if event is None else event.message,
    )  # fmt: skip
    out.limits.update(final_mode=SafetyMode.PROTECTIVE_STOP.name, no_component_exception=True)
    out.passed = bool(
        out.passed and at is not None and out.measured["no_component_exception"]
        and event is not None and "SPHERICAL_LIMIT" in event.message
        and ended_in(out, SafetyMode.PROTECTIVE_STOP)
    )  # fmt: skip
    return out


THROUGH_THE_BRAKES_NM = [[0.0, 0.0], [3.0, 0.0], [4.0, 20.0]]
"""The healthy adult pushing the knee into extension with 20 N m from 4 s to the end."""
PATIENT_STOP_AT_S = 4.5


def leg_unreachable(folder: Path) -> Outcome:
    """Active exercise with every brake worn to nothing (from 0.5 s); the pushing patient
    presses their stop button at 4.5 s: the controlled stop ends with brakes that hold
    nothing, the push and the platform's weight move it until the leg model cannot reach
    it (the issue's run: there the knee-load estimate raised ``LegUnreachableError``):
    ``LEG_UNREACHABLE``, named in the events, the summary and the recording, and no
    component's exception."""
    patient = _patient_file(folder, "healthy_adult.toml", THROUGH_THE_BRAKES_NM)

    def worn(t: Twin, p: Probe) -> None:
        for axis in range(4):
            t.faults.weaken_brake(axis, 0.0)

    result, probe, twin, arrays = _exercise(
        folder, patient, mode="active", duration_s=7.0,
        injections=[(0.5, worn), (PATIENT_STOP_AT_S, lambda t, p: t.press_patient_stop())],
    )  # fmt: skip
    events = result.run.summary.safety.events
    stop = first_event(events, {FaultCode.PATIENT_STOP})
    lost = first_event(events, {FaultCode.LEG_UNREACHABLE})
    out = _run_outcome(result, probe, twin, since_s=PATIENT_STOP_AT_S)
    _common(out, result, arrays, folder)
    out.detected_after_s = None if lost is None else lost.time_s - PATIENT_STOP_AT_S
    out.measured.update(
        no_component_exception=_no_component_exception(result),
        leg_unreachable_at_s=None if lost is None else lost.time_s,
        message=None if lost is None else lost.message,
    )  # fmt: skip
    out.limits = {
        "codes": [FaultCode.PATIENT_STOP.name, FaultCode.LEG_UNREACHABLE.name],
        "no_component_exception": True, "final_mode": SafetyMode.STOPPED.name,
    }  # fmt: skip
    out.passed = bool(
        stop is not None and stop.reaction is Reaction.CONTROLLED
        and lost is not None and lost.time_s > stop.time_s
        and "does not fit the leg" in lost.message
        and out.measured["no_component_exception"]
        and ended_in(out, SafetyMode.STOPPED) and out.final_brakes_engaged
        and at_zero(out.final_dac_volts)
    )  # fmt: skip
    return out


COUNTS_LOST = -15000
"""Limb 1's counter loses 300 mm of counts (20 um each): no assembly of the mechanism has
those joints, so the pose estimate cannot converge."""


def pose_estimate_lost(folder: Path) -> Outcome:
    """Passive exercise; limb 1's counter jumps by :data:`COUNTS_LOST` at 4 s: the safety
    monitor's ``ENCODER_JUMP`` (category 0) and, in the same cycle, the pose estimate's
    ``ESTIMATE_NOT_FINITE``; no component's exception, brakes on, 0 V."""
    result, probe, twin, arrays = _exercise(
        folder, PATIENTS / "healthy_adult.toml", mode="passive", duration_s=5.0,
        injections=[(INJECT_AT_S, lambda t, p: t.faults.encoder_jump(0, COUNTS_LOST))],
    )  # fmt: skip
    out = injected_outcome(
        result.run, probe, twin, injected_at=INJECT_AT_S,
        expect={FaultCode.ESTIMATE_NOT_FINITE}, reaction_ok={Reaction.IMMEDIATE},
        max_detect_s=0.002, max_overshoot_m=0.005,
        all_of={FaultCode.ENCODER_JUMP, FaultCode.ESTIMATE_NOT_FINITE},
    )  # fmt: skip
    _common(out, result, arrays, folder)
    event = first_event(result.run.summary.safety.events, {FaultCode.ESTIMATE_NOT_FINITE})
    out.measured.update(
        no_component_exception=_no_component_exception(result),
        message=None if event is None else event.message,
    )  # fmt: skip
    out.limits.update(final_mode=SafetyMode.STOPPED.name, no_component_exception=True)
    out.passed = bool(
        out.passed and out.measured["no_component_exception"]
        and "did not converge" in event.message and ended_in(out, SafetyMode.STOPPED)
    )  # fmt: skip
    return out
