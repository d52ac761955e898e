"""``EncoderCard``: the counter card's 32-bit counts -> joint lengths (m).

Each channel is unwrapped: the difference of two readings taken modulo
``2**32`` and read as signed is the motion between them (valid while an axis
moves less than half the counter range per cycle, 2**31 counts = 43 km on
limbs 1-3). ``q = q_home + counts / counts_per_m``: the homing offset
``q_home`` is the joint vector at the pose where the counters read 0
(the home pose after the twin's power-up, or ``home_pose`` given).
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict

from rehabpm.components._common import joints_port
from rehabpm.kinematics import inverse
from rehabpm.rt import Component
from rehabpm.schema import Finite4


class EncoderCardProperties(BaseModel):
    model_config = ConfigDict(extra="forbid")
    home_pose: Finite4 | None = None
    """Pose at which the counters read 0; default: the robot's home pose."""


class EncoderCard(Component):
    outputs = (joints_port("q", "m", "measured joint lengths (q13, q23, q33, q42)"),)
    Properties = EncoderCardProperties
    requires = ("encoder", "robot")

    def configure_hook(self) -> bool:
        robot = self.resources["robot"]
        home = self.properties.home_pose
        self._q_home = inverse(
            robot.geometry, robot.geometry.home_pose if home is None else home
        ).tolist()
        per_count = 1.0 / (robot.drives.motor_rad_per_m * robot.cards.counts_per_motor_rad)
        self._m_per_count = per_count.tolist()
        self._modulus = 1 << robot.cards.counter_bits
        self._encoder = self.resources["encoder"]
        self._out = self.output("q")
        return True

    def start_hook(self) -> bool:
        self._last = self._encoder.read().tolist()
        self._counts = [0] * 4
        self._q = [0.0] * 4  # scratch: the port copies it
        return True

    def update_hook(self) -> None:
        raw = self._encoder.read().tolist()
        modulus = self._modulus
        half = modulus >> 1
        counts, last, q = self._counts, self._last, self._q
        q_home, m_per_count = self._q_home, self._m_per_count
        for k in range(4):
            counts[k] += (raw[k] - last[k] + half) % modulus - half
            q[k] = q_home[k] + counts[k] * m_per_count[k]
        self._last = raw
        self._out.write(q)
