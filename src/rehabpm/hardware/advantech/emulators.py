"""Register-level emulators of the PCI-1720 and the PCI-1784, for the backends' tests.

Each is a :class:`~rehabpm.hardware.advantech.ports.MemoryPorts` window that
reacts to reads and writes as :mod:`~rehabpm.hardware.advantech.registers`
says the card does. They implement this package's reading of the register
map, including its unverified bits: a backend that passes against them
follows that reading, which is not yet proof that it drives a real card.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

from rehabpm.hardware.advantech.ports import MemoryPorts
from rehabpm.hardware.advantech.registers import (
    DECODING_OF_MODE,
    PCI1720_BITS,
    PCI1720_N_CHANNELS,
    PCI1720_RANGE,
    PCI1720_RANGES_V,
    PCI1720_SYNC_CONTROL,
    PCI1720_SYNC_OUTPUT,
    PCI1720_WINDOW_BYTES,
    PCI1784_COUNTER_RESET,
    PCI1784_DI,
    PCI1784_DO,
    PCI1784_INDEX_RESET,
    PCI1784_N_CHANNELS,
    PCI1784_WINDOW_BYTES,
    CounterMode,
    Pci1720Range,
    pci1720_da_data,
    pci1784_counter,
)
from rehabpm.hardware.cards import dac_volts_one, wrap_count_one

__all__ = ["Pci1720Emulator", "Pci1784Emulator"]

TWO_PI = 2.0 * math.pi


def _touches(offset: int, width: int, register: int) -> bool:
    return offset <= register < offset + width


class Pci1720Emulator(MemoryPorts):
    """A PCI-1720 on a 16-byte window.

    A channel takes its new 12-bit code when its MSB (``2n + 1``) is written,
    from the LSB and MSB bytes then in the window; with synchronous mode on
    (0x0F non-zero) the codes wait for a write to 0x09. The range register
    (0x08) sets each channel's range. Outputs start at ``power_on_code`` on the
    0-5 V range (a jumper's choice on the card; here 0x800, 2.5 V, so that a
    backend that forgets to zero is caught).
    """

    def __init__(self, *, power_on_code: int = 0x800) -> None:
        super().__init__(PCI1720_WINDOW_BYTES)
        self.codes = [power_on_code] * PCI1720_N_CHANNELS
        self._pending = list(self.codes)
        self.ranges = [Pci1720Range.UNI_5] * PCI1720_N_CHANNELS
        self.writes = 0

    def on_write(self, offset: int, width: int) -> None:
        self.writes += 1
        memory = self.memory
        for n in range(PCI1720_N_CHANNELS):
            lsb = pci1720_da_data(n)
            if _touches(offset, width, lsb + 1):
                self._pending[n] = memory[lsb] | (memory[lsb + 1] & 0x0F) << 8
                if not memory[PCI1720_SYNC_CONTROL]:
                    self.codes[n] = self._pending[n]
        if _touches(offset, width, PCI1720_RANGE):
            byte = memory[PCI1720_RANGE]
            self.ranges = [Pci1720Range(byte >> (2 * n) & 3) for n in range(PCI1720_N_CHANNELS)]
        if _touches(offset, width, PCI1720_SYNC_OUTPUT) and memory[PCI1720_SYNC_CONTROL]:
            self.codes = list(self._pending)

    def volts(self) -> list[float]:
        """The voltage on each output, V."""
        return [
            dac_volts_one(code, PCI1720_BITS, *PCI1720_RANGES_V[r])
            for code, r in zip(self.codes, self.ranges, strict=True)
        ]


class Pci1784Emulator(MemoryPorts):
    """A PCI-1784 whose four encoders turn with ``motor_angle_rad()`` (``(4,)`` rad).

    The motor angle is sampled at every access of the window (the card counts
    continuously; the emulator catches up when it is looked at). In a
    quadrature mode a counter moves by ``floor(angle * counts_per_turn *
    decoding / 2 pi + 1/2)`` (its change since the last access, so a mode change
    does not make it jump), wraps at ``2**32``, and reads back through the
    counter registers. Any other mode word leaves the counter still (not
    emulated). Writing ``1 << n`` to 0x28 resets counter n; reading 0x28 gives
    ``board_id``. A counter armed at 0x2C is reset at the next index pulse
    (the encoder passing ``index_angle_rad`` + k 2 pi), its count then being
    the counts since the pulse, and its bit clears. The digital inputs (bits
    4-7 at 0x30) are the test's (:meth:`set_inputs`); the outputs are what was
    last written at 0x32 (:meth:`outputs`).
    """

    def __init__(
        self,
        motor_angle_rad: Callable[[], Sequence[float]],
        *,
        counts_per_turn: int,
        index_angle_rad: Sequence[float] = (0.0,) * PCI1784_N_CHANNELS,
        board_id: int = 0,
    ) -> None:
        super().__init__(PCI1784_WINDOW_BYTES)
        self._angle = motor_angle_rad
        self.counts_per_turn = counts_per_turn
        self.index_angle_rad = [float(a) for a in index_angle_rad]
        self.board_id = board_id
        self.modes = [CounterMode.PULSE_DIRECTION] * PCI1784_N_CHANNELS
        self.counts = [0] * PCI1784_N_CHANNELS
        self._last = [float(a) for a in motor_angle_rad()]
        self._armed = 0
        self._inputs = 0
        self._sync_registers()

    # -- what the test sets and sees ---------------------------------------- #

    def set_inputs(self, byte: int) -> None:
        """The digital inputs' levels as the byte at 0x30 (only bits 4-7 exist)."""
        self._inputs = byte & 0xF0
        self.memory[PCI1784_DI] = self._inputs

    def outputs(self) -> int:
        """The digital-output byte last written at 0x32."""
        return self.memory[PCI1784_DO]

    # -- the card ------------------------------------------------------------ #

    def _position(self, n: int, angle: float) -> int:
        decoding = DECODING_OF_MODE[self.modes[n]]
        # The count nearest the angle (as the twin's counters): a turn reads exactly
        # counts_per_turn * decoding despite the rounding of 2 pi.
        return math.floor(angle * self.counts_per_turn * decoding / TWO_PI + 0.5)

    def _follow(self) -> None:
        angles = [float(a) for a in self._angle()]
        for n, (before, after) in enumerate(zip(self._last, angles, strict=True)):
            if self.modes[n] not in DECODING_OF_MODE:
                continue
            self.counts[n] += self._position(n, after) - self._position(n, before)
            phase = self.index_angle_rad[n]
            turn_before = math.floor((before - phase) / TWO_PI)
            turn_after = math.floor((after - phase) / TWO_PI)
            if self._armed >> n & 1 and turn_before != turn_after:
                # The pulse crossed last (nearest the present angle) resets the counter.
                pulse = TWO_PI * (max(turn_before, turn_after)) + phase
                if after < before:
                    pulse = TWO_PI * (min(turn_before, turn_after) + 1) + phase
                self.counts[n] = self._position(n, after) - self._position(n, pulse)
                self._armed &= ~(1 << n)
        self._last = angles
        self._sync_registers()

    def _sync_registers(self) -> None:
        memory = self.memory
        for n in range(PCI1784_N_CHANNELS):
            at = pci1784_counter(n)
            memory[at : at + 4] = wrap_count_one(self.counts[n], 32).to_bytes(4, "little")
        memory[PCI1784_COUNTER_RESET : PCI1784_COUNTER_RESET + 4] = self.board_id.to_bytes(
            4, "little"
        )
        memory[PCI1784_INDEX_RESET : PCI1784_INDEX_RESET + 4] = self._armed.to_bytes(4, "little")
        memory[PCI1784_DI] = self._inputs

    def on_read(self, offset: int, width: int) -> None:
        self._follow()

    def on_write(self, offset: int, width: int) -> None:
        memory = self.memory
        # The encoders moved up to now under the old settings.
        written = bytes(memory[offset : offset + width])
        self._follow()
        memory[offset : offset + width] = written
        for n in range(PCI1784_N_CHANNELS):
            at = pci1784_counter(n)
            if offset < at + 4 and at < offset + width:
                word = int.from_bytes(memory[at : at + 4], "little")
                self.modes[n] = CounterMode(word & 0x3)  # every 2-bit value is a mode
        if _touches(offset, width, PCI1784_COUNTER_RESET):
            mask = int.from_bytes(
                memory[PCI1784_COUNTER_RESET : PCI1784_COUNTER_RESET + 4], "little"
            )
            for n in range(PCI1784_N_CHANNELS):
                if mask >> n & 1:
                    self.counts[n] = 0
        if _touches(offset, width, PCI1784_INDEX_RESET):
            self._armed = memory[PCI1784_INDEX_RESET] & 0x0F
        do = bytes(memory[PCI1784_DO : PCI1784_DO + 2])
        self._sync_registers()
        memory[PCI1784_DO : PCI1784_DO + 2] = do
