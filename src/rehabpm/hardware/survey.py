"""What hardware this machine has, per backend (``rehabpm hardware list``).

Reads only: sysfs (the PCI bus, the network interfaces), the libraries the
optional routes need, the device files. It opens nothing and writes nothing.
"""

from __future__ import annotations

import ctypes.util
import importlib.util
import os
from dataclasses import dataclass
from pathlib import Path

from rehabpm.hardware.advantech import biodaq, comedi
from rehabpm.hardware.advantech.ports import find_pci_cards
from rehabpm.hardware.advantech.registers import (
    ADVANTECH_VENDOR_ID,
    PCI1720_DEVICE_ID,
    PCI1784_DEVICE_ID,
)

__all__ = ["ARPHRD_CAN", "Finding", "survey"]

ARPHRD_CAN = 280
"""``/sys/class/net/<if>/type`` of a CAN interface (``can0``, ``vcan0``)."""


@dataclass(frozen=True)
class Finding:
    """One backend: whether it can be used here, what was found, and notes."""

    backend: str
    usable: bool
    found: tuple[str, ...]
    notes: tuple[str, ...]


def _can_interfaces(sysfs_net: Path) -> list[str]:
    found = []
    if sysfs_net.is_dir():
        for entry in sorted(sysfs_net.iterdir()):
            try:
                if int((entry / "type").read_text()) == ARPHRD_CAN:
                    found.append(entry.name)
            except (OSError, ValueError):
                continue
    return found


def _daqnavi() -> str:
    """Whether DAQNavi's Python package and its library are installed (found, not loaded)."""
    try:
        package = importlib.util.find_spec("Automation.BDaq") is not None
    except (ImportError, ValueError):  # no ``Automation`` package at all
        package = False
    library = ctypes.util.find_library("biodaq") is not None
    if package and library:
        return "Automation.BDaq and libbiodaq found"
    missing = [
        name for name, ok in (("Automation.BDaq", package), ("libbiodaq", library)) if not ok
    ]
    return f"{' and '.join(missing)} not found: {biodaq.INSTALL}"


def survey(
    *, sysfs_pci: str | os.PathLike[str] = "/sys/bus/pci/devices",
    sysfs_net: str | os.PathLike[str] = "/sys/class/net", dev_port: str = "/dev/port",
) -> list[Finding]:  # fmt: skip
    """The twin, the Advantech cards and the CANopen buses, as this machine has them."""
    twin = importlib.util.find_spec("mujoco") is not None
    findings = [Finding(
        "twin", twin,
        ("simulated encoder, DAC, digital I/O, current sense, force sensor",) if twin else (),
        () if twin else ("mujoco is not installed",),
    )]  # fmt: skip
    cards = [
        f"PCI-{name} at {c.address} (BAR2 {'I/O' if c.is_io else 'memory'} {c.io_base:#x}, "
        f"{c.io_size} bytes)"
        for name, device in (("1720", PCI1720_DEVICE_ID), ("1784", PCI1784_DEVICE_ID))
        for c in find_pci_cards(ADVANTECH_VENDOR_ID, device, sysfs_pci)
    ]
    ports = os.path.exists(dev_port) and os.access(dev_port, os.R_OK | os.W_OK)
    comedi_ok, comedi_why = comedi.available()
    notes = (
        f"register route: {dev_port} {'writable' if ports else 'not writable (needs root)'}",
        f"comedi route: {'available' if comedi_ok else comedi_why}",
        "DAQNavi route: " + _daqnavi(),
    )
    findings.append(Finding("advantech", bool(cards) and ports, tuple(cards) or (
        "no PCI-1720 or PCI-1784 on the PCI bus",), notes))  # fmt: skip
    libraries = all(importlib.util.find_spec(m) is not None for m in ("canopen", "can"))
    buses = _can_interfaces(Path(sysfs_net))
    findings.append(Finding(
        "canopen", libraries,
        tuple(f"CAN interface {name}" for name in buses) or ("no CAN interface (socketcan)",),
        ("python-can's virtual bus with emulated drives: available" if libraries
         else "canopen or python-can is not installed",),
    ))  # fmt: skip
    return findings
