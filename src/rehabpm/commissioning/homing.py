"""Homing by index pulse: the joints' exact positions after power-up.

Incremental encoders count from wherever the robot was at power-up. The robot is
parked at its park (home) pose, which the operator confirms (``Homing`` today);
the encoders' index pulses make that exact. One motor turn has one index pulse,
at the motor angle ``index_angle_rad`` (``robots/*.toml``) from the joint's zero,
so along a joint the pulses are one index pitch apart (``2 pi / G``: 10 mm on the
paper's limbs 1-3, 1.15 mm on its geared limb 4) at known positions
``q_n = (2 pi n - phase) / G``.

:func:`home_by_index` does, one axis at a time (``homing.order``), the other axes
braked:

1. move the axis towards the end named in ``homing.direction``, at
   ``homing.speed_m_s`` and low force (:mod:`.motion`), at most one index pitch and
   a tenth, until its index pulse is latched (the counter card latches the count at
   the pulse; a CANopen drive's touch probe does);
2. take the pulse at the known position nearest the one the counts and the park
   pose say: the correction is the park pose's error on that axis;
3. move back to where the axis started, and brake it.

Then the counters are preset so that they read 0 at the robot's home pose, as the
encoder component expects. This is exact only if the robot really rested within half
an index pitch of its park pose on every axis (5 mm on limbs 1-3, 0.58 mm on the
paper's limb 4): a larger error picks the wrong pulse, a whole pitch off, and no
measurement here can tell. The end stops themselves are not searched for.

Homing is refused unless the operator confirms that nobody is on the platform (and,
where the backend knows it, no leg is strapped to the footplate); the emergency stop,
the patient's stop, a dead-man release, a blocked axis, a slipping brake or a force at
the sensor stop it at once (:mod:`.motion`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rehabpm.commissioning.cards import N_AXES, CardSet
from rehabpm.commissioning.motion import (
    AxisServo,
    DeadMan,
    Motion,
    MotionRefusedError,
    move_joints,
)
from rehabpm.kinematics import joint_velocity

__all__ = ["AxisHoming", "HomingRefusedError", "HomingResult", "home_by_index", "index_pitch_m"]

SEARCH_PITCHES = 1.1
"""A search goes at most this many index pitches."""
LOAD_CHANGE_OF_HOLDING = 0.25
"""A one-axis path is refused if it changes a braked axis's load by more than this
fraction of the brake's holding force."""


class HomingRefusedError(MotionRefusedError):
    """Homing did not start: what was wrong."""


@dataclass(frozen=True)
class AxisHoming:
    """One axis's homing: its search, the pulse, the correction, the way back."""

    axis: int
    search: Motion
    back: Motion | None
    index_at_m: float | None
    """The joint's true position at the pulse latched, m."""
    correction_m: float | None
    """How far the joint truly was from where the park pose said, m."""

    @property
    def ok(self) -> bool:
        return self.search.ok and self.back is not None and self.back.ok

    def to_dict(self) -> dict:
        return {
            "axis": self.axis, "ok": self.ok, "index_at_m": self.index_at_m,
            "correction_m": self.correction_m, "search": self.search.to_dict(),
            "back": None if self.back is None else self.back.to_dict(),
        }  # fmt: skip


@dataclass(frozen=True)
class HomingResult:
    """The whole homing: each axis's, and the counters' preset when all succeeded."""

    axes: tuple[AxisHoming, ...]
    preset_counts: tuple[int, ...] | None
    """What the counters were preset to (they read 0 at the home pose); None: not homed."""
    q_m: tuple[float, ...] | None
    """The joints when homing ended, m, from the preset counters."""

    @property
    def ok(self) -> bool:
        return self.preset_counts is not None

    @property
    def reason(self) -> str:
        for a in self.axes:
            if not a.search.ok:
                return f"axis {a.axis}: {a.search.stop.value}"
            if a.back is not None and not a.back.ok:
                return f"axis {a.axis} on its way back: {a.back.stop.value}"
        return "homed" if self.ok else "not homed"

    def to_dict(self) -> dict:
        return {
            "ok": self.ok, "reason": self.reason,
            "preset_counts": None if self.preset_counts is None else list(self.preset_counts),
            "q_m": None if self.q_m is None else list(self.q_m),
            "axes": [a.to_dict() for a in self.axes],
        }  # fmt: skip


def index_pitch_m(cards: CardSet) -> list[float]:
    """The distance between two index pulses along each joint, m."""
    return (2.0 * np.pi / cards.robot.drives.motor_rad_per_m).tolist()


def _nearest_pulse_m(q_m: float, gain: float, phase: float) -> float:
    """The position of the index pulse nearest ``q_m`` (motor angle ``G q + phase`` = 2 pi n)."""
    n = round((q_m * gain + phase) / (2.0 * math.pi))
    return (2.0 * math.pi * n - phase) / gain


def _axis_path_problem(servo: AxisServo, cards: CardSet, axis: int, travel_m: float) -> str:
    """Why moving ``axis`` alone by ``travel_m`` from the park pose is unsafe ('' if not)."""
    q = list(servo.q_park)
    q[axis] += travel_m
    try:
        pose = servo.pose(q)
        loads = servo.dynamics.gravity(pose)
    except (MotionRefusedError, ValueError):
        return f"axis {axis} alone by {travel_m * 1e3:+.1f} mm leaves the workspace"
    start = servo.dynamics.gravity(list(cards.robot.geometry.home_pose))
    holding = cards.robot.drives.brake_holding_force_n.tolist()
    moved = max(abs(a - b) for a, b in zip(pose, cards.robot.geometry.home_pose, strict=True))
    for j in range(N_AXES):
        change = abs(loads[j] - start[j])
        if j != axis and change > LOAD_CHANGE_OF_HOLDING * holding[j]:
            return (
                f"axis {axis} alone by {travel_m * 1e3:+.1f} mm changes the load on braked axis "
                f"{j} by {change:.0f} N (its brake holds {holding[j]:.0f} N) and moves the "
                f"platform by up to {moved * 1e3:.0f} mm (or mrad)"
            )
    return ""


def _lift_direction(servo: AxisServo, cards: CardSet) -> list[float]:
    """Each joint's travel per metre of the platform lifted straight up at the park pose."""
    up = np.array([0.0, 1.0, 0.0, 0.0])
    return joint_velocity(cards.robot.geometry, cards.robot.geometry.home_pose, up).tolist()


def home_by_index(
    cards: CardSet, *, patient_clear: bool, hold: DeadMan | None = None
) -> HomingResult:
    """Home every axis of ``homing.order`` by its index pulse (see the module).

    Args:
        patient_clear: the operator confirms that nobody is on the platform.
        hold: the operator's dead-man hold (None: none).

    Raises:
        HomingRefusedError: not confirmed, a leg strapped, the emergency stop pressed,
            or (``axis`` mode) a one-axis path that would overload a braked axis.
        MotionRefusedError: a motion could not start (the watchdog relay, the drives).
    """
    if not patient_clear:
        raise HomingRefusedError(
            "homing moves every axis: confirm that nobody is on the platform "
            "(no leg strapped, no hand on it)"
        )
    if cards.patient_present:
        raise HomingRefusedError(
            "a leg is strapped to the footplate: homing needs the platform clear"
        )
    if cards.dio.read().emergency_stop:
        raise HomingRefusedError("the emergency stop is pressed (or its circuit is open)")
    settings = cards.settings.homing
    servo = AxisServo(cards)
    robot = cards.robot
    gains = robot.drives.motor_rad_per_m.tolist()
    phases = robot.cards.index_angle_rad.tolist()
    pitches = index_pitch_m(cards)
    per_m = servo.counts_per_m
    if settings.mode == "axis":
        problems = [
            _axis_path_problem(servo, cards, k, settings.direction[k] * SEARCH_PITCHES
                               * pitches[k])
            for k in settings.order
        ]  # fmt: skip
        problems = [p for p in problems if p]
        if problems:
            raise HomingRefusedError(
                "one axis at a time is unsafe at this robot's park pose: "
                + "; ".join(problems)
                + "; home all axes together ([commissioning] "
                'homing.mode = "lift")'
            )
        plan = []
        for k in settings.order:
            direction = [0.0] * N_AXES
            direction[k] = float(settings.direction[k])
            plan.append((direction, SEARCH_PITCHES * pitches[k]))
    else:
        lift = _lift_direction(servo, cards)
        distance = max(SEARCH_PITCHES * pitches[k] / abs(lift[k]) for k in range(N_AXES))
        plan = [(lift, distance)]
    start = [int(c) for c in cards.encoder.read().tolist()]

    def joints(raw: list[int]) -> list[float]:
        """Where the counts say the joints are, from the park pose at the start."""
        return [servo.q_park[k] + servo.signed(raw[k] - start[k]) / per_m[k]
                for k in range(N_AXES)]  # fmt: skip

    done: list[AxisHoming] = []
    corrections = [0.0] * N_AXES
    for direction, distance in plan:
        search = move_joints(
            cards, servo, direction, distance, settings.speed_m_s,
            q_start_m=joints(cards.encoder.read().tolist()), hold=hold, search_index=True,
        )  # fmt: skip
        if not search.ok:
            done.extend(AxisHoming(k, search, None, None, None) for k in search.axes)
            return HomingResult(tuple(done), None, None)
        back_distance = max(abs(t) / abs(direction[k]) for k, t in enumerate(search.travelled_m)
                            if direction[k])  # fmt: skip
        back = move_joints(
            cards, servo, [-u for u in direction], back_distance, settings.speed_m_s,
            q_start_m=joints(cards.encoder.read().tolist()), hold=hold,
        )  # fmt: skip
        for k in search.axes:
            latched = list(start)
            latched[k] = search.index_counts[k]
            q_index = joints(latched)[k]
            at = _nearest_pulse_m(q_index, gains[k], phases[k])
            corrections[k] = at - q_index
            done.append(AxisHoming(k, search, back, at, corrections[k]))
        if not back.ok:
            return HomingResult(tuple(done), None, None)
    raw = cards.encoder.read().tolist()
    q_true = [q + c for q, c in zip(joints(raw), corrections, strict=True)]
    preset = [round((q_true[k] - servo.q_park[k]) * per_m[k]) for k in range(N_AXES)]
    cards.encoder.preset(np.array(preset, dtype=np.int64) % servo.modulus)
    q_homed = [servo.q_park[k] + preset[k] / per_m[k] for k in range(N_AXES)]
    return HomingResult(tuple(done), tuple(preset), tuple(q_homed))
