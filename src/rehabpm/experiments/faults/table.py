"""The campaign's cases, in the order ``faults.json`` and ``docs/safety.md`` list them."""

from __future__ import annotations

import math

from rehabpm.components.safety_events import FaultCode as F
from rehabpm.components.safety_events import Homing
from rehabpm.experiments.faults import cases, patient
from rehabpm.experiments.faults.harness import (
    CONTROLLED,
    IMMEDIATE,
    PROTECTIVE,
    Case,
    Refusal,
    Stage,
    inject,
    refused,
)
from rehabpm.robot import RobotFileError
from rehabpm.rt import DeploymentError, RunError
from rehabpm.run import movement_properties

__all__ = ["CASES"]

REFERENCE_REFUSES = Refusal(RunError, Stage.CONFIGURE, component="reference")
"""The reference's check before motion refuses the trajectory."""
SELF_TEST_REFUSES = Refusal(RunError, Stage.CONFIGURE, component="safety")
"""The safety monitor's start-up self-test refuses."""


def _robot_file_refuses(key: tuple[str | int, ...], problem: str) -> Refusal:
    return Refusal(RobotFileError, Stage.LOAD, key=key, problem=problem)


CASES: list[Case] = [
    Case(
        "estop_during_motion",
        "emergency stop pressed during movement 1",
        "detected within 2 ms, category 1 (controlled), joints travel <= 5 mm, brakes on, 0 V",
        inject(
            lambda t, p: t.press_emergency_stop(),
            expect={F.EMERGENCY_STOP},
            reaction_ok=CONTROLLED,
            max_detect_s=0.002,
            max_overshoot_m=0.005,
        ),
    ),
    Case(
        "estop_reset_no_restart",
        "emergency stop, then released: reset never restarts motion",
        "as above, and < 1 count of motion after the release, mode stays STOPPED",
        cases.estop_reset,
    ),
    Case(
        "protective_stop_standstill",
        "reference leaves the Cartesian range: protective stop",
        "category 2: power stays on, brakes off, the hold drifts < 0.5 mm",
        cases.protective_standstill,
    ),
    Case(
        "protective_stop_push",
        "a push while holding a protective stop",
        "motion while holding escalates to category 1 within 0.5 s; joints <= 20 mm; brakes on",
        inject(
            lambda t, p: t.set_external_load(force_f_n=(0.0, 0.0, -1500.0)),
            at=6.0,
            duration_s=8.0,
            properties=cases.NARROW_WORKSPACE,
            expect={F.STANDSTILL_VIOLATED, F.OVERLOAD, F.FOLLOWING_ERROR},
            reaction_ok=CONTROLLED,
            max_detect_s=0.5,
            max_overshoot_m=0.02,
        ),
    ),
    Case(
        "loop_stall_watchdog",
        "the loop hangs for 0.3 s (process hang)",
        "the watchdog relay opens, drives off, brakes on (hardware path, 50 ms timeout)",
        cases.stall,
    ),
    Case(
        "one_overrun",
        "one deadline overrun (real-time executor)",
        "logged (>= 1 overrun counted), the run completes",
        cases.overruns(in_a_row=False),
        wall_clock=True,
    ),
    Case(
        "overruns_in_a_row",
        "a 3 ms compute time every cycle (real-time executor, limit 5)",
        "fault stop (overruns) after 5 overruns in a row, brakes on",
        cases.overruns(in_a_row=True),
        wall_clock=True,
    ),
    Case(
        "encoder_frozen",
        "limb 1's encoder stops counting while driving",
        "a fault within 0.5 s (frozen, following error or overload), category 0/1, "
        "joints <= 10 mm, brakes on",
        inject(
            lambda t, p: t.faults.freeze_encoder(0),
            expect={F.ENCODER_FROZEN, F.FOLLOWING_ERROR, F.OVERLOAD},
            reaction_ok=CONTROLLED,
            max_detect_s=0.5,
            max_overshoot_m=0.01,
        ),
    ),
    Case(
        "encoder_jump",
        "limb 2's counter jumps by 500 counts (10 mm)",
        "detected within 2 ms, category 0, joints <= 5 mm, brakes on",
        inject(
            lambda t, p: t.faults.encoder_jump(1, 500),
            expect={F.ENCODER_JUMP},
            reaction_ok=IMMEDIATE,
            max_detect_s=0.002,
            max_overshoot_m=0.005,
        ),
    ),
    Case(
        "counter_wrap",
        "the 32-bit counters wrap at 2^32 during the movement",
        "no fault, tracking error < 1 mm",
        cases.counter_wrap,
    ),
    Case(
        "motor_runaway",
        "limb 3's drive applies +12 V whatever the command",
        "a fault within 0.2 s, category 0/1, joints <= 20 mm, brakes on",
        inject(
            lambda t, p: t.faults.motor_runaway(2, 12.0),
            expect={
                F.MOTOR_RUNAWAY,
                F.FOLLOWING_ERROR,
                F.VELOCITY_LIMIT,
                F.ENCODER_JUMP,
                F.OVERLOAD,
            },
            reaction_ok=CONTROLLED,
            max_detect_s=0.2,
            max_overshoot_m=0.02,
        ),
    ),
    Case(
        "following_error",
        "limb 3's drive dies (0 V, shorted)",
        "following error within 1 s, category 1, joints <= 20 mm, brakes on",
        inject(
            lambda t, p: t.faults.motor_runaway(2, 0.0),
            expect={F.FOLLOWING_ERROR, F.SATURATION},
            reaction_ok=CONTROLLED,
            max_detect_s=1.0,
            max_overshoot_m=0.02,
        ),
    ),
    Case(
        "dac_saturation",
        "the PID's output limited to 0.25 V: sustained saturation",
        "saturation fault, brakes on, the integral stays within u_max / ki",
        cases.saturation,
    ),
    Case(
        "nan_reference",
        "the reference becomes NaN",
        "protective stop within 2 ms, no NaN reaches the DAC, brakes off (holding)",
        inject(
            cases.nan_in("reference", "trajectory"),
            expect={F.REFERENCE_NOT_FINITE},
            reaction_ok=PROTECTIVE,
            max_detect_s=0.002,
            max_overshoot_m=0.002,
            brakes_on=False,
        ),
    ),
    Case(
        "nan_gain",
        "a PID gain is NaN in the deployment file",
        "refused before start (the deployment, naming kp_v_per_m); drives never enabled",
        refused(
            Refusal(
                DeploymentError,
                Stage.LOAD,
                component="pid",
                key=("kp_v_per_m", 0),
                problem="finite_number",
            ),
            properties={"pid": {"kp_v_per_m": [math.nan, 1.0, 1.0, 1.0]}},
        ),
    ),
    Case(
        "nan_sensor",
        "the velocity estimate becomes NaN",
        "category 0 within 2 ms; brakes on; 0 V",
        inject(
            cases.nan_in("velocity", "_v"),
            expect={F.SENSOR_NOT_FINITE},
            reaction_ok=IMMEDIATE,
            max_detect_s=0.002,
            max_overshoot_m=0.005,
        ),
    ),
    Case(
        "target_outside_workspace",
        "movement 1 centred at z = 0.95 m (beyond the strokes)",
        "refused before start (the reference's check)",
        refused(
            REFERENCE_REFUSES,
            properties=movement_properties("paper_movement_1", z_center_m=0.95),
        ),
    ),
    Case(
        "trajectory_too_fast",
        "movement 1 at 1 Hz",
        "refused before start (the reference's check)",
        refused(
            REFERENCE_REFUSES,
            properties=movement_properties("paper_movement_1", frequency_hz=1.0),
        ),
    ),
    Case(
        "near_singular_path",
        "movement 1 with yaw +/- 0.12 rad (the singular yaw is 0.135)",
        "refused before start (the reference's check)",
        refused(
            REFERENCE_REFUSES,
            properties=movement_properties("paper_movement_1", yaw_amplitude_rad=0.12),
        ),
    ),
    Case(
        "power_loss_restart",
        "mains lost mid-movement, restored 1.5 s later",
        "category 0 within 2 ms, brakes hold, no motion after power returns, restart refused "
        "(not homed)",
        cases.power_loss,
    ),
    Case(
        "self_test_estop",
        "start-up with the emergency stop pressed",
        "refused before start (the self-test)",
        refused(SELF_TEST_REFUSES, setup=lambda t: t.press_emergency_stop()),
    ),
    Case(
        "self_test_dac",
        "start-up with an analog output stuck at 0.5 V",
        "refused before start (the self-test)",
        refused(SELF_TEST_REFUSES, setup=lambda t: t.faults.stick_dac(0.5)),
    ),
    Case(
        "self_test_counters",
        "start-up with a dead counter card",
        "refused before start (the self-test)",
        refused(SELF_TEST_REFUSES, setup=lambda t: t.faults.kill_encoder_card()),
    ),
    Case(
        "self_test_config",
        "a safety limit wider than the mechanism (velocity limit 5 m/s)",
        "refused before start (the self-test)",
        refused(
            SELF_TEST_REFUSES,
            properties={"safety": {"velocity_limit_m_s": [5.0, 0.15, 0.15, 0.12]}},
        ),
    ),
    Case(
        "motion_before_homing",
        "start without homing",
        "refused before start (the safety monitor's start)",
        refused(cases.NOT_HOMED, homing=Homing()),
    ),
    Case(
        "external_overload",
        "a 1200 N push down on the platform (a patient)",
        "overload or following error within 0.2 s, category 1, joints <= 20 mm, brakes on",
        inject(
            lambda t, p: t.set_external_load(force_f_n=(0.0, 0.0, -1200.0)),
            expect={F.OVERLOAD, F.FOLLOWING_ERROR, F.SATURATION},
            reaction_ok=CONTROLLED,
            max_detect_s=0.2,
            max_overshoot_m=0.02,
        ),
    ),
    Case(
        "two_faults_at_once",
        "emergency stop and an encoder jump in the same cycle",
        "both logged, category 0, brakes on",
        inject(
            cases.estop_and_encoder_jump,
            expect={F.EMERGENCY_STOP, F.ENCODER_JUMP},
            all_of={F.EMERGENCY_STOP, F.ENCODER_JUMP},
            reaction_ok=IMMEDIATE,
            max_detect_s=0.002,
            max_overshoot_m=0.005,
        ),
    ),
    Case(
        "fault_during_stop",
        "an encoder jump during an emergency stop's deceleration",
        "escalates to category 0, brakes on",
        inject(
            lambda t, p: t.press_emergency_stop(),
            more=[(4.01, lambda t, p: t.faults.encoder_jump(0, 400))],
            expect={F.EMERGENCY_STOP},
            all_of={F.ENCODER_JUMP},
            reaction_ok=IMMEDIATE,
            max_detect_s=0.002,
            max_overshoot_m=0.01,
        ),
    ),
    Case(
        "config_missing_key",
        "robot file without its torque constant",
        "refused before start (drives.motor.torque_constant_nm_per_a missing)",
        cases.bad_robot_file(
            ("torque_constant_nm_per_a = 0.0302\n", ""),
            _robot_file_refuses(("drives", "motor", "torque_constant_nm_per_a"), "missing"),
        ),
    ),
    Case(
        "config_wrong_range",
        "robot file with a negative screw lead",
        "refused before start (drives.screw_lead_m[0] not > 0)",
        cases.bad_robot_file(
            ("screw_lead_m = [0.010,", "screw_lead_m = [-0.010,"),
            _robot_file_refuses(("drives", "screw_lead_m", 0), "greater_than"),
        ),
    ),
    Case(
        "config_nan",
        "robot file with a NaN supply voltage",
        "refused before start (amplifier.supply_voltage_v not finite)",
        cases.bad_robot_file(
            ("supply_voltage_v = 24.0", "supply_voltage_v = nan"),
            _robot_file_refuses(("amplifier", "supply_voltage_v"), "finite_number"),
        ),
    ),
    Case(
        "config_limit_wider",
        "robot file whose stroke minimum is above its maximum",
        "refused before start (geometry.limits)",
        cases.bad_robot_file(
            ("prismatic_min_m = [0.6537,", "prismatic_min_m = [0.9537,"),
            _robot_file_refuses(("geometry", "limits"), "value_error"),
        ),
    ),
    Case(
        "recording_killed",
        "the recording process is killed (SIGKILL)",
        "the recording stays readable: >= 1000 messages without a gap",
        cases.killed_recording,
        fast=False,
    ),
    Case(
        "disk_full",
        "the disk fills up while recording",
        "the run stops with a fault of the recorder component; brakes on",
        cases.disk_full,
        wall_clock=True,
    ),
    # -- the patient's safety: an exercise with a leg strapped on (docs/safety.md) -- #
    Case(
        "patient_force_limit",
        "active mode: the patient's push ramps past the mode's 200 N",
        "compliant within 2 ms, PATIENT_FORCE_LIMIT (protective) within 0.5 s, held with "
        "power and still (< 1 mm), force <= 110 % of the limit",
        patient.patient_force_limit,
    ),
    Case(
        "reverse_on_load",
        "passive CPM: the patient resists the flexion (reverse on load at 30 N)",
        "the reference reverses (>= 1), no safety event, force <= 150 N",
        patient.reverse_on_load,
    ),
    Case(
        "spasm_compliant_stop",
        "passive flexion of the spastic knee at 15 deg/s (catch above 5 deg/s)",
        "SPASM: compliant first, protective hold within 0.5 s (still, power on), force <= "
        "110 % of 150 N and rising <= 20 N after compliance",
        patient.spasm_compliant_stop,
    ),
    Case(
        "range_of_motion",
        "active mode: the post-surgery knee (0-60 deg) pushed into flexion",
        "blocked at the limit, the true knee <= 2 deg past it, RANGE_OF_MOTION only beyond that",
        patient.range_of_motion,
    ),
    Case(
        "patient_stop_button",
        "the patient presses their stop button during the passive flexion",
        "PATIENT_STOP within 2 ms, category 1, joints <= 5 mm, brakes on, 0 V",
        patient.patient_stop_button,
    ),
    Case(
        "force_sensor_silent",
        "the force sensor stops sending (passive exercise, relaxed patient)",
        "FORCE_SENSOR within 27 ms (SILENT after 25 ms), category 1, joints <= 5 mm, brakes "
        "on, 0 V",
        patient.force_sensor(lambda t: t.faults.ft_silent(), max_detect_s=0.027),
    ),
    Case(
        "force_sensor_saturated",
        "the force sensor saturates (+5000 N on every axis)",
        "FORCE_SENSOR within 7 ms (the next sample), category 1, joints <= 5 mm, brakes on, 0 V",
        patient.force_sensor(lambda t: t.faults.ft_saturate(), max_detect_s=0.007),
    ),
    Case(
        "force_sensor_frozen",
        "the force sensor repeats its last sample (a hung converter)",
        "FORCE_SENSOR within 0.112 s (> 20 identical samples at 200 Hz), category 1, "
        "joints <= 5 mm, brakes on, 0 V",
        patient.force_sensor(lambda t: t.faults.ft_frozen(), max_detect_s=0.112),
    ),
    Case(
        "reference_unreachable",
        "passive exercise: the reference's path set to a pose past the spherical joints' cones",
        "REFERENCE_UNREACHABLE (protective) in the cycle the reference leaves the reach, the "
        "IK's reason in the event, held with power and still (< 1 mm), no component's exception",
        patient.reference_unreachable,
    ),
    Case(
        "leg_unreachable",
        "active exercise, every brake worn to nothing; the pushing patient (20 N m) presses "
        "their stop button: the platform is pushed and falls until the leg cannot reach it",
        "PATIENT_STOP (category 1), then LEG_UNREACHABLE named with the pose; the run "
        "completes with no component's exception, brakes on, 0 V",
        patient.leg_unreachable,
    ),
    Case(
        "pose_estimate_lost",
        "limb 1's counter loses 300 mm during a passive exercise (no pose has those joints)",
        "ENCODER_JUMP (category 0) and the pose estimate's ESTIMATE_NOT_FINITE within 2 ms, "
        "no component's exception, joints <= 5 mm, brakes on, 0 V",
        patient.pose_estimate_lost,
    ),
    Case(
        "force_sensor_drift",
        "the force sensor's bias drifts by 2 N/s per axis while the leg rests",
        "FORCE_SENSOR within 5 s of the drift's start, category 1, brakes on, 0 V",
        patient.force_sensor(
            lambda t: t.faults.ft_bias_drift(2.0),
            max_detect_s=5.0,
            at=2.0,
            duration_s=8.0,
            parameters={"settle_s": 8.0},
        ),
        fast=False,  # 8 s of a resting leg: tests/test_patient_faults.py runs it
    ),
]
