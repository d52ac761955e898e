"""The cards a deployment's ``[hardware]`` names, opened for the bring-up.

:func:`open_cards` gives a :class:`CardSet`: the encoder, analog outputs and digital
I/O behind the card protocols, how time passes (``wait``), and what the backend
can tell about itself. Which backend:

- ``twin``: the twin's simulated cards; time is the twin's (``advance``), paced to
  the wall clock when asked (an engineer practising the steps);
- ``canopen`` without ``channel``: emulated CiA 402 drives on a virtual bus backed by
  the twin (``twin.canopen_bench.CanopenOnTwin``), in lockstep with it;
- ``advantech``: the PCI-1720 and PCI-1784 found on the PCI bus, through their
  registers (root); time is the wall clock;
- ``canopen`` with ``channel``: the drives on that bus; time is the wall clock.

A real backend (the last two) is opened only with ``real_hardware=True``: the person
at the robot confirmed that the cards are there and it is safe to talk to them.
Closing the set leaves every output safe (0 V, brakes engaged, amplifiers off).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rehabpm.commissioning.settings import CommissioningSettings, commissioning_settings
from rehabpm.hardware.backend import hardware_settings
from rehabpm.hardware.cards import AnalogOutput, DigitalIO, EncoderCounter
from rehabpm.hardware.force import ForceSensorCard
from rehabpm.hardware.opening import open_advantech, open_canopen
from rehabpm.robot import Robot
from rehabpm.run import load_deployment, robot_of
from rehabpm.twin import Twin

__all__ = ["N_AXES", "CardSet", "RealHardwareNotConfirmedError", "open_cards", "safe_outputs"]

N_AXES = 4


class RealHardwareNotConfirmedError(ValueError):
    """A real backend was asked for without the confirmation that real cards are safe."""


@dataclass
class CardSet:
    """The cards of one backend as the bring-up uses them.

    Attributes:
        backend: what stands behind the cards, in words (``"twin"``, ``"canopen
            (emulated drives on the twin)"``, ...).
        real: real hardware (no twin behind the cards).
        wait: lets ``seconds`` pass (the twin's time, or the wall clock).
        patient_present: whether a leg is strapped to the footplate, where the backend
            knows it (the twin); ``None`` on real hardware: the operator must say.
        watchdog_relay: the cards have a watchdog relay fed by a toggling output;
            False for CANopen drives, whose watchdog is the controller's heartbeat.
        stop_heartbeat: for CANopen, stops the controller's heartbeat (what a hung
            controller does), for the watchdog step.
        watchdog_timeout_s: how long the relay (or the drives' heartbeat consumer)
            waits before it cuts the power.
    """

    backend: str
    robot: Robot
    settings: CommissioningSettings
    encoder: EncoderCounter
    dac: AnalogOutput
    dio: DigitalIO
    wait: Callable[[float], None]
    real: bool
    watchdog_timeout_s: float
    twin: Twin | None = None
    force_sensor: ForceSensorCard | None = None
    patient_present: bool | None = None
    watchdog_relay: bool = True
    stop_heartbeat: Callable[[], None] | None = None
    _closers: list[Callable[[], None]] = field(default_factory=list, repr=False)


def _paced(advance: Callable[[float], None]) -> Callable[[float], None]:
    """``advance``, then sleep until the wall clock has caught up with the simulated time."""
    start = time.monotonic()
    simulated = [0.0]

    def wait(seconds: float) -> None:
        advance(seconds)
        simulated[0] += seconds
        ahead = start + simulated[0] - time.monotonic()
        if ahead > 0.0:
            time.sleep(ahead)

    return wait


def _twin_set(twin: Twin, settings: CommissioningSettings, pace: bool, hw) -> CardSet:
    common = dict(
        robot=twin.robot, settings=settings, real=False, twin=twin,
        force_sensor=twin.force_sensor, patient_present=twin.patient is not None,
    )  # fmt: skip
    if hw.backend == "twin":
        wait = _paced(twin.advance) if pace else twin.advance
        return CardSet(
            backend="twin", encoder=twin.encoder, dac=twin.dac, dio=twin.dio, wait=wait,
            watchdog_timeout_s=twin.robot.cards.watchdog_timeout_s, **common,
        )  # fmt: skip
    from rehabpm.twin.canopen_bench import CanopenOnTwin

    drives = CanopenOnTwin(twin, hw, settings.period_s)
    period = settings.period_s
    clock = [0.0]

    def advance(seconds: float) -> None:
        for _ in range(max(1, round(seconds / period))):
            drives.before_period(twin, clock[0])
            twin.advance(period)
            clock[0] += period

    backend = drives.backend
    cards = CardSet(
        backend="canopen (emulated drives on the twin)", encoder=backend.encoder,
        dac=backend.dac, dio=backend.dio, wait=_paced(advance) if pace else advance,
        watchdog_timeout_s=backend.consumer_timeout_s, watchdog_relay=False,
        stop_heartbeat=backend.stop_heartbeat, **common,
    )  # fmt: skip
    cards._closers.append(drives.close)
    return cards


def _real_set(robot: Robot, settings: CommissioningSettings, hw) -> CardSet:
    if hw.backend == "advantech":
        opened = open_advantech(hw, dac_range_v=robot.cards.dac_range_v,
                                decoding=robot.cards.decoding)  # fmt: skip
    else:
        opened = open_canopen(hw, sync_period_s=settings.period_s)
    cards = CardSet(
        backend=opened.description, robot=robot, settings=settings, encoder=opened.encoder,
        dac=opened.dac, dio=opened.dio, wait=time.sleep, real=True,
        watchdog_timeout_s=opened.watchdog_timeout_s or robot.cards.watchdog_timeout_s,
        watchdog_relay=opened.watchdog_relay, stop_heartbeat=opened.stop_heartbeat,
    )  # fmt: skip
    cards._closers.append(opened.close)
    return cards


@contextmanager
def open_cards(
    deployment: str | Path,
    *,
    real_hardware: bool = False,
    twin: Twin | None = None,
    pace: bool = False,
) -> Iterator[CardSet]:
    """The cards of ``deployment``'s ``[hardware]``; safe outputs on exit.

    Args:
        real_hardware: the person at the robot confirms that real cards are there and
            safe to talk to; without it a real backend is refused.
        twin: the twin behind a simulated backend (default: a new one of the robot).
        pace: keep a simulated backend's time with the wall clock.

    Raises:
        RealHardwareNotConfirmedError: a real backend without ``real_hardware``.
        ValueError: the deployment's tables are wrong, or the cards are not found.
    """
    loaded = load_deployment(deployment)
    robot = robot_of(loaded)
    hw = hardware_settings(loaded.extra.get("hardware"), str(deployment))
    settings = commissioning_settings(loaded.extra.get("commissioning"), str(deployment))
    real = hw.backend == "advantech" or (hw.backend == "canopen" and hw.channel is not None)
    if real and not real_hardware:
        raise RealHardwareNotConfirmedError(
            f"{deployment}: [hardware] backend = {hw.backend!r} talks to real hardware: "
            "confirm with --real-hardware (brakes engaged, nobody on the platform)"
        )
    if not real:
        cards = _twin_set(twin or Twin(robot), settings, pace, hw)
    else:
        cards = _real_set(robot, settings, hw)
    try:
        yield cards
    finally:
        try:
            safe_outputs(cards)
        finally:
            for close in reversed(cards._closers):
                close()


def safe_outputs(cards: CardSet) -> None:
    """0 V on every axis, then every brake engaged, then the amplifiers off."""
    cards.dac.write(np.zeros(N_AXES))
    cards.dio.write(brake_release=False)
    cards.dio.write(amplifier_enable=False)
