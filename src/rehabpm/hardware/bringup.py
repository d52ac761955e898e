"""The first checks on the day the hardware arrives: does every card answer, safely?

:func:`check_cards` talks only to the card protocols (:mod:`rehabpm.hardware.cards`),
so it checks the twin, the register-level backends and the CANopen drives alike.
It never enables an amplifier or releases a brake: each check reads, or writes
0 V and the watchdog, and it leaves the outputs safe (0 V, brakes engaged,
amplifiers off) whatever happens. Time passes through ``wait(seconds)``: the
twin's ``advance`` in simulation, ``time.sleep`` on the robot.

The checks, in order:

1. the counter card answers with one count per axis;
2. the counts stay put at rest (brakes engaged) within ``rest_counts``;
3. the analog outputs read back 0 V (if not, 0 V is written and the check fails);
4. the brakes are engaged and the amplifiers off;
5. the emergency stop is released;
6. the watchdog relay closes while its output toggles;
7. the watchdog relay opens once the toggling stops for longer than its timeout.

CiA 402 drives have no watchdog relay (``watchdog_relay=False``): the controller's
heartbeat is their watchdog, so 6 and 7 become one check, that every drive answers
the cycle's SYNC and none is in fault; ``rehabpm hardware step watchdog`` stops the
heartbeat and sees the drives quick-stop.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rehabpm.hardware.cards import AnalogOutput, DigitalIO, EncoderCounter

__all__ = ["Check", "check_cards"]


@dataclass(frozen=True)
class Check:
    """One check's outcome, in words a person reads."""

    name: str
    ok: bool
    detail: str


def _safe(dac: AnalogOutput, dio: DigitalIO, n_axes: int) -> None:
    dac.write(np.zeros(n_axes))
    dio.write(brake_release=False)
    dio.write(amplifier_enable=False)


def check_cards(
    encoder: EncoderCounter,
    dac: AnalogOutput,
    dio: DigitalIO,
    *,
    watchdog_timeout_s: float,
    wait: Callable[[float], None],
    toggle_period_s: float = 0.005,
    rest_counts: int = 2,
    n_axes: int = 4,
    watchdog_relay: bool = True,
) -> list[Check]:
    """Run the checks of the module doc; the outputs are safe before and after.

    Args:
        watchdog_timeout_s: the relay's timeout (``robot.cards.watchdog_timeout_s``).
        wait: lets ``seconds`` pass (simulated or real).
        toggle_period_s: how often the watchdog output toggles while it should be held.
        rest_counts: how far a counter may move at rest (noise), counts.
        watchdog_relay: the cards have a watchdog relay (False: CANopen drives).
    """
    checks: list[Check] = []
    _safe(dac, dio, n_axes)
    try:
        counts = np.asarray(encoder.read())
        ok = counts.shape == (n_axes,)
        checks.append(Check("counter card answers", ok, f"counts {counts.tolist()}"))
        wait(0.05)
        again = np.asarray(encoder.read())
        moved = np.abs(again.astype(np.int64) - counts.astype(np.int64))
        moved = np.minimum(moved, 2**32 - moved)  # a 32-bit counter wraps
        checks.append(Check(
            "counters steady at rest", bool(np.all(moved <= rest_counts)),
            f"moved {moved.tolist()} counts in 50 ms (at most {rest_counts})",
        ))  # fmt: skip
        volts = np.asarray(dac.read_back(), dtype=float)
        zero = bool(np.all(np.abs(volts) < 1e-9))
        if not zero:
            dac.write(np.zeros(n_axes))
        checks.append(Check("analog outputs at 0 V", zero, f"read back {volts.tolist()} V"))
        outputs = dio.outputs()
        checks.append(Check(
            "brakes engaged, amplifiers off",
            not outputs.brake_release and not outputs.amplifier_enable,
            f"brake_release={outputs.brake_release}, amplifier_enable={outputs.amplifier_enable}",
        ))  # fmt: skip
        inputs = dio.read()
        checks.append(Check(
            "emergency stop released", not inputs.emergency_stop,
            "pressed (or its circuit open)" if inputs.emergency_stop else "released",
        ))  # fmt: skip
        if not watchdog_relay:
            for _ in range(5):
                encoder.read()  # a cycle: the drives answer its SYNC
                wait(toggle_period_s)
            answering = dio.read().watchdog_ok
            checks.append(Check(
                "every drive answers the cycle, none in fault", answering,
                "all answered" if answering else "a drive did not answer or is in fault",
            ))  # fmt: skip
            return checks
        level = dio.outputs().watchdog
        elapsed = 0.0
        while elapsed < 2.0 * watchdog_timeout_s:
            level = not level
            dio.write(watchdog=level)
            wait(toggle_period_s)
            elapsed += toggle_period_s
        closed = dio.read().watchdog_ok
        checks.append(Check(
            "watchdog relay closes while toggled", closed,
            f"{'closed' if closed else 'open'} after {elapsed:.3f} s of toggling",
        ))  # fmt: skip
        wait(1.5 * watchdog_timeout_s)
        opened = not dio.read().watchdog_ok
        checks.append(Check(
            "watchdog relay opens when the toggling stops", opened,
            f"{'open' if opened else 'still closed'} {1.5 * watchdog_timeout_s:.3f} s after "
            f"the last toggle (timeout {watchdog_timeout_s:g} s)",
        ))  # fmt: skip
    finally:
        _safe(dac, dio, n_axes)
    return checks
