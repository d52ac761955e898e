"""``PassivityPID``: the paper's eq. (14), in volts.

``u = -Kp e - Kd v - Ki integral(e + v) dt`` with ``e = q - q_d`` (measured
minus reference), ``v`` the estimated velocity (eq. 15). The output is in
volts (the DAC's), so the gains are V/m, V s/m and V/(m s).

- **Saturation with anti-windup**: ``u`` is clipped to ``+/- u_max_v``; while
  an axis is saturated, its integral does not grow in the direction that
  deepens the saturation (conditional integration).
- **Bumpless start**: at the first cycle the integral is set so that the
  output equals ``initial_output_v`` (0 V: what the actuator card outputs
  while not running), so the control action does not jump.
- A non-finite input never reaches the output: the component outputs 0 V
  and goes to RunTimeError.

Forward-Euler integration of the integral, at the executor's period.
"""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict

from rehabpm.components._common import NO_DATA, joints_port
from rehabpm.rt import Component
from rehabpm.schema import Finite4, NonNegative4, Positive4


class PassivityPIDProperties(BaseModel):
    model_config = ConfigDict(extra="forbid")
    kp_v_per_m: NonNegative4
    kd_v_s_per_m: NonNegative4
    ki_v_per_m_s: NonNegative4
    u_max_v: Positive4 = [5.0, 5.0, 5.0, 5.0]
    initial_output_v: Finite4 = [0.0, 0.0, 0.0, 0.0]


class PassivityPID(Component):
    inputs = (joints_port("q", "m"), joints_port("v", "m/s"), joints_port("q_ref", "m"))
    outputs = (joints_port("u", "V", "control action, volts at the DAC"),)
    Properties = PassivityPIDProperties
    requires = ("clock",)

    def configure_hook(self) -> bool:
        p = self.properties
        # Plain floats: on 4 axes the per-call cost of numpy exceeds the arithmetic.
        self._kp = list(p.kp_v_per_m)
        self._kd = list(p.kd_v_s_per_m)
        self._ki = list(p.ki_v_per_m_s)
        self._u_max = list(p.u_max_v)
        self._u0 = list(p.initial_output_v)
        self._T = self.resources["clock"].period_s
        self._q, self._v, self._q_ref = self.input("q"), self.input("v"), self.input("q_ref")
        self._reads = (self._q.reader(), self._v.reader(), self._q_ref.reader())
        self._out = self.output("u")
        self._u = [0.0] * 4
        self._integral = [0.0] * 4
        return True

    def start_hook(self) -> bool:
        self._first = True
        self._integral = [0.0] * 4
        return True

    def stop_hook(self) -> None:
        self._u = [0.0] * 4

    def update_hook(self) -> None:
        read_q, read_v, read_q_ref = self._reads
        fq, q = read_q()
        fv, v = read_v()
        fr, q_ref = read_q_ref()
        if fq is NO_DATA or fv is NO_DATA or fr is NO_DATA:
            return
        q, v, q_ref = q.tolist(), v.tolist(), q_ref.tolist()
        # One test: a NaN or inf anywhere makes the sum non-finite (so do values
        # near 1e308 whose sum overflows: refused as well).
        if not math.isfinite(sum(q) + sum(v) + sum(q_ref)):
            self._u = [0.0] * 4
            self._out.write(self._u)
            self.error("non-finite input to the PID; output held at 0 V")
            return
        kp, kd, ki, u_max, T = self._kp, self._kd, self._ki, self._u_max, self._T
        integral = self._integral
        u_out = self._u
        first = self._first
        for k in range(4):
            e = q[k] - q_ref[k]
            pd = kp[k] * e + kd[k] * v[k]
            if first and ki[k] > 0.0:
                # Bumpless: the integral that makes u equal the initial output.
                integral[k] = -(pd + self._u0[k]) / ki[k]
            u = -(pd + ki[k] * integral[k])
            step = (e + v[k]) * T  # changes u by -ki * step
            if u > u_max[k]:
                u = u_max[k]
                if step < 0.0:
                    step = 0.0  # would deepen the saturation
            elif u < -u_max[k]:
                u = -u_max[k]
                if step > 0.0:
                    step = 0.0
            integral[k] += step
            u_out[k] = u
        self._first = False
        self._out.write(u_out)

    @property
    def integral(self) -> list[float]:
        """The integral state ``integral(e + v) dt`` (m s), a copy."""
        return list(self._integral)
