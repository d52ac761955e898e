"""``VelocityEstimation``: eq. (15), ``v = diag(b_i s / (s + a_i)) q``, discretised exactly.

The discretisation is **ramp-invariant** (first-order hold): it is exact
when ``q`` moves linearly between two samples, which is what a sampled
encoder of a smooth motion looks like. With ``T`` the period::

    v_k = exp(-a T) v_{k-1} + (b / (a T)) (1 - exp(-a T)) (q_k - q_{k-1})

(the ramp response of ``b s / (s + a)``, ``(b / a)(1 - exp(-a t))``, sampled
and differenced twice). For ``b = a`` the estimate of a constant speed is
exact after the filter's transient. The first sample initialises the state
(``q_{-1} = q_0``, ``v = 0``), so the estimate does not spike at start.
"""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict

from rehabpm.components._common import NO_DATA, joints_port
from rehabpm.rt import Component
from rehabpm.schema import Positive4


class VelocityEstimationProperties(BaseModel):
    model_config = ConfigDict(extra="forbid")
    a_rad_s: Positive4
    """Pole of each filter, rad/s."""
    b_rad_s: Positive4
    """Gain of each filter, 1/s (``b = a``: unity gain on the derivative)."""


class VelocityEstimation(Component):
    inputs = (joints_port("q", "m"),)
    outputs = (joints_port("v", "m/s", "estimated joint velocities"),)
    Properties = VelocityEstimationProperties
    requires = ("clock",)

    def configure_hook(self) -> bool:
        T = self.resources["clock"].period_s
        pairs = [
            self.coefficients(a, b, T)
            for a, b in zip(self.properties.a_rad_s, self.properties.b_rad_s, strict=True)
        ]
        self._decay = [d for d, _ in pairs]
        self._gain = [g for _, g in pairs]
        self._in = self.input("q")
        self._read = self._in.reader()
        self._out = self.output("v")
        return True

    def start_hook(self) -> bool:
        self._q_prev: list[float] | None = None
        self._v = [0.0] * 4
        return True

    def update_hook(self) -> None:
        fresh, q = self._read()
        if fresh is NO_DATA:
            return
        q = q.tolist()
        q_prev = self._q_prev
        if q_prev is None:
            q_prev = q  # first sample: no motion yet, no spike
        v, decay, gain = self._v, self._decay, self._gain
        for k in range(4):
            v[k] = decay[k] * v[k] + gain[k] * (q[k] - q_prev[k])
        self._q_prev = q
        self._out.write(v)

    @staticmethod
    def coefficients(a_rad_s: float, b_rad_s: float, period_s: float) -> tuple[float, float]:
        """``(decay, gain)`` of the recursion above, for one axis."""
        decay = math.exp(-a_rad_s * period_s)
        return decay, b_rad_s / (a_rad_s * period_s) * (1.0 - decay)
