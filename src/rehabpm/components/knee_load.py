"""``KneeLoad``: the knee's load estimated online from the measured wrench (docs/interaction.md).

Each cycle, from the measured pose and the force sensor's wrench:

1. The leg's angles at the measured pose (the leg model's two-link chain).
2. The pose's rate and acceleration: filtered differences (first-order, time
   constant ``filter_s``; the encoders resolve 20 um, so raw second
   differences at 1 kHz would be noise).
3. The foot's whole load on the footplate: ``ForceSensing``'s tared wrench
   plus the resting leg's load at the tare pose (the tare took it out; it is a
   constant in the sensor frame, turned into ``{f}`` with the present
   orientation). The plate's wrench on the foot is its opposite, its moment
   moved to the ankle.
4. Inverse dynamics of shank and foot (:func:`rehabpm.patient.leg.knee_load_one`):
   the wrench the thigh exerts on the shank at the knee, in the shank frame,
   at each new sample of the wrench (the sensor's rate; the leg's angles and the
   filters every cycle).

The resource ``leg_model`` is a :class:`rehabpm.patient.loop.LegModel`.

It never raises out of its cycle (issue 25): a measured pose the leg cannot reach (the
ankle farther from the hip than the leg is long) reports ``LEG_UNREACHABLE`` on
``fault``, an estimate that is not a number ``ESTIMATE_NOT_FINITE`` (the safety
monitor's ``knee_fault``: a controlled stop); the sample is skipped and the last estimate
kept, and the estimate resumes with the next pose the leg fits.
"""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict

from rehabpm.components._common import NEW, NO_DATA, FaultOutput, fault_port, pose_port
from rehabpm.components.safety_events import FaultCode
from rehabpm.kinematics import rotate_f_m_one
from rehabpm.rt import Component, PortSpec
from rehabpm.schema import Positive


class KneeLoadProperties(BaseModel):
    model_config = ConfigDict(extra="forbid")
    filter_s: Positive = 0.02
    """Time constant of the pose-rate and acceleration filters, s."""


class KneeLoad(Component):
    inputs = (
        PortSpec("wrench_raw_f", (6,), "float64", "N,N,N,N m,N m,N m",
                 doc="the tared wrench on the footplate in {f}, before the dead band"),
        pose_port("pose", "measured platform pose"),
        PortSpec("leg_angles_in", (4,), "float64", "rad", required=False,
                 doc="the leg's angles at this pose if already computed (PatientSafety's)"),
    )  # fmt: skip
    outputs = (
        PortSpec("knee_load", (6,), "float64", "N,N,N,N m,N m,N m",
                 doc="the thigh's wrench on the shank at the knee, shank frame"),
        PortSpec("leg_angles", (4,), "float64", "rad", doc="hip, knee, knee rotation, ankle"),
        fault_port(),
    )  # fmt: skip
    Properties = KneeLoadProperties
    requires = ("clock", "leg_model")

    def configure_hook(self) -> bool:
        leg = self.resources["leg_model"]
        self._leg = leg
        self._T = self.resources["clock"].period_s
        self._beta = self._T / (self.properties.filter_s + self._T)
        sensor = leg.robot.force_sensor
        self._p_m_s = leg.p_m_sensor.tolist()
        self._p_m_ankle = leg.p_m_ankle.tolist()
        # The resting leg's wrench is constant in {s}, hence in {m}: turned once, here.
        R_m_s, rest_s = sensor.mount_rotation, leg.rest_wrench_s(leg.start_pose)
        self._rest_force_m = (R_m_s @ rest_s[:3]).tolist()
        self._rest_moment_m = (R_m_s @ rest_s[3:]).tolist()
        self._reads = (self.input("wrench_raw_f").reader(), self.input("pose").reader())
        self._read_angles = self.input("leg_angles_in").reader()
        self._out_load = self.output("knee_load")
        self._out_angles = self.output("leg_angles")
        self._fault = FaultOutput(self.output("fault"), self.resources.get("safety_log"))
        return True

    def start_hook(self) -> bool:
        self._last = None
        self._rate = [0.0] * 4
        self._acc = [0.0] * 4
        self._fault.start()
        return True

    def _unreachable(self, pose: list[float], exc: ValueError) -> None:
        self._fault.report(
            FaultCode.LEG_UNREACHABLE,
            f"{self.name}: the measured pose {[round(v, 4) for v in pose]} does not fit the "
            f"leg: {exc}",
        )

    def update_hook(self) -> None:
        read_wrench, read_pose = self._reads
        fw, w = read_wrench()
        fp, pose = read_pose()
        if fw is NO_DATA or fp is NO_DATA:
            return
        pose = pose.tolist()
        fa, given = self._read_angles()
        if fa is NEW:
            angles = given.tolist()
        else:
            try:
                angles = self._leg.angles(pose)
            except ValueError as exc:
                self._unreachable(pose, exc)
                return
        self._out_angles.write(angles)
        rate, acc, beta, T = self._rate, self._acc, self._beta, self._T
        last = self._last
        if last is not None:
            for k in range(4):
                r = rate[k] + beta * ((pose[k] - last[k]) / T - rate[k])
                acc[k] += beta * ((r - rate[k]) / T - acc[k])
                rate[k] = r
        self._last = pose
        if fw is not NEW:
            return  # the sensor is slower than the loop: the estimate changes with its samples
        th, ps = pose[2], pose[3]
        w = w.tolist()
        rf = rotate_f_m_one(th, ps, self._rest_force_m)
        rm = rotate_f_m_one(th, ps, self._rest_moment_m)
        # The foot's load on the plate, moment about the sensor's origin, {f}.
        fx, fy, fz = w[0] + rf[0], w[1] + rf[1], w[2] + rf[2]
        mx, my, mz = w[3] + rm[0], w[4] + rm[1], w[5] + rm[2]
        s = rotate_f_m_one(th, ps, self._p_m_s)
        a = rotate_f_m_one(th, ps, self._p_m_ankle)
        dx, dy, dz = s[0] - a[0], s[1] - a[1], s[2] - a[2]  # sensor origin - ankle
        # The plate on the foot: the opposite wrench; about the ankle: M + (S - A) x F.
        gx, gy, gz = -fx, -fy, -fz
        on_foot = (
            gx, gy, gz,
            -mx + dy * gz - dz * gy, -my + dz * gx - dx * gz, -mz + dx * gy - dy * gx,
        )  # fmt: skip
        try:
            load = self._leg.knee_load(pose, rate, acc, on_foot)
        except ValueError as exc:  # the leg model's LegUnreachableError
            self._unreachable(pose, exc)
            return
        if not math.isfinite(sum(load)):
            self._fault.report(
                FaultCode.ESTIMATE_NOT_FINITE,
                f"{self.name}: knee load {list(load)} at pose {[round(v, 4) for v in pose]}, "
                f"rates {[round(v, 4) for v in rate]}",
            )
            return
        self._out_load.write(load)
