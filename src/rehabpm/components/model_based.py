"""Model-based controllers: PD with gravity compensation, computed torque, LABC and ILC.

Each is a component with the same ports as the paper's PID plus the measured
pose, and outputs DAC volts like it, so every one goes through the safety
layer and the cards unchanged::

    q (encoders), v (velocity estimate), q_ref (the safety monitor's), pose (PoseEstimation)
        -> force law (N, per joint) -> + the drives' own load -> volts (DriveModel) -> u

- :class:`PDGravity` (the lab's PDG): ``F = Kp e + Kd e_dot + g(pose)``;
- :class:`ComputedTorque` (CTC): ``F = M(pose) a + h(pose, v)`` with
  ``a = a_ref + Kd e_dot + Kp e`` (``Kp = w^2``, ``Kd = 2 zeta w``);
- :class:`LinearAlgebraController` (LABC, Scaglia et al. 2025): a two-stage
  discrete law, desired velocity then desired acceleration, through the model;
- :class:`IterativeLearning` (ILC): PDG plus a feedforward learned across the
  repetitions of a periodic reference (PD-type).

``e = q_ref - q`` (reference minus measured, as a control law is written;
``rehabpm.analysis`` reports measured minus reference). The model is
:class:`rehabpm.dynamics.DynamicsModel` (the bodies of the robot file) and
:class:`rehabpm.dynamics.drives.DriveModel` (rotor inertia, friction, the
voltage drive's back-EMF). Derivations: ``docs/control.md``.

The reference's velocity, acceleration and next sample come from its last
three samples (second-order backward differences, quadratic extrapolation),
so the controllers need nothing but ``q_ref``, and a reference the safety
monitor holds gives zero feed-forward within three cycles. At the first
cycle the history is the first reference (no feed-forward jump).

A non-finite input or a model failure (an unreachable measured pose) never
reaches the output: the component writes 0 V and goes to RunTimeError.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from rehabpm.components._common import NO_DATA, joints_port, pose_port
from rehabpm.dynamics import DynamicsModel
from rehabpm.dynamics.drives import DriveModel
from rehabpm.rt import Component
from rehabpm.schema import NonNegative4, Positive, Positive4

__all__ = [
    "ComputedTorque",
    "IterativeLearning",
    "LinearAlgebraController",
    "PDGravity",
    "ilc_learning_rate",
]


def ilc_learning_rate(repetitions: int) -> float:
    """The lab's learning rate over ``N`` repetitions: ``alpha = 2^(10 / (N + 9)) - 1``."""
    if repetitions < 1:
        raise ValueError(f"ilc_learning_rate: expected N >= 1 repetitions, got {repetitions}")
    return 2.0 ** (10.0 / (repetitions + 9)) - 1.0


class ModelBasedProperties(BaseModel):
    model_config = ConfigDict(extra="forbid")
    u_max_v: Positive4 = [5.0, 5.0, 5.0, 5.0]
    """The command's saturation, V (the lab's 5 V)."""
    friction_compensation: bool = True
    """Add the drives' nominal viscous and (smoothed) Coulomb friction to the force."""
    friction_smoothing_m_s: Positive = 0.005
    """Speed at which the Coulomb term's smooth sign reaches tanh(1) = 76 %."""
    footplate: bool = False
    """Count the force sensor's boot as a body on the platform."""
    back_emf_speed: Literal["measured", "desired"] = "measured"
    """The speed whose back-EMF the command adds (docs/control.md): ``"measured"`` cancels
    the voltage drive's electrical damping, so the motor makes the force asked for (what a
    current amplifier does); ``"desired"`` (the law's desired speed) leaves that damping
    acting on the speed error."""


class _ModelBased(Component):
    """What the model-based laws share: the reference's history, the model, the drives."""

    inputs = (
        joints_port("q", "m"),
        joints_port("v", "m/s"),
        joints_port("q_ref", "m"),
        pose_port("pose", "measured platform pose"),
    )
    outputs = (joints_port("u", "V", "control action, volts at the DAC"),)
    requires = ("clock", "robot")

    def configure_hook(self) -> bool:
        p = self.properties
        robot = self.resources["robot"]
        self._T = self.resources["clock"].period_s
        self._clock = self.resources["clock"]
        self._model = DynamicsModel(robot, footplate=p.footplate)
        self._drive = DriveModel.of(robot)
        self._u_max = list(p.u_max_v)
        self._smoothing = p.friction_smoothing_m_s if p.friction_compensation else 0.0
        self._viscous = p.friction_compensation
        self._emf_measured = p.back_emf_speed == "measured"
        self._reads = tuple(self.input(n).reader() for n in ("q", "v", "q_ref", "pose"))
        self._out = self.output("u")
        self._u = [0.0] * 4
        self._force = [0.0] * 4
        self._load = [0.0] * 4
        self._zero = [0.0] * 4
        self._v_ref, self._a_ref, self._r_next = [0.0] * 4, [0.0] * 4, [0.0] * 4
        return self.configure_law()

    def configure_law(self) -> bool:
        return True

    def start_hook(self) -> bool:
        self._r1: list[float] | None = None
        self._r2: list[float] | None = None
        self._t0 = self._clock.now_s
        self.start_law()
        return True

    def start_law(self) -> None:
        pass

    def stop_hook(self) -> None:
        self._u = [0.0] * 4

    def _fail(self, reason: str) -> None:
        self._u = [0.0] * 4
        self._out.write(self._u)
        self.error(reason)

    def drive_load(self, a: list[float], v: list[float], speed: list[float]) -> list[float]:
        """The drives' inertia and (if compensated) friction for acceleration ``a``."""
        return self._drive.drive_forces(
            a, v if self._viscous else self._zero, speed, self._smoothing, self._load
        )

    def inverse_model(self, pose, v, a, speed) -> list[float]:
        """The motors' force for joint acceleration ``a`` at the measured ``pose`` and ``v``:
        the bodies' ``M a + h`` (:meth:`DynamicsModel.joint_forces`) plus the drives' load
        (the Coulomb term's sign at ``speed``)."""
        bodies = self._model.joint_forces(pose, v, a)
        load = self.drive_load(a, v, speed)
        force = self._force
        for k in range(4):
            force[k] = bodies[k] + load[k]
        return force

    def update_hook(self) -> None:
        read_q, read_v, read_r, read_pose = self._reads
        fq, q = read_q()
        fv, v = read_v()
        fr, r = read_r()
        fp, pose = read_pose()
        if fq is NO_DATA or fv is NO_DATA or fr is NO_DATA or fp is NO_DATA:
            return
        q, v, r, pose = q.tolist(), v.tolist(), r.tolist(), pose.tolist()
        if not math.isfinite(sum(q) + sum(v) + sum(r) + sum(pose)):
            self._fail(f"non-finite input to {type(self).__name__}; output held at 0 V")
            return
        r1 = r if self._r1 is None else self._r1
        r2 = r1 if self._r2 is None else self._r2
        T = self._T
        v_ref, a_ref, r_next = self._v_ref, self._a_ref, self._r_next  # reused: no allocation
        for k in range(4):
            v_ref[k] = (3.0 * r[k] - 4.0 * r1[k] + r2[k]) / (2.0 * T)
            a_ref[k] = (r[k] - 2.0 * r1[k] + r2[k]) / (T * T)
            r_next[k] = 3.0 * r[k] - 3.0 * r1[k] + r2[k]
        self._r2, self._r1 = r1, r
        self.desired_speed = v_ref
        try:
            force = self.law(q, v, r, pose, v_ref, a_ref, r_next)
        except ValueError as exc:
            self._fail(f"{type(self).__name__}: the model failed at pose {pose}: {exc}")
            return
        u = self._drive.volts(force, v if self._emf_measured else self.desired_speed, self._u)
        u_max = self._u_max
        for k in range(4):
            if u[k] > u_max[k]:
                u[k] = u_max[k]
            elif u[k] < -u_max[k]:
                u[k] = -u_max[k]
        if not math.isfinite(sum(u)):
            self._fail(f"{type(self).__name__}: non-finite command; output held at 0 V")
            return
        self._out.write(u)

    def law(self, q, v, r, pose, v_ref, a_ref, r_next) -> list[float]:
        """The force per joint (N) the motors must make, drives' own load included."""
        raise NotImplementedError


# --------------------------------------------------------------------------- #
# PD with gravity compensation
# --------------------------------------------------------------------------- #


class PDGravityProperties(ModelBasedProperties):
    kp_n_per_m: NonNegative4
    kd_n_s_per_m: NonNegative4
    friction_compensation: bool = False
    back_emf_speed: Literal["measured", "desired"] = "desired"


class PDGravity(_ModelBased):
    """``F = Kp (q_ref - q) + Kd (v_ref - v) + g(pose)``: the lab's PDG, in newtons.

    The lab ran ``Kp = 27 394 N/m`` and ``Kv = 109.75 N s/m``. The volts come from
    :class:`DriveModel` (with the back-EMF at the measured speed), so the gains
    are forces whatever the amplifier.
    """

    Properties = PDGravityProperties

    def configure_law(self) -> bool:
        self._kp = list(self.properties.kp_n_per_m)
        self._kd = list(self.properties.kd_n_s_per_m)
        return True

    def pd_gravity(self, q, v, r, pose, v_ref) -> list[float]:
        g = self._model.gravity(pose)
        kp, kd, force = self._kp, self._kd, self._force
        for k in range(4):
            force[k] = kp[k] * (r[k] - q[k]) + kd[k] * (v_ref[k] - v[k]) + g[k]
        return force

    def law(self, q, v, r, pose, v_ref, a_ref, r_next) -> list[float]:
        force = self.pd_gravity(q, v, r, pose, v_ref)
        if self._viscous:
            load = self.drive_load(self._zero, v, v_ref)
            for k in range(4):
                force[k] += load[k]
        return force


# --------------------------------------------------------------------------- #
# Computed torque
# --------------------------------------------------------------------------- #


class ComputedTorqueProperties(ModelBasedProperties):
    natural_frequency_rad_s: Positive4
    """``w`` of the error's dynamics ``e'' + 2 zeta w e' + w^2 e = 0``, per joint."""
    damping_ratio: Positive = 1.0


class ComputedTorque(_ModelBased):
    """``F = M(pose) a + h(pose, v) + drives``, ``a = a_ref + 2 zeta w e_dot + w^2 e``.

    ``M a + h`` is one call of :meth:`DynamicsModel.joint_forces` at the measured
    pose and speeds; the drives add the rotor's inertia and the friction.
    """

    Properties = ComputedTorqueProperties

    def configure_law(self) -> bool:
        p = self.properties
        self._kp = [w * w for w in p.natural_frequency_rad_s]
        self._kd = [2.0 * p.damping_ratio * w for w in p.natural_frequency_rad_s]
        self._a = [0.0] * 4
        return True

    def law(self, q, v, r, pose, v_ref, a_ref, r_next) -> list[float]:
        a, kp, kd = self._a, self._kp, self._kd
        for k in range(4):
            a[k] = a_ref[k] + kd[k] * (v_ref[k] - v[k]) + kp[k] * (r[k] - q[k])
        return self.inverse_model(pose, v, a, v_ref)


# --------------------------------------------------------------------------- #
# The linear-algebra-based controller (LABC)
# --------------------------------------------------------------------------- #


class LinearAlgebraControllerProperties(ModelBasedProperties):
    k1: float = Field(0.75, gt=0.0, lt=1.0)
    """Position stage: the error left after one period of ``gains_period_s`` (the lab: 0.75)."""
    k2: float = Field(0.5, gt=0.0, lt=1.0)
    """Velocity stage: the same for the velocity error (the lab: 0.5)."""
    gains_period_s: Positive = 0.01
    """The period the gains are given for (the lab's 10 ms); docs/control.md."""


class LinearAlgebraController(_ModelBased):
    """The two-stage discrete law of Scaglia et al. (2025), derived in docs/control.md.

    At cycle ``n`` (period ``T``), with ``e_n = r_n - q_n`` and ``r_{n+1}`` the next
    reference sample::

        v*_n = (r_{n+1} - k1 e_n - q_n) / T           # so that e_{n+1} = k1 e_n
        a*_n = (v*_n - k2 (v*_{n-1} - v_n) - v_n) / T  # so that v-error_{n+1} = k2 v-error_n
        F_n  = M(pose_n) a*_n + h(pose_n, v_n) + drives(a*_n, v_n)

    At a period ``T`` other than ``gains_period_s`` (``T0``) the gains are
    ``k^(T / T0)``: the same decay of the error per second.
    """

    Properties = LinearAlgebraControllerProperties

    def configure_law(self) -> bool:
        p = self.properties
        ratio = self._T / p.gains_period_s
        self._k1 = p.k1**ratio
        self._k2 = p.k2**ratio
        self._a = [0.0] * 4
        # v*_n and v*_{n-1}: two buffers swapped each cycle (no allocation in the loop).
        self._v_star, self._v_star_last = [0.0] * 4, [0.0] * 4
        return True

    def start_law(self) -> None:
        self._first = True

    def law(self, q, v, r, pose, v_ref, a_ref, r_next) -> list[float]:
        T, k1, k2 = self._T, self._k1, self._k2
        v_star, last, a = self._v_star, self._v_star_last, self._a
        first = self._first
        for k in range(4):
            v_star[k] = (r_next[k] - k1 * (r[k] - q[k]) - q[k]) / T
        for k in range(4):
            previous = v[k] if first else last[k]
            a[k] = (v_star[k] - k2 * (previous - v[k]) - v[k]) / T
        self._first = False
        self._v_star, self._v_star_last = last, v_star  # this cycle's v* is next's previous
        self.desired_speed = v_star
        return self.inverse_model(pose, v, a, v_star)

    @property
    def gains(self) -> tuple[float, float]:
        """``(k1, k2)`` at the running period."""
        return self._k1, self._k2


# --------------------------------------------------------------------------- #
# Iterative learning (PD-type) on top of PDG
# --------------------------------------------------------------------------- #


class IterativeLearningProperties(PDGravityProperties):
    period_s: Positive
    """The reference's period (the lab's ellipse: 7.85 s)."""
    start_s: float = Field(ge=0.0, allow_inf_nan=False)
    """When the first repetition starts, s after the run's start."""
    repetitions: int = Field(ge=1)
    """``N``: how many periods the reference repeats (the learning rate depends on it)."""
    learning_rate: float | None = Field(None, gt=0.0, allow_inf_nan=False)
    """``alpha``; default the lab's ``2^(10 / (N + 9)) - 1``."""
    lp_n_per_m: NonNegative4 | None = None
    """The learning law's P gain; default ``kp_n_per_m``."""
    ld_n_s_per_m: NonNegative4 | None = None
    """The learning law's D gain; default ``kd_n_s_per_m``."""


class IterativeLearning(PDGravity):
    """PDG plus a feed-forward ``f_j(t)`` learned over the repetitions ``j`` of the reference.

    ``F = PDG + f_j(t)``; after each sample, ``f_{j+1}(t_i - T) = f_j(t_i - T) +
    alpha (Lp e_j(t_i) + Ld e_dot_j(t_i))``: the error at ``t_i`` corrects the
    feed-forward one period ``T`` before it, which caused it (PD-type, one-sample
    lead). Outside the repetitions nothing is added. The memory (one sample of
    4 forces per control period of the reference's period) is allocated at
    configure time.
    """

    Properties = IterativeLearningProperties

    def configure_law(self) -> bool:
        super().configure_law()
        p = self.properties
        self._samples = round(p.period_s / self._T)
        if self._samples < 2 or abs(self._samples * self._T - p.period_s) > 1e-9 * p.period_s:
            self.error_reason = (
                f"period_s = {p.period_s} s is not a whole number (>= 2) of control periods "
                f"of {self._T} s"
            )
            return False
        self._alpha = (
            p.learning_rate if p.learning_rate is not None else ilc_learning_rate(p.repetitions)
        )
        self._lp = list(p.lp_n_per_m if p.lp_n_per_m is not None else p.kp_n_per_m)
        self._ld = list(p.ld_n_s_per_m if p.ld_n_s_per_m is not None else p.kd_n_s_per_m)
        self._memory = [[0.0] * 4 for _ in range(self._samples)]
        return True

    def start_law(self) -> None:
        for row in self._memory:
            row[:] = [0.0] * 4

    def law(self, q, v, r, pose, v_ref, a_ref, r_next) -> list[float]:
        force = super().law(q, v, r, pose, v_ref, a_ref, r_next)
        p = self.properties
        elapsed = self._clock.now_s - self._t0 - p.start_s
        n = round(elapsed / self._T)
        if 0 <= n < self._samples * p.repetitions:
            i = n % self._samples
            ff = self._memory[i]
            for k in range(4):
                force[k] += ff[k]
            if n > 0:
                earlier = self._memory[i - 1]  # i = 0: the period's last sample (wraps)
                alpha, lp, ld = self._alpha, self._lp, self._ld
                for k in range(4):
                    earlier[k] += alpha * (lp[k] * (r[k] - q[k]) + ld[k] * (v_ref[k] - v[k]))
        return force

    @property
    def learning_rate(self) -> float:
        return self._alpha

    @property
    def feedforward_n(self) -> list[list[float]]:
        """The learned feed-forward, one row of 4 forces (N) per sample of the period (a copy)."""
        return [list(row) for row in self._memory]
