"""A card's I/O window: the :class:`PortIO` protocol, a memory window, ``/dev/port``, PCI discovery.

Every register access of the backends goes through :class:`PortIO` at a byte
offset into the card's window, little-endian as on x86. :class:`MemoryPorts`
is a plain ``bytearray`` (the emulators subclass it); :class:`DevPortIO` reads
and writes the real ports through ``/dev/port`` (Linux, root); and
:func:`find_pci_cards` finds the cards and their BAR2 in sysfs.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from rehabpm.hardware.cards import CardError

__all__ = [
    "IORESOURCE_IO",
    "DevPortIO",
    "MemoryPorts",
    "PciCard",
    "PortIO",
    "find_pci_cards",
]

IORESOURCE_IO = 0x100
"""The flag of an I/O-port BAR in sysfs ``resource`` (Linux ``include/linux/ioport.h``)."""


class PortIO(Protocol):
    """Reads and writes of 8, 16 and 32 bits at byte offsets of one card's I/O window."""

    def read8(self, offset: int) -> int: ...
    def read16(self, offset: int) -> int: ...
    def read32(self, offset: int) -> int: ...
    def write8(self, offset: int, value: int) -> None: ...
    def write16(self, offset: int, value: int) -> None: ...
    def write32(self, offset: int, value: int) -> None: ...


def _check(offset: int, width: int, size: int, value: int | None = None) -> None:
    if not 0 <= offset <= size - width:
        raise CardError(
            f"I/O offset {offset:#x} ({width} bytes) is outside the card's window of {size} bytes"
        )
    if value is not None and not 0 <= value < 1 << (8 * width):
        raise CardError(f"I/O value {value:#x} does not fit in {width} bytes")


class _Widths:
    """``PortIO``'s six methods on a subclass's ``_read(offset, width)`` and
    ``_write(offset, width, value)``."""

    def _read(self, offset: int, width: int) -> int:
        raise NotImplementedError

    def _write(self, offset: int, width: int, value: int) -> None:
        raise NotImplementedError

    def read8(self, offset: int) -> int:
        return self._read(offset, 1)

    def read16(self, offset: int) -> int:
        return self._read(offset, 2)

    def read32(self, offset: int) -> int:
        return self._read(offset, 4)

    def write8(self, offset: int, value: int) -> None:
        self._write(offset, 1, value)

    def write16(self, offset: int, value: int) -> None:
        self._write(offset, 2, value)

    def write32(self, offset: int, value: int) -> None:
        self._write(offset, 4, value)


class MemoryPorts(_Widths):
    """A window of ``size`` bytes in memory (little-endian), for the emulators and tests.

    Subclasses react to accesses by overriding :meth:`on_write` and :meth:`on_read`
    (called with the offset and width after a write, before a read).
    """

    def __init__(self, size: int) -> None:
        self.size = size
        self.memory = bytearray(size)

    def on_write(self, offset: int, width: int) -> None:
        """Called after every write (a plain window: nothing happens)."""

    def on_read(self, offset: int, width: int) -> None:
        """Called before every read (a plain window: nothing happens)."""

    def _read(self, offset: int, width: int) -> int:
        _check(offset, width, self.size)
        self.on_read(offset, width)
        return int.from_bytes(self.memory[offset : offset + width], "little")

    def _write(self, offset: int, width: int, value: int) -> None:
        _check(offset, width, self.size, value)
        self.memory[offset : offset + width] = value.to_bytes(width, "little")
        self.on_write(offset, width)


class DevPortIO(_Widths):
    """The I/O ports ``base`` to ``base + size - 1`` through ``/dev/port`` (Linux, as root).

    ``os.pread``/``os.pwrite`` at ``base + offset`` of the given width: the kernel
    turns them into ``inb``/``outb`` per byte, so a 16- or 32-bit access is 2 or 4
    byte accesses, low byte first (whether each card tolerates that on a 32-bit
    counter is *unverified until checked on a card*). ``path`` is for tests only.
    """

    def __init__(self, base: int, size: int, *, path: str | os.PathLike[str] = "/dev/port") -> None:
        if base < 0 or size <= 0:
            raise CardError(f"I/O window base {base:#x} size {size}: expected base >= 0, size > 0")
        self.base = base
        self.size = size
        self.path = os.fspath(path)
        try:
            self._fd: int | None = os.open(self.path, os.O_RDWR)
        except PermissionError as error:
            raise CardError(f"{self.path}: {error.strerror} (the I/O ports need root)") from error
        except OSError as error:
            raise CardError(f"{self.path}: {error.strerror}") from error

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> DevPortIO:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _fd_open(self) -> int:
        if self._fd is None:
            raise CardError(f"{self.path}: closed")
        return self._fd

    def _read(self, offset: int, width: int) -> int:
        _check(offset, width, self.size)
        data = os.pread(self._fd_open(), width, self.base + offset)
        if len(data) != width:
            raise CardError(f"{self.path}: short read at port {self.base + offset:#x}")
        return int.from_bytes(data, "little")

    def _write(self, offset: int, width: int, value: int) -> None:
        _check(offset, width, self.size, value)
        done = os.pwrite(self._fd_open(), value.to_bytes(width, "little"), self.base + offset)
        if done != width:
            raise CardError(f"{self.path}: short write at port {self.base + offset:#x}")


@dataclass(frozen=True)
class PciCard:
    """One PCI card found in sysfs.

    Attributes:
        address: its PCI address, e.g. ``"0000:03:01.0"``.
        io_base: BAR2's first port (or address, when not an I/O BAR).
        io_size: BAR2's size in bytes (0 when BAR2 is unassigned).
        is_io: BAR2 is an I/O-port BAR (``/dev/port`` can reach it).
    """

    address: str
    io_base: int
    io_size: int
    is_io: bool


def find_pci_cards(
    vendor: int, device: int, sysfs_root: str | os.PathLike[str] = "/sys/bus/pci/devices"
) -> list[PciCard]:
    """Every card of ``vendor``:``device`` under ``sysfs_root``, sorted by address, with its BAR2.

    Reads each device directory's ``vendor``, ``device`` and ``resource`` files
    (``resource``: one ``start end flags`` line of hex numbers per BAR). A root that
    does not exist gives no card.
    """
    root = Path(sysfs_root)
    if not root.is_dir():
        return []
    found = []
    for entry in sorted(root.iterdir()):
        try:
            ids = (int((entry / "vendor").read_text(), 16), int((entry / "device").read_text(), 16))
            lines = (entry / "resource").read_text().split("\n")
        except (OSError, ValueError):
            continue
        if ids != (vendor, device) or len(lines) < 3:
            continue
        try:
            start, end, flags = (int(x, 16) for x in lines[2].split())
        except ValueError:
            continue
        size = end - start + 1 if end > start else 0
        found.append(PciCard(entry.name, start, size, bool(flags & IORESOURCE_IO)))
    return found
