"""``Admittance``: the patient's wrench -> the pose the inverse kinematics is given.

Position-based admittance, per task axis ``k`` of ``(x, z, pitch, yaw)`` driven
by the wrench component ``(Fx, Fz, My, Mz)`` of ``wrench_f`` (in ``{f}``, the
moments about the sensor's origin, :mod:`.force_sensing`)::

    M a + D v + K e = u,   u = F - F_ref + F_assist + F_resist,   x = x0 + e

``x0`` the exercise's reference pose (input ``reference``), ``x`` the output
``pose_ref``. The discretisation is exact under a zero-order hold of ``u`` over
the period ``T``: with ``A = [[0, 1], [-K/M, -D/M]]``, ``B = [0, 1/M]``,
``[e, v]_{n+1} = Phi [e, v]_n + Gamma u_n``, ``Phi = expm(A T)``,
``Gamma = int_0^T expm(A s) ds B``, both from one ``expm`` of the augmented
``[[A, B], [0, 0]] T`` at configure (any ``K >= 0``, ``K = 0`` included). The
cycle is two multiply-adds per state and axis in plain floats.

**State.** In ``active`` and ``resistive`` the state is the offset ``e`` (the
lab's: the offset is added to the reference pose), so a moving ``x0`` carries
the admittance with it and ``K`` pulls the offset to 0. In
``active_assisted`` the state is the pose ``x`` itself (``K`` pulls it towards
``x0``): the robot does not follow the reference by itself, only under the
patient's force and the assistance, which is what assist-as-needed needs.
``velocity`` is the state's ``v``.

**Modes** (:class:`InteractionMode`):

- ``passive``, ``isometric``: ``pose_ref = x0`` exactly (position control;
  the wrench is still read, e.g. recorded by others); velocity and assist 0.
- ``active``: the admittance as configured (transparent with ``K = 0``).
- ``resistive``: ``D + resistive_damping``, ``K + resistive_stiffness``, and a
  force opposing the motion ``-resistive_force tanh(v / resistive_velocity_scale)``
  (a sign smoothed over the velocity scale, taken from the previous cycle's
  ``v``: no chattering at rest, Coulomb-like above the scale).
- ``active_assisted``: assist-as-needed after Emken et al. (JNER 2007), a
  leaky integral of the position deficit, per axis::

      F_a <- f F_a + alpha g T (x0 - x),   f = exp(-T / assist_forgetting_s)

  bounded by ``+/- assist_max``; ``alpha F_a`` is added to ``u`` and output as
  ``assist``. The forgetting factor makes the assistance fade once the patient
  supplies the force (``F_a`` falls by ``f`` per cycle when the deficit is 0).
  With ``assist_direction_gating`` the lab's alpha: the angle between the
  patient's sagittal force ``(Fx, Fz)`` and the reference's velocity
  ``(dx0/dt, dz0/dt)`` (consecutive samples) gives a target 1 within 45 deg,
  0 beyond 90 deg, linear between; alpha moves towards it by at most
  ``assist_gating_rate_per_s`` (the lab: 0.01 per 10 ms sample). Departure:
  below ``assist_gating_force_n`` (no intention to read) or with a still
  reference the target is 1, so a passive patient is helped and only a patient
  who pushes away from the intended direction is not pushed against. Without
  gating alpha is 1.

  Defaults: ``g = 3 D /s`` per axis and ``assist_forgetting_s = 1 s``. At low
  frequency the assistance is a spring ``g tau`` towards ``x0``: on a ramp of
  speed ``w`` the steady deficit is ``D w / (g tau) = w x 0.33 s`` (1.7 cm at
  5 cm/s), and a patient who does not push follows a 5 cm / 4 cm, 0.1 Hz
  sagittal circle-like reference within 2 cm after 5 s (the test). With
  ``K = 0`` the loop ``M s^3 + (D + M/tau) s^2 + (D/tau) s + g`` is stable
  while ``g < D (D/M + 1/tau) / tau`` (Routh): ``5.47 D /s`` with the lab's
  active set, a margin of 1.8. ``configure`` refuses an ``assist_gain`` whose
  discrete loop (assistance, admittance, one cycle) is unstable.

**Compliant** (input ``compliant`` = 1, latched until the next start; the
patient's safety sets it on a force limit or a spasm): whatever the mode, the
pose yields to the wrench from where it was, ``M a + compliant_damping v = F``,
no stiffness, reference or assistance, clipped to the pose box.

**Limits, without wind-up.** After each step, per axis: the offset is clipped
to ``[offset_min, offset_max]`` and the pose to ``[pose_min, pose_max]`` (the
safety box); ``blocked`` (+1 / -1) forbids the state to move towards + / -
this cycle (the pose brakes to rest in that direction within ``limit_deceleration``);
a pose the IK cannot reach (``inverse_one`` raises) reverts every
axis that moved to its previous state and forbids that direction until the
state moves back or ``ik_retry_s`` has passed (an unreachable ``inverse_one``
costs ~0.3 ms, so it is not retried every cycle). In each case the velocity
component pointing outward is zeroed and the state stays at the limit, so
motion back is immediate. The assistance does not integrate outward on a
limited axis.
"""

from __future__ import annotations

import math
from enum import StrEnum

import numpy as np
import scipy.linalg
from pydantic import BaseModel, ConfigDict, model_validator

from rehabpm.components._common import NO_DATA, pose_port
from rehabpm.components.force_sensing import WRENCH_UNIT
from rehabpm.kinematics import KinematicsError, inverse_one
from rehabpm.rt import Component, ComponentError, PortSpec
from rehabpm.schema import Finite4, NonNegative, NonNegative4, Positive, Positive4

__all__ = [
    "AXIS_FORCE_UNIT",
    "Admittance",
    "AdmittanceProperties",
    "InteractionMode",
    "braking_distance",
    "exact_discretisation",
]

AXIS_FORCE_UNIT = "N,N,N m,N m"
"""Unit of a per-axis generalised force ``(Fx, Fz, My, Mz)``."""


class InteractionMode(StrEnum):
    PASSIVE = "passive"
    ACTIVE_ASSISTED = "active_assisted"
    ACTIVE = "active"
    RESISTIVE = "resistive"
    ISOMETRIC = "isometric"


class AdmittanceProperties(BaseModel):
    """Per-axis values are ``(x, z, pitch, yaw)``: kg / kg m^2, N s/m / N m s/rad, N/m / N m/rad."""

    model_config = ConfigDict(extra="forbid")
    mode: InteractionMode = InteractionMode.ACTIVE
    mass: Positive4 = [200.0, 200.0, 5.0, 1000.0]
    damping: NonNegative4 = [894.0, 894.0, 22.35, 4470.0]
    stiffness: NonNegative4 = [0.0, 0.0, 0.0, 0.0]
    force_ref: Finite4 = [0.0, 0.0, 0.0, 0.0]
    """``F_ref`` (N, N, N m, N m) while the ``force_ref`` input is unconnected."""
    offset_min: Finite4 = [-0.15, -0.15, -0.35, -0.35]
    offset_max: Finite4 = [0.15, 0.15, 0.35, 0.35]
    pose_min: Finite4 = [-0.10, 0.60, -0.25, -0.12]
    pose_max: Finite4 = [0.12, 0.85, 0.25, 0.12]
    """The box the pose stays in. ``pose_min[k] == pose_max[k]``: axis ``k`` is held at that
    value (an exercise that prescribes it, e.g. the footplate's pitch)."""
    check_reachability: bool = True
    ik_retry_s: Positive = 0.05
    resistive_damping: NonNegative4 = [894.0, 894.0, 22.35, 4470.0]
    resistive_stiffness: NonNegative4 = [0.0, 0.0, 0.0, 0.0]
    resistive_force: NonNegative4 = [0.0, 0.0, 0.0, 0.0]
    resistive_velocity_scale: Positive4 = [0.01, 0.01, 0.05, 0.05]
    """m/s, m/s, rad/s, rad/s."""
    assist_gain: NonNegative4 = [2682.0, 2682.0, 67.05, 13410.0]
    """``g``: N per m of deficit per s (N m per rad per s on pitch and yaw)."""
    assist_forgetting_s: Positive = 1.0
    assist_max: NonNegative4 = [100.0, 100.0, 10.0, 50.0]
    assist_direction_gating: bool = False
    assist_gating_rate_per_s: Positive = 1.0
    assist_gating_force_n: NonNegative = 2.0
    max_velocity: Positive4 = [0.08, 0.08, 0.3, 0.3]
    """The state's speed limit per axis (m/s, m/s, rad/s, rad/s): below the safety layer's
    reference speed limits, whatever the patient pushes."""
    limit_deceleration: Positive4 = [0.5, 0.5, 2.0, 2.0]
    """Towards a bound of ``[pose_min, pose_max]`` the speed is held to
    ``sqrt(2 a d)`` (``d`` the distance left): the pose stops at the bound within this
    deceleration instead of in one cycle (m/s^2, m/s^2, rad/s^2, rad/s^2)."""
    stroke_margin_m: NonNegative = 0.0035
    """With ``check_reachability``: the joints stay this far inside their strokes (more
    than the safety layer's 3 mm, so the admittance never asks what it refuses; a joint
    that starts closer keeps to where it started)..."""
    joint_deceleration_m_s2: Positive = 0.5
    """...and slow down towards those bounds within this deceleration (the whole step is
    scaled, so the pose keeps its direction): no stop in one cycle at a stroke."""
    compliant_damping: NonNegative4 = [894.0, 894.0, 22.35, 4470.0]
    """The damping while the ``compliant`` input is 1 (the patient's safety asks it): no
    stiffness, no reference, no assistance; the lab's transparent damping."""

    @model_validator(mode="after")
    def _check_bounds(self) -> AdmittanceProperties:
        for k in range(4):
            lo, hi = self.offset_min[k], self.offset_max[k]
            if not lo <= 0.0 <= hi or lo == hi:
                raise ValueError(
                    f"offset_min[{k}] = {lo} and offset_max[{k}] = {hi} must bracket 0 "
                    "(offset_min <= 0 <= offset_max, not equal)"
                )
            if not self.pose_min[k] <= self.pose_max[k]:
                raise ValueError(
                    f"pose_min[{k}] = {self.pose_min[k]} must not be above "
                    f"pose_max[{k}] = {self.pose_max[k]} (equal: the axis is held)"
                )
        return self


def exact_discretisation(
    mass: float, damping: float, stiffness: float, period_s: float
) -> tuple[tuple[float, float, float, float], tuple[float, float]]:
    """``Phi`` (row-major ``(4,)``) and ``Gamma`` ``(2,)`` of ``M a + D v + K e = u`` held over T.

    One ``expm`` of ``[[0, 1, 0], [-K/M, -D/M, 1/M], [0, 0, 0]] T`` =
    ``[[Phi, Gamma], [0, 1]]`` (Van Loan's augmented matrix).
    """
    aug = np.array(
        [
            [0.0, 1.0, 0.0],
            [-stiffness / mass, -damping / mass, 1.0 / mass],
            [0.0, 0.0, 0.0],
        ]
    )
    E = scipy.linalg.expm(aug * period_s)
    phi = (float(E[0, 0]), float(E[0, 1]), float(E[1, 0]), float(E[1, 1]))
    return phi, (float(E[0, 2]), float(E[1, 2]))


def braking_distance(max_velocity: float, limit_deceleration: float, period_s: float) -> float:
    """How far from a bound of the pose box the admittance may brake (m or rad): the step
    is capped only where the speed exceeds what stops at the bound within
    ``limit_deceleration``, and at most ``max_velocity`` that is the discrete profile's
    ``v^2 / (2 a) + v T / 2`` (the inverse of :func:`_braking_speed`). Farther than this from
    every bound the configured law ``M a + D v + K e = u`` holds unchanged."""
    v, a = max_velocity, limit_deceleration
    return v * v / (2.0 * a) + 0.5 * v * period_s


def _braking_speed(room: float, aT: float, T: float) -> float:
    """The largest speed from which a profile moving ``v T`` per cycle and slowing by at
    most ``aT`` (deceleration times period) per cycle stops within ``room``: the
    discrete ``sqrt(2 a d)``, ``v = a T (sqrt(1/4 + 2 d / (a T^2)) - 1/2)``."""
    if room <= 0.0:
        return 0.0
    return aT * (math.sqrt(0.25 + 2.0 * room / (aT * T)) - 0.5)


class Admittance(Component):
    """``wrench_f`` -> ``pose_ref = x0 + e`` with the interaction mode's dynamics."""

    inputs = (
        PortSpec("wrench_f", (6,), unit=WRENCH_UNIT, doc="patient's wrench in {f} (ForceSensing)"),
        pose_port("reference", "x0: the exercise's reference pose"),
        PortSpec(
            "force_ref",
            (4,),
            unit=AXIS_FORCE_UNIT,
            required=False,
            doc="F_ref per axis; unconnected: the property",
        ),
        PortSpec(
            "blocked",
            (4,),
            required=False,
            doc="per axis +1 / -1: motion towards + / - forbidden this cycle; 0 free",
        ),
        PortSpec(
            "compliant",
            (1,),
            required=False,
            doc="1: yield to the patient from where the pose is (latched; PatientSafety)",
        ),
    )
    outputs = (
        pose_port("pose_ref", "pose for the inverse kinematics (x, z, pitch, yaw)"),
        PortSpec("velocity", (4,), unit="m/s,m/s,rad/s,rad/s", doc="the admittance state's v"),
        PortSpec("assist", (4,), unit=AXIS_FORCE_UNIT, doc="assistance alpha F_a added to u"),
    )
    Properties = AdmittanceProperties
    requires = ("robot", "clock")

    def configure_hook(self) -> bool:
        p = self.properties
        T = float(self.resources["clock"].period_s)
        self._T = T
        self._geometry = self.resources["robot"].geometry
        mode = p.mode
        self._position_mode = mode in (InteractionMode.PASSIVE, InteractionMode.ISOMETRIC)
        self._absolute = mode is InteractionMode.ACTIVE_ASSISTED
        self._assisted = self._absolute
        resistive = mode is InteractionMode.RESISTIVE
        M = list(p.mass)
        D = [p.damping[k] + (p.resistive_damping[k] if resistive else 0.0) for k in range(4)]
        K = [p.stiffness[k] + (p.resistive_stiffness[k] if resistive else 0.0) for k in range(4)]
        self._M, self._D, self._K = M, D, K
        self._phi, self._gamma = [], []
        for k in range(4):
            phi, gamma = exact_discretisation(M[k], D[k], K[k], T)
            self._phi.append(phi)
            self._gamma.append(gamma)
        self._coulomb = list(p.resistive_force) if resistive else [0.0] * 4
        self._v_scale = list(p.resistive_velocity_scale)
        self._has_coulomb = any(c > 0.0 for c in self._coulomb)
        for k in range(4):
            # Explicit in v: the smoothed sign's slope c/v_s acts as a damping taken one
            # cycle late; its step T c / (v_s M) must stay well below 1.
            if T * self._coulomb[k] / (self._v_scale[k] * M[k]) >= 0.5:
                raise ComponentError(
                    f"{self.name}: resistive_force[{k}] = {self._coulomb[k]} over "
                    f"resistive_velocity_scale[{k}] = {self._v_scale[k]} is too steep for "
                    f"mass[{k}] = {M[k]} at T = {T} s (needs T c / (v_s M) < 0.5)",
                    component=self.name,
                )
        self._f = math.exp(-T / p.assist_forgetting_s)
        self._gT = [g * T for g in p.assist_gain]
        self._a_max = list(p.assist_max)
        if self._assisted:
            for k in range(4):
                if p.assist_gain[k] == 0.0:
                    continue  # no loop on this axis (with K = 0 its pose is a pure integrator)
                radius = self._assist_loop_radius(k)
                if radius >= 1.0:
                    raise ComponentError(
                        f"{self.name}: assist_gain[{k}] = {p.assist_gain[k]} makes the "
                        f"assistance loop unstable (spectral radius {radius:.6f} >= 1) with "
                        f"mass {M[k]}, damping {D[k]}, stiffness {K[k]}, "
                        f"assist_forgetting_s {p.assist_forgetting_s}",
                        component=self.name,
                    )
        self._gating = self._assisted and p.assist_direction_gating
        self._alpha_step = p.assist_gating_rate_per_s * T
        self._gate_force = p.assist_gating_force_n
        self._cos45 = math.cos(math.pi / 4)
        self._v_max = list(p.max_velocity)
        self._aT = [a * T for a in p.limit_deceleration]
        self._off_lo, self._off_hi = list(p.offset_min), list(p.offset_max)
        self._pose_lo, self._pose_hi = list(p.pose_min), list(p.pose_max)
        self._force_ref_default = list(p.force_ref)
        self._check_ik = p.check_reachability
        self._ik_retry_cycles = max(1, math.ceil(p.ik_retry_s / T - 1e-9))
        g = self._geometry
        self._q_lo = (g.q_min_m + p.stroke_margin_m).tolist()
        self._q_hi = (g.q_max_m - p.stroke_margin_m).tolist()
        self._aT_joint = p.joint_deceleration_m_s2 * T
        self._read_wrench = self.input("wrench_f").reader()
        self._read_ref = self.input("reference").reader()
        self._read_force_ref = self.input("force_ref").reader()
        self._read_blocked = self.input("blocked").reader()
        self._read_compliant = self.input("compliant").reader()
        self._compliant_phi, self._compliant_gamma = [], []
        for k in range(4):
            phi, gamma = exact_discretisation(M[k], p.compliant_damping[k], 0.0, T)
            self._compliant_phi.append(phi)
            self._compliant_gamma.append(gamma)
        out = self.output_ports
        self._out_pose, self._out_v, self._out_assist = (
            out["pose_ref"],
            out["velocity"],
            out["assist"],
        )
        return True

    def _assist_loop_radius(self, k: int) -> float:
        """Spectral radius of the discrete loop (x, v, F_a) of axis ``k``, no patient force."""
        p00, p01, p10, p11 = self._phi[k]
        g0, g1 = self._gamma[k]
        f, gT = self._f, self._gT[k]
        # F_a' = f F_a - gT x (x0 = 0, so the spring's K x0 is 0; K is inside Phi);
        # x' = p00 x + p01 v + g0 F_a'.
        A = np.array(
            [
                [p00 - g0 * gT, p01, g0 * f],
                [p10 - g1 * gT, p11, g1 * f],
                [-gT, 0.0, f],
            ]
        )
        return float(np.max(np.abs(np.linalg.eigvals(A))))

    def start_hook(self) -> bool:
        self._first = True
        self._s = [0.0] * 4
        self._v = [0.0] * 4
        self._fa = [0.0] * 4
        self._alpha = 1.0
        self._limit = [0] * 4
        self._ik_block = [0] * 4
        self._ik_countdown = 0
        self._x = [0.0] * 4
        self._x0_prev = [0.0] * 4
        self._assist_out = [0.0] * 4
        self.ik_rejections = 0
        """Steps refused because the IK could not reach them (since start)."""
        self.stroke_brakings = 0
        """Steps scaled down near a joint's stroke (since start): the law did not hold."""
        self.blocked_brakings = 0
        """Steps braked because ``blocked`` forbade their direction (since start)."""
        self.compliant = False
        """Latched once the ``compliant`` input was 1."""
        self._compliant_x = [0.0] * 4
        self._last_out = None
        self._before_out = None
        self._q_prev = None
        g = self._geometry
        self._q_lo = (g.q_min_m + self.properties.stroke_margin_m).tolist()
        self._q_hi = (g.q_max_m - self.properties.stroke_margin_m).tolist()
        return True

    def _turn_compliant(self, x0: list[float]) -> None:
        """From now on: no stiffness, no reference, no assistance, the compliant damping,
        from the pose last output (latched)."""
        self.compliant = True
        here = list(self._last_out if self._last_out is not None else x0)
        before = self._before_out if self._before_out is not None else here
        self._compliant_x = here
        self._position_mode = self._absolute = self._assisted = False
        self._has_coulomb = False
        self._K = [0.0] * 4
        self._phi, self._gamma = self._compliant_phi, self._compliant_gamma
        self._s = [0.0] * 4
        # The pose keeps the speed it had (no step in velocity), then yields.
        self._v = [(here[k] - before[k]) / self._T for k in range(4)]
        self._x = list(here)
        self._x0_prev = list(here)
        self._first = False

    # -- the cycle -------------------------------------------------------- #

    def update_hook(self) -> None:
        fresh, ref = self._read_ref()
        if fresh is NO_DATA:
            return
        x0 = ref.tolist()
        fresh, w = self._read_wrench()
        if fresh is NO_DATA:
            F = [0.0, 0.0, 0.0, 0.0]
        else:
            wl = w.tolist()
            F = [wl[0], wl[2], wl[4], wl[5]]  # (Fx, Fz, My, Mz) drive (x, z, pitch, yaw)
        fresh, fr = self._read_force_ref()
        F_ref = self._force_ref_default if fresh is NO_DATA else fr.tolist()
        fresh, bl = self._read_blocked()
        blocked = None if fresh is NO_DATA else bl.tolist()
        total = sum(x0) + sum(F) + sum(F_ref) + (sum(blocked) if blocked is not None else 0.0)
        if not math.isfinite(total):
            self.error("non-finite reference, wrench, force_ref or blocked; pose held")
            return
        if not self.compliant:
            fresh, c = self._read_compliant()
            if fresh is not NO_DATA and c[0] > 0.5:
                self._turn_compliant(x0)
        if self.compliant:
            # Yield from where the pose was (the frozen x0), with every limit as before.
            x0 = self._compliant_x
            F_ref = [0.0, 0.0, 0.0, 0.0]
        if self._position_mode:
            self._before_out, self._last_out = self._last_out, x0
            self._out_pose.write(x0)
            if self._first:
                self._out_v.write(self._v)
                self._out_assist.write(self._assist_out)
                self._first = False
            return
        absolute = self._absolute
        s, v, x = self._s, self._v, self._x
        if self._first:
            self._first = False
            for k in range(4):
                s[k] = x0[k] if absolute else 0.0
                x[k] = x0[k]
                self._x0_prev[k] = x0[k]
        if self._assisted:
            alpha = self._update_alpha(F, x0) if self._gating else 1.0
            fa, f, gT, a_max, limit, assist = (
                self._fa,
                self._f,
                self._gT,
                self._a_max,
                self._limit,
                self._assist_out,
            )
            for k in range(4):
                inc = alpha * gT[k] * (x0[k] - x[k])
                if limit[k] * inc > 0.0:
                    inc = 0.0  # no integration outward on a limited axis
                a = f * fa[k] + inc
                if a > a_max[k]:
                    a = a_max[k]
                elif a < -a_max[k]:
                    a = -a_max[k]
                fa[k] = a
                assist[k] = alpha * a
        K, phi, gamma = self._K, self._phi, self._gamma
        coulomb, v_scale = self._coulomb, self._v_scale
        off_lo, off_hi, pose_lo, pose_hi = self._off_lo, self._off_hi, self._pose_lo, self._pose_hi
        ik_block, limit, assist = self._ik_block, self._limit, self._assist_out
        aT, T = self._aT, self._T
        s_old = s.copy()
        for k in range(4):
            u = F[k] - F_ref[k]
            if absolute:
                u += assist[k] + K[k] * x0[k]
            if self._has_coulomb:
                u -= coulomb[k] * math.tanh(v[k] / v_scale[k])
            p00, p01, p10, p11 = phi[k]
            g0, g1 = gamma[k]
            sk, vk = s[k], v[k]
            s_new = p00 * sk + p01 * vk + g0 * u
            v_new = p10 * sk + p11 * vk + g1 * u
            step = s_new - sk
            b = blocked[k] if blocked is not None else 0.0
            ib = ik_block[k]
            if ib and ib * step <= 0.0:
                ik_block[k] = ib = 0  # moving away from the IK limit lifts its block
            if ib:
                s_new = sk
                if v_new * step > 0.0:
                    v_new = 0.0
            elif (b > 0.0 and step > 0.0) or (b < 0.0 and step < 0.0):
                # Blocked (the patient's range of motion near): brake to rest in that
                # direction within the deceleration, never in one cycle.
                self.blocked_brakings += 1
                slower = max(abs(vk) - aT[k], 0.0)
                v_new = slower if step > 0.0 else -slower
                s_new = sk + v_new * T
            base = x0[k] if absolute else 0.0
            # Speed: the limit, and towards a bound what stops there within the deceleration
            # (the step itself is capped, so the discrete profile stops exactly at the bound).
            step = s_new - sk
            x_now = x0[k] + sk - base
            if step > 0.0:
                cap = min(self._v_max[k], _braking_speed(pose_hi[k] - x_now, aT[k], T))
                if step > cap * T:
                    s_new = sk + cap * T
                    v_new = min(v_new, cap)
            elif step < 0.0:
                cap = min(self._v_max[k], _braking_speed(x_now - pose_lo[k], aT[k], T))
                if -step > cap * T:
                    s_new = sk - cap * T
                    v_new = max(v_new, -cap)
            e = s_new - base
            lim = 0
            if e > off_hi[k]:
                e, lim = off_hi[k], 1
            elif e < off_lo[k]:
                e, lim = off_lo[k], -1
            xk = x0[k] + e
            if xk > pose_hi[k]:
                xk, lim = pose_hi[k], 1
            elif xk < pose_lo[k]:
                xk, lim = pose_lo[k], -1
            if lim * v_new > 0.0:
                v_new = 0.0
            limit[k] = lim
            s[k] = xk - x0[k] + base
            v[k] = v_new
            x[k] = xk
        if self._check_ik:
            self._check_reachable(x0, s_old)
        self._x0_prev = x0
        self._before_out, self._last_out = self._last_out, list(x)
        self._out_pose.write(x)
        self._out_v.write(v)
        if self._assisted:
            self._out_assist.write(assist)

    def _check_reachable(self, x0: list[float], s_old: list[float]) -> None:
        """Revert the axes that moved if the IK cannot reach the new pose (see the module)."""
        ik_block = self._ik_block
        if self._ik_countdown:
            self._ik_countdown -= 1
            if not self._ik_countdown:
                ik_block[:] = [0, 0, 0, 0]
        x = self._x
        try:
            q = inverse_one(self._geometry, x[0], x[1], x[2], x[3])
        except KinematicsError:
            q = None
        if q is not None:
            q = self._brake_at_strokes(x0, s_old, q)
            if q is not None:
                self._q_prev = q
                return
        self.ik_rejections += 1
        s, v, limit = self._s, self._v, self._limit
        base_abs = self._absolute
        for k in range(4):
            step = s[k] - s_old[k]
            if step == 0.0:
                continue
            s[k] = s_old[k]
            x[k] = s_old[k] if base_abs else x0[k] + s_old[k]
            if v[k] * step > 0.0:
                v[k] = 0.0
            direction = 1 if step > 0.0 else -1
            ik_block[k] = direction
            limit[k] = direction
        self._ik_countdown = self._ik_retry_cycles

    def _brake_at_strokes(self, x0: list[float], s_old: list[float], q) -> list[float] | None:
        """Scale this cycle's step so that no joint comes closer to its stroke (less the
        margin) than it can stop within the joint deceleration; ``None`` if even a scaled
        step leaves the strokes (the caller reverts it)."""
        q = list(q)
        q_prev = self._q_prev
        if q_prev is None:
            # A joint that starts inside the margin keeps to where it started.
            self._q_lo = [min(lo, qj) for lo, qj in zip(self._q_lo, q, strict=True)]
            self._q_hi = [max(hi, qj) for hi, qj in zip(self._q_hi, q, strict=True)]
            return q
        ratio = 1.0
        aT, T = self._aT_joint, self._T
        for j in range(4):
            dq = q[j] - q_prev[j]
            if dq > 0.0:
                room = self._q_hi[j] - q_prev[j]
            elif dq < 0.0:
                room = q_prev[j] - self._q_lo[j]
            else:
                continue
            cap = T * _braking_speed(room, aT, T)  # the largest step, m per cycle
            if abs(dq) > cap:
                ratio = min(ratio, cap / abs(dq))
        if ratio >= 1.0:
            return q
        self.stroke_brakings += 1
        s, v, x = self._s, self._v, self._x
        base_abs = self._absolute
        for k in range(4):
            s[k] = s_old[k] + ratio * (s[k] - s_old[k])
            x[k] = s[k] if base_abs else x0[k] + s[k]
            v[k] *= ratio
        try:
            return list(inverse_one(self._geometry, x[0], x[1], x[2], x[3]))
        except KinematicsError:
            return None

    def _update_alpha(self, F: list[float], x0: list[float]) -> float:
        """The lab's direction gating: alpha towards its target, rate limited."""
        fx, fz = F[0], F[1]
        vx, vz = x0[0] - self._x0_prev[0], x0[1] - self._x0_prev[1]  # T cancels in the angle
        fn, vn = math.hypot(fx, fz), math.hypot(vx, vz)
        if fn < self._gate_force or vn == 0.0:
            target = 1.0
        else:
            c = (fx * vx + fz * vz) / (fn * vn)
            if c >= self._cos45:
                target = 1.0
            elif c <= 0.0:
                target = 0.0
            else:  # linear in the angle between 45 and 90 degrees
                target = (math.pi / 2 - math.acos(c)) / (math.pi / 4)
        alpha, step = self._alpha, self._alpha_step
        if target > alpha + step:
            alpha += step
        elif target < alpha - step:
            alpha -= step
        else:
            alpha = target
        self._alpha = alpha
        return alpha

    # -- inspection ------------------------------------------------------- #

    @property
    def offset(self) -> list[float]:
        """``e = x - x0`` per axis of the last output (m, m, rad, rad), a copy."""
        return [self._x[k] - self._x0_prev[k] for k in range(4)]

    @property
    def assist_force(self) -> list[float]:
        """``F_a`` per axis before alpha (N, N, N m, N m), a copy."""
        return list(self._fa)

    @property
    def alpha(self) -> float:
        """The direction gating's factor (1 without gating)."""
        return self._alpha
