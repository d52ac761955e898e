"""Optional route: the paper's cards through Advantech DAQNavi's Python package ``Automation.BDaq``.

DAQNavi is Advantech's own driver stack, the one the lab that built the robot used. Its
Linux package installs under ``/opt/advantech`` with its kernel modules, ``libbiodaq.so``
and the Python package ``Automation.BDaq`` (a ctypes wrapper of that library). It is
proprietary and on no package registry, so this module imports it only inside functions:
:func:`available` says whether it imports, and :func:`open_cards` refuses with the same
reason when it does not.

What it drives (the lab's route, from the project's design notes):

- encoders: one ``UdCounterCtrl`` on the counter card (``"PCI-1784,BID#0"``), channels
  0-3, counting type ``AbPhaseX1`` / ``X2`` / ``X4`` from the robot file's decoding,
  enabled; 32-bit counters (:class:`BiodaqCounter`);
- brakes and the other outputs: the PCI-1784's digital output port 0 (``InstantDoCtrl``),
  inputs its digital input port 0 (``InstantDiCtrl``), bits as
  :class:`~.pci1784.Pci1784Wiring` (:class:`BiodaqDigitalIO`);
- motors: an ``InstantAoCtrl`` on the analog output card (``"PCI-1720,BID#15"``), one
  value range for the four channels (:class:`BiodaqDac`).

Where the names come from. Every class, property, method and enum member used here was
read in the public repository ``EduCatCode/Advantech_iDAQ`` (commit ``6e3c211``), folder
``Automation/BDaq/``, a copy of DAQNavi's Python package; only the names and signatures
were taken, none of its code:

- ``InstantAoCtrl.py``: ``InstantAoCtrl()``, ``writeAny(chStart, chCount, dataRaw,
  dataScaled)`` returning an ``ErrorCode``;
- ``AoCtrlBase.py`` / ``AoFeatures.py`` / ``AnalogOutputChannel.py``: ``features``
  (``resolution``, ``channelCountMax``), ``channels[n].valueRange`` (a ``ValueRange``);
- ``UdCounterCtrl.py``: ``UdCounterCtrl()``, ``channels``, ``read(count)`` returning
  ``(ErrorCode, list of int)`` (``BDaqApi.py``: the library fills ``c_int32``, so counts
  arrive signed), ``valueReset()``;
- ``CntrCtrlBase.py``: ``channelStart``, ``channelCount``, ``enabled`` (a ``bool``);
- ``UdChannel.py``: ``countingType`` (a ``CountingType``), ``initialValue`` (an ``int``);
- ``InstantDoCtrl.py``: ``InstantDoCtrl()``, ``writeAny(portStart, portCount, data)``;
  ``InstantDiCtrl.py``: ``InstantDiCtrl()``, ``readAny(portStart, portCount)`` returning
  ``(ErrorCode, list of int)``;
- ``DaqCtrlBase.py``: ``selectedDevice = "<description>"`` (a string selects the device
  by its description; the setter raises ``ValueError`` when the device does not open),
  ``dispose()``;
- ``__init__.py``: ``CountingType.AbPhaseX1`` / ``AbPhaseX2`` / ``AbPhaseX4``,
  ``ValueRange.V_Neg5To5`` / ``V_Neg10To10`` / ``V_0To5`` / ``V_0To10``, ``ErrorCode``
  (an ``Enum``; ``Success`` is 0); ``BDaqApi.py``: ``BioFailed`` counts a code
  ``>= 0xC0000000`` as an error (warnings are ``0xA...``), the rule :func:`_check` follows;
  the control classes live in submodules of the same name (``Automation.BDaq.InstantAoCtrl``
  ...), not in the package itself, and ``BDaqApi`` loads ``libbiodaq.so`` on import.

**None of it has run against the real library** nor on a card: it is tested against a
fake ``Automation.BDaq`` (``tests/test_biodaq.py``) built from those names. Assumed and
unverified:

- ``UdCounterCtrl.valueReset()`` loads every channel's ``initialValue`` (set to 0 on
  attach), so :meth:`BiodaqCounter.preset` is that reset plus a software offset, as
  :class:`~.pci1784.Pci1784Counter` does it;
- the DI port 0 byte has the register route's layout (inputs in bits 4-7, read by
  :class:`~.pci1784.Pci1784Wiring`'s bit numbers) and DO port 0 carries outputs 0-7;
- DAQNavi quantises a scaled value as :func:`~rehabpm.hardware.cards.dac_code_one` does:
  this module writes the voltage of the code it computed (so saturation and the codes it
  returns are the twin's), which a driver scaling by ``2**bits - 1`` could move by one code.

The index: DAQNavi reports a counter's index pulse as an event (``EvtUdIndex0`` ...) or
resets the counter at it (``UdChannel.resetTimesByIndex``); neither is used here, as
neither could be checked. :meth:`BiodaqCounter.read_index` never reports a pulse: homing
needs the register route (:mod:`.pci1784`) or CANopen.
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Callable, Sequence
from types import SimpleNamespace
from typing import Any, NamedTuple

import numpy as np

from rehabpm.hardware.advantech.pci1784 import Pci1784Wiring
from rehabpm.hardware.advantech.registers import DECODING_OF_MODE, counter_mode_for
from rehabpm.hardware.cards import (
    CardError,
    DigitalInputs,
    DigitalOutputs,
    IndexLatch,
    dac_codes_list,
    wrap_count_one,
)

__all__ = [
    "COUNTER_BITS",
    "COUNTER_DEVICE",
    "DAC_DEVICE",
    "INSTALL",
    "N_CHANNELS",
    "BiodaqCards",
    "BiodaqCounter",
    "BiodaqDac",
    "BiodaqDigitalIO",
    "available",
    "load_bdaq",
    "open_cards",
]

INSTALL = "install Advantech DAQNavi for Linux (/opt/advantech)"
DAC_DEVICE = "PCI-1720,BID#15"
"""The analog output card's DAQNavi description (a setting: the board ID is a switch)."""
COUNTER_DEVICE = "PCI-1784,BID#0"
"""The counter card's DAQNavi description."""
N_CHANNELS = 4
COUNTER_BITS = 32
_PORT = 0
"""The digital input and output port used: each card has one byte of each."""

_CONTROLS = ("InstantAoCtrl", "UdCounterCtrl", "InstantDoCtrl", "InstantDiCtrl")
_ENUMS = ("CountingType", "ValueRange", "ErrorCode")
_RANGE_NAMES = {
    (-5.0, 5.0): "V_Neg5To5",
    (-10.0, 10.0): "V_Neg10To10",
    (0.0, 5.0): "V_0To5",
    (0.0, 10.0): "V_0To10",
}
"""``ValueRange`` member of each of the PCI-1720's ranges, volts."""
_COUNTING_TYPE_NAMES = {1: "AbPhaseX1", 2: "AbPhaseX2", 4: "AbPhaseX4"}
"""``CountingType`` member of each decoding (counts per encoder line)."""


def load_bdaq() -> SimpleNamespace:
    """DAQNavi's Python API as one namespace: the four controls and the three enums.

    The controls are in submodules named after them (``Automation.BDaq.InstantAoCtrl``),
    the enums in the package. Importing ``Automation.BDaq.BDaqApi`` (which the controls
    do) loads ``libbiodaq.so``.

    Raises:
        CardError: the package or its library is missing, saying what to install.
    """
    try:
        package = importlib.import_module("Automation.BDaq")
        names = {n: getattr(package, n) for n in _ENUMS}
        for n in _CONTROLS:
            names[n] = getattr(importlib.import_module(f"Automation.BDaq.{n}"), n)
    except (ImportError, OSError, AttributeError) as exc:
        raise CardError(
            f"Advantech's DAQNavi Python package Automation.BDaq is not usable ({exc}): {INSTALL}"
        ) from None
    return SimpleNamespace(**names)


def available() -> tuple[bool, str]:
    """Whether the DAQNavi route can be used here: ``Automation.BDaq`` imports with its
    library; else False and what to install."""
    try:
        load_bdaq()
    except CardError as exc:
        return False, str(exc)
    return True, "Automation.BDaq and libbiodaq.so load"


def _code_value(code: Any) -> int:
    return int(getattr(code, "value", code)) & 0xFFFFFFFF


def _check(code: Any, what: str) -> None:
    """Raise when a DAQNavi ``ErrorCode`` is an error (``>= 0xC0000000``, as ``BioFailed``)."""
    value = _code_value(code)
    if value >= 0xC0000000:
        name = getattr(code, "name", "ErrorCode")
        raise CardError(f"DAQNavi {what}: {name} (0x{value:08X})")


def _select(ctrl: Any, device: str, what: str) -> None:
    try:
        ctrl.selectedDevice = device
    except (ValueError, TypeError) as exc:
        raise CardError(f"DAQNavi {what}: device {device!r} did not open ({exc})") from None


class BiodaqDac:
    """The analog output card through ``InstantAoCtrl`` (``AnalogOutput``), four channels.

    On attach it writes 0 V on every channel in whatever range the driver holds (the
    driver does not zero the outputs), sets each channel's ``ValueRange`` to ``range_v``,
    and writes 0 V again, so a range change never leaves a non-zero code on a motor. A
    write quantises each channel with :func:`~rehabpm.hardware.cards.dac_codes_list`
    (nearest code, saturating at the range, as the twin's card) and writes the voltage of
    that code. A non-finite value: 0 V on every channel, then :class:`CardError` naming
    the channel, as :class:`~.pci1720.Pci1720Dac`.

    Args:
        ctrl: a new ``InstantAoCtrl``; selected, configured and owned from here on.
        device: its DAQNavi description, e.g. ``"PCI-1720,BID#15"``.
        range_v: ``(lo, hi)`` volts for every channel: one of the PCI-1720's four ranges.
        value_range: the ``ValueRange`` enum.
    """

    def __init__(
        self, ctrl: Any, *, device: str, range_v: Sequence[float], value_range: Any
    ) -> None:
        try:
            key = (float(range_v[0]), float(range_v[1]))
            range_name = _RANGE_NAMES[key] if len(range_v) == 2 else None
        except (KeyError, TypeError, ValueError, IndexError):
            range_name = None
        if range_name is None:
            raise CardError(
                f"DAQNavi analog output range {range_v!r}: expected one of "
                "(0, 5), (0, 10), (-5, 5), (-10, 10) V"
            )
        self._ctrl = ctrl
        self.device = device
        self.lo, self.hi = key
        _select(ctrl, device, "analog output")
        n_max = int(ctrl.features.channelCountMax)
        if n_max < N_CHANNELS:
            raise CardError(f"DAQNavi {device}: {n_max} analog outputs, the robot needs 4")
        self.bits = int(ctrl.features.resolution)
        self._codes = [0] * N_CHANNELS
        self._volts = [0.0] * N_CHANNELS
        self._write_scaled([0.0] * N_CHANNELS)
        for n in range(N_CHANNELS):
            try:
                ctrl.channels[n].valueRange = getattr(value_range, range_name)
            except (ValueError, TypeError) as exc:
                raise CardError(
                    f"DAQNavi {device}: channel {n} range {range_name}: {exc}"
                ) from None
        self._output([0.0] * N_CHANNELS)

    def _write_scaled(self, volts: list[float]) -> None:
        _check(self._ctrl.writeAny(0, N_CHANNELS, None, volts), f"{self.device} writeAny")

    def _output(self, volts: list[float]) -> None:
        codes, out = dac_codes_list(volts, self.bits, self.lo, self.hi)
        self._write_scaled(out)
        self._codes, self._volts = codes, out

    def write(self, volts: np.ndarray) -> np.ndarray:
        """Output ``(4,)`` volts; returns the codes, ``(4,)`` int32.

        Raises:
            CardError: not 4 channels; a non-finite value (every channel is at 0 V
                when it is raised); the driver reports an error.
        """
        values = volts.tolist() if isinstance(volts, np.ndarray) else list(volts)
        try:
            floats = [float(v) for v in values]
        except TypeError:
            floats = []
        if len(floats) != N_CHANNELS:
            raise CardError(
                f"DAQNavi analog output: expected 4 channels, got shape {np.shape(volts)}"
            )
        for n, v in enumerate(floats):
            if not math.isfinite(v):
                # Never output a value that was not meant: go to 0 V, then refuse.
                self._output([0.0] * N_CHANNELS)
                raise CardError(f"analog output: channel {n} value {v} is not finite")
        self._output(floats)
        return np.array(self._codes, dtype=np.int32)

    def read_back(self) -> np.ndarray:
        """The voltages written, ``(4,)`` V, after quantisation."""
        return np.array(self._volts)

    def close(self) -> None:
        """0 V on every channel (the outputs hold their last value otherwise)."""
        self._output([0.0] * N_CHANNELS)


class BiodaqCounter:
    """The counter card's four 32-bit up/down counters through ``UdCounterCtrl``
    (``EncoderCounter``).

    On attach: channels 0-3 (``channelStart`` 0, ``channelCount`` 4), each with the
    counting type of ``decoding`` and initial value 0, then enabled and reset. A read is
    one ``read(4)``; the signed 32-bit values it gives are wrapped to ``uint32`` with the
    preset's offset added (:func:`~rehabpm.hardware.cards.wrap_count_one`).

    ``preset`` is ``valueReset()`` (to the initial value 0: assumed, see the module) and a
    software offset. The index is not available in this route: :meth:`read_index` never
    reports a pulse (homing needs the register route or CANopen).
    """

    def __init__(self, ctrl: Any, *, device: str, decoding: object, counting_type: Any) -> None:
        try:
            self.decoding = DECODING_OF_MODE[counter_mode_for(decoding)]
        except ValueError as exc:
            raise CardError(f"DAQNavi counter: {exc}") from None
        self._ctrl = ctrl
        self.device = device
        self.counting_type = getattr(counting_type, _COUNTING_TYPE_NAMES[self.decoding])
        self._offset = [0] * N_CHANNELS
        _select(ctrl, device, "counter")
        try:
            ctrl.channelStart = 0
            ctrl.channelCount = N_CHANNELS
            for n in range(N_CHANNELS):
                ctrl.channels[n].countingType = self.counting_type
                ctrl.channels[n].initialValue = 0
            ctrl.enabled = True
        except (ValueError, TypeError, IndexError) as exc:
            raise CardError(f"DAQNavi {device}: configuring the counters: {exc}") from None
        _check(ctrl.valueReset(), f"{device} valueReset")

    def read(self) -> np.ndarray:
        """The four counts, ``(4,)`` uint32."""
        code, data = self._ctrl.read(N_CHANNELS)
        _check(code, f"{self.device} read")
        if len(data) != N_CHANNELS:
            raise CardError(f"DAQNavi {self.device} read: {len(data)} counts, expected 4")
        offset = self._offset
        return np.array(
            [wrap_count_one(int(c) + offset[n], COUNTER_BITS) for n, c in enumerate(data)],
            dtype=np.uint32,
        )

    def preset(self, counts: np.ndarray) -> None:
        """Load the counters with ``(4,)`` integer counts (any sign; wrapped to 32 bits)."""
        values = np.asarray(counts)
        if values.shape != (N_CHANNELS,) or not np.issubdtype(values.dtype, np.integer):
            raise CardError(f"DAQNavi counter preset: expected 4 integer counts, got {counts!r}")
        _check(self._ctrl.valueReset(), f"{self.device} valueReset")
        self._offset = [wrap_count_one(int(c), COUNTER_BITS) for c in values.tolist()]

    def read_index(self) -> IndexLatch:
        """Never a pulse: this route has no index latch that could be verified."""
        return IndexLatch(
            seen=np.zeros(N_CHANNELS, dtype=bool), counts=np.zeros(N_CHANNELS, dtype=np.uint32)
        )

    def clear_index(self) -> None:
        """Nothing to clear (see :meth:`read_index`)."""


class BiodaqDigitalIO:
    """The counter card's digital output and input ports through ``InstantDoCtrl`` and
    ``InstantDiCtrl`` (``DigitalIO``), bits as :class:`~.pci1784.Pci1784Wiring`.

    On attach every output is written 0 (brakes engaged, amplifiers disabled); outputs
    are written as one byte on port 0, inputs read as one byte of port 0 (a 0 bit: that
    circuit is open, so read as a stop).
    """

    def __init__(
        self, do_ctrl: Any, di_ctrl: Any, *, device: str, wiring: Pci1784Wiring | None = None
    ) -> None:
        self._do, self._di = do_ctrl, di_ctrl
        self.device = device
        self.wiring = wiring or Pci1784Wiring()
        _select(do_ctrl, device, "digital output")
        _select(di_ctrl, device, "digital input")
        self._outputs = DigitalOutputs()
        self._write_outputs()

    def output_byte(self) -> int:
        """The output byte of the outputs as last written."""
        return self.wiring.output_byte(self._outputs)

    def _write_outputs(self) -> None:
        _check(self._do.writeAny(_PORT, 1, [self.output_byte()]), f"{self.device} DO writeAny")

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
        code, data = self._di.readAny(_PORT, 1)
        _check(code, f"{self.device} DI readAny")
        return self.wiring.inputs(int(data[0]))

    def outputs(self) -> DigitalOutputs:
        return self._outputs

    def close(self) -> None:
        """Every output 0: brakes engaged, amplifiers disabled, watchdog still."""
        self._outputs = DigitalOutputs()
        self._write_outputs()


class BiodaqCards(NamedTuple):
    """The three cards open through DAQNavi, and how to close them (0 V, brakes, dispose)."""

    encoder: BiodaqCounter
    dac: BiodaqDac
    dio: BiodaqDigitalIO
    close: Callable[[], None]


def _dispose_all(controls: list[Any]) -> None:
    """Dispose of every control, the last opened first; raise the first failure after."""
    errors = []
    for ctrl in reversed(controls):
        try:
            ctrl.dispose()
        except Exception as exc:  # the others must still be released
            errors.append(exc)
    controls.clear()
    if errors:
        raise errors[0]


def open_cards(
    *,
    dac_device: str = DAC_DEVICE,
    counter_device: str = COUNTER_DEVICE,
    dac_range_v: Sequence[float] = (-5.0, 5.0),
    decoding: object = "x1",
    wiring: Pci1784Wiring | None = None,
    bdaq: Any = None,
) -> BiodaqCards:
    """Open the analog output and counter cards through DAQNavi, every output safe.

    In this order: the analog outputs to 0 V, the digital outputs to 0 (brakes engaged),
    the counters configured and reset. ``close`` writes 0 V, then engages the brakes,
    then disposes of the four controls, each step attempted even if one before failed;
    closing again does nothing.

    Args:
        dac_device: the analog output card's DAQNavi description.
        counter_device: the counter card's (it carries the digital I/O too).
        dac_range_v: the robot's ``cards.dac_range_v``.
        decoding: the robot's encoder decoding (``"x1"``, ``"x2"``, ``"x4"`` or 1, 2, 4).
        wiring: which digital bits carry what (default :class:`~.pci1784.Pci1784Wiring`).
        bdaq: for tests, a namespace as :func:`load_bdaq` returns; default: load it.

    Raises:
        CardError: ``Automation.BDaq`` is not installed (saying what to install, as
            :func:`available`), a device does not open, or a setting is refused.
    """
    api = bdaq if bdaq is not None else load_bdaq()
    controls: list[Any] = []

    def new(name: str) -> Any:
        ctrl = getattr(api, name)()
        controls.append(ctrl)
        return ctrl

    try:
        dac = BiodaqDac(
            new("InstantAoCtrl"), device=dac_device, range_v=dac_range_v, value_range=api.ValueRange
        )
        dio = BiodaqDigitalIO(
            new("InstantDoCtrl"), new("InstantDiCtrl"), device=counter_device, wiring=wiring
        )
        encoder = BiodaqCounter(
            new("UdCounterCtrl"),
            device=counter_device,
            decoding=decoding,
            counting_type=api.CountingType,
        )
    except BaseException:
        _dispose_all(controls)
        raise

    def close() -> None:
        if not controls:  # closed already: the controls are disposed of
            return
        errors: list[BaseException] = []
        for step in (dac.close, dio.close, lambda: _dispose_all(controls)):
            try:
                step()
            except Exception as exc:  # every step must be tried: report the first failure
                errors.append(exc)
        if errors:
            raise errors[0]

    return BiodaqCards(encoder, dac, dio, close)
