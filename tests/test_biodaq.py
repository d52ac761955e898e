"""The DAQNavi route (``rehabpm.hardware.advantech.biodaq``) against a fake ``Automation.BDaq``.

The fake has the names the module's docstring lists (read in DAQNavi's Python package),
records every call the backend makes and holds a small board: four counters, four
analog outputs, a digital output byte and a digital input byte. It is not DAQNavi: what
these tests prove is what the backend asks of the package, in which order.
"""

from __future__ import annotations

import math
import sys
import types
from enum import Enum, IntEnum

import numpy as np
import pytest

from rehabpm.hardware.advantech import biodaq
from rehabpm.hardware.advantech.pci1784 import Pci1784Wiring
from rehabpm.hardware.cards import CardError, dac_codes, dac_volts


class CountingType(IntEnum):
    AbPhaseX1 = 5
    AbPhaseX2 = 6
    AbPhaseX4 = 7


class ValueRange(IntEnum):
    V_Neg10To10 = 1
    V_Neg5To5 = 2
    V_0To10 = 7
    V_0To5 = 8


class ErrorCode(Enum):
    Success = 0
    WarningParamOutOfRange = 0xA0000001
    ErrorDeviceIoTimeOut = 0xE000001C


class Board:
    """The two cards' state and every call made to them, in order."""

    def __init__(self) -> None:
        self.devices = {"PCI-1720,BID#15", "PCI-1784,BID#0"}
        self.counts = [0, 0, 0, 0]
        self.initial = [None] * 4
        self.ao = [math.nan] * 4  # what the outputs held before the backend: unknown
        self.do = 0xFF
        self.di = 0xF0
        self.ao_result = ErrorCode.Success
        self.calls: list[tuple] = []


class _Ctrl:
    kind = ""

    def __init__(self, board: Board) -> None:
        self._board = board

    @property
    def selectedDevice(self) -> str:
        raise AssertionError("the backend never reads the selected device")

    @selectedDevice.setter
    def selectedDevice(self, description: str) -> None:
        self._board.calls.append((self.kind, "select", description))
        if description not in self._board.devices:
            raise ValueError("The device is not opened, and the error code is 0xE0000015")

    def dispose(self) -> None:
        self._board.calls.append((self.kind, "dispose"))


class _AoChannel:
    def __init__(self, board: Board, n: int) -> None:
        self._board, self._n = board, n

    @property
    def valueRange(self) -> ValueRange:
        raise AssertionError("not read")

    @valueRange.setter
    def valueRange(self, value: ValueRange) -> None:
        if not isinstance(value, ValueRange):
            raise TypeError("a ValueRange is required")
        self._board.calls.append(("ao", "range", self._n, value))


class InstantAoCtrl(_Ctrl):
    kind = "ao"

    def __init__(self, board: Board) -> None:
        super().__init__(board)
        self.features = types.SimpleNamespace(resolution=12, channelCountMax=4)
        self.channels = [_AoChannel(board, n) for n in range(4)]

    def writeAny(self, chStart, chCount, dataRaw, dataScaled):
        assert (chStart, chCount, dataRaw) == (0, 4, None)
        self._board.calls.append(("ao", "write", tuple(dataScaled)))
        if self._board.ao_result is ErrorCode.Success:
            self._board.ao = list(dataScaled)
        return self._board.ao_result


class _UdChannel:
    def __init__(self, board: Board, n: int) -> None:
        self._board, self._n = board, n

    def __setattr__(self, name: str, value: object) -> None:
        if not name.startswith("_"):
            if name == "countingType" and not isinstance(value, CountingType):
                raise TypeError("a CountingType is required")
            self._board.calls.append(("counter", name, self._n, value))
            if name == "initialValue":
                self._board.initial[self._n] = value
        object.__setattr__(self, name, value)


class UdCounterCtrl(_Ctrl):
    kind = "counter"

    def __init__(self, board: Board) -> None:
        super().__init__(board)
        self.channels = [_UdChannel(board, n) for n in range(8)]  # the card reports its max

    def __setattr__(self, name: str, value: object) -> None:
        if name in ("channelStart", "channelCount", "enabled"):
            self._board.calls.append(("counter", name, value))
        object.__setattr__(self, name, value)

    def read(self, count=1):
        start = self.channelStart
        # The library fills c_int32: a count below 0 arrives negative.
        return ErrorCode.Success, list(self._board.counts[start : start + count])

    def valueReset(self):
        self._board.calls.append(("counter", "valueReset"))
        self._board.counts = [v or 0 for v in self._board.initial]
        return ErrorCode.Success


class InstantDoCtrl(_Ctrl):
    kind = "do"

    def writeAny(self, portStart, portCount, data):
        assert (portStart, portCount, len(data)) == (0, 1, 1)
        self._board.calls.append(("do", "write", data[0]))
        self._board.do = data[0]
        return ErrorCode.Success


class InstantDiCtrl(_Ctrl):
    kind = "di"

    def readAny(self, portStart, portCount):
        assert (portStart, portCount) == (0, 1)
        return ErrorCode.Success, [self._board.di]


def fake_bdaq(board: Board) -> types.SimpleNamespace:
    """A namespace as ``biodaq.load_bdaq`` returns, over ``board``."""
    return types.SimpleNamespace(
        InstantAoCtrl=lambda: InstantAoCtrl(board),
        UdCounterCtrl=lambda: UdCounterCtrl(board),
        InstantDoCtrl=lambda: InstantDoCtrl(board),
        InstantDiCtrl=lambda: InstantDiCtrl(board),
        CountingType=CountingType,
        ValueRange=ValueRange,
        ErrorCode=ErrorCode,
    )


def open_fake(board: Board, **kwargs) -> biodaq.BiodaqCards:
    kwargs.setdefault("dac_range_v", (-5.0, 5.0))
    kwargs.setdefault("decoding", "x1")
    return biodaq.open_cards(bdaq=fake_bdaq(board), **kwargs)


def test_attach_zeroes_the_outputs_first_engages_the_brakes_then_configures_the_counters():
    board = Board()
    board.counts = [7, 8, 9, 10]
    cards = open_fake(board)
    zero = ("ao", "write", (0.0, 0.0, 0.0, 0.0))
    assert board.calls == [
        ("ao", "select", "PCI-1720,BID#15"),
        zero,  # in the range the driver held, before anything else is changed
        *[("ao", "range", n, ValueRange.V_Neg5To5) for n in range(4)],
        zero,  # and again in the robot's range
        ("do", "select", "PCI-1784,BID#0"),
        ("di", "select", "PCI-1784,BID#0"),
        ("do", "write", 0),  # every brake engaged, amplifiers disabled
        ("counter", "select", "PCI-1784,BID#0"),
        ("counter", "channelStart", 0),
        ("counter", "channelCount", 4),
        *[
            call
            for n in range(4)
            for call in (
                ("counter", "countingType", n, CountingType.AbPhaseX1),
                ("counter", "initialValue", n, 0),
            )
        ],
        ("counter", "enabled", True),
        ("counter", "valueReset"),
    ]
    assert board.ao == [0.0] * 4 and board.do == 0
    assert cards.encoder.read().tolist() == [0, 0, 0, 0]
    assert cards.dio.outputs().brakes_released == (False,) * 4


@pytest.mark.parametrize(
    ("decoding", "counting_type"),
    [("x1", CountingType.AbPhaseX1), ("x2", CountingType.AbPhaseX2), (4, CountingType.AbPhaseX4)],
)
def test_the_counting_type_is_the_robot_files_decoding(decoding, counting_type):
    board = Board()
    cards = open_fake(board, decoding=decoding)
    types_set = [c[3] for c in board.calls if c[:2] == ("counter", "countingType")]
    assert types_set == [counting_type] * 4
    assert cards.encoder.decoding == int(decoding[1] if isinstance(decoding, str) else decoding)
    with pytest.raises(CardError, match="decoding 'x3'"):
        open_fake(Board(), decoding="x3")


def test_counts_are_uint32_and_wrap_below_zero():
    board = Board()
    cards = open_fake(board)
    board.counts = [-5, 2**31 - 1, -(2**31), 1234]
    counts = cards.encoder.read()
    assert counts.dtype == np.uint32
    assert counts.tolist() == [2**32 - 5, 2**31 - 1, 2**31, 1234]


def test_preset_resets_the_counters_and_offsets_later_reads():
    board = Board()
    cards = open_fake(board)
    board.counts = [50, 60, 70, 80]
    board.calls.clear()
    cards.encoder.preset(np.array([100, -1, 2**32 + 3, 0]))
    assert board.calls == [("counter", "valueReset")]
    assert cards.encoder.read().tolist() == [100, 2**32 - 1, 3, 0]
    board.counts = [10, 10, -4, -1]  # the motors moved after the preset
    assert cards.encoder.read().tolist() == [110, 9, 2**32 - 1, 2**32 - 1]
    with pytest.raises(CardError, match="4 integer counts"):
        cards.encoder.preset(np.array([1.5, 0.0, 0.0, 0.0]))


def test_no_index_pulse_is_ever_reported_in_this_route():
    cards = open_fake(Board())
    cards.encoder.clear_index()
    latch = cards.encoder.read_index()
    assert latch.seen.tolist() == [False] * 4
    assert latch.counts.dtype == np.uint32 and latch.counts.tolist() == [0] * 4


def test_dac_writes_the_quantised_volts_of_each_channel():
    board = Board()
    cards = open_fake(board)
    codes = cards.dac.write(np.array([1.0, -2.5, 4.0, 0.0]))
    # 12 bits over 10 V: (v + 5) * 409.6, rounded.
    assert codes.tolist() == [2458, 1024, 3686, 2048]
    assert board.ao == pytest.approx([1.0009765625, -2.5, 3.9990234375, 0.0], abs=1e-12)
    assert cards.dac.read_back().tolist() == board.ao


def test_dac_saturates_beyond_the_range_as_dac_codes():
    board = Board()
    cards = open_fake(board)
    volts = np.array([7.0, -9.0, 4.999, -5.0])
    codes = cards.dac.write(volts)
    expected = dac_codes(volts, bits=12, range_v=(-5.0, 5.0))
    assert codes.tolist() == expected.tolist() == [4095, 0, 4095, 0]
    assert board.ao == dac_volts(expected, bits=12, range_v=(-5.0, 5.0)).tolist()
    assert board.ao[0] == pytest.approx(5.0 - 10.0 / 4096) and board.ao[1] == -5.0


def test_dac_refuses_nan_naming_the_channel_after_writing_zero_volts():
    board = Board()
    cards = open_fake(board)
    cards.dac.write(np.array([1.0, 2.0, 3.0, 4.0]))
    board.calls.clear()
    with pytest.raises(CardError, match="channel 2 value nan"):
        cards.dac.write(np.array([1.0, 1.0, math.nan, 1.0]))
    assert board.calls == [("ao", "write", (0.0, 0.0, 0.0, 0.0))]
    assert cards.dac.read_back().tolist() == [0.0] * 4
    with pytest.raises(CardError, match="expected 4 channels"):
        cards.dac.write(np.zeros(3))


def test_dac_range_is_the_robot_files_and_must_be_a_pci1720_range():
    board = Board()
    open_fake(board, dac_range_v=(-10.0, 10.0))
    ranges = [c[3] for c in board.calls if c[:2] == ("ao", "range")]
    assert ranges == [ValueRange.V_Neg10To10] * 4
    with pytest.raises(CardError, match=r"range \(-1.0, 1.0\)"):
        open_fake(Board(), dac_range_v=(-1.0, 1.0))


def test_a_driver_error_is_a_card_error_with_its_name():
    board = Board()
    cards = open_fake(board)
    board.ao_result = ErrorCode.ErrorDeviceIoTimeOut
    with pytest.raises(CardError, match=r"ErrorDeviceIoTimeOut \(0xE000001C\)"):
        cards.dac.write(np.zeros(4))
    board.ao_result = ErrorCode.WarningParamOutOfRange  # a warning is not an error
    cards.dac.write(np.zeros(4))


def test_brakes_amplifier_enable_and_watchdog_are_the_wired_bits():
    board = Board()
    dio = open_fake(board).dio
    dio.write(brake_release=(False, False, True, False))
    assert board.do == 0x04
    assert dio.outputs().brakes_released == (False, False, True, False)
    dio.write(amplifier_enable=True)
    assert board.do == 0x14
    dio.write(watchdog=True)
    assert board.do == 0x34
    dio.write(brake_release=True, watchdog=False)
    assert board.do == 0x1F
    dio.write(brake_release=False, amplifier_enable=False)
    assert board.do == 0x00
    with pytest.raises(CardError, match="3 flags"):
        dio.write(brake_release=(True, True, True))


def test_inputs_are_decoded_per_the_wiring_with_an_open_circuit_a_stop():
    board = Board()
    dio = open_fake(board).dio
    board.di = 0xF0  # every circuit closed
    assert (dio.read().emergency_stop, dio.read().watchdog_ok, dio.read().patient_stop) == (
        False,
        True,
        False,
    )
    board.di = 0xE0  # bit 4 open: the emergency stop is pressed
    assert dio.read().emergency_stop and dio.read().watchdog_ok
    board.di = 0xD0  # bit 5 open: the watchdog relay is open
    assert not dio.read().emergency_stop and not dio.read().watchdog_ok
    board.di = 0xB0  # bit 6 open: the patient's button
    assert dio.read().patient_stop and not dio.read().emergency_stop
    board.di = 0x00  # a broken cable: every stop
    inputs = dio.read()
    assert inputs.emergency_stop and inputs.patient_stop and not inputs.watchdog_ok


def test_another_wiring_moves_the_bits():
    board = Board()
    wiring = Pci1784Wiring(brake_release_bits=(4, 5, 6, 7), amplifier_enable_bit=0, watchdog_bit=1)
    dio = open_fake(board, wiring=wiring).dio
    dio.write(brake_release=(True, False, False, False), amplifier_enable=True)
    assert board.do == 0x11


def test_close_writes_zero_volts_then_engages_the_brakes_then_disposes():
    board = Board()
    cards = open_fake(board)
    cards.dac.write(np.array([2.0, -2.0, 1.0, 0.5]))
    cards.dio.write(brake_release=True, amplifier_enable=True)
    board.calls.clear()
    cards.close()
    assert board.calls == [
        ("ao", "write", (0.0, 0.0, 0.0, 0.0)),
        ("do", "write", 0),
        ("counter", "dispose"),
        ("di", "dispose"),
        ("do", "dispose"),
        ("ao", "dispose"),
    ]
    board.calls.clear()
    cards.close()  # a second close touches nothing: the controls are gone
    assert board.calls == []


def test_close_still_engages_the_brakes_when_zero_volts_fails():
    board = Board()
    cards = open_fake(board)
    cards.dio.write(brake_release=True)
    board.ao_result = ErrorCode.ErrorDeviceIoTimeOut
    board.calls.clear()
    with pytest.raises(CardError, match="ErrorDeviceIoTimeOut"):
        cards.close()
    assert ("do", "write", 0) in board.calls and board.do == 0
    assert [c[0] for c in board.calls if c[1] == "dispose"] == ["counter", "di", "do", "ao"]


def test_a_device_that_does_not_open_is_named_and_the_controls_are_released():
    board = Board()
    with pytest.raises(CardError, match=r"'PCI-1784,BID#3' did not open"):
        open_fake(board, counter_device="PCI-1784,BID#3")
    disposed = [c[0] for c in board.calls if c[1] == "dispose"]
    assert disposed == ["di", "do", "ao"]  # both opened before the failure, the last first
    assert board.ao == [0.0] * 4  # and the outputs it had reached stay at 0 V


def test_unavailable_without_the_package_and_open_cards_says_what_to_install():
    assert "Automation" not in sys.modules  # DAQNavi is not installed on this machine
    ok, message = biodaq.available()
    assert not ok
    assert "Automation.BDaq is not usable" in message
    assert message.endswith("install Advantech DAQNavi for Linux (/opt/advantech)")
    with pytest.raises(CardError) as refused:
        biodaq.open_cards(dac_range_v=(-5.0, 5.0), decoding="x1")
    assert str(refused.value) == message


def test_the_package_without_its_library_is_unavailable(monkeypatch):
    def import_module(name: str):
        if name == "Automation.BDaq":
            return types.SimpleNamespace(
                CountingType=CountingType, ValueRange=ValueRange, ErrorCode=ErrorCode
            )
        raise OSError("libbiodaq.so: cannot open shared object file")

    monkeypatch.setattr(biodaq.importlib, "import_module", import_module)
    ok, message = biodaq.available()
    assert not ok and "libbiodaq.so: cannot open shared object file" in message


def test_load_bdaq_finds_the_controls_in_their_submodules(monkeypatch):
    board = Board()
    package = types.ModuleType("Automation.BDaq")
    package.CountingType, package.ValueRange, package.ErrorCode = (
        CountingType,
        ValueRange,
        ErrorCode,
    )
    monkeypatch.setitem(sys.modules, "Automation", types.ModuleType("Automation"))
    monkeypatch.setitem(sys.modules, "Automation.BDaq", package)
    for cls in (InstantAoCtrl, UdCounterCtrl, InstantDoCtrl, InstantDiCtrl):
        module = types.ModuleType(f"Automation.BDaq.{cls.__name__}")
        setattr(module, cls.__name__, lambda cls=cls: cls(board))
        monkeypatch.setitem(sys.modules, module.__name__, module)
    assert biodaq.available() == (True, "Automation.BDaq and libbiodaq.so load")
    cards = biodaq.open_cards(dac_range_v=(-5.0, 5.0), decoding="x4")
    assert cards.encoder.counting_type is CountingType.AbPhaseX4
    assert board.ao == [0.0] * 4 and board.do == 0


def test_the_runner_and_the_bring_up_open_the_biodaq_route_or_say_what_to_install() -> None:
    from rehabpm.hardware.backend import hardware_settings
    from rehabpm.hardware.opening import open_advantech

    settings = hardware_settings({"backend": "advantech", "route": "biodaq"})
    assert (settings.dac_device, settings.counter_device) == ("PCI-1720,BID#15", "PCI-1784,BID#0")
    with pytest.raises(CardError, match=r"install Advantech DAQNavi for Linux \(/opt/advantech\)"):
        open_advantech(settings, dac_range_v=(-5.0, 5.0), decoding="x1")
    comedi = hardware_settings({"backend": "advantech", "route": "comedi"})
    with pytest.raises(ValueError, match="'comedi' route is not opened by the runner"):
        open_advantech(comedi, dac_range_v=(-5.0, 5.0), decoding="x1")
