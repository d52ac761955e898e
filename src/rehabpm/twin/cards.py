"""The twin's simulated cards, behind the protocols of :mod:`rehabpm.hardware.cards`.

``twin.encoder`` (:class:`SimulatedEncoder`), ``twin.dac``
(:class:`SimulatedDac`), ``twin.dio`` (:class:`SimulatedDigitalIO`) and
``twin.current_sense`` (:class:`SimulatedCurrentSense`) are all the controller
sees of the twin. What they and the amplifier share is one :class:`Board`; the
counters' arithmetic against the joint positions is the twin's
(:class:`rehabpm.twin.twin.Twin`).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from rehabpm.hardware.cards import (
    CardError,
    DigitalInputs,
    DigitalOutputs,
    IndexLatch,
    dac_codes_list,
)
from rehabpm.twin.physics import N_AXES

if TYPE_CHECKING:
    from rehabpm.twin.twin import Twin

__all__ = [
    "Board",
    "SimulatedCurrentSense",
    "SimulatedDac",
    "SimulatedDigitalIO",
    "SimulatedEncoder",
]


class Board:
    """Every value the simulated cards and the amplifier share (one place, plain state)."""

    def __init__(self, n_delay: int) -> None:
        self.codes_list = [0] * N_AXES
        self.volts_list = [0.0] * N_AXES
        self.delay_line = [[0.0] * N_AXES for _ in range(max(n_delay, 1))]
        self.delay_head = 0
        self.n_delay = n_delay
        # Digital outputs as last written (all safe when False).
        self.brake_release = False
        self.amplifier_enable = False
        self.watchdog = False
        self.emergency_stop = False
        self.relay_ok = False
        self.last_watchdog_change_s = -math.inf
        self.count_offset = [0] * N_AXES
        self.index_seen = np.zeros(N_AXES, dtype=bool)
        self.index_counts = np.zeros(N_AXES, dtype=np.uint32)


class SimulatedEncoder:
    """PCI-1784-like: 32-bit up/down counters of each motor's encoder, with index latch."""

    def __init__(self, twin: Twin) -> None:
        self._twin = twin

    def read(self) -> np.ndarray:
        return self._twin._read_counts()

    def preset(self, counts: np.ndarray) -> None:
        self._twin._preset_counts(_channels(counts, "encoder.preset", integer=True))

    def read_index(self) -> IndexLatch:
        board = self._twin._board
        return IndexLatch(seen=board.index_seen.copy(), counts=board.index_counts.copy())

    def clear_index(self) -> None:
        self._twin._board.index_seen[:] = False
        self._twin._board.index_counts[:] = 0


class SimulatedDac:
    """PCI-1720-like: four 12-bit outputs over the configured range, held until written."""

    def __init__(self, twin: Twin) -> None:
        self._twin = twin

    def write(self, volts: np.ndarray) -> np.ndarray:
        cards = self._twin.robot.cards
        bits = cards.dac_bits
        lo, hi = cards.dac_range_v
        values = volts.tolist() if isinstance(volts, np.ndarray) else volts
        if len(values) != N_AXES:
            raise _channel_error(volts)
        try:
            floats = [float(v) for v in values]
        except TypeError:  # a nested sequence: not one value per channel
            raise _channel_error(volts) from None
        board = self._twin._board
        if not math.isfinite(sum(floats)):
            for channel, v in enumerate(floats):
                if not math.isfinite(v):
                    # Never output a value that was not meant: go to 0 V, then refuse.
                    board.codes_list, board.volts_list = dac_codes_list(
                        [0.0] * N_AXES, bits, lo, hi
                    )
                    raise CardError(f"analog output: channel {channel} value {v} is not finite")
        # Plain lists: written every control cycle; arrays are made on reading.
        board.codes_list, board.volts_list = dac_codes_list(floats, bits, lo, hi)
        return np.array(board.codes_list, dtype=np.int32)

    def read_back(self) -> np.ndarray:
        stuck = self._twin.faults.dac_stuck_volts
        if stuck is not None:
            return np.full(N_AXES, stuck)
        return np.array(self._twin._board.volts_list)

    def codes(self) -> np.ndarray:
        """The codes currently held, ``(4,)`` int."""
        return np.array(self._twin._board.codes_list, dtype=np.int32)


class SimulatedDigitalIO:
    """Brake release, amplifier enable and watchdog outputs; emergency-stop input."""

    def __init__(self, twin: Twin) -> None:
        self._twin = twin

    def write(
        self,
        *,
        brake_release: bool | None = None,
        amplifier_enable: bool | None = None,
        watchdog: bool | None = None,
    ) -> None:
        board = self._twin._board
        if brake_release is not None:
            board.brake_release = bool(brake_release)
        if amplifier_enable is not None:
            board.amplifier_enable = bool(amplifier_enable)
        if watchdog is not None and bool(watchdog) != board.watchdog:
            board.watchdog = bool(watchdog)
            board.last_watchdog_change_s = self._twin._physics.data.time
            if not board.relay_ok and not board.amplifier_enable:
                # The relay closes again only on a toggling watchdog with the
                # amplifier enable off: re-enabling is a deliberate act.
                board.relay_ok = True

    def read(self) -> DigitalInputs:
        board = self._twin._board
        # Read every cycle; the four possible answers are made once (they are immutable).
        return _INPUTS[board.emergency_stop, board.relay_ok]

    def outputs(self) -> DigitalOutputs:
        board = self._twin._board
        return DigitalOutputs(
            brake_release=board.brake_release,
            amplifier_enable=board.amplifier_enable,
            watchdog=board.watchdog,
        )


_INPUTS = {
    (stop, relay): DigitalInputs(emergency_stop=stop, watchdog_ok=relay)
    for stop in (False, True)
    for relay in (False, True)
}


class SimulatedCurrentSense:
    """The bridges' current-sense outputs (DRV8701 SO), as an analog input card reads them, A."""

    def __init__(self, twin: Twin) -> None:
        self._twin = twin

    def read(self) -> np.ndarray:
        return np.array(self._twin._current)


def _channel_error(volts: object) -> CardError:
    return CardError(f"dac.write: expected {N_AXES} channels, got shape {np.shape(volts)}")


def _channels(values: object, what: str, *, integer: bool = False) -> np.ndarray:
    arr = np.asarray(values, dtype=np.int64 if integer else float)
    if arr.shape != (N_AXES,):
        raise CardError(f"{what}: expected {N_AXES} channels, got shape {arr.shape}")
    return arr
