"""Optional route: Advantech DAQNavi (``libbiodaq.so``), the lab's own, through ctypes.

DAQNavi is not on any package registry; its Linux package installs under
``/opt/advantech`` with its kernel modules. Its body is **not written**:
:func:`available` reports whether the library is present, and
:func:`open_cards` always refuses, with the reason, rather than pretend. Use
the register-level backends (:mod:`.pci1720`, :mod:`.pci1784`) instead.
"""

from __future__ import annotations

import ctypes.util

from rehabpm.hardware.cards import CardError

__all__ = ["available", "open_cards"]

NOT_WRITTEN = (
    "the DAQNavi (libbiodaq) route is not written yet: use "
    "rehabpm.hardware.advantech.Pci1720Dac and Pci1784Counter over DevPortIO"
)


def available() -> tuple[bool, str]:
    """Whether the DAQNavi route can be used (never yet: its body is not written)."""
    if ctypes.util.find_library("biodaq") is None:
        return False, "libbiodaq not found: install Advantech DAQNavi for Linux (/opt/advantech)"
    return False, "libbiodaq found, but " + NOT_WRITTEN


def open_cards() -> None:
    """Refuses: always raises :class:`~rehabpm.hardware.cards.CardError` with the reason."""
    raise CardError(available()[1])
