"""The drives as a model-based controller sees them: force at a joint <-> volts at the DAC.

The robot's actuators are voltage-driven DC motors on ball screws (the paper's
amplifier: DAC voltage -> PWM duty -> H-bridge on the supply). Per axis, with
``G`` the motor angle per metre of travel (rad/m), ``eta`` the screw's
efficiency, ``k_t`` the torque constant, ``k_e`` the back-EMF constant, ``R``
the winding's resistance and ``s = V_supply / V_full_duty`` the amplifier's
gain (motor volts per DAC volt):

- the force the motor applies at the joint is ``F = eta G k_t i``;
- the current settles within the winding's ``L / R`` (0.27 ms for the RE 40,
  shorter than one control period) at ``i = (s u - k_e G q_dot) / R``;
- the drive's own inertia and friction load the joint: the rotor's reflected
  inertia ``J_r G^2`` (kg), viscous ``b q_dot`` and Coulomb ``F_c sign(q_dot)``
  friction (screw and motor).

So the DAC voltage that makes force ``F`` at joint speed ``q_dot`` is
``u = (R F / (eta G k_t) + k_e G q_dot) / s`` (:meth:`DriveModel.volts`), and
the force the bodies need becomes the force the motor must make by adding
:meth:`DriveModel.drive_forces`. The back-EMF term is what a voltage-driven
motor needs to move at all: without it, moving at 0.05 m/s costs about 0.85 V
of error signal on the lab's 5P drives. All values are the robot file's
``[drives]`` and ``[amplifier]``; nothing here reads the twin (which
integrates the same equations, ``rehabpm.twin.drives``).

Plain floats, per axis: this runs every control cycle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rehabpm.robot import Robot

__all__ = ["DriveModel"]


@dataclass(frozen=True)
class DriveModel:
    """Per-axis drive constants of a robot (lists of 4 floats, axes ``q13, q23, q33, q42``)."""

    ohm_per_newton: tuple[float, ...]
    """``R / (eta G k_t)``: motor volts per newton at stall, V/N."""
    emf_v_s_per_m: tuple[float, ...]
    """``k_e G``: motor volts per m/s of joint speed, V s/m."""
    dac_per_motor_v: float
    """``1 / s``: DAC volts per motor volt."""
    armature_kg: tuple[float, ...]
    """The rotor's inertia reflected to the joint, ``J_r G^2``, kg."""
    viscous_n_s_per_m: tuple[float, ...]
    coulomb_n: tuple[float, ...]
    """Screw and motor Coulomb friction at the joint, N."""
    max_force_n: tuple[float, ...]
    """The force at the amplifier's current limit, N."""

    @classmethod
    def of(cls, robot: Robot) -> DriveModel:
        d, a = robot.drives, robot.amplifier
        m = d.motor
        G = [float(v) for v in d.motor_rad_per_m]
        newton_per_amp = [float(v) for v in d.force_per_amp_n]
        return cls(
            ohm_per_newton=tuple(m.terminal_resistance_ohm / n for n in newton_per_amp),
            emf_v_s_per_m=tuple(m.back_emf_v_s_per_rad * g for g in G),
            dac_per_motor_v=a.full_duty_input_v / a.supply_voltage_v,
            armature_kg=tuple(float(v) for v in d.reflected_inertia_kg),
            viscous_n_s_per_m=tuple(float(v) for v in d.viscous_friction_n_s_per_m),
            coulomb_n=tuple(float(v) for v in d.total_coulomb_friction_n),
            max_force_n=tuple(a.current_limit_a * n for n in newton_per_amp),
        )

    def volts(self, force_n: list[float], q_dot_m_s: list[float], out: list[float]) -> list[float]:
        """DAC volts ``(4,)`` into ``out`` that make ``force_n`` at joint speeds ``q_dot_m_s``."""
        r, e, s = self.ohm_per_newton, self.emf_v_s_per_m, self.dac_per_motor_v
        for k in range(4):
            out[k] = (r[k] * force_n[k] + e[k] * q_dot_m_s[k]) * s
        return out

    def newtons_per_volt(self) -> list[float]:
        """Joint force per DAC volt at stall, N/V (the lab's current amplifiers: 28.46 N/V)."""
        return [1.0 / (r * self.dac_per_motor_v) for r in self.ohm_per_newton]

    def drive_forces(
        self,
        q_ddot: list[float],
        q_dot: list[float],
        friction_speed: list[float],
        smoothing_m_s: float,
        out: list[float],
    ) -> list[float]:
        """The drives' own load ``(4,)`` into ``out``: ``J_r G^2 q_ddot + b q_dot + F_c s``.

        ``s = tanh(friction_speed / smoothing_m_s)`` is a smooth sign of the speed the
        controller means to move at (its reference, not the noisy estimate), so the
        Coulomb term does not chatter at rest; ``smoothing_m_s = 0``: no Coulomb term.
        """
        m, b, c = self.armature_kg, self.viscous_n_s_per_m, self.coulomb_n
        for k in range(4):
            coulomb = (
                c[k] * math.tanh(friction_speed[k] / smoothing_m_s) if smoothing_m_s > 0.0 else 0.0
            )
            out[k] = m[k] * q_ddot[k] + b[k] * q_dot[k] + coulomb
        return out
