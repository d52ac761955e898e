"""The Advantech PCI-1720 and PCI-1784 backends against their register-level emulators."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rehabpm.hardware.advantech import (
    DevPortIO,
    MemoryPorts,
    Pci1720Dac,
    Pci1720Emulator,
    Pci1784Counter,
    Pci1784DigitalIO,
    Pci1784Emulator,
    Pci1784Wiring,
    PciCard,
    biodaq,
    comedi,
    find_pci_cards,
)
from rehabpm.hardware.advantech.registers import (
    ADVANTECH_VENDOR_ID,
    PCI1720_DEVICE_ID,
    PCI1720_RANGE,
    PCI1784_DEVICE_ID,
    CounterMode,
    Pci1720Range,
)
from rehabpm.hardware.cards import CardError, DigitalInputs, DigitalOutputs, wrap_count_one

LSB_BI_5 = 10.0 / 4096
CPT = 500  # the paper's encoders: 500 lines per turn


# --------------------------------------------------------------------------- #
# The port window
# --------------------------------------------------------------------------- #


def test_memory_ports_are_little_endian_and_bounded() -> None:
    ports = MemoryPorts(8)
    ports.write32(4, 0x12345678)
    assert ports.read8(4) == 0x78
    assert ports.read8(7) == 0x12
    assert ports.read16(5) == 0x3456
    with pytest.raises(CardError, match="outside the card's window of 8 bytes"):
        ports.read32(5)
    with pytest.raises(CardError, match="does not fit"):
        ports.write8(0, 256)


def test_dev_port_io_uses_the_offset_from_base_and_refuses_offsets_outside(tmp_path) -> None:
    fake = tmp_path / "port"
    fake.write_bytes(bytes(64))
    with DevPortIO(0x20, 16, path=fake) as ports:
        ports.write16(2, 0xBEEF)
        ports.write32(12, 0x01020304)
        assert ports.read16(2) == 0xBEEF
        for offset, width in [(16, 1), (15, 2), (13, 4), (-1, 1)]:
            with pytest.raises(CardError, match="outside the card's window of 16 bytes"):
                getattr(ports, f"read{8 * width}")(offset)
            with pytest.raises(CardError, match="outside"):
                getattr(ports, f"write{8 * width}")(offset, 0)
    data = fake.read_bytes()
    assert data[0x22:0x24] == b"\xef\xbe"
    assert data[0x2C:0x30] == b"\x04\x03\x02\x01"
    assert data.count(0) == 64 - 6  # nothing written outside the window


def test_dev_port_io_says_what_is_missing(tmp_path) -> None:
    with pytest.raises(CardError, match="No such file"):
        DevPortIO(0x100, 16, path=tmp_path / "none")


def _fake_device(root, address, vendor, device, bar2) -> None:
    d = root / address
    d.mkdir(parents=True)
    (d / "vendor").write_text(f"{vendor:#06x}\n")
    (d / "device").write_text(f"{device:#06x}\n")
    empty = "0x0000000000000000 0x0000000000000000 0x0000000000000000"
    lines = [empty, empty, bar2] + [empty] * 4
    (d / "resource").write_text("\n".join(lines) + "\n")


def test_find_pci_cards_reads_bar2_from_a_fake_sysfs(tmp_path) -> None:
    _fake_device(
        tmp_path,
        "0000:05:02.0",
        ADVANTECH_VENDOR_ID,
        PCI1720_DEVICE_ID,
        "0x000000000000d000 0x000000000000d00f 0x0000000000040101",
    )
    _fake_device(
        tmp_path,
        "0000:05:01.0",
        ADVANTECH_VENDOR_ID,
        PCI1784_DEVICE_ID,
        "0x000000000000c000 0x000000000000c07f 0x0000000000040101",
    )
    _fake_device(
        tmp_path,
        "0000:05:03.0",
        ADVANTECH_VENDOR_ID,
        PCI1784_DEVICE_ID,
        "0x00000000fe000000 0x00000000fe000fff 0x0000000000040200",
    )
    _fake_device(tmp_path, "0000:00:1f.0", 0x8086, 0x1720, "0x1 0x2 0x101")
    assert find_pci_cards(ADVANTECH_VENDOR_ID, PCI1720_DEVICE_ID, tmp_path) == [
        PciCard("0000:05:02.0", 0xD000, 16, True)
    ]
    assert find_pci_cards(ADVANTECH_VENDOR_ID, PCI1784_DEVICE_ID, tmp_path) == [
        PciCard("0000:05:01.0", 0xC000, 128, True),
        PciCard("0000:05:03.0", 0xFE000000, 4096, False),
    ]
    assert find_pci_cards(ADVANTECH_VENDOR_ID, PCI1720_DEVICE_ID, tmp_path / "absent") == []


# --------------------------------------------------------------------------- #
# PCI-1720
# --------------------------------------------------------------------------- #


def test_dac_zeroes_every_channel_on_attach_and_writes_the_range_register() -> None:
    card = Pci1720Emulator(power_on_code=0x800)
    assert card.volts() == [2.5] * 4  # a jumper's power-on state, not 0 V
    dac = Pci1720Dac(card, range_v=[(-5, 5), (-10, 10), (0, 5), (0, 10)])
    assert card.memory[PCI1720_RANGE] == 0b01_00_11_10
    expected = [Pci1720Range.BI_5, Pci1720Range.BI_10, Pci1720Range.UNI_5, Pci1720Range.UNI_10]
    assert card.ranges == expected
    assert card.codes == [2048, 2048, 0, 0]
    assert card.volts() == [0.0] * 4
    assert dac.read_back().tolist() == [0.0] * 4


def test_dac_one_range_for_all_channels() -> None:
    card = Pci1720Emulator()
    Pci1720Dac(card, range_v=(-10, 10))
    assert card.memory[PCI1720_RANGE] == 0xFF


@pytest.mark.parametrize(
    ("range_v", "volts", "codes"),
    [
        ((-5, 5), [0.0, -5.0, 5.0, 2.5], [2048, 0, 4095, 3072]),
        ((-5, 5), [-7.0, 9.0, -1.25, 0.6 * LSB_BI_5], [0, 4095, 1536, 2049]),
        ((-10, 10), [0.0, -10.0, 10.0, 5.0], [2048, 0, 4095, 3072]),
        ((0, 5), [0.0, 2.5, 5.0, -1.0], [0, 2048, 4095, 0]),
    ],
)
def test_dac_codes_in_the_card_registers(range_v, volts, codes) -> None:
    card = Pci1720Emulator()
    dac = Pci1720Dac(card, range_v=range_v)
    assert dac.write(np.array(volts)).tolist() == codes
    assert card.codes == codes
    lsb = [card.memory[2 * n] for n in range(4)]
    msb = [card.memory[2 * n + 1] for n in range(4)]
    assert [lo | hi << 8 for lo, hi in zip(lsb, msb, strict=True)] == codes


def test_dac_read_back_is_the_quantised_voltage_the_card_outputs() -> None:
    card = Pci1720Emulator()
    dac = Pci1720Dac(card, range_v=(-5, 5))
    dac.write(np.array([1.0, -1.0, 0.3 * LSB_BI_5, 4.999]))
    expected = [
        -5.0 + 2458 * LSB_BI_5,  # round(6 / 10 * 4096) = 2458
        -5.0 + 1638 * LSB_BI_5,
        0.0,
        -5.0 + 4095 * LSB_BI_5,  # saturated at the top code
    ]
    assert dac.read_back().tolist() == pytest.approx(expected, abs=1e-12)
    assert card.volts() == pytest.approx(expected, abs=1e-12)
    assert abs(dac.read_back()[0] - 1.0) <= LSB_BI_5 / 2


def test_dac_nan_is_refused_after_zeroing_every_channel_as_the_twin_does() -> None:
    card = Pci1720Emulator()
    dac = Pci1720Dac(card, range_v=(-5, 5))
    dac.write(np.array([1.0, 2.0, 3.0, 4.0]))
    with pytest.raises(CardError, match="channel 2 value nan is not finite"):
        dac.write(np.array([1.0, 2.0, math.nan, 4.0]))
    # No channel keeps a value from the refused command (nor holds the previous one).
    assert card.codes == [2048] * 4
    assert dac.read_back().tolist() == [0.0] * 4
    with pytest.raises(CardError, match="expected 4 channels"):
        dac.write(np.zeros(3))


def test_dac_close_writes_zero_volts_and_ranges_are_checked() -> None:
    card = Pci1720Emulator()
    dac = Pci1720Dac(card, range_v=(0, 10))
    dac.write(np.array([1.0, 2.0, 3.0, 4.0]))
    assert card.volts()[3] == pytest.approx(4.0, abs=10.0 / 4096)
    dac.close()
    assert card.codes == [0] * 4
    assert card.volts() == [0.0] * 4
    with pytest.raises(CardError, match="expected one of"):
        Pci1720Dac(Pci1720Emulator(), range_v=(-2, 2))


def test_dac_sync_mode_latches_only_on_the_sync_register() -> None:
    card = Pci1720Emulator()
    Pci1720Dac(card)
    card.write8(0x0F, 1)
    card.write16(0, 0x0ABC)
    assert card.codes[0] == 2048
    card.write8(0x09, 0)
    assert card.codes[0] == 0x0ABC


# --------------------------------------------------------------------------- #
# PCI-1784 counters
# --------------------------------------------------------------------------- #


class Motors:
    """Four motor angles the test turns, rad."""

    def __init__(self) -> None:
        self.angle_rad = [0.0] * 4

    def __call__(self) -> list[float]:
        return list(self.angle_rad)


@pytest.mark.parametrize(("decoding", "per_line"), [("x1", 1), ("x2", 2), ("x4", 4), (4, 4)])
def test_counts_follow_the_motor_angle_in_each_decoding(decoding, per_line) -> None:
    motors = Motors()
    card = Pci1784Emulator(motors, counts_per_turn=CPT, index_angle_rad=[0.5] * 4)
    counter = Pci1784Counter(card, decoding=decoding)
    assert card.modes[0] == {1: CounterMode.QUADRATURE_X1, 2: CounterMode.QUADRATURE_X2}.get(
        per_line, CounterMode.QUADRATURE_X4
    )
    motors.angle_rad = [2 * math.pi, -math.pi, 0.6 * math.pi, 10 * 2 * math.pi]
    expected = [CPT * per_line, -CPT * per_line // 2, 3 * CPT * per_line // 10, 10 * CPT * per_line]
    assert counter.read().tolist() == [wrap_count_one(c, 32) for c in expected]
    assert counter.read().dtype == np.uint32


def test_counters_wrap_at_2_to_the_32_both_ways() -> None:
    motors = Motors()
    card = Pci1784Emulator(motors, counts_per_turn=CPT)
    counter = Pci1784Counter(card, decoding="x4")
    counter.preset(np.array([2**32 - 10, 5, 0, 0]))
    motors.angle_rad = [20 * 2 * math.pi / (4 * CPT), -8 * 2 * math.pi / (4 * CPT), 0.0, 0.0]
    counts = counter.read()
    assert counts.tolist() == [10, 2**32 - 3, 0, 0]
    # The controller's arithmetic: the signed difference on the uint32 circle.
    moved = [
        (int(c) - p + 2**31) % 2**32 - 2**31 for c, p in zip(counts, [2**32 - 10, 5], strict=False)
    ]
    assert moved == [20, -8]


def test_reset_of_one_counter_leaves_the_others() -> None:
    motors = Motors()
    card = Pci1784Emulator(motors, counts_per_turn=CPT)
    counter = Pci1784Counter(card)
    motors.angle_rad = [2 * math.pi] * 4
    assert counter.read().tolist() == [500] * 4
    card.write32(0x28, 1 << 2)
    assert counter.read().tolist() == [500, 500, 0, 500]
    counter.reset([0])
    motors.angle_rad = [3 * math.pi] * 4
    assert counter.read().tolist() == [250, 750, 250, 750]


def test_preset_loads_exact_counts_that_then_move_with_the_motor() -> None:
    motors = Motors()
    motors.angle_rad = [1.0, 2.0, 3.0, 4.0]
    card = Pci1784Emulator(motors, counts_per_turn=CPT)
    counter = Pci1784Counter(card, decoding="x2")
    counter.preset(np.array([100, -100, 2**31, 7]))
    assert counter.read().tolist() == [100, 2**32 - 100, 2**31, 7]
    motors.angle_rad = [1.0 + 2 * math.pi, 2.0, 3.0, 4.0 - 2 * math.pi]
    assert counter.read().tolist() == [1100, 2**32 - 100, 2**31, 7 - 1000 + 2**32]
    with pytest.raises(CardError, match="4 integer counts"):
        counter.preset(np.array([1.5, 0, 0, 0]))


def test_the_index_resets_the_armed_counter_at_the_pulse() -> None:
    motors = Motors()
    card = Pci1784Emulator(motors, counts_per_turn=CPT, index_angle_rad=[1.0, 1.0, 1.0, -1.0])
    counter = Pci1784Counter(card, decoding="x1")
    motors.angle_rad = [0.5] * 4
    assert counter.read_index().seen.tolist() == [False] * 4  # not armed yet
    counter.preset(np.array([1000, 1000, 1000, 1000]))
    counter.clear_index()
    assert card.read32(0x2C) == 0x0F
    # Axis 0 up past its index at 1 rad; axis 3 down past -1 rad; 1 and 2 stay short of it.
    motors.angle_rad = [1.0 + 2 * math.pi * 100 / CPT, 0.9, 0.5, -1.0 - 2 * math.pi * 50 / CPT]
    latch = counter.read_index()
    assert latch.seen.tolist() == [True, False, False, True]
    assert latch.counts.tolist() == [1000, 0, 0, 1000]
    assert card.read32(0x2C) == 0b0110
    counts = counter.read().tolist()
    assert counts[0] == 1000 + 100  # counted from the pulse
    assert counts[3] == 1000 - 50
    assert counts[1] == 1000 + math.floor(0.9 * CPT / (2 * math.pi)) - math.floor(
        0.5 * CPT / (2 * math.pi)
    )
    # A second pass of axis 0's index is not a new pulse: the card disarmed it.
    motors.angle_rad[0] += 2 * math.pi
    assert counter.read().tolist()[0] == 1000 + 100 + CPT
    counter.clear_index()
    assert counter.read_index().seen.tolist() == [False] * 4


def test_a_mode_change_does_not_make_the_counter_jump() -> None:
    motors = Motors()
    card = Pci1784Emulator(motors, counts_per_turn=CPT)
    Pci1784Counter(card, decoding="x1")
    motors.angle_rad = [2 * math.pi] * 4
    assert card.read32(0) == 500
    card.write32(0, int(CounterMode.QUADRATURE_X4))
    motors.angle_rad = [4 * math.pi] * 4
    assert card.read32(0) == 500 + 2000
    assert card.read32(4) == 1000


# --------------------------------------------------------------------------- #
# PCI-1784 digital I/O
# --------------------------------------------------------------------------- #


def test_digital_outputs_set_the_wired_bits() -> None:
    card = Pci1784Emulator(Motors(), counts_per_turn=CPT)
    card.write8(0x32, 0xFF)
    dio = Pci1784DigitalIO(card)
    assert card.outputs() == 0  # all safe on attach
    dio.write(brake_release=True)
    assert card.outputs() == 0x0F
    dio.write(amplifier_enable=True)
    assert card.outputs() == 0x1F
    dio.write(watchdog=True, brake_release=False)
    assert card.outputs() == 0x30
    assert dio.outputs() == DigitalOutputs(
        brakes_released=(False,) * 4, amplifier_enable=True, watchdog=True
    )
    dio.write(brake_release=(False, False, True, False))  # axis 2's brake alone
    assert card.outputs() == 0x34
    assert dio.outputs().brakes_released == (False, False, True, False)
    with pytest.raises(CardError, match="3 flags, the card has 4 axes"):
        dio.write(brake_release=(True, True, True))
    dio.close()
    assert card.outputs() == 0


def test_digital_inputs_read_the_wired_bits_fail_safe() -> None:
    card = Pci1784Emulator(Motors(), counts_per_turn=CPT)
    dio = Pci1784DigitalIO(card)
    card.set_inputs(0x70)  # every circuit closed
    assert dio.read() == DigitalInputs(emergency_stop=False, watchdog_ok=True, patient_stop=False)
    card.set_inputs(0x60)  # the emergency-stop circuit open
    assert dio.read() == DigitalInputs(emergency_stop=True, watchdog_ok=True, patient_stop=False)
    card.set_inputs(0x50)  # the watchdog relay open
    assert dio.read() == DigitalInputs(emergency_stop=False, watchdog_ok=False, patient_stop=False)
    card.set_inputs(0x30)  # the patient's button
    assert dio.read().patient_stop
    card.set_inputs(0x0F)  # bits 0-3 do not exist; nothing connected reads as stopped
    assert dio.read() == DigitalInputs(emergency_stop=True, watchdog_ok=False, patient_stop=True)
    no_button = Pci1784DigitalIO(card, wiring=Pci1784Wiring(patient_stop_bit=None))
    assert not no_button.read().patient_stop


def test_wiring_refuses_shared_or_missing_bits() -> None:
    with pytest.raises(CardError, match="share a bit"):
        Pci1784Wiring(amplifier_enable_bit=2)
    with pytest.raises(CardError, match="inputs are distinct bits 4-7"):
        Pci1784Wiring(watchdog_ok_bit=3)
    with pytest.raises(CardError, match="inputs are distinct"):
        Pci1784Wiring(patient_stop_bit=4)


# --------------------------------------------------------------------------- #
# The optional routes
# --------------------------------------------------------------------------- #


class FakeComedi:
    """The libcomedi functions ComediDac calls, recording every data write."""

    def __init__(self) -> None:
        self.writes: list[tuple[int, int, int, int]] = []
        self.closed = False

    def comedi_open(self, path: bytes) -> int:
        return 1 if path == b"/dev/comedi0" else 0

    def comedi_close(self, dev: int) -> int:
        self.closed = True
        return 0

    def comedi_find_subdevice_by_type(self, dev: int, kind: int, start: int) -> int:
        return 0 if kind == comedi.COMEDI_SUBD_AO else -1

    def comedi_find_range(self, dev, subd, chan, unit, lo, hi) -> int:
        return {(0.0, 5.0): 0, (0.0, 10.0): 1, (-5.0, 5.0): 2, (-10.0, 10.0): 3}.get((lo, hi), -1)

    def comedi_get_maxdata(self, dev, subd, chan) -> int:
        return 4095

    def comedi_data_write(self, dev, subd, chan, range_, aref, data) -> int:
        self.writes.append((chan, range_, aref, data))
        return 1


def test_comedi_dac_zeroes_on_attach_writes_codes_and_refuses_nan() -> None:
    lib = FakeComedi()
    dac = comedi.ComediDac(range_v=(-10.0, 10.0), library=lib)
    assert lib.writes == [(n, 3, 0, 2048) for n in range(4)]
    lib.writes.clear()
    assert dac.write(np.array([10.0, -10.0, 5.0, 0.0])).tolist() == [4095, 0, 3072, 2048]
    assert [w[3] for w in lib.writes] == [4095, 0, 3072, 2048]
    with pytest.raises(CardError, match="channel 1 value nan"):
        dac.write(np.array([1.0, math.nan, 0.0, 0.0]))
    assert dac.read_back().tolist() == [0.0] * 4
    dac.close()
    assert lib.closed
    with pytest.raises(CardError, match="comedi_open"):
        comedi.ComediDac("/dev/comedi9", library=FakeComedi())


def test_the_optional_routes_refuse_with_one_clear_reason(monkeypatch) -> None:
    monkeypatch.setattr(comedi.ctypes.util, "find_library", lambda name: None)
    assert comedi.available() == (False, "libcomedi not found: install Debian's libcomedi0")
    with pytest.raises(CardError, match="libcomedi not found"):
        comedi.ComediDac()
    # DAQNavi's Automation.BDaq is not installed here (tests/test_biodaq.py fakes it).
    ok, reason = biodaq.available()
    assert not ok
    assert reason.startswith("Advantech's DAQNavi Python package Automation.BDaq is not usable")
    assert reason.endswith("install Advantech DAQNavi for Linux (/opt/advantech)")
    with pytest.raises(CardError, match=r"Automation\.BDaq is not usable") as refused:
        biodaq.open_cards()
    assert str(refused.value) == reason
