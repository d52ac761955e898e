"""Optional route: the PCI-1720 through the comedi library (``libcomedi``, ctypes).

Loaded only when ``ctypes.util.find_library("comedi")`` finds it (Debian:
``libcomedi0``) and the kernel's ``adv_pci1720`` comedi driver has made
``/dev/comediN``. :func:`available` says whether it can be used and why not;
:class:`ComediDac` refuses with that reason otherwise. Tested against a fake
library only: it has never run on libcomedi nor on a card.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import math
import os
from collections.abc import Sequence
from typing import Any

import numpy as np

from rehabpm.hardware.advantech.registers import PCI1720_N_CHANNELS
from rehabpm.hardware.cards import CardError, dac_code_one, dac_volts_one

__all__ = ["AREF_GROUND", "COMEDI_SUBD_AO", "UNIT_VOLT", "ComediDac", "available"]

COMEDI_SUBD_AO = 2
"""comedi's subdevice type of analog outputs (``comedi.h``)."""
UNIT_VOLT = 0
AREF_GROUND = 0


def _find() -> str | None:
    return ctypes.util.find_library("comedi")


def available(device: str | os.PathLike[str] = "/dev/comedi0") -> tuple[bool, str]:
    """Whether the comedi route can be used: the library and ``device`` are present."""
    if _find() is None:
        return False, "libcomedi not found: install Debian's libcomedi0"
    if not os.path.exists(device):
        return False, f"{os.fspath(device)} not found: load the adv_pci1720 comedi driver"
    return True, "libcomedi and " + os.fspath(device) + " present"


def _load() -> Any:
    name = _find()
    if name is None:
        raise CardError("libcomedi not found: install Debian's libcomedi0")
    lib = ctypes.CDLL(name)
    lib.comedi_open.restype = ctypes.c_void_p
    lib.comedi_open.argtypes = [ctypes.c_char_p]
    lib.comedi_close.argtypes = [ctypes.c_void_p]
    lib.comedi_find_subdevice_by_type.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_uint]
    lib.comedi_find_range.argtypes = [ctypes.c_void_p, ctypes.c_uint, ctypes.c_uint]
    lib.comedi_find_range.argtypes += [ctypes.c_uint, ctypes.c_double, ctypes.c_double]
    lib.comedi_get_maxdata.restype = ctypes.c_uint
    lib.comedi_get_maxdata.argtypes = [ctypes.c_void_p, ctypes.c_uint, ctypes.c_uint]
    lib.comedi_data_write.argtypes = [ctypes.c_void_p] + [ctypes.c_uint] * 5
    return lib


class ComediDac:
    """The four outputs of an ``adv_pci1720`` comedi device (``AnalogOutput``).

    On attach it finds the analog-output subdevice, each channel's range
    (``comedi_find_range`` over ``range_v``) and writes 0 V on every channel;
    NaN is refused after 0 V on every channel, as :class:`~.pci1720.Pci1720Dac`.
    ``library`` is for tests (an object with the libcomedi functions).
    """

    def __init__(
        self,
        device: str | os.PathLike[str] = "/dev/comedi0",
        *,
        range_v: Sequence[float] = (-5.0, 5.0),
        library: Any = None,
    ) -> None:
        self._lib = library if library is not None else _load()
        self.lo, self.hi = float(range_v[0]), float(range_v[1])
        self._dev = self._lib.comedi_open(os.fsencode(device))
        if not self._dev:
            raise CardError(f"comedi_open({os.fspath(device)!r}) failed")
        self._subdevice = self._lib.comedi_find_subdevice_by_type(self._dev, COMEDI_SUBD_AO, 0)
        if self._subdevice < 0:
            self._lib.comedi_close(self._dev)
            raise CardError(f"{os.fspath(device)}: no analog-output subdevice")
        self._ranges, self._maxdata = [], []
        for n in range(PCI1720_N_CHANNELS):
            r = self._lib.comedi_find_range(
                self._dev, self._subdevice, n, UNIT_VOLT, self.lo, self.hi
            )
            if r < 0:
                self._lib.comedi_close(self._dev)
                raise CardError(f"{os.fspath(device)}: channel {n} has no range {range_v}")
            self._ranges.append(r)
            self._maxdata.append(int(self._lib.comedi_get_maxdata(self._dev, self._subdevice, n)))
        self._codes = [0] * PCI1720_N_CHANNELS
        self._volts = [0.0] * PCI1720_N_CHANNELS
        self._output([0.0] * PCI1720_N_CHANNELS)

    def _output(self, volts: list[float]) -> None:
        for n, v in enumerate(volts):
            bits = self._maxdata[n].bit_length()  # maxdata is 2**bits - 1
            code = dac_code_one(v, bits, self.lo, self.hi)
            if (
                self._lib.comedi_data_write(
                    self._dev, self._subdevice, n, self._ranges[n], AREF_GROUND, code
                )
                < 0
            ):
                raise CardError(f"comedi_data_write: channel {n} failed")
            self._codes[n] = code
            self._volts[n] = dac_volts_one(code, bits, self.lo, self.hi)

    def write(self, volts: np.ndarray) -> np.ndarray:
        floats = [float(v) for v in np.asarray(volts, dtype=float).ravel()]
        if len(floats) != PCI1720_N_CHANNELS:
            raise CardError(f"comedi write: expected {PCI1720_N_CHANNELS} channels")
        for n, v in enumerate(floats):
            if not math.isfinite(v):
                self._output([0.0] * PCI1720_N_CHANNELS)
                raise CardError(f"analog output: channel {n} value {v} is not finite")
        self._output(floats)
        return np.array(self._codes, dtype=np.int32)

    def read_back(self) -> np.ndarray:
        return np.array(self._volts)

    def close(self) -> None:
        """0 V on every channel, then close the device."""
        if self._dev:
            self._output([0.0] * PCI1720_N_CHANNELS)
            self._lib.comedi_close(self._dev)
            self._dev = None
