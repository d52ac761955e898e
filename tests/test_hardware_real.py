"""The Advantech backends on the real cards: runs only on the robot's PC.

How to run them there, as root, with the amplifiers' power OFF (the DAC test
drives the outputs) and the wheels free to stay still with the brakes engaged
(the tests never release them)::

    sudo REHABPM_REAL_HARDWARE=1 .venv/bin/pytest -q tests/test_hardware_real.py

Elsewhere every test is skipped with that message. The cards are found in
sysfs (vendor 0x13fe, devices 0x1720 and 0x1784) and reached through
``/dev/port`` at their BAR2.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from rehabpm.hardware.advantech import (
    DevPortIO,
    Pci1720Dac,
    Pci1784Counter,
    Pci1784DigitalIO,
    PciCard,
    find_pci_cards,
)
from rehabpm.hardware.advantech.registers import (
    ADVANTECH_VENDOR_ID,
    PCI1720_DEVICE_ID,
    PCI1720_WINDOW_BYTES,
    PCI1784_DEVICE_ID,
    PCI1784_WINDOW_BYTES,
)

HOW = (
    "real-hardware test: on the robot's PC, as root, with the amplifiers' power off "
    "and the brakes engaged, run `sudo REHABPM_REAL_HARDWARE=1 .venv/bin/pytest -q "
    "tests/test_hardware_real.py`"
)


def _card(device: int, window: int) -> PciCard:
    if os.environ.get("REHABPM_REAL_HARDWARE") != "1":
        pytest.skip(f"REHABPM_REAL_HARDWARE is not 1; {HOW}")
    cards = find_pci_cards(ADVANTECH_VENDOR_ID, device)
    if not cards:
        pytest.skip(f"no card 13fe:{device:04x} in /sys/bus/pci/devices; {HOW}")
    card = cards[0]
    if not card.is_io or card.io_size < window:
        pytest.skip(f"{card}: BAR2 is not an I/O window of {window} bytes or more")
    if os.geteuid() != 0:
        pytest.skip(f"not root; {HOW}")
    return card


def test_real_pci1720_zeroes_writes_and_zeroes_again() -> None:
    card = _card(PCI1720_DEVICE_ID, PCI1720_WINDOW_BYTES)
    with DevPortIO(card.io_base, card.io_size) as ports:
        dac = Pci1720Dac(ports, range_v=(-5, 5))
        try:
            assert dac.read_back().tolist() == [0.0] * 4
            # A small voltage (amplifiers off): measure it on the connector if you can.
            codes = dac.write(np.array([0.1, -0.1, 0.2, -0.2]))
            assert codes.tolist() == [2089, 2007, 2130, 1966]
        finally:
            dac.close()
        assert dac.read_back().tolist() == [0.0] * 4


def test_real_pci1784_counts_stay_still_with_the_brakes_engaged() -> None:
    card = _card(PCI1784_DEVICE_ID, PCI1784_WINDOW_BYTES)
    with DevPortIO(card.io_base, card.io_size) as ports:
        dio = Pci1784DigitalIO(ports)  # every output 0: brakes engaged
        counter = Pci1784Counter(ports, decoding="x1")
        first = counter.read()
        assert first.dtype == np.uint32
        # Reset on attach; a still wheel moves by a count at most (an edge's jitter).
        assert all(min(int(c), 2**32 - int(c)) <= 1 for c in first)
        counter.preset(np.array([1000, 2000, 3000, 4000]))
        after = counter.read().astype(np.int64)
        assert np.all(np.abs(after - [1000, 2000, 3000, 4000]) <= 1)
        inputs = dio.read()
        print(f"PCI-1784 inputs: {inputs}, raw byte {ports.read8(0x30):#04x}")
        dio.close()
