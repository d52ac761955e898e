"""One axis moved a short way at low speed and force, the other axes braked.

Every motion of the bring-up (homing, the guided move, nothing else) goes through
:func:`move_axis`, on the card protocols only, so it runs the same on the twin, the
emulated CANopen drives and the real cards. The order is the safe one of
docs/hardware.md: outputs at 0 V, the watchdog toggling, the amplifiers enabled, the
axis's holding voltage, then only that axis's brake released after a settle time; on
any stop, 0 V first, then every brake, then the amplifiers off.

The command is a position loop on a trapezoidal reference, for the robot's
voltage-driven motors (``dynamics.DriveModel``). With the other joints braked the
axis moves the mass ``m`` of its diagonal entry of the joint-space mass matrix
(``dynamics.DynamicsModel.joint_mass_matrix``, plus the rotor's reflected inertia):
about 5 t on the paper's limb 1, whose geometry couples it to the whole platform,
so the reference accelerates at most at ``max_force_n / (2 m)``. The force is the
gravity that axis carries (``DynamicsModel.gravity`` at the pose the encoders say),
the drive's friction and ``m a`` at the reference, plus a PD on the error (stiffness
``m w^2`` with ``w = bandwidth_rad_s``, critical damping less the drive's own
back-EMF damping) clamped at ``max_force_n``; the volts add the back-EMF at the
reference speed. So the motion never pushes harder than ``max_force_n`` beyond what
moves the platform along its path; an axis held fast also gets the back-EMF
compensation as force, its electrical damping times the reference speed (2 N at
2 mm/s on the paper's limbs 1-3, 162 N on its geared limb 4, whose brake holds
2178 N), until the following error stops it.

It stops at once, and says why (:class:`Stop`), when:

- the emergency stop or the patient's stop is pressed;
- the drives lose power (the watchdog relay opens; CANopen: a drive stops answering);
- the dead-man hold is released;
- the axis falls ``following_error_m`` behind its reference (blocked, or pushed);
- a braked axis moves ``braked_motion_m`` (its brake slips);
- the force sensor's force changes by ``excess_force_n`` from the start (a hand, a leg);
- (homing) the index pulse is latched, or the search ends without one.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from rehabpm.commissioning.cards import N_AXES, CardSet, safe_outputs
from rehabpm.dynamics import DynamicsModel
from rehabpm.dynamics.drives import DriveModel
from rehabpm.kinematics import forward, inverse

__all__ = [
    "AxisServo",
    "DeadMan",
    "Motion",
    "MotionRefusedError",
    "Stop",
    "move_axis",
    "move_joints",
    "powered",
]

RAMP_S = 0.1
"""The reference accelerates to its speed (and slows to rest) over this time."""
SETTLE_S = 0.1
"""Between the amplifiers' enable (holding voltage out) and the brake's release."""
AT_TARGET_M = 2e-5
"""A motion is done once its reference is at the target and the axis within this of it."""
INDEX_POLL_S = 0.01
"""How often a search reads the index latch (a CANopen drive's is read by SDO)."""


class DeadMan(Protocol):
    """The operator's hold: motion goes on only while it is held."""

    def held(self) -> bool: ...


class MotionRefusedError(RuntimeError):
    """A motion did not start: what was wrong, in words the operator reads."""


class Stop(enum.Enum):
    """Why a motion ended."""

    DONE = "reached its target"
    INDEX = "index pulse latched"
    NO_INDEX = "no index pulse within the search"
    EMERGENCY_STOP = "emergency stop pressed"
    PATIENT_STOP = "patient's stop pressed"
    POWER = "the drives lost power (watchdog relay open, or a drive not answering)"
    DEADMAN = "dead-man hold released"
    FOLLOWING_ERROR = "following error: the axis is blocked or pushed"
    BRAKE_SLIP = "a braked axis moved: its brake slips"
    EXCESS_FORCE = "excess force at the force sensor"


@dataclass(frozen=True)
class Motion:
    """What one motion did.

    Attributes:
        axes: the axes that moved (their brakes released); the others stayed braked.
        travelled_m: each axis's travel from its start, m (signed).
        index_counts: per axis, the counter's value at its index pulse (a search).
        braked_motion_m: the largest travel of a braked axis, m.
        force_change_n: the largest change of the force sensor's force, N (0: no sensor).
    """

    axes: tuple[int, ...]
    stop: Stop
    travelled_m: tuple[float, ...]
    duration_s: float
    index_counts: tuple[int | None, ...]
    max_following_error_m: float
    braked_motion_m: float
    force_change_n: float

    @property
    def ok(self) -> bool:
        return self.stop in (Stop.DONE, Stop.INDEX)

    def to_dict(self) -> dict:
        return {
            "axes": list(self.axes), "stop": self.stop.name, "reason": self.stop.value,
            "ok": self.ok, "travelled_m": list(self.travelled_m),
            "duration_s": self.duration_s, "index_counts": list(self.index_counts),
            "max_following_error_m": self.max_following_error_m,
            "braked_motion_m": self.braked_motion_m, "force_change_n": self.force_change_n,
        }  # fmt: skip


class AxisServo:
    """A robot's constants for moving one axis: counts, gravity, the drives' volts."""

    def __init__(self, cards: CardSet) -> None:
        robot = cards.robot
        self.geometry = robot.geometry
        self.settings = cards.settings.motion
        self.period_s = cards.settings.period_s
        per_m = robot.drives.motor_rad_per_m * robot.cards.counts_per_motor_rad
        self.counts_per_m = per_m.tolist()
        self.modulus = 1 << robot.cards.counter_bits
        self.q_park = inverse(robot.geometry, robot.geometry.home_pose).tolist()
        footplate = cards.force_sensor is not None
        self.dynamics = DynamicsModel(robot, footplate=footplate)
        self.drives = DriveModel.of(robot)

    def pose(self, q_m: list[float], guess: list[float] | None = None) -> list[float]:
        """The pose of joints ``q_m`` (forward kinematics from ``guess``, or the home pose)."""
        start = self.geometry.home_pose if guess is None else np.asarray(guess)
        result = forward(self.geometry, np.asarray(q_m), guess=start)
        if not bool(result.converged):
            raise MotionRefusedError(
                f"the joints {np.round(q_m, 5).tolist()} m give no pose (forward kinematics "
                "did not converge): is the robot at its park pose?"
            )
        return np.asarray(result.pose).tolist()

    def signed(self, count: int) -> int:
        """A counter difference as signed counts (the counters wrap)."""
        half = self.modulus >> 1
        return (int(count) + half) % self.modulus - half

    def gravity_n(self, q_m: list[float]) -> list[float]:
        """The force each axis carries against gravity at joints ``q_m``."""
        return list(self.dynamics.gravity(self.pose(q_m)))


class _Ticker:
    """Time passing in periods with the watchdog output toggling each period."""

    def __init__(self, cards: CardSet, period_s: float) -> None:
        self.cards = cards
        self.period_s = period_s
        self.level = cards.dio.outputs().watchdog

    def tick(self, periods: int = 1) -> None:
        for _ in range(periods):
            self.level = not self.level
            self.cards.dio.write(watchdog=self.level)
            self.cards.wait(self.period_s)

    def periods(self, seconds: float) -> int:
        return max(1, math.ceil(seconds / self.period_s - 1e-9))


@contextmanager
def powered(cards: CardSet, axes: tuple[int, ...], hold_volts: list[float]) -> Iterator[_Ticker]:
    """The safe start for moving ``axes`` (none: no brake released), the safe stop after.

    Raises:
        MotionRefusedError: the emergency stop is pressed, or the watchdog relay does not
            close while its output toggles (the drives would get no power).
    """
    ticker = _Ticker(cards, cards.settings.period_s)
    safe_outputs(cards)
    try:
        if cards.dio.read().emergency_stop:
            raise MotionRefusedError("the emergency stop is pressed (or its circuit is open)")
        ticker.tick(ticker.periods(2.0 * cards.watchdog_timeout_s))
        if not cards.dio.read().watchdog_ok:
            raise MotionRefusedError(
                "the watchdog relay does not close while its output toggles"
                if cards.watchdog_relay
                else "a drive does not answer (or is in fault)"
            )
        cards.dio.write(amplifier_enable=True)
        cards.dac.write(np.array(hold_volts))
        ticker.tick(ticker.periods(SETTLE_S))
        if axes:
            cards.dio.write(brake_release=tuple(k in axes for k in range(N_AXES)))
        yield ticker
    finally:
        safe_outputs(cards)
        ticker.tick(ticker.periods(SETTLE_S))  # the brakes grip before the power goes
        cards.dio.write(amplifier_enable=False)


def _hold_volts(servo: AxisServo, axes: tuple[int, ...], q_m: list[float]) -> list[float]:
    gravity = servo.gravity_n(q_m)
    force = [gravity[k] if k in axes else 0.0 for k in range(N_AXES)]
    return servo.drives.volts(force, [0.0] * N_AXES, [0.0] * N_AXES)


def move_joints(
    cards: CardSet,
    servo: AxisServo,
    direction: list[float],
    distance_m: float,
    speed_m_s: float,
    *,
    q_start_m: list[float],
    hold: DeadMan | None = None,
    search_index: bool = False,
) -> Motion:
    """Move the joints along the straight line ``q_start + s * direction`` for ``s`` from 0
    to ``distance_m`` at ``speed_m_s`` (of ``s``): the axes whose ``direction`` is not 0
    move (brakes released), the others stay braked. With ``search_index`` it goes until
    every moving axis has latched its index pulse (then comes to rest), or to the end.

    Args:
        direction: per axis, its travel per metre of ``s`` (``e_k``: axis ``k`` alone).
        q_start_m: the joints at the start as the encoders say.
        hold: the operator's dead-man hold; None: no hold (homing, the twin).

    Raises:
        MotionRefusedError: it could not start (see :func:`powered`).
    """
    axes = tuple(k for k in range(N_AXES) if direction[k] != 0.0)
    if len(direction) != N_AXES or not axes:
        raise MotionRefusedError(f"direction {direction}: one factor per axis, one not 0")
    if not (math.isfinite(distance_m) and math.isfinite(speed_m_s) and speed_m_s > 0.0
            and distance_m >= 0.0 and all(math.isfinite(u) for u in direction)):  # fmt: skip
        raise MotionRefusedError(
            f"distance {distance_m} m at {speed_m_s} m/s along {direction}: not a motion"
        )
    s = servo.settings
    omega = s.bandwidth_rad_s
    per_m = servo.counts_per_m
    period = servo.period_s
    target = distance_m
    # The force one m/s^2 along the path takes at each axis (bodies and rotors).
    pose = servo.pose(q_start_m)
    mass = servo.dynamics.joint_mass_matrix(pose)
    armature = servo.drives.armature_kg
    path_force = max(
        abs(sum(mass[k][j] * direction[j] for j in range(N_AXES)) + armature[k] * direction[k])
        for k in axes
    )
    accel = min(speed_m_s / RAMP_S, 0.5 * s.max_force_n / path_force)
    poll = max(1, round(INDEX_POLL_S / period))
    zeros = [0.0] * N_AXES
    q_dot = [0.0] * N_AXES
    q_ddot = [0.0] * N_AXES
    volts = [0.0] * N_AXES
    friction = [0.0] * N_AXES
    force = [0.0] * N_AXES
    a_cmd = [0.0] * N_AXES
    rotor = [0.0] * N_AXES
    with powered(cards, axes, _hold_volts(servo, axes, q_start_m)) as ticker:
        start = [int(c) for c in cards.encoder.read().tolist()]
        if search_index:
            cards.encoder.clear_index()
        f0 = _force(cards)
        s_ref = v_ref = max_error = braked = force_change = 0.0
        last = [0.0] * N_AXES
        index: list[int | None] = [None] * N_AXES
        stop: Stop | None = None
        cycle = 0
        limit_cycles = math.ceil((target / speed_m_s + 2 * speed_m_s / accel + 1.0) / period)
        moved = [0.0] * N_AXES
        while stop is None:
            raw = cards.encoder.read().tolist()
            moved = [servo.signed(raw[k] - start[k]) / per_m[k] for k in range(N_AXES)]
            errors = [s_ref * direction[k] - moved[k] for k in range(N_AXES)]
            speeds = [(moved[k] - last[k]) / period for k in range(N_AXES)]
            last = moved
            braked = max([braked] + [abs(moved[k]) for k in range(N_AXES) if k not in axes])
            error = max(abs(errors[k]) for k in axes)
            max_error = max(max_error, error)
            inputs = cards.dio.read()
            if f0 is not None:
                force_change = max(force_change, _distance(_force(cards), f0))
            if inputs.emergency_stop:
                stop = Stop.EMERGENCY_STOP
            elif inputs.patient_stop:
                stop = Stop.PATIENT_STOP
            elif not inputs.watchdog_ok:
                stop = Stop.POWER
            elif hold is not None and not hold.held():
                stop = Stop.DEADMAN
            elif braked > s.braked_motion_m:
                stop = Stop.BRAKE_SLIP
            elif force_change > s.excess_force_n:
                stop = Stop.EXCESS_FORCE
            elif error > s.following_error_m:
                stop = Stop.FOLLOWING_ERROR
            elif (s_ref >= target and error <= AT_TARGET_M) or cycle > limit_cycles:
                found = all(index[k] is not None for k in axes)
                stop = (Stop.INDEX if found else Stop.NO_INDEX) if search_index else Stop.DONE
            if stop is not None:
                break
            if search_index and cycle % poll == 0 and any(index[k] is None for k in axes):
                latch = cards.encoder.read_index()
                for k in axes:
                    if index[k] is None and latch.seen[k]:
                        index[k] = int(latch.counts[k])
                if all(index[k] is not None for k in axes):
                    # Every pulse latched: come to rest under control.
                    target = min(target, s_ref + v_ref * v_ref / (2.0 * accel))
            remaining = target - s_ref
            v_new = min(speed_m_s, v_ref + accel * period,
                        math.sqrt(2.0 * accel * max(remaining, 0.0)))  # fmt: skip
            a_ref = (v_new - v_ref) / period
            v_ref = v_new
            q_ref = [q_start_m[k] + s_ref * direction[k] for k in range(N_AXES)]
            pose = servo.pose(q_ref, guess=pose)
            for k in range(N_AXES):
                q_dot[k] = v_ref * direction[k]
                q_ddot[k] = a_ref * direction[k]
            # Computed torque on the path: the feed-forward, and the force of the PD's
            # acceleration through the mass matrix (the axes are coupled), clamped.
            for k in range(N_AXES):
                a_cmd[k] = (q_ddot[k] + 2.0 * omega * (q_dot[k] - speeds[k])
                            + omega * omega * errors[k]) if k in axes else 0.0  # fmt: skip
            body = servo.dynamics.joint_forces(pose, q_dot, q_ddot)
            with_feedback = servo.dynamics.joint_forces(pose, q_dot, a_cmd)
            servo.drives.drive_forces(q_ddot, q_dot, q_dot, 1e-3, friction)
            servo.drives.drive_forces(a_cmd, zeros, zeros, 0.0, rotor)
            for k in range(N_AXES):
                if k not in axes:
                    force[k] = 0.0
                    continue
                feedback = with_feedback[k] - body[k] + rotor[k] - armature[k] * q_ddot[k]
                force[k] = body[k] + friction[k] + max(-s.max_force_n,
                                                       min(s.max_force_n, feedback))  # fmt: skip
            servo.drives.volts(force, [q_dot[k] if k in axes else 0.0 for k in range(N_AXES)],
                               volts)  # fmt: skip
            for k in range(N_AXES):
                if k not in axes:
                    volts[k] = 0.0
            cards.dac.write(np.array(volts))
            ticker.tick()
            s_ref = min(target, s_ref + v_ref * period)
            cycle += 1
    return Motion(
        axes=axes, stop=stop, travelled_m=tuple(moved), duration_s=cycle * period,
        index_counts=tuple(index), max_following_error_m=max_error, braked_motion_m=braked,
        force_change_n=force_change,
    )  # fmt: skip


def move_axis(
    cards: CardSet, servo: AxisServo, axis: int, distance_m: float, speed_m_s: float,
    **kwargs,
) -> Motion:  # fmt: skip
    """:func:`move_joints` of ``axis`` alone by ``distance_m`` (signed), the others braked."""
    if not 0 <= axis < N_AXES:
        raise MotionRefusedError(f"axis {axis}: the robot has axes 0 to {N_AXES - 1}")
    direction = [0.0] * N_AXES
    direction[axis] = 1.0 if distance_m >= 0.0 else -1.0
    return move_joints(cards, servo, direction, abs(distance_m), speed_m_s, **kwargs)


def _force(cards: CardSet) -> tuple[float, float, float] | None:
    if cards.force_sensor is None:
        return None
    wrench = cards.force_sensor.read().wrench
    return float(wrench[0]), float(wrench[1]), float(wrench[2])


def _distance(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    return math.sqrt(sum((x - y) ** 2 for x, y in zip(a, b, strict=True)))
