"""The PCI-1720 analog output card behind :class:`rehabpm.hardware.cards.AnalogOutput`."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from rehabpm.hardware.advantech.ports import PortIO
from rehabpm.hardware.advantech.registers import (
    PCI1720_BITS,
    PCI1720_N_CHANNELS,
    PCI1720_RANGE,
    PCI1720_RANGES_V,
    PCI1720_SYNC_CONTROL,
    Pci1720Range,
    pci1720_da_data,
)
from rehabpm.hardware.cards import CardError, dac_code_one, dac_volts_one

__all__ = ["Pci1720Dac", "range_code_of", "range_register_of"]

_RANGE_OF_VOLTS = {volts: code for code, volts in PCI1720_RANGES_V.items()}


def range_code_of(range_v: Sequence[float]) -> Pci1720Range:
    """The range code of ``(lo, hi)`` volts, one of the card's four ranges.

    Raises:
        CardError: not one of 0-5, 0-10, -5-5, -10-10 V.
    """
    try:
        key = (float(range_v[0]), float(range_v[1]))
        if len(range_v) != 2:
            raise ValueError
        return _RANGE_OF_VOLTS[key]
    except (KeyError, TypeError, ValueError, IndexError):
        raise CardError(
            f"PCI-1720 range {range_v!r}: expected one of (0, 5), (0, 10), (-5, 5), (-10, 10) V"
        ) from None


def range_register_of(codes: Sequence[Pci1720Range]) -> int:
    """The range register's byte: channel n's 2-bit code in bits ``2n, 2n + 1``."""
    return sum(int(code) << (2 * n) for n, code in enumerate(codes))


class Pci1720Dac:
    """Four 12-bit outputs of a PCI-1720, held until written (``AnalogOutput``).

    On attach it turns synchronous mode off, writes the range register and then
    0 V on every channel: the kernel driver does not zero the outputs, and the
    power-on state is a jumper's. A write quantises each channel to the nearest
    code of its range, saturating at the range (offset binary, so a bipolar
    range's 0 V is code 2048), with :func:`rehabpm.hardware.cards.dac_code_one`,
    the twin's arithmetic. A non-finite value is refused as the twin's
    ``SimulatedDac`` does: every channel goes to 0 V first, then ``CardError``.

    Args:
        ports: the card's I/O window (:class:`~rehabpm.hardware.advantech.ports.PortIO`).
        range_v: ``(lo, hi)`` volts for every channel, or one pair per channel.
    """

    def __init__(
        self, ports: PortIO, *, range_v: Sequence[float] | Sequence[Sequence[float]] = (-5, 5)
    ) -> None:
        self._ports = ports
        per_channel = range_v and isinstance(range_v[0], Sequence)
        pairs = list(range_v) if per_channel else [range_v] * PCI1720_N_CHANNELS
        if len(pairs) != PCI1720_N_CHANNELS:
            raise CardError(f"PCI-1720: expected {PCI1720_N_CHANNELS} ranges, got {len(pairs)}")
        self.range_codes = tuple(range_code_of(p) for p in pairs)  # type: ignore[arg-type]
        self.ranges_v = tuple(PCI1720_RANGES_V[c] for c in self.range_codes)
        self._codes = [0] * PCI1720_N_CHANNELS
        self._volts = [0.0] * PCI1720_N_CHANNELS
        ports.write8(PCI1720_SYNC_CONTROL, 0)
        ports.write8(PCI1720_RANGE, range_register_of(self.range_codes))
        self._zero()

    def _output(self, volts: list[float]) -> None:
        for n, v in enumerate(volts):
            lo, hi = self.ranges_v[n]
            code = dac_code_one(v, PCI1720_BITS, lo, hi)
            # LSB first: the MSB write completes the channel's update.
            self._ports.write8(pci1720_da_data(n), code & 0xFF)
            self._ports.write8(pci1720_da_data(n) + 1, code >> 8)
            self._codes[n] = code
            self._volts[n] = dac_volts_one(code, PCI1720_BITS, lo, hi)

    def _zero(self) -> None:
        self._output([0.0] * PCI1720_N_CHANNELS)

    def write(self, volts: np.ndarray) -> np.ndarray:
        """Output ``(4,)`` volts; returns the codes written, ``(4,)`` int32 (as the protocol
        and the twin's card do; :meth:`read_back` gives the volts actually output).

        Raises:
            CardError: not 4 channels; or a value is NaN or infinite (every channel is
                at 0 V when it is raised).
        """
        values = volts.tolist() if isinstance(volts, np.ndarray) else list(volts)
        if len(values) != PCI1720_N_CHANNELS:
            raise CardError(
                f"PCI-1720 write: expected {PCI1720_N_CHANNELS} channels, "
                f"got shape {np.shape(volts)}"
            )
        try:
            floats = [float(v) for v in values]
        except TypeError:
            raise CardError(f"PCI-1720 write: shape {np.shape(volts)}, not 4 values") from None
        for n, v in enumerate(floats):
            if not math.isfinite(v):
                # Never output a value that was not meant: go to 0 V, then refuse.
                self._zero()
                raise CardError(f"analog output: channel {n} value {v} is not finite")
        self._output(floats)
        return np.array(self._codes, dtype=np.int32)

    def read_back(self) -> np.ndarray:
        """The voltages output, ``(4,)`` V, after quantisation (as written: the card's data
        registers are not read back)."""
        return np.array(self._volts)

    def codes(self) -> np.ndarray:
        """The codes held, ``(4,)`` int32."""
        return np.array(self._codes, dtype=np.int32)

    def close(self) -> None:
        """0 V on every channel (the outputs hold their last value otherwise)."""
        self._zero()
