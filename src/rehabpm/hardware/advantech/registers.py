"""PCI-1720 and PCI-1784 register maps: every offset and bit this package uses, in one place.

Facts from ``shared/design/HARDWARE.md`` (read from the comedi ``adv_pci1720``
driver and Advantech's 2006 GPL PCI-1784 driver). Offsets are bytes into the
card's I/O window (BAR2). Values marked *unverified* have not been checked
against the card's user manual nor on a card: the backends and the emulators
agree on them, which proves nothing about the card.
"""

from __future__ import annotations

from enum import IntEnum

__all__ = [
    "ADVANTECH_VENDOR_ID",
    "DECODING_OF_MODE",
    "PCI1720_BITS",
    "PCI1720_BOARD_ID",
    "PCI1720_DEVICE_ID",
    "PCI1720_N_CHANNELS",
    "PCI1720_RANGE",
    "PCI1720_RANGES_V",
    "PCI1720_SYNC_CONTROL",
    "PCI1720_SYNC_OUTPUT",
    "PCI1720_WINDOW_BYTES",
    "PCI1784_BOARD_ID",
    "PCI1784_CLOCK_CONTROL",
    "PCI1784_COUNTER_RESET",
    "PCI1784_DEVICE_ID",
    "PCI1784_DI",
    "PCI1784_DI_FIRST_BIT",
    "PCI1784_DO",
    "PCI1784_INDEX_RESET",
    "PCI1784_INTERRUPT",
    "PCI1784_INTERRUPT_ENABLE",
    "PCI1784_N_CHANNELS",
    "PCI1784_WINDOW_BYTES",
    "CounterMode",
    "Pci1720Range",
    "counter_mode_for",
    "pci1720_da_data",
    "pci1784_counter",
]

ADVANTECH_VENDOR_ID = 0x13FE
PCI1720_DEVICE_ID = 0x1720
PCI1784_DEVICE_ID = 0x1784

# --------------------------------------------------------------------------- #
# PCI-1720: 4 isolated 12-bit analog outputs, 16 bytes of I/O ports
# --------------------------------------------------------------------------- #

PCI1720_N_CHANNELS = 4
PCI1720_WINDOW_BYTES = 16
PCI1720_BITS = 12


def pci1720_da_data(channel: int) -> int:
    """Offset of channel ``channel``'s 12-bit code: LSB at ``2n``, MSB at ``2n + 1``."""
    return 2 * channel


PCI1720_RANGE = 0x08
"""Range register: 2 bits per channel, channel n in bits ``2n, 2n + 1`` (:class:`Pci1720Range`)."""
PCI1720_SYNC_OUTPUT = 0x09
"""A write latches all channels together when synchronous mode is on (not used here)."""
PCI1720_SYNC_CONTROL = 0x0F
"""Synchronous-mode control; this package writes 0 (each channel updates on its own
write). That 0 means "not synchronous" is *unverified until checked on a card*."""
PCI1720_BOARD_ID = 0x14
"""Board ID (newer kernel driver only); read by nothing here."""


class Pci1720Range(IntEnum):
    """The 2-bit range code of a PCI-1720 channel."""

    UNI_5 = 0
    UNI_10 = 1
    BI_5 = 2
    BI_10 = 3


PCI1720_RANGES_V: dict[Pci1720Range, tuple[float, float]] = {
    Pci1720Range.UNI_5: (0.0, 5.0),
    Pci1720Range.UNI_10: (0.0, 10.0),
    Pci1720Range.BI_5: (-5.0, 5.0),
    Pci1720Range.BI_10: (-10.0, 10.0),
}
"""Each range's code-0 and full-scale voltages (bipolar ranges offset binary: 0 V = 2048)."""

# --------------------------------------------------------------------------- #
# PCI-1784: 4-axis 32-bit quadrature counter (registers in BAR2)
# --------------------------------------------------------------------------- #

PCI1784_N_CHANNELS = 4
PCI1784_WINDOW_BYTES = 0x34
"""The highest register used (0x32, 16 bits) ends here; the real BAR may be larger."""


def pci1784_counter(channel: int) -> int:
    """Counter ``channel``'s 32-bit word: read gives the count, write sets the mode."""
    return 4 * channel


PCI1784_INTERRUPT = 0x20
"""Interrupt control and status; this package writes 0 (no interrupts)."""
PCI1784_INTERRUPT_ENABLE = 1 << 31
PCI1784_CLOCK_CONTROL = 0x24
"""Clock control (digital filter clock); left as the card powers up."""
PCI1784_COUNTER_RESET = 0x28
"""Write ``1 << n``: reset counter n to 0. Read: the board ID."""
PCI1784_BOARD_ID = PCI1784_COUNTER_RESET
PCI1784_INDEX_RESET = 0x2C
"""Index (Z) reset control. This package's reading, *unverified until checked on a
card*: writing ``1 << n`` arms counter n to be reset to 0 at its next index pulse;
the bit reads 1 while armed and 0 once the pulse has reset the counter."""
PCI1784_DI = 0x30
"""Digital inputs, in bits 4-7 of the byte at 0x30."""
PCI1784_DI_FIRST_BIT = 4
PCI1784_DO = 0x32
"""Digital outputs. HARDWARE.md calls 0x32 the "digital-output mode"; that writing the
output bits here drives the outputs (bits 0-3: brake release, as the lab wires them)
is *unverified until checked on a card*."""


class CounterMode(IntEnum):
    """Counter mode words written to a counter's register.

    The bit values are *unverified until checked on a card* (HARDWARE.md: "the
    meaning of each mode bit needs the card's manual"): this package's
    assumption is bits 0-1 select the input mode (here) and every other bit 0.
    """

    QUADRATURE_X1 = 0x1
    QUADRATURE_X2 = 0x2
    QUADRATURE_X4 = 0x3
    PULSE_DIRECTION = 0x0


_MODE_OF_DECODING = {1: CounterMode.QUADRATURE_X1, 2: CounterMode.QUADRATURE_X2}
_MODE_OF_DECODING[4] = CounterMode.QUADRATURE_X4
DECODING_OF_MODE = {mode: d for d, mode in _MODE_OF_DECODING.items()}
"""Counts per encoder line of each quadrature mode."""


def counter_mode_for(decoding: object) -> CounterMode:
    """The mode word of a decoding: ``"x1"``, ``"x2"``, ``"x4"`` or 1, 2, 4 (e.g. the
    robot file's ``Decoding``, an ``IntEnum``).

    Raises:
        ValueError: any other value.
    """
    key = decoding
    if isinstance(decoding, str) and decoding.lower() in ("x1", "x2", "x4"):
        key = int(decoding[1])
    try:
        return _MODE_OF_DECODING[int(key)]  # type: ignore[call-overload]
    except (KeyError, TypeError, ValueError):
        raise ValueError(f"decoding {decoding!r}: expected 'x1', 'x2' or 'x4'") from None
