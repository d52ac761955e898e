"""The paper's Advantech cards at register level: PCI-1720 analog outputs, PCI-1784 counters.

- :mod:`.registers`: the register maps (offsets, bits; the unverified ones say so).
- :mod:`.ports`: the I/O window (:class:`~.ports.PortIO`), ``/dev/port``, sysfs discovery.
- :mod:`.pci1720`: :class:`~.pci1720.Pci1720Dac` (``AnalogOutput``).
- :mod:`.pci1784`: :class:`~.pci1784.Pci1784Counter` (``EncoderCounter``) and
  :class:`~.pci1784.Pci1784DigitalIO` (``DigitalIO``).
- :mod:`.emulators`: register-level emulators of both cards.
- :mod:`.comedi`, :mod:`.biodaq`: optional routes through the comedi library and
  Advantech's DAQNavi; each says whether it is available and refuses otherwise.

Everything here is tested against the emulators only: no line has yet run on
a real card (``docs/hardware.md``, "Advantech PCI-1720 and PCI-1784";
``tests/test_hardware_real.py`` runs on the robot's PC).
"""

from __future__ import annotations

from rehabpm.hardware.advantech.emulators import Pci1720Emulator, Pci1784Emulator
from rehabpm.hardware.advantech.pci1720 import Pci1720Dac
from rehabpm.hardware.advantech.pci1784 import Pci1784Counter, Pci1784DigitalIO, Pci1784Wiring
from rehabpm.hardware.advantech.ports import (
    DevPortIO,
    MemoryPorts,
    PciCard,
    PortIO,
    find_pci_cards,
)

__all__ = [
    "DevPortIO",
    "MemoryPorts",
    "Pci1720Dac",
    "Pci1720Emulator",
    "Pci1784Counter",
    "Pci1784DigitalIO",
    "Pci1784Emulator",
    "Pci1784Wiring",
    "PciCard",
    "PortIO",
    "find_pci_cards",
]
