"""``SafetyMonitor``: the software half of the safety layer (docs/safety.md).

It sits in the loop between the inverse kinematics and the PID::

    ik.q_ref -> SafetyMonitor.q_ref -> q_ref_safe -> pid.q_ref
    SafetyMonitor.enable -> actuators.enable     (False: 0 V, brakes on, drives off, latched)
    pid.u -(delayed)-> SafetyMonitor.u           (the last command, for plausibility checks)
    patient.fault -> SafetyMonitor.patient_fault (optional: PatientSafety's FaultCode, 0: none)
    operator.fault -> SafetyMonitor.operator_fault (optional: OperatorLink's FaultCode, 0: none)
    ik.fault, pose.fault, knee.fault -> ik_fault, pose_fault, knee_fault (optional: the
        loop's estimates, a FaultCode where one meets a pose it cannot solve, 0: none)

Every cycle it checks the inputs and the hardware signals it can read (the
emergency-stop input, the patient's stop button, the motor currents) and
reacts with a stop category of IEC 60204-1:

- ``PROTECTIVE`` (category 2): hold the last safe reference with power on;
  standstill is monitored (motion while holding escalates to category 1).
- ``CONTROLLED`` (category 1): hold where the joints are, let the PID brake
  for ``stop_time_s`` (or until standstill), then drives off and brakes on.
- ``IMMEDIATE`` (category 0): drives off and brakes on at once (the
  measurement itself cannot be trusted, so a controlled stop cannot either).

Stops are latched: nothing restarts motion during the run. A fault during
a stop escalates it (never the other way): every stop ends with brakes on,
except a protective stop that stays clean. Each fault is an event with a
monotonic timestamp, a code, the reaction and the last second of loop data
(a flight recorder), kept in the ``safety_log`` resource.

At ``configure`` it runs the start-up self-test (counters answer, emergency
stop released, DAC at 0 V, limits within the mechanism); at ``start`` it
refuses to run unless the robot is homed. Either refusal leaves every
drive disabled.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Annotated

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from rehabpm.components._common import NEW, NO_DATA, joints_port, pose_port
from rehabpm.components.safety_events import (
    FLIGHT_COLUMNS,
    LOSES_HOMING,
    REACTIONS,
    FaultCode,
    Homing,
    Reaction,
    SafetyEvent,
    SafetyLog,
    SafetyMode,
)
from rehabpm.hardware.cards import CardError
from rehabpm.rt import Component, PortSpec
from rehabpm.schema import NonNegative, Positive, Positive4

__all__ = ["SafetyMonitor", "SafetyProperties", "safety_mode_of"]

# Read every cycle: module constants cost less than an enum's attribute lookup.
RUN, STOPPED, NO_REACTION = SafetyMode.RUN, SafetyMode.STOPPED, Reaction.NONE


@dataclass(frozen=True)
class _Limits:
    """The thresholds as plain floats and lists, for the cycle."""

    q_lo: list[float]
    q_hi: list[float]
    v_max: list[float]
    jump: float
    frozen_v: float
    frozen_s: float
    runaway_speed: float
    runaway_v: float
    runaway_s: float
    u_sat: list[float]
    saturation_s: float
    force_per_amp: list[float]
    overload_n: list[float]
    overload_s: float
    following: float
    pose_lo: list[float]
    pose_hi: list[float]
    vref_max: list[float]
    aref_max: list[float]


class SafetyProperties(BaseModel):
    """Thresholds (docs/safety.md gives each one's reason)."""

    model_config = ConfigDict(extra="forbid")
    stroke_margin_m: Annotated[float, Field(ge=0.0, le=0.05)] = 0.003
    velocity_limit_m_s: Positive4 = [0.15, 0.15, 0.15, 0.14]
    # Above the 0.1 m/s that trajectories are checked against before motion, so a
    # trajectory accepted then never trips here; a reference from elsewhere may.
    reference_velocity_limit_m_s: Positive4 = [0.12, 0.12, 0.12, 0.12]
    reference_acceleration_limit_m_s2: Positive4 = [1.0, 1.0, 1.0, 1.0]
    following_error_limit_m: Positive = 0.005
    encoder_jump_limit_m: Positive = 0.002
    frozen_command_v: Positive = 1.0
    frozen_time_s: Positive = 0.05
    runaway_speed_m_s: Positive = 0.02
    runaway_command_v: Positive = 0.3
    runaway_time_s: Positive = 0.02
    overload_force_n: Positive4 = [320.0, 320.0, 320.0, 800.0]
    overload_time_s: NonNegative = 0.05
    overload_filter_s: Positive = 0.05
    saturation_time_s: Positive = 0.5
    standstill_speed_m_s: Positive = 0.01
    standstill_time_s: Positive = 0.2
    stop_time_s: Positive = 0.3
    workspace_min: Annotated[list[float], Field(min_length=4, max_length=4)] = [
        -0.10,
        0.60,
        -0.25,
        -0.12,
    ]
    workspace_max: Annotated[list[float], Field(min_length=4, max_length=4)] = [
        0.12,
        0.85,
        0.25,
        0.12,
    ]
    u_max_v: Positive4 = [5.0, 5.0, 5.0, 5.0]
    reference_timeout_s: Positive | None = None
    """A reference that has not been renewed for this long is stale: protective stop.
    ``None``: not checked (a reference computed in the loop is renewed every cycle).
    Until then the loop holds the last reference (a distributed deployment sets it)."""


class SafetyMonitor(Component):
    inputs = (
        joints_port("q", "m"),
        joints_port("v", "m/s"),
        joints_port("q_ref", "m"),
        pose_port("pose_ref"),
        joints_port("u", "V", "the PID's last command (a delayed connection)"),
        PortSpec(
            "patient_fault",
            (1,),
            required=False,
            doc="a FaultCode from the patient's safety (PatientSafety.fault), 0: none",
        ),
        PortSpec(
            "operator_fault",
            (1,),
            required=False,
            doc="a FaultCode from the operator's console (OperatorLink.fault), 0: none",
        ),
        PortSpec(
            "ik_fault",
            (1,),
            required=False,
            doc="a FaultCode from the inverse kinematics (InverseKinematics.fault), 0: none",
        ),
        PortSpec(
            "pose_fault",
            (1,),
            required=False,
            doc="a FaultCode from the pose estimate (PoseEstimation.fault), 0: none",
        ),
        PortSpec(
            "knee_fault",
            (1,),
            required=False,
            doc="a FaultCode from the knee-load estimate (KneeLoad.fault), 0: none",
        ),
    )
    outputs = (
        joints_port("q_ref_safe", "m", "the reference the PID follows (held while stopping)"),
        PortSpec("enable", (1,), "bool", "", doc="False: drives off and brakes on (latched)"),
        PortSpec("mode", (1,), "int64", "", doc="SafetyMode"),
    )
    Properties = SafetyProperties
    requires = ("clock", "robot", "dio", "encoder", "dac", "homing", "safety_log")

    # -- configure: the start-up self-test ----------------------------------- #

    def configure_hook(self) -> bool:
        robot = self.resources["robot"]
        p = self.properties
        g = robot.geometry
        problems = []
        try:
            counts = self.resources["encoder"].read()
            if np.shape(counts) != (4,):
                problems.append(f"counter card answered {np.shape(counts)} values, expected 4")
        except (CardError, OSError) as exc:
            problems.append(f"counter card does not answer: {exc}")
        dio_inputs = self.resources["dio"].read()
        if dio_inputs.emergency_stop:
            problems.append("emergency stop is pressed")
        if dio_inputs.patient_stop:
            problems.append("the patient's stop button is pressed")
        volts = self.resources["dac"].read_back()
        if not np.all(np.abs(volts) < 1e-9):
            problems.append(f"analog outputs are not at 0 V: {np.round(volts, 4).tolist()} V")
        no_load = (
            robot.drives.motor.speed_constant_rpm_per_v
            * robot.drives.motor.nominal_voltage_v
            * 2
            * math.pi
            / 60.0
            / robot.drives.motor_rad_per_m
        )
        for k, (limit, top) in enumerate(zip(p.velocity_limit_m_s, no_load, strict=True)):
            if limit > top:
                problems.append(
                    f"velocity_limit_m_s[{k}] = {limit} m/s is above what the drive can do "
                    f"({top:.3f} m/s at no load): a limit wider than the mechanism"
                )
        stroke = np.minimum(g.q_max_m - g.q_min_m, 1.0)
        if np.any(2 * p.stroke_margin_m >= stroke):
            problems.append(f"stroke_margin_m = {p.stroke_margin_m} m leaves no stroke")
        for k in range(4):
            if not p.workspace_min[k] < p.workspace_max[k]:
                problems.append(f"workspace_min[{k}] must be below workspace_max[{k}]")
        if problems:
            self.error_reason = "start-up self-test failed: " + "; ".join(problems)
            return False
        self._clock = self.resources["clock"]
        self._dio = self.resources["dio"]
        self._current = self.resources.get("current_sense")
        self._log: SafetyLog = self.resources["safety_log"]
        self._homing: Homing = self.resources["homing"]
        self._q_lo = (g.q_min_m + p.stroke_margin_m).tolist()
        self._q_hi = (g.q_max_m - p.stroke_margin_m).tolist()
        self._force_per_amp = (
            robot.drives.screw_efficiency
            * robot.drives.motor_rad_per_m
            * robot.drives.motor.torque_constant_nm_per_a
        ).tolist()
        self._ports = [self.input(n) for n in ("q", "v", "q_ref", "pose_ref", "u")]
        self._reads = tuple(port.reader() for port in self._ports)
        patient = self.input("patient_fault")
        # Unconnected (the paper deployment): not read at all, the cycle as before.
        self._read_patient = patient.reader() if patient.connection is not None else None
        self._patient_safety = self.resources.get("patient_safety")
        operator = self.input("operator_fault")
        self._read_operator = operator.reader() if operator.connection is not None else None
        self._operator_link = self.resources.get("operator_link")
        # The loop's estimates (issue 25): a component that meets a pose it cannot solve
        # reports a code here instead of raising out of its cycle; unconnected: not read.
        self._estimate_faults = tuple(
            (self.input(name).reader(), source)
            for name, source in (
                ("ik_fault", "inverse kinematics"),
                ("pose_fault", "pose estimate"),
                ("knee_fault", "knee load"),
            )
            if self.input(name).connection is not None
        )
        self._out_ref = self.output("q_ref_safe")
        self._out_enable = self.output("enable")
        self._out_mode = self.output("mode")
        # The flight recorder: the last second of rows, a ring of tuples (a row of
        # plain floats per cycle costs less than a store into an array row).
        self._flight_size = max(round(1.0 / self._clock.period_s), 1)
        self._flight: list[tuple[float, ...]] = []
        return True

    def start_hook(self) -> bool:
        if not self._homing.homed:
            self.error_reason = (
                f"not homed ({self._homing.method or 'never homed'}): motion refused"
            )
            return False
        self.mode = SafetyMode.RUN
        self.reaction = Reaction.NONE
        self._logged: set[FaultCode] = set()
        p = self.properties
        self._limits = _Limits(
            q_lo=self._q_lo,
            q_hi=self._q_hi,
            v_max=list(p.velocity_limit_m_s),
            jump=p.encoder_jump_limit_m,
            frozen_v=p.frozen_command_v,
            frozen_s=p.frozen_time_s,
            runaway_speed=p.runaway_speed_m_s,
            runaway_v=p.runaway_command_v,
            runaway_s=p.runaway_time_s,
            u_sat=[0.999 * x for x in p.u_max_v],
            saturation_s=p.saturation_time_s,
            force_per_amp=self._force_per_amp,
            overload_n=list(p.overload_force_n),
            overload_s=p.overload_time_s,
            following=p.following_error_limit_m,
            pose_lo=list(p.workspace_min),
            pose_hi=list(p.workspace_max),
            vref_max=list(p.reference_velocity_limit_m_s),
            aref_max=list(p.reference_acceleration_limit_m_s2),
        )
        self._frozen_t, self._runaway_t = [0.0] * 4, [0.0] * 4
        self._saturation_t, self._overload_t = [0.0] * 4, [0.0] * 4
        self._ref_safe: list[float] | None = None
        self._force = [0.0] * 4
        self._force_decay = math.exp(-self._clock.period_s / self.properties.overload_filter_s)
        self._flight_rows = 0
        self._flight = []
        self._q_prev: list[float] | None = None
        self._ref_prev: list[float] | None = None
        self._vref_prev: list[float] | None = None
        self._T_prev = 0.0  # the interval of _vref_prev, s
        self._hold: list[float] | None = None
        self._stop_started = 0.0
        self._ref_new_t = self._clock.now_s
        self._timers = {"standstill": 0.0}
        self._out_enable.write([True])
        self._out_mode.write([int(SafetyMode.RUN)])
        self._mode_written = int(SafetyMode.RUN)
        return True

    # -- the cycle ---------------------------------------------------------- #

    def update_hook(self) -> None:
        read_q, read_v, read_q_ref, read_pose_ref, read_u = self._reads
        fq, q = read_q()
        _, v = read_v()
        fr, q_ref = read_q_ref()
        _, pose_ref = read_pose_ref()
        _, u = read_u()
        if fq is NO_DATA:
            return
        q, v, q_ref, pose_ref, u = (
            q.tolist(),
            v.tolist(),
            q_ref.tolist(),
            pose_ref.tolist(),
            u.tolist(),
        )
        clock = self._clock
        now = clock.now_s
        T = clock.period_s
        self._record(now, q, v, q_ref, u)
        p = self.properties
        mode = self.mode
        # Sensors: nothing else can be judged on a measurement that is not a number.
        # A NaN or inf anywhere makes the sum non-finite: one test per cycle.
        if not math.isfinite(sum(q) + sum(v)):
            self._fault(FaultCode.SENSOR_NOT_FINITE, f"measured q {q}, v {v}")
        elif mode is not STOPPED:
            # Once stopped (drives off, brakes on) the plausibility checks have nothing to judge.
            self._check_measurements(q, v, u, T, p)
        ref_ok = fr is not NO_DATA and math.isfinite(sum(q_ref) + sum(pose_ref))
        if not ref_ok and fr is not NO_DATA:
            self._fault(FaultCode.REFERENCE_NOT_FINITE, f"reference q_d {q_ref}, pose {pose_ref}")
        elif ref_ok and fr is NEW and now > self._ref_new_t:
            # Judge each new reference sample once, over the time since the previous
            # one: a held (not renewed) reference is not a stop of the reference.
            self._check_reference(q_ref, pose_ref, now - self._ref_new_t, p)
            self._ref_new_t = now
        timeout = p.reference_timeout_s
        if timeout is not None and now - self._ref_new_t > timeout:
            self._fault(
                FaultCode.REFERENCE_STALE,
                f"no new reference for {now - self._ref_new_t:.3f} s (limit {timeout} s)",
            )
        inputs = self._dio.read()
        if inputs.emergency_stop:
            self._fault(FaultCode.EMERGENCY_STOP, "emergency-stop input")
        if inputs.patient_stop:
            self._fault(FaultCode.PATIENT_STOP, "the patient's stop button")
        if self._read_patient is not None:
            self._check_code(self._read_patient, "patient safety", self._patient_safety)
        if self._read_operator is not None:
            self._check_code(self._read_operator, "operator", self._operator_link)
        for read, source in self._estimate_faults:
            self._check_code(read, source, None)
        if not inputs.watchdog_ok and self.mode is not STOPPED:
            self._fault(FaultCode.DRIVE_POWER_LOST, "watchdog relay open: drives unpowered")
        self._act(q, v, q_ref if ref_ok else None, now, p)

    def _check_measurements(self, q, v, u, T, p) -> None:
        # Plain floats and local names: this runs every cycle (benchmarks/bench_rt.py).
        lim = self._limits
        frozen_t, runaway_t, saturation_t = self._frozen_t, self._runaway_t, self._saturation_t
        q_prev = self._q_prev
        fault = self._fault
        for k in range(4):
            qk, vk, uk = q[k], v[k], u[k]
            avk, auk = abs(vk), abs(uk)
            if not lim.q_lo[k] <= qk <= lim.q_hi[k]:
                fault(
                    FaultCode.STROKE_LIMIT,
                    f"q[{k}] = {qk:.5f} m outside [{lim.q_lo[k]:.4f}, "
                    f"{lim.q_hi[k]:.4f}] m (stroke with margin)",
                )
            if avk > lim.v_max[k]:
                fault(FaultCode.VELOCITY_LIMIT, f"|v[{k}]| = {avk:.4f} m/s > {lim.v_max[k]} m/s")
            if q_prev is not None:
                dq = qk - q_prev[k]
                if abs(dq) > lim.jump:
                    fault(FaultCode.ENCODER_JUMP, f"q[{k}] moved {dq * 1e3:.3f} mm in one cycle")
                # A large command and not one count of motion: the encoder does not see the motor.
                frozen_t[k] = frozen_t[k] + T if (auk > lim.frozen_v and dq == 0.0) else 0.0
                if frozen_t[k] >= lim.frozen_s:
                    fault(
                        FaultCode.ENCODER_FROZEN,
                        f"q[{k}] unchanged for {frozen_t[k]:.3f} s under {uk:.2f} V",
                    )
            against = uk * vk < 0.0 and avk > lim.runaway_speed and auk > lim.runaway_v
            runaway_t[k] = runaway_t[k] + T if against else 0.0
            if runaway_t[k] >= lim.runaway_s:
                fault(
                    FaultCode.MOTOR_RUNAWAY,
                    f"axis {k} moves at {vk:.3f} m/s against {uk:.2f} V for {runaway_t[k]:.3f} s",
                )
            # Leaky: a command chattering at its limit is still saturated.
            if auk >= lim.u_sat[k]:
                saturation_t[k] += T
                if saturation_t[k] >= lim.saturation_s:
                    fault(
                        FaultCode.SATURATION,
                        f"axis {k} command saturated at {uk:.2f} V for {saturation_t[k]:.3f} s",
                    )
            elif saturation_t[k] > 0.0:
                saturation_t[k] = max(saturation_t[k] - T, 0.0)
        if self._current is not None:
            # The force from the motor current, low-passed: the current itself
            # chatters with the command (one count is 0.4 V at these gains).
            currents = self._current.read().tolist()
            keep = self._force_decay
            force_f, overload_t = self._force, self._overload_t
            for k in range(4):
                force_f[k] = keep * force_f[k] + (1.0 - keep) * currents[k] * lim.force_per_amp[k]
                force = abs(force_f[k])
                if force > lim.overload_n[k]:
                    overload_t[k] += T
                    if overload_t[k] >= lim.overload_s:
                        fault(
                            FaultCode.OVERLOAD,
                            f"axis {k} force {force:.0f} N > "
                            f"{lim.overload_n[k]:.0f} N (from motor current)",
                        )
                else:
                    overload_t[k] = 0.0
        if self._ref_safe is not None:
            ref = self._ref_safe
            for k in range(4):
                error = q[k] - ref[k]
                if abs(error) > lim.following:
                    fault(
                        FaultCode.FOLLOWING_ERROR,
                        f"q[{k}] is {error * 1e3:.2f} mm from its "
                        f"reference (limit {lim.following * 1e3:.1f} mm)",
                    )
        self._q_prev = q

    def _check_reference(self, q_ref, pose_ref, T, p) -> None:
        lim = self._limits
        ref_prev, vref_prev = self._ref_prev, self._vref_prev
        vref = [0.0] * 4
        for k in range(4):
            if not lim.q_lo[k] <= q_ref[k] <= lim.q_hi[k]:
                self._fault(
                    FaultCode.REFERENCE_STROKE_LIMIT,
                    f"q_d[{k}] = {q_ref[k]:.5f} m outside the stroke with margin",
                )
            if not lim.pose_lo[k] <= pose_ref[k] <= lim.pose_hi[k]:
                self._fault(
                    FaultCode.WORKSPACE_LIMIT,
                    f"reference pose[{k}] = {pose_ref[k]:.4f} "
                    f"outside [{lim.pose_lo[k]}, {lim.pose_hi[k]}]",
                )
            if ref_prev is None:
                continue
            vref[k] = (q_ref[k] - ref_prev[k]) / T
            if abs(vref[k]) > lim.vref_max[k]:
                self._fault(
                    FaultCode.REFERENCE_VELOCITY_LIMIT,
                    f"reference speed of q[{k}] {abs(vref[k]):.4f} m/s > {lim.vref_max[k]} m/s",
                )
            if vref_prev is not None:
                # Each speed is a mean over its own interval (after a held reference,
                # over the gap): their difference is an acceleration over half the two
                # intervals, the finite difference on uneven steps (one period when
                # every sample is new). Over T alone, a smooth reference resumed after
                # a 30 ms gap would read several m/s^2.
                aref = (vref[k] - vref_prev[k]) / (0.5 * (T + self._T_prev))
                if abs(aref) > lim.aref_max[k]:
                    self._fault(
                        FaultCode.REFERENCE_ACCELERATION_LIMIT,
                        f"reference acceleration "
                        f"of q[{k}] {abs(aref):.3f} m/s^2 > {lim.aref_max[k]} m/s^2",
                    )
        if ref_prev is not None:
            self._vref_prev = vref
            self._T_prev = T
        self._ref_prev = q_ref

    def _check_code(self, read, source: str, reporter) -> None:
        """A fault input: a :class:`FaultCode` number (0: none) from ``source``, whose
        component ``reporter`` (a resource, may be ``None``) keeps the messages with the
        numbers in ``fault_messages``; without it, what the component reported to the
        safety log (:meth:`SafetyLog.report`)."""
        fp, value = read()
        if fp is NO_DATA:
            return
        number = value[0]
        if number == 0.0:
            return
        try:
            code = FaultCode(int(number))
        except (ValueError, OverflowError):  # not a code (NaN, inf, an unknown number)
            code = FaultCode.COMPONENT_FAULT
            self._fault(code, f"{source}: unknown fault code {number!r}")
            return
        if code in self._logged:
            return
        message = f"{source}: {code.name}"
        details = getattr(reporter, "fault_messages", None) or self._log.reports
        if code in details:
            message = f"{message}: {details[code]}"
        self._fault(code, message)

    # -- reactions ----------------------------------------------------------- #

    def _fault(self, code: FaultCode, message: str) -> None:
        reaction = REACTIONS[code]
        if code in self._logged:
            return  # one event per fault and run: the first occurrence, with its data
        self._logged.add(code)
        if self.mode is not SafetyMode.RUN and reaction < Reaction.IMMEDIATE:
            # A fault during a stop never softens it; during a controlled stop it ends it now.
            reaction = max(reaction, self.reaction)
            if self.mode is SafetyMode.STOPPING and code is not FaultCode.EMERGENCY_STOP:
                reaction = Reaction.IMMEDIATE
        self._log.events.append(
            SafetyEvent(
                time.monotonic_ns(), self._clock.now_s, code, reaction, message, self._flight_copy()
            )
        )
        if reaction > self.reaction:
            self.reaction = reaction
        if code in LOSES_HOMING:
            self._homing.invalidate(code.name)

    def _act(self, q, v, q_ref, now, p) -> None:
        reaction = self.reaction
        mode = self.mode
        if reaction is NO_REACTION and mode is RUN:
            # Nothing has happened (every cycle of a good run): follow the reference.
            if q_ref is not None:
                self._out_ref.write(q_ref)
                self._ref_safe = q_ref
            return
        if reaction is Reaction.IMMEDIATE:
            mode = SafetyMode.STOPPED
        elif reaction is Reaction.CONTROLLED and mode in (
            SafetyMode.RUN,
            SafetyMode.PROTECTIVE_STOP,
        ):
            mode = SafetyMode.STOPPING
            self._stop_started = now
            self._hold = list(q)
        elif reaction is Reaction.PROTECTIVE and mode is SafetyMode.RUN:
            mode = SafetyMode.PROTECTIVE_STOP
            self._hold = list(self._ref_safe if self._ref_safe is not None else q)
        if mode is SafetyMode.PROTECTIVE_STOP:
            moving = max(abs(x) for x in v) > p.standstill_speed_m_s
            self._timers["standstill"] = (
                self._timers["standstill"] + self._clock.period_s if moving else 0.0
            )
            if self._timers["standstill"] >= p.standstill_time_s:
                self._fault(FaultCode.STANDSTILL_VIOLATED, "motion while holding a protective stop")
                mode = SafetyMode.STOPPING
                self._stop_started = now
                self._hold = list(q)
        if mode is SafetyMode.STOPPING:
            still = max(abs(x) for x in v) < p.standstill_speed_m_s
            if now - self._stop_started >= p.stop_time_s or (
                still and now - self._stop_started > 0.05
            ):
                mode = SafetyMode.STOPPED
        self.mode = mode
        if mode is SafetyMode.RUN and q_ref is not None:
            self._out_ref.write(q_ref)
            self._ref_safe = q_ref
        elif mode in (SafetyMode.PROTECTIVE_STOP, SafetyMode.STOPPING) and self._hold is not None:
            self._out_ref.write(self._hold)
            self._ref_safe = self._hold
        if mode is SafetyMode.STOPPED and self._out_enable.value[0]:
            self._out_enable.write([False])
        if int(mode) != self._mode_written:
            self._out_mode.write([int(mode)])
            self._mode_written = int(mode)

    # -- flight recorder ---------------------------------------------------- #

    def _record(self, now, q, v, q_ref, u) -> None:
        row = (now, *q, *v, *q_ref, *u)
        k = self._flight_rows
        if k < self._flight_size:
            self._flight.append(row)
        else:
            self._flight[k % self._flight_size] = row
        self._flight_rows = k + 1

    def _flight_copy(self) -> np.ndarray:
        """The flight recorder's rows, oldest first, ``(rows, len(FLIGHT_COLUMNS))``."""
        rows = self._flight
        if not rows:
            return np.zeros((0, len(FLIGHT_COLUMNS)))
        start = self._flight_rows % self._flight_size if len(rows) == self._flight_size else 0
        return np.array(rows[start:] + rows[:start], dtype=np.float64)

    def exception_hook(self) -> None:
        self._out_enable.write([False])


def safety_mode_of(components: Iterable[Component]) -> SafetyMode | None:
    """The mode of the first started :class:`SafetyMonitor` among ``components``
    (a graph's ``order``); ``None`` when there is none."""
    for component in components:
        if isinstance(component, SafetyMonitor) and hasattr(component, "mode"):
            return SafetyMode(int(component.mode))
    return None
