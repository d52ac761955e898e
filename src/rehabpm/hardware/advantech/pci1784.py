"""The PCI-1784 counter card behind :class:`~rehabpm.hardware.cards.EncoderCounter` and its
digital I/O behind :class:`~rehabpm.hardware.cards.DigitalIO`."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rehabpm.hardware.advantech.ports import PortIO
from rehabpm.hardware.advantech.registers import (
    DECODING_OF_MODE,
    PCI1784_COUNTER_RESET,
    PCI1784_DI,
    PCI1784_DO,
    PCI1784_INDEX_RESET,
    PCI1784_INTERRUPT,
    PCI1784_N_CHANNELS,
    counter_mode_for,
    pci1784_counter,
)
from rehabpm.hardware.cards import (
    CardError,
    DigitalInputs,
    DigitalOutputs,
    IndexLatch,
    wrap_count_one,
)

__all__ = ["COUNTER_BITS", "Pci1784Counter", "Pci1784DigitalIO", "Pci1784Wiring"]

COUNTER_BITS = 32
ALL_CHANNELS = (1 << PCI1784_N_CHANNELS) - 1


class Pci1784Counter:
    """Four 32-bit up/down quadrature counters (``EncoderCounter``).

    On attach it disables the card's interrupts, writes each counter's mode
    (``decoding``: ``"x1"``, ``"x2"``, ``"x4"`` or 1, 2, 4) and resets the four
    counters to 0.

    ``preset`` is the card's reset followed by a software offset: HARDWARE.md
    gives the PCI-1784 no preset register. The reset is exact (no count is lost
    between reading and writing), and the offset is added, modulo ``2**32``, to
    every later read (:func:`~rehabpm.hardware.cards.wrap_count_one`).

    The index: :meth:`clear_index` arms each counter's index reset (0x2C); at its
    next index pulse the card resets the counter to 0, so from then the counts
    are referenced to the pulse, and :meth:`read_index` reports the pulse as
    seen with its count (the present offset). Unlike the twin's latch, the
    count jumps at that pulse: arm it for homing, not while controlling. Before
    the first :meth:`clear_index` no pulse is reported.
    """

    def __init__(self, ports: PortIO, *, decoding: object = "x1") -> None:
        self._ports = ports
        self.mode = counter_mode_for(decoding)
        self.decoding = DECODING_OF_MODE[self.mode]
        self._offset = [0] * PCI1784_N_CHANNELS
        self._armed = 0
        self._seen = [False] * PCI1784_N_CHANNELS
        self._index_counts = [0] * PCI1784_N_CHANNELS
        ports.write32(PCI1784_INTERRUPT, 0)
        ports.write32(PCI1784_INDEX_RESET, 0)
        for n in range(PCI1784_N_CHANNELS):
            ports.write32(pci1784_counter(n), int(self.mode))
        self.reset(range(PCI1784_N_CHANNELS))

    def reset(self, channels: object) -> None:
        """Reset the counters of ``channels`` (an iterable of 0-3) to 0, others untouched."""
        mask = 0
        for n in channels:  # type: ignore[attr-defined]
            if not 0 <= int(n) < PCI1784_N_CHANNELS:
                raise CardError(f"PCI-1784: no counter {n}")
            mask |= 1 << int(n)
            self._offset[int(n)] = 0
        self._ports.write32(PCI1784_COUNTER_RESET, mask)

    def read(self) -> np.ndarray:
        """The four counts, ``(4,)`` uint32."""
        read32, offset = self._ports.read32, self._offset
        return np.array(
            [
                wrap_count_one(read32(pci1784_counter(n)) + offset[n], COUNTER_BITS)
                for n in range(PCI1784_N_CHANNELS)
            ],
            dtype=np.uint32,
        )

    def preset(self, counts: np.ndarray) -> None:
        """Load the counters with ``(4,)`` integer counts (any sign; wrapped to 32 bits)."""
        values = np.asarray(counts)
        if values.shape != (PCI1784_N_CHANNELS,) or not np.issubdtype(values.dtype, np.integer):
            raise CardError(f"PCI-1784 preset: expected 4 integer counts, got {counts!r}")
        self._ports.write32(PCI1784_COUNTER_RESET, ALL_CHANNELS)
        self._offset = [wrap_count_one(int(c), COUNTER_BITS) for c in values.tolist()]

    def read_index(self) -> IndexLatch:
        """The channels whose armed index reset has fired since :meth:`clear_index`."""
        still_armed = self._ports.read32(PCI1784_INDEX_RESET) & ALL_CHANNELS
        for n in range(PCI1784_N_CHANNELS):
            bit = 1 << n
            if self._armed & bit and not still_armed & bit:
                self._armed &= ~bit
                self._seen[n] = True
                self._index_counts[n] = self._offset[n]
        return IndexLatch(
            seen=np.array(self._seen, dtype=bool),
            counts=np.array(self._index_counts, dtype=np.uint32),
        )

    def clear_index(self) -> None:
        """Forget the pulses seen and arm every counter's index reset again."""
        self._seen = [False] * PCI1784_N_CHANNELS
        self._index_counts = [0] * PCI1784_N_CHANNELS
        self._armed = ALL_CHANNELS
        self._ports.write32(PCI1784_INDEX_RESET, ALL_CHANNELS)


@dataclass(frozen=True)
class Pci1784Wiring:
    """Which bits of the PCI-1784's digital I/O carry what: this project's wiring assumption.

    Only the brake release on outputs 0-3 (axis k on bit k) is the lab's (HARDWARE.md);
    the rest is
    assumed and must be checked against the robot's cabinet. Inputs are numbered
    as bits of the byte at 0x30 (the card's inputs are bits 4-7). Every input
    reads 1 while its circuit is closed, so a broken wire reads as a stop (and as
    the watchdog relay open).

    Attributes:
        brake_release_bits: the output releasing each axis's brake (the lab: 0-3).
        amplifier_enable_bit: output enabling the amplifiers (assumed 4).
        watchdog_bit: output toggled for the watchdog relay (assumed 5).
        emergency_stop_bit: input, 1 while the emergency-stop circuit is closed (assumed 4).
        watchdog_ok_bit: input, 1 while the watchdog relay is closed (assumed 5).
        patient_stop_bit: input, 1 while the patient's stop circuit is closed
            (assumed 6); ``None``: no patient button (never pressed).
    """

    brake_release_bits: tuple[int, ...] = (0, 1, 2, 3)
    amplifier_enable_bit: int = 4
    watchdog_bit: int = 5
    emergency_stop_bit: int = 4
    watchdog_ok_bit: int = 5
    patient_stop_bit: int | None = 6

    def __post_init__(self) -> None:
        outputs = [*self.brake_release_bits, self.amplifier_enable_bit, self.watchdog_bit]
        if len(self.brake_release_bits) != 4:
            raise CardError(f"PCI-1784 wiring {self}: one brake output per axis (4)")
        if any(not 0 <= b < 8 for b in outputs):
            raise CardError(f"PCI-1784 wiring {self}: outputs are bits 0-7")
        if len(set(outputs)) != len(outputs):
            raise CardError(f"PCI-1784 wiring {self}: two outputs share a bit")
        inputs = [self.emergency_stop_bit, self.watchdog_ok_bit]
        inputs += [] if self.patient_stop_bit is None else [self.patient_stop_bit]
        if any(not 4 <= b <= 7 for b in inputs) or len(set(inputs)) != len(inputs):
            raise CardError(f"PCI-1784 wiring {self}: inputs are distinct bits 4-7")

    def output_byte(self, out: DigitalOutputs) -> int:
        """The output byte that sets ``out``."""
        byte = 0
        for bit, released in zip(self.brake_release_bits, out.brakes_released, strict=True):
            byte |= (1 << bit) if released else 0
        byte |= (1 << self.amplifier_enable_bit) if out.amplifier_enable else 0
        byte |= (1 << self.watchdog_bit) if out.watchdog else 0
        return byte

    def inputs(self, byte: int) -> DigitalInputs:
        """The inputs an input byte says (a circuit open reads as a stop)."""
        patient = self.patient_stop_bit is not None and not byte >> self.patient_stop_bit & 1
        return DigitalInputs(
            emergency_stop=not byte >> self.emergency_stop_bit & 1,
            watchdog_ok=bool(byte >> self.watchdog_ok_bit & 1),
            patient_stop=patient,
        )


class Pci1784DigitalIO:
    """The PCI-1784's digital outputs and inputs (``DigitalIO``), per :class:`Pci1784Wiring`.

    On attach every output is written 0 (brakes engaged, amplifiers disabled).
    """

    def __init__(self, ports: PortIO, *, wiring: Pci1784Wiring | None = None) -> None:
        self._ports = ports
        self.wiring = wiring or Pci1784Wiring()
        self._outputs = DigitalOutputs()
        self._write_outputs()

    def _write_outputs(self) -> None:
        self._ports.write8(PCI1784_DO, self.wiring.output_byte(self._outputs))

    def write(
        self,
        *,
        brake_release: bool | Sequence[bool] | None = None,
        amplifier_enable: bool | None = None,
        watchdog: bool | None = None,
    ) -> None:
        self._outputs = self._outputs.updated(
            brake_release=brake_release, amplifier_enable=amplifier_enable, watchdog=watchdog
        )
        self._write_outputs()

    def read(self) -> DigitalInputs:
        return self.wiring.inputs(self._ports.read8(PCI1784_DI))

    def outputs(self) -> DigitalOutputs:
        return self._outputs

    def close(self) -> None:
        """Every output 0: brakes engaged, amplifiers disabled, watchdog still."""
        self._outputs = DigitalOutputs()
        self._write_outputs()
