"""The drives of the twin: amplifier, DC motor, screw and brake, as equations.

The equations are written once, on plain floats for one axis (``*_one``),
which is what the twin's inner loop calls (numpy on 4-element arrays costs
more per call than the arithmetic); array forms loop over them. MuJoCo integrates the
mechanics (rotor inertia as the slide's ``armature``, friction as its
``damping`` and ``frictionloss``), this module the electrics.

Amplifier (the paper's): the DAC voltage sets a PWM duty ``|v| / v_full``
(saturating at 100 %), the H-bridge applies ``duty * V_supply`` to the motor
with the sign of ``v``. Averaged over a PWM period (tens of kHz, far above
every other dynamics here) the motor sees that mean voltage. While enabled
the bridge is driven in both quadrants (current may flow back to the supply:
a motor at 0 V is a short, which brakes it); while disabled every switch is
open and no current flows. The bridge's current regulation clamps the
current at ``current_limit_a``.

Motor (electrical): ``L di/dt = u - R i - k_e w``. Its time constant ``L/R``
(0.27 ms for the RE 40) is shorter than the physics step, so it is integrated
exactly over each step with ``u`` and ``w`` held (zero-order hold):
``i+ = i_ss + (i - i_ss) exp(-h R / L)``, ``i_ss = (u - k_e w) / R``, which is
stable for any step. Mechanical: torque ``k_t i``; rotor inertia, friction
and load are the multibody model's.

Transmission: ``w = G q_dot`` with ``G = 2 pi gear / lead`` rad/m; force at
the joint ``F = eta G k_t i`` (constant efficiency in both directions).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rehabpm.robot import Amplifier, Drives, Motor

__all__ = [
    "ElectricalModel",
    "EnabledDrives",
    "FreeMotorResult",
    "bridge_voltage",
    "bridge_voltage_one",
    "joint_force_per_amp",
    "simulate_free_motor",
]


def bridge_voltage_one(dac_v: float, amplifier: Amplifier) -> float:
    """Mean H-bridge output voltage for one DAC voltage, amplifier enabled, V."""
    supply = amplifier.supply_voltage_v
    u = dac_v * (supply / amplifier.full_duty_input_v)
    return supply if u > supply else -supply if u < -supply else u


def bridge_voltage(
    dac_v: np.ndarray, enabled: np.ndarray | bool, amplifier: Amplifier, out: np.ndarray
) -> np.ndarray:
    """Mean H-bridge output voltages for DAC voltages ``(n,)``, written into ``out``."""
    on = np.broadcast_to(np.asarray(enabled, dtype=bool), np.shape(dac_v))
    for k, v in enumerate(np.asarray(dac_v, dtype=float)):
        out[k] = bridge_voltage_one(float(v), amplifier) if on[k] else 0.0
    return out


@dataclass(frozen=True)
class ElectricalModel:
    """Exact one-step update of the motor current (zero-order hold on ``u`` and ``w``)."""

    resistance_ohm: float
    back_emf_v_s_per_rad: float
    decay: float
    """``exp(-h R / L)``: the fraction of the current's transient left after one step."""

    @classmethod
    def for_step(cls, motor: Motor, step_s: float) -> ElectricalModel:
        R = motor.terminal_resistance_ohm
        return cls(
            resistance_ohm=R,
            back_emf_v_s_per_rad=motor.back_emf_v_s_per_rad,
            decay=math.exp(-step_s * R / motor.terminal_inductance_h),
        )

    def step_one(
        self, current_a: float, voltage_v: float, speed_rad_s: float, limit_a: float
    ) -> float:
        """The current after one step from ``current_a`` (plain floats: the twin's inner loop)."""
        steady = (voltage_v - self.back_emf_v_s_per_rad * speed_rad_s) / self.resistance_ohm
        i = steady + (current_a - steady) * self.decay
        return limit_a if i > limit_a else -limit_a if i < -limit_a else i

    def step(
        self,
        current_a: np.ndarray,
        voltage_v: np.ndarray,
        speed_rad_s: np.ndarray,
        limit_a: float,
    ) -> None:
        """Advance ``current_a`` ``(n,)`` in place over one step (:meth:`step_one` per axis)."""
        for k in range(current_a.shape[0]):
            current_a[k] = self.step_one(
                float(current_a[k]), float(voltage_v[k]), float(speed_rad_s[k]), limit_a
            )


@dataclass(frozen=True)
class EnabledDrives:
    """The four drives with their bridges enabled, stepped together: the twin's inner loop.

    :meth:`step` is :func:`bridge_voltage_one` then :meth:`ElectricalModel.step_one`
    for each axis, the same arithmetic in the same order (tests/test_drives.py checks
    it bit for bit), written out in one loop: at 1 kHz the eight calls per step
    cost more than the arithmetic.
    """

    volts_per_dac_v: float
    """``V_supply / v_full``: bridge volts per DAC volt below saturation."""
    supply_v: float
    electrical: ElectricalModel
    limit_a: float
    motor_rad_per_m: tuple[float, ...]
    force_per_amp: tuple[float, ...]

    @classmethod
    def of(cls, drives: Drives, amplifier: Amplifier, step_s: float) -> EnabledDrives:
        return cls(
            volts_per_dac_v=amplifier.supply_voltage_v / amplifier.full_duty_input_v,
            supply_v=amplifier.supply_voltage_v,
            electrical=ElectricalModel.for_step(drives.motor, step_s),
            limit_a=amplifier.current_limit_a,
            motor_rad_per_m=tuple(float(g) for g in drives.motor_rad_per_m),
            force_per_amp=tuple(float(f) for f in joint_force_per_amp(drives)),
        )

    def step(
        self, current_a: list[float], dac_v: list[float], joint_speed_m_s: list[float],
        force_n: list[float],
    ) -> None:  # fmt: skip
        """Advance ``current_a`` in place over one step; the joint forces into ``force_n``."""
        gain, supply, limit = self.volts_per_dac_v, self.supply_v, self.limit_a
        e = self.electrical
        ke, R, decay = e.back_emf_v_s_per_rad, e.resistance_ohm, e.decay
        G, per_amp = self.motor_rad_per_m, self.force_per_amp
        for k in range(len(current_a)):
            u = dac_v[k] * gain
            u = supply if u > supply else -supply if u < -supply else u
            steady = (u - ke * (joint_speed_m_s[k] * G[k])) / R
            i = steady + (current_a[k] - steady) * decay
            i = limit if i > limit else -limit if i < -limit else i
            current_a[k] = i
            force_n[k] = i * per_amp[k]


def joint_force_per_amp(drives: Drives) -> np.ndarray:
    """``eta G k_t``: force at each joint per ampere of motor current, N/A, ``(4,)``."""
    return drives.force_per_amp_n


@dataclass(frozen=True)
class FreeMotorResult:
    """A motor run alone (no transmission) at a constant voltage."""

    speed_rpm: float
    current_a: float
    torque_nm: float


def simulate_free_motor(
    motor: Motor,
    voltage_v: float,
    *,
    duration_s: float,
    step_s: float = 1e-4,
    stalled: bool = False,
) -> FreeMotorResult:
    """Run the twin's motor equations on the bare rotor (inertia and own friction).

    With ``stalled`` the shaft is held: the result's torque is the stall torque.
    Used to check the model against the datasheet (no-load speed, stall torque).
    """
    electrical = ElectricalModel.for_step(motor, step_s)
    current = speed = 0.0
    kt = motor.torque_constant_nm_per_a
    friction = motor.friction_torque_nm
    for _ in range(round(duration_s / step_s)):
        current = electrical.step_one(current, voltage_v, speed, math.inf)
        if stalled:
            continue
        torque = kt * current
        if speed != 0.0 or abs(torque) > friction:
            # Semi-implicit Euler on J dw/dt = k_t i - tau_f sign(w).
            torque -= math.copysign(friction, speed if speed != 0.0 else torque)
            speed += step_s * torque / motor.rotor_inertia_kg_m2
    return FreeMotorResult(
        speed_rpm=speed * 60.0 / (2.0 * math.pi), current_a=current, torque_nm=kt * current
    )
