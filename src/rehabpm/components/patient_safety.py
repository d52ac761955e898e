"""``PatientSafety``: the patient's safety checks, every cycle.

docs/safety.md, "The patient's safety", gives each threshold's reason.

It watches what the robot's own safety layer cannot see: the force between
the footplate and the patient, the leg's range of motion and the force
sensor itself. It acts in two steps, so that the robot never stiffens
against the patient:

1. at once, on the cycle a check trips: ``compliant`` = 1 (the admittance
   yields), ``hold`` = 1 (the exercise reference brakes to rest), and near a
   range-of-motion limit ``blocked`` forbids the task directions that would
   move the leg further;
2. then ``fault`` carries a :class:`~rehabpm.components.safety_events.FaultCode`
   to the :class:`~rehabpm.components.safety.SafetyMonitor` (its
   ``patient_fault`` input), which stops with the code's reaction.

Checks (the thresholds are properties):

a. **Interaction force and torque** (the norm of ``(Fx, Fy, Fz)`` and of
   ``(Mx, My, Mz)`` of ``wrench_f``, ``{f}``) over ``force_limit_n`` /
   ``torque_limit_nm``: compliant at once; ``PATIENT_FORCE_LIMIT``
   (protective hold) after ``compliant_time_s``, or earlier once both are
   below ``release_fraction`` of their limits and the platform is at rest.
b. **Spasm**: the force opposing the motion rising faster than
   ``spasm_rate_n_per_s`` (over ``spasm_window_s``) while above
   ``spasm_force_n``: the same sequence, ``SPASM``. The opposing force is the
   generalised force ``(Fx, Fz, My / l, Mz / l)`` (``l = moment_arm_m``) against
   the unit motion in ``(x, z, pitch l, yaw l)``; at rest, the norm of its change since
   the rest began (what the relaxed leg itself puts on the plate away from the tare pose
   is no effort). Its rise is the
   change of the (low-passed) generalised force over the window along the present
   opposing direction (at rest, along the force itself): a steady force is no rise when
   the platform comes to rest, starts moving or turns back (the measures differ across
   those switches, the force does not).
c. **Range of motion** from the measured pose through the ``leg_model``
   resource (``angles(pose) -> 4 angles``, ``min_rad``, ``max_rad``): within
   ``rom_margin_deg`` of a limit, the task directions whose finite-difference
   derivative ``d angle / d pose`` moves the angle towards it are ``blocked``
   (+1: motion towards + forbidden, -1: towards -); moving towards the limit
   also asks ``hold``. The derivative is computed only near a limit. Beyond
   a limit by more than ``rom_tolerance_deg``: ``RANGE_OF_MOTION``. A measured pose
   the leg does not fit (``angles`` raises ``ValueError``: the ankle out of the leg's
   reach): ``LEG_UNREACHABLE`` (a controlled stop: the leg model and the platform
   disagree, so these checks are blind).
d. **The force sensor**: a status with a flag of ``FAULTY`` (``SILENT``,
   ``SATURATED``, ``SENSOR_ERROR``; ``NOT_STARTED`` after
   ``sensor_startup_s``), a non-finite wrench, a wrench bit-identical on more
   than ``frozen_samples`` consecutive new samples (an all-zero sample, what
   a dead band gives at rest, carries no noise and is not counted), or a
   drifting bias: at rest for ``rest_time_s``, the force low-passed with
   ``drift_filter_s`` moving more than ``drift_band_n`` from its value when
   the rest began: ``FORCE_SENSOR``. ``STALE`` (the 200 Hz sensor under a
   1 kHz loop) is normal.

Motion (for "opposing", "towards" and "at rest"): the measured pose's finite
difference, low-passed with ``velocity_filter_s``. The optional ``velocity``
input (the admittance's offset velocity, which leads the measurement) adds:
at rest needs it still too, and moving towards a range limit counts by it
as well.

Each fault is raised once per run (latched here); ``fault`` shows the last
one raised (one new code per cycle when several come at once), and
``fault_messages`` keeps each one's message with the numbers (the monitor
appends it to its event when given this component as its ``patient_safety``
resource). ``compliant`` and the protective ``hold`` stay latched.

Per cycle: plain floats; ``leg_model.angles`` once (four more times near a
limit); a preallocated ring for the spasm rate.
"""

from __future__ import annotations

import math
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

from rehabpm.components._common import NEW, NO_DATA, pose_port
from rehabpm.components.force_sensing import WRENCH_UNIT
from rehabpm.components.safety_events import FaultCode
from rehabpm.hardware.force import FAULTY, ForceStatus
from rehabpm.rt import Component, PortSpec
from rehabpm.schema import NonNegative, Positive

__all__ = ["POSE_VELOCITY_UNIT", "PatientSafety", "PatientSafetyProperties"]

POSE_VELOCITY_UNIT = "m/s,m/s,rad/s,rad/s"
"""Unit of a pose-velocity port ``(x, z, pitch, yaw)`` rates."""

_NOT_STARTED = int(ForceStatus.NOT_STARTED)
_FAULTY_NOW = int(FAULTY) & ~_NOT_STARTED
_DEG = math.pi / 180.0
_FD_STEP = 1e-5
"""Finite-difference step of ``d angle / d pose`` (m or rad)."""


def _slow(v: list[float], v_lin: float, v_rot: float) -> bool:
    """Every axis of a pose velocity within the rest speeds (m/s for x, z; rad/s)."""
    return abs(v[0]) <= v_lin and abs(v[1]) <= v_lin and abs(v[2]) <= v_rot and (abs(v[3]) <= v_rot)


class PatientSafetyProperties(BaseModel):
    """Thresholds of the patient's safety (docs/safety.md says why each)."""

    model_config = ConfigDict(extra="forbid")
    force_limit_n: Positive = 150.0
    torque_limit_nm: Positive = 15.0
    compliant_time_s: NonNegative = 0.5
    release_fraction: Annotated[float, Field(gt=0.0, lt=1.0)] = 0.5
    spasm_detection: bool = True
    """Check (b). Off where the patient's own effort is the exercise (active, resistive,
    isometric: a voluntary push against a limit rises as fast as a spasm); the force and
    torque limits still hold."""
    drift_detection: bool = True
    """Check (d)'s drift. Off where the patient may push at rest (a steady voluntary
    effort looks like a drifting bias); frozen, silent, saturated still checked."""
    spasm_rate_n_per_s: Positive = 100.0
    spasm_force_n: Positive = 40.0
    spasm_window_s: Positive = 0.05
    spasm_filter_s: NonNegative = 0.015
    """The generalised force is low-passed with this time constant before its rise is taken
    (0: not): the twin's interaction force swings by +/-15 N from sample to sample in a
    passive motion (the strapped foot shaken at the loop's rate), which read as 950 N/s
    between two single samples and tripped the check on a relaxed leg."""
    moment_arm_m: Positive = 0.1
    rom_margin_deg: NonNegative = 5.0
    rom_tolerance_deg: NonNegative = 2.0
    rom_gradient_min: Positive = 0.05
    """A task axis counts for a leg angle when ``|d angle / d axis|`` exceeds this
    (rad per m for x and z, rad per rad for pitch and yaw)."""
    rom_rate_rad_s: NonNegative = 0.005
    """"Moving towards a limit": the angle's rate towards it above this."""
    frozen_samples: int = Field(20, ge=1)
    rest_speed_m_s: Positive = 0.002
    rest_speed_rad_s: Positive = 0.01
    rest_time_s: Positive = 1.0
    drift_filter_s: Positive = 2.0
    drift_band_n: Positive = 5.0
    velocity_filter_s: Positive = 0.02
    rest_filter_s: Positive = 0.2
    """The drift check's "at rest" is judged on the pose's speed filtered this slowly:
    with ``velocity_filter_s`` the encoders' 20 um steps and the platform's vibration
    keep the speed about the 2 mm/s threshold, and the rest never began."""
    sensor_startup_s: NonNegative = 1.0
    """How long after start ``NOT_STARTED`` (or no status yet) is tolerated."""


class PatientSafety(Component):
    """The patient's safety: compliance at once, then a fault code for the safety monitor."""

    inputs = (
        PortSpec(
            "wrench_f", (6,), unit=WRENCH_UNIT, doc="the patient's wrench on the footplate, {f}"
        ),
        PortSpec("force_status", (1,), doc="ForceStatus flags as a float"),
        pose_port("pose", "the measured platform pose (x, z, pitch, yaw) in {f}"),
        PortSpec(
            "velocity",
            (4,),
            unit=POSE_VELOCITY_UNIT,
            required=False,
            doc="pose velocity (the admittance's); unconnected: from the measured pose",
        ),
        PortSpec(
            "wrench_raw_f",
            (6,),
            unit=WRENCH_UNIT,
            required=False,
            doc="the wrench before the dead band, for the frozen and drift checks",
        ),
    )
    outputs = (
        PortSpec("fault", (1,), doc="FaultCode value of the last fault raised (0: none)"),
        PortSpec("compliant", (1,), doc="1: the admittance must turn compliant now"),
        PortSpec("blocked", (4,), doc="per task axis: +1 / -1 motion towards + / - forbidden"),
        PortSpec("hold", (1,), doc="1: the exercise reference brakes to rest and stays"),
        PortSpec("leg_angles", (4,), unit="rad", doc="hip, knee flexion, knee rotation, ankle"),
    )
    Properties = PatientSafetyProperties
    requires = ("clock", "robot", "leg_model")

    def configure_hook(self) -> bool:
        p = self.properties
        self._clock = self.resources["clock"]
        T = self._clock.period_s
        self._T = T
        leg = self.resources["leg_model"]
        self._log = self.resources.get("safety_log")
        self._angles_of = leg.angles
        self._min = [float(x) for x in leg.min_rad]
        self._max = [float(x) for x in leg.max_rad]
        if len(self._min) != 4 or len(self._max) != 4:
            self.error_reason = "leg_model.min_rad and max_rad must have 4 angles each"
            return False
        for i in range(4):
            if not self._min[i] < self._max[i]:
                self.error_reason = f"leg_model.min_rad[{i}] must be below max_rad[{i}]"
                return False
        self._reads = tuple(
            self.input(n).reader()
            for n in ("wrench_f", "force_status", "pose", "velocity", "wrench_raw_f")
        )
        out = self.output_ports
        self._out_fault, self._out_compliant = out["fault"], out["compliant"]
        self._out_blocked, self._out_hold = out["blocked"], out["hold"]
        self._out_angles = out["leg_angles"]
        self._window_n = max(1, round(p.spasm_window_s / T))
        self._margin = p.rom_margin_deg * _DEG
        self._tolerance = p.rom_tolerance_deg * _DEG
        self._keep_v = math.exp(-T / p.velocity_filter_s)
        self._keep_rest = math.exp(-T / p.rest_filter_s)
        self._keep_spasm = math.exp(-T / p.spasm_filter_s) if p.spasm_filter_s > 0.0 else 0.0
        self._keep_drift = math.exp(-T / p.drift_filter_s)
        return True

    def start_hook(self) -> bool:
        self._t_start = self._clock.now_s
        self._raised: set[FaultCode] = set()
        self._pending: list[FaultCode] = []
        self.fault_messages: dict[FaultCode, str] = {}
        self._fault_value = 0.0
        self._compliant = False
        self._hold_latched = False
        self._force_t0: float | None = None
        self._spasm_t0: float | None = None
        self._ring = [[0.0] * 4 for _ in range(self._window_n)]
        self._ring_i = 0
        self._ring_filled = False
        self._g_lp = [0.0] * 4
        self._rest_origin: list[float] | None = None
        self._pose_prev: list[float] | None = None
        self._v_filtered = [0.0] * 4
        self._v_slow = [0.0] * 4
        self._rest_s = 0.0
        self._drift_lp: list[float] | None = None
        self._drift_ref: list[float] | None = None
        self._last_sample: list[float] | None = None
        self._same = 0
        self._angles = [0.0] * 4
        self._blocked = [0.0] * 4
        self._rom_hold = False
        for port, value in (
            (self._out_fault, [0.0]),
            (self._out_compliant, [0.0]),
            (self._out_blocked, self._blocked),
            (self._out_hold, [0.0]),
        ):
            port.write(value)
        return True

    # -- faults ---------------------------------------------------------------- #

    def _raise(self, code: FaultCode, message: str) -> None:
        if code in self._raised:
            return
        self._raised.add(code)
        self.fault_messages[code] = message
        if self._log is not None:  # the monitor's event carries the numbers
            self._log.report(code, message)
        self._pending.append(code)

    # -- the cycle --------------------------------------------------------------- #

    def update_hook(self) -> None:
        p = self.properties
        read_wrench, read_status, read_pose, read_velocity, read_raw = self._reads
        now, T = self._clock.now_s, self._T
        fw, wrench = read_wrench()
        fs, status_value = read_status()
        fp, pose_value = read_pose()
        fv, velocity_value = read_velocity()
        fr, raw_value = read_raw()

        # d. the sensor's status; STALE and PACKETS_LOST are normal.
        status = _NOT_STARTED if fs is NO_DATA else int(status_value[0])
        # Before its first sample a sensor is silent too: that is still its start-up.
        if (
            now - self._t_start > p.sensor_startup_s
            if status & _NOT_STARTED
            else status & _FAULTY_NOW
        ):
            self._raise(
                FaultCode.FORCE_SENSOR,
                f"force sensor status {ForceStatus(status)!r} ({status}) at t = {now:.3f} s",
            )
        w = wrench.tolist() if fw is not NO_DATA else None
        if w is not None and not math.isfinite(sum(w)):
            self._raise(FaultCode.FORCE_SENSOR, f"non-finite wrench {w}")
            w = None

        # Motion: the velocity input, else the measured pose's filtered difference.
        pose = pose_value.tolist() if fp is not NO_DATA else None
        if pose is not None and not math.isfinite(sum(pose)):
            pose = None  # the safety monitor judges a non-finite measurement
        vf, vs = self._v_filtered, self._v_slow
        if pose is not None:
            prev = self._pose_prev
            if prev is not None:
                keep, keep_slow = self._keep_v, self._keep_rest
                for j in range(4):
                    d = (pose[j] - prev[j]) / T
                    vf[j] = keep * vf[j] + (1.0 - keep) * d
                    vs[j] = keep_slow * vs[j] + (1.0 - keep_slow) * d
            self._pose_prev = pose
        motion = vf
        commanded = velocity_value.tolist() if fv is not NO_DATA else None
        if commanded is not None and not math.isfinite(sum(commanded)):
            commanded = None
        v_lin, v_rot = p.rest_speed_m_s, p.rest_speed_rad_s
        commanded_slow = commanded is None or _slow(commanded, v_lin, v_rot)
        still = commanded_slow and _slow(vf, v_lin, v_rot)
        resting = commanded_slow and _slow(vs, v_lin, v_rot)
        self._rest_s = self._rest_s + T if resting else 0.0

        if w is not None:
            self._check_forces(w, motion, still, now, p)
        sample = raw_value.tolist() if fr is not NO_DATA else w
        if sample is not None and math.isfinite(sum(sample)):
            fresh = fr is NEW if fr is not NO_DATA else fw is NEW
            self._check_sensor(sample, fresh, p)
        if pose is not None:
            self._check_range(pose, motion, commanded, p)

        # Outputs.
        if self._pending:
            self._fault_value = float(self._pending.pop(0))
        self._out_fault.write([self._fault_value])
        self._out_compliant.write([1.0 if self._compliant else 0.0])
        self._out_blocked.write(self._blocked)
        hold = self._hold_latched or self._rom_hold
        self._out_hold.write([1.0 if hold else 0.0])
        self._out_angles.write(self._angles)

    # a. and b. ------------------------------------------------------------------- #

    def _check_forces(self, w, motion, still, now, p) -> None:
        fx, fy, fz, mx, my, mz = w
        force = math.sqrt(fx * fx + fy * fy + fz * fz)
        torque = math.sqrt(mx * mx + my * my + mz * mz)
        if (force > p.force_limit_n or torque > p.torque_limit_nm) and self._force_t0 is None:
            self._force_t0 = now
            self._compliant = self._hold_latched = True
            self._force_first = (force, torque)
        t0 = self._force_t0
        if t0 is not None and FaultCode.PATIENT_FORCE_LIMIT not in self._raised:
            rf = p.release_fraction
            released = still and force < rf * p.force_limit_n and torque < rf * p.torque_limit_nm
            if now - t0 >= p.compliant_time_s - 1e-12 or released:
                f0, m0 = self._force_first
                self._raise(
                    FaultCode.PATIENT_FORCE_LIMIT,
                    f"interaction force {f0:.1f} N / moment {m0:.2f} N m over the limits "
                    f"{p.force_limit_n} N / {p.torque_limit_nm} N m at t = {t0:.3f} s; "
                    f"compliant for {now - t0:.3f} s, then hold",
                )
        # The force opposing the motion, in (x, z, pitch l, yaw l) (module docstring): the
        # generalised force low-passed, its rise over the window taken along the present
        # opposing direction (a steady force does not rise when the motion stops, starts or
        # turns back, whichever measure of "opposing" applies).
        arm = p.moment_arm_m
        vx, vz, wp, wy = motion[0], motion[1], motion[2] * arm, motion[3] * arm
        g, ring, i = self._g_lp, self._ring, self._ring_i
        if self._ring_filled:
            keep, take = self._keep_spasm, 1.0 - self._keep_spasm
            g[0] = keep * g[0] + take * fx
            g[1] = keep * g[1] + take * fz
            g[2] = keep * g[2] + take * my / arm
            g[3] = keep * g[3] + take * mz / arm
        else:
            g[0], g[1], g[2], g[3] = fx, fz, my / arm, mz / arm
            for row in ring:
                row[:] = g
            self._ring_filled = True
        gx, gz, gp, gy = g
        speed = math.sqrt(vx * vx + vz * vz + wp * wp + wy * wy)
        if still or speed == 0.0:
            # At rest: the load's change since the rest began (the relaxed leg's own load
            # differs from the tare's away from the tare pose: the decline squat's far end
            # holds 55 N of it, no effort and no spasm).
            origin = self._rest_origin
            if origin is None:
                origin = self._rest_origin = [gx, gz, gp, gy]
            dx, dz, dp, dy = gx - origin[0], gz - origin[1], gp - origin[2], gy - origin[3]
            opposing = math.sqrt(dx * dx + dz * dz + dp * dp + dy * dy)
            scale = 1.0 / opposing if opposing > 0.0 else 0.0
            ux, uz, up, uy = dx * scale, dz * scale, dp * scale, dy * scale
        else:
            self._rest_origin = None
            ux, uz, up, uy = -vx / speed, -vz / speed, -wp / speed, -wy / speed
            opposing = gx * ux + gz * uz + gp * up + gy * uy
        old = ring[i]
        rise = (gx - old[0]) * ux + (gz - old[1]) * uz + (gp - old[2]) * up + (gy - old[3]) * uy
        rate = rise / (len(ring) * self._T)
        old[0], old[1], old[2], old[3] = gx, gz, gp, gy
        self._ring_i = (i + 1) % len(ring)
        if (
            p.spasm_detection
            and rate > p.spasm_rate_n_per_s
            and opposing > p.spasm_force_n
            and self._spasm_t0 is None
        ):
            self._spasm_t0 = now
            self._compliant = self._hold_latched = True
            self._spasm_first = (opposing, rate)
        t0 = self._spasm_t0
        if t0 is not None and FaultCode.SPASM not in self._raised:
            released = still and opposing < p.release_fraction * p.spasm_force_n
            if now - t0 >= p.compliant_time_s - 1e-12 or released:
                f0, r0 = self._spasm_first
                self._raise(
                    FaultCode.SPASM,
                    f"opposing force {f0:.1f} N rising at {r0:.0f} N/s (limits "
                    f"{p.spasm_force_n} N, {p.spasm_rate_n_per_s} N/s) at t = {t0:.3f} s; "
                    f"compliant for {now - t0:.3f} s, then hold",
                )

    # d. frozen and drifting ------------------------------------------------------- #

    def _check_sensor(self, sample, fresh, p) -> None:
        if fresh:
            if sample == self._last_sample and any(sample):
                self._same += 1
                if self._same > p.frozen_samples:
                    self._raise(
                        FaultCode.FORCE_SENSOR,
                        f"wrench frozen: {self._same} new samples in a row equal to {sample} "
                        f"(limit {p.frozen_samples})",
                    )
            else:
                self._same = 0
            self._last_sample = sample
        if not p.drift_detection:
            return
        lp = self._drift_lp
        if lp is None:
            self._drift_lp = lp = sample[:3]
        else:
            keep = self._keep_drift
            for j in range(3):
                lp[j] = keep * lp[j] + (1.0 - keep) * sample[j]
        if self._rest_s < p.rest_time_s:
            self._drift_ref = None
            return
        ref = self._drift_ref
        if ref is None:
            self._drift_ref = list(lp)
            return
        moved = math.sqrt(sum((lp[j] - ref[j]) ** 2 for j in range(3)))
        if moved > p.drift_band_n:
            self._raise(
                FaultCode.FORCE_SENSOR,
                f"force bias drifting at rest: the low-passed force moved {moved:.2f} N "
                f"(band {p.drift_band_n} N) after {self._rest_s:.2f} s at rest",
            )

    # c. range of motion ------------------------------------------------------------- #

    def _check_range(self, pose, motion, commanded, p) -> None:
        try:
            angles = self._angles_of(pose)
        except ValueError as exc:
            self._raise(
                FaultCode.LEG_UNREACHABLE,
                f"the measured pose {[round(v, 4) for v in pose]} does not fit the leg: {exc}",
            )
            self._rom_hold = True
            return
        self._angles = angles = [float(a) for a in angles]
        lo, hi, margin, tol = self._min, self._max, self._margin, self._tolerance
        blocked = self._blocked
        near = False
        for i in range(4):
            a = angles[i]
            if a > hi[i] + tol or a < lo[i] - tol:
                limit = hi[i] if a > hi[i] else lo[i]
                self._raise(
                    FaultCode.RANGE_OF_MOTION,
                    f"leg angle {i} = {a / _DEG:.2f} deg beyond its limit {limit / _DEG:.2f} deg "
                    f"by more than {p.rom_tolerance_deg} deg",
                )
            if a > hi[i] - margin or a < lo[i] + margin:
                near = True
        if not near:
            if self._rom_hold or any(blocked):
                blocked[:] = [0.0, 0.0, 0.0, 0.0]
                self._rom_hold = False
            return
        gradient = self._gradient(pose, angles)
        depth = [-math.inf] * 4
        new_blocked = [0.0] * 4
        threshold = p.rom_gradient_min
        for i in range(4):
            a = angles[i]
            if a > hi[i] - margin:
                towards, into = 1.0, a - (hi[i] - margin)
            elif a < lo[i] + margin:
                towards, into = -1.0, (lo[i] + margin) - a
            else:
                continue
            g = gradient[i]
            rate = towards * sum(g[j] * motion[j] for j in range(4))
            if commanded is not None:
                rate = max(rate, towards * sum(g[j] * commanded[j] for j in range(4)))
            if rate > p.rom_rate_rad_s:
                self._rom_hold = True
            for j in range(4):
                gj = towards * g[j]
                if abs(gj) > threshold and into > depth[j]:
                    # Conflicting limits on one axis: the angle furthest into its margin wins.
                    depth[j] = into
                    new_blocked[j] = 1.0 if gj > 0.0 else -1.0
        blocked[:] = new_blocked

    def _gradient(self, pose, angles) -> list[list[float]]:
        """``d angle_i / d pose_j`` by forward differences (backward where the leg does not fit)."""
        columns = []
        for j in range(4):
            shifted = list(pose)
            shifted[j] += _FD_STEP
            try:
                moved = self._angles_of(shifted)
                column = [(moved[i] - angles[i]) / _FD_STEP for i in range(4)]
            except ValueError:
                shifted[j] = pose[j] - _FD_STEP
                try:
                    moved = self._angles_of(shifted)
                    column = [(angles[i] - moved[i]) / _FD_STEP for i in range(4)]
                except ValueError:
                    # Out of the leg's reach both ways: this axis moves no angle it can
                    # tell (never raise out of the cycle; the next pose that does not fit
                    # is LEG_UNREACHABLE).
                    column = [0.0, 0.0, 0.0, 0.0]
            columns.append(column)
        return [[columns[j][i] for j in range(4)] for i in range(4)]

    @property
    def leg_angles_rad(self) -> list[float]:
        return list(self._angles)
