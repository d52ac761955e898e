"""The guided bring-up steps: move one axis a few millimetres, test each brake, test the
watchdog. Each returns a :class:`StepResult` in words the engineer reads.

- :func:`move_step`: one axis, at most ``steps.max_move_m``, at ``steps.speed_m_s``,
  the others braked, while the operator holds the dead-man (:mod:`.motion`).
- :func:`brake_test`: every brake engaged and the amplifiers on, the motor of one axis
  pushes against its brake with ``steps.brake_test_fraction`` of the brake's rated
  holding force (the axis's gravity load taken off), one way then the other, for
  ``steps.brake_test_s`` each; the brake holds if the axis moved less than
  ``motion.braked_motion_m``. At the first sign of slipping the push stops (0 V).
- :func:`watchdog_test`: with 0 V out and the brakes engaged, the amplifiers enabled,
  the watchdog's toggling is stopped (CANopen: the controller's heartbeat); the power
  must go within the timeout: the relay opens (the drives quick-stop).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from rehabpm.commissioning.cards import N_AXES, CardSet, safe_outputs
from rehabpm.commissioning.motion import AxisServo, DeadMan, MotionRefusedError, move_axis, powered

__all__ = ["StepResult", "brake_test", "move_step", "watchdog_test"]


@dataclass(frozen=True)
class StepResult:
    """One step's outcome."""

    name: str
    ok: bool
    detail: str
    data: dict

    def to_dict(self) -> dict:
        return {"name": self.name, "ok": self.ok, "detail": self.detail, **self.data}


def _joints_now(cards: CardSet, servo: AxisServo) -> list[float]:
    """The joints as the counters say, taking them to read 0 at the park pose."""
    raw = cards.encoder.read().tolist()
    return [servo.q_park[k] + servo.signed(raw[k]) / servo.counts_per_m[k] for k in range(N_AXES)]


def move_step(
    cards: CardSet, axis: int, distance_m: float, *, hold: DeadMan | None,
    speed_m_s: float | None = None,
) -> StepResult:  # fmt: skip
    """Move ``axis`` by ``distance_m`` (at most ``steps.max_move_m``) while ``hold`` is held.

    Raises:
        MotionRefusedError: too far or too fast, or the motion could not start.
    """
    steps = cards.settings.steps
    speed = steps.speed_m_s if speed_m_s is None else speed_m_s
    if abs(distance_m) > steps.max_move_m:
        raise MotionRefusedError(
            f"a guided move goes at most {steps.max_move_m * 1e3:g} mm "
            f"([commissioning] steps.max_move_m); asked {distance_m * 1e3:g} mm"
        )
    if not 0.0 < speed <= steps.speed_m_s:
        raise MotionRefusedError(
            f"a guided move goes at most {steps.speed_m_s * 1e3:g} mm/s; asked {speed * 1e3:g}"
        )
    servo = AxisServo(cards)
    motion = move_axis(cards, servo, axis, distance_m, speed,
                       q_start_m=_joints_now(cards, servo), hold=hold)  # fmt: skip
    return StepResult(
        f"move axis {axis} by {distance_m * 1e3:g} mm", motion.ok,
        f"{motion.stop.value}: moved {motion.travelled_m[axis] * 1e3:.3f} mm in "
        f"{motion.duration_s:.2f} s; the braked axes moved at most "
        f"{motion.braked_motion_m * 1e3:.3f} mm",
        motion.to_dict(),
    )  # fmt: skip


def brake_test(cards: CardSet, axis: int) -> StepResult:
    """Push ``axis`` against its engaged brake, both ways (see the module)."""
    if not 0 <= axis < N_AXES:
        raise MotionRefusedError(f"axis {axis}: the robot has axes 0 to {N_AXES - 1}")
    steps, limit = cards.settings.steps, cards.settings.motion.braked_motion_m
    servo = AxisServo(cards)
    holding = float(cards.robot.drives.brake_holding_force_n[axis])
    test_n = steps.brake_test_fraction * holding
    gravity = servo.gravity_n(_joints_now(cards, servo))[axis]
    moved_max = 0.0
    slipped_at: float | None = None
    with powered(cards, (), [0.0] * N_AXES) as ticker:
        start = [int(c) for c in cards.encoder.read().tolist()]
        for sign in (1.0, -1.0):
            force = [0.0] * N_AXES
            force[axis] = gravity + sign * test_n
            volts = servo.drives.volts(force, [0.0] * N_AXES, [0.0] * N_AXES)
            cards.dac.write(np.array(volts))
            for _ in range(ticker.periods(steps.brake_test_s)):
                ticker.tick()
                raw = cards.encoder.read().tolist()
                moved = abs(servo.signed(raw[axis] - start[axis])) / servo.counts_per_m[axis]
                moved_max = max(moved_max, moved)
                if moved > limit:
                    slipped_at = sign * test_n
                    break
            cards.dac.write(np.zeros(N_AXES))
            if slipped_at is not None:
                break
    ok = slipped_at is None
    detail = (
        f"held {test_n:.0f} N both ways ({steps.brake_test_fraction:.0%} of its rated "
        f"{holding:.0f} N): moved at most {moved_max * 1e3:.3f} mm"
        if ok
        else f"SLIPPED under {slipped_at:+.0f} N ({steps.brake_test_fraction:.0%} of its rated "
        f"{holding:.0f} N): moved {moved_max * 1e3:.3f} mm; the push stopped at once"
    )
    return StepResult(
        f"brake of axis {axis}", ok, detail,
        {"axis": axis, "test_force_n": test_n, "holding_force_n": holding,
         "moved_m": moved_max, "slipped_under_n": slipped_at},
    )  # fmt: skip


def watchdog_test(cards: CardSet) -> StepResult:
    """Stop the watchdog (see the module): the power must go within its timeout."""
    timeout = cards.watchdog_timeout_s
    with powered(cards, (), [0.0] * N_AXES) as ticker:
        if cards.watchdog_relay:
            ticker.level = not ticker.level  # the last toggle, then none
            cards.dio.write(watchdog=ticker.level)
        elif cards.stop_heartbeat is not None:
            cards.stop_heartbeat()
        else:
            raise MotionRefusedError(f"{cards.backend}: no way to stop its watchdog")
        # A relay's timeout runs on the cards' time; the drives judge the heartbeat on
        # the wall clock (an emulated bus's twin may run faster).
        wall = not cards.watchdog_relay
        began = time.monotonic()
        elapsed, cut_at = 0.0, None
        while elapsed < 3.0 * timeout:
            cards.wait(ticker.period_s)
            if wall:
                time.sleep(ticker.period_s)
            elapsed = time.monotonic() - began if wall else elapsed + ticker.period_s
            cards.encoder.read()  # the cycle's read (CANopen: the SYNC the drives answer)
            inputs = cards.dio.read()
            cut = not inputs.watchdog_ok if cards.watchdog_relay else inputs.emergency_stop
            if cut:
                cut_at = elapsed
                break
    safe_outputs(cards)
    ok = cut_at is not None and cut_at <= timeout + 2 * ticker.period_s
    what = "the watchdog relay opened" if cards.watchdog_relay else "the drives quick-stopped"
    detail = (
        f"{what} {cut_at * 1e3:.0f} ms after the watchdog stopped (timeout {timeout * 1e3:.0f} ms)"
        if cut_at is not None
        else f"NOTHING cut the power {3 * timeout * 1e3:.0f} ms after the watchdog stopped "
        f"(timeout {timeout * 1e3:.0f} ms): a hung controller would keep the drives powered"
    )
    return StepResult("watchdog", ok, detail, {"timeout_s": timeout, "cut_after_s": cut_at})
