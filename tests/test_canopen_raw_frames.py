"""The emulated CiA 402 drive seen through raw CAN frames, written from the standards.

The master's side here uses no CANopen library: every frame is built by hand with
python-can on a virtual bus, from CiA 301 (NMT on COB-ID 0, SYNC on 0x080, SDO requests
on 0x600 + node and responses on 0x580 + node, expedited transfers, heartbeat and boot-up
on 0x700 + node, the PDO communication and mapping objects 0x1400/0x1600/0x1800/0x1A00)
and CiA 402 (the controlword's commands and the statusword's state table). Only the
device under test, :class:`~rehabpm.hardware.canopen.emulator.EmulatedDrive`, is built on
the canopen library. The drive's TPDO COB-IDs are the ones its EDS configures
(0x180 + node for TPDO1, 0x280 + node for TPDO2, both shipped disabled, bit 31 set).

What was found (issue 25): the state machine started in *Switch on disabled* and the
TPDOs carried that, but 0x6041 read by SDO stayed 0x0000 (*Not ready to switch on*) until
the first controlword, so a master polling it for *Switch on disabled* waited forever.
"""

from __future__ import annotations

import struct
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass

import can
import pytest

from rehabpm.hardware.canopen.emulator import EmulatedDrive
from rehabpm.twin.canopen_bench import virtual_network

NODE = 5
MASTER = 0x7E  # the master's own node id, for the consumer heartbeat
ANSWER_TIMEOUT_S = 5.0
"""How long the master waits for an answer frame: the drive answers on its network's
receive thread, within milliseconds when the machine is idle; this only bounds a hang."""

# CiA 301 function codes (COB-ID = code + node id).
NMT_ID, SYNC_ID = 0x000, 0x080
TPDO1, TPDO2, RPDO1 = 0x180, 0x280, 0x200
SDO_REQUEST, SDO_RESPONSE, HEARTBEAT = 0x600, 0x580, 0x700
NMT_START, NMT_ENTER_PRE_OPERATIONAL = 0x01, 0x80
HEARTBEAT_STATE = {0x00: "boot-up", 0x04: "stopped", 0x05: "operational", 0x7F: "pre-operational"}
PDO_INVALID = 0x8000_0000  # bit 31 of a PDO's COB-ID: the PDO does not exist (disabled)

# CiA 402's controlword commands (bits 0-3, 7).
SHUTDOWN, SWITCH_ON, ENABLE_OPERATION = 0x06, 0x07, 0x0F
DISABLE_VOLTAGE, QUICK_STOP, DISABLE_OPERATION = 0x00, 0x02, 0x07

# CiA 402's statusword table: (mask, value, state). Bits 0-3 and 6 tell the first group
# apart; the states with the power stage on also need bit 5 (quick stop).
STATES = (
    (0x004F, 0x0000, "not ready to switch on"),
    (0x004F, 0x0040, "switch on disabled"),
    (0x006F, 0x0021, "ready to switch on"),
    (0x006F, 0x0023, "switched on"),
    (0x006F, 0x0027, "operation enabled"),
    (0x006F, 0x0007, "quick stop active"),
    (0x004F, 0x000F, "fault reaction active"),
    (0x004F, 0x0008, "fault"),
)


def state_of(statusword: int) -> str:
    """The CiA 402 state a statusword reports (AssertionError for a pattern that is none)."""
    found = [name for mask, value, name in STATES if statusword & mask == value]
    assert len(found) == 1, f"statusword 0x{statusword:04X} is no CiA 402 state"
    return found[0]


class SdoAbortError(Exception):
    """The drive answered an SDO request with an abort (CiA 301's abort code)."""

    def __init__(self, code: int) -> None:
        super().__init__(f"SDO abort 0x{code:08X}")
        self.code = code


class Master:
    """A CANopen master made of raw frames on a python-can virtual bus."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)

    def send(self, cob_id: int, data: bytes = b"") -> None:
        self.bus.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))

    def receive(self, cob_id: int, timeout_s: float = ANSWER_TIMEOUT_S) -> can.Message:
        """The next frame with ``cob_id`` (others are passed over)."""
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0.0:
            frame = self.bus.recv(timeout=left)
            if frame is not None and frame.arbitration_id == cob_id:
                return frame
        raise AssertionError(f"no frame 0x{cob_id:03X} within {timeout_s} s")

    def drain(self) -> None:
        """Forget the frames received so far."""
        while self.bus.recv(timeout=0.0) is not None:
            pass

    # -- CiA 301 services -------------------------------------------------------------

    def nmt(self, command: int, node: int) -> None:
        self.send(NMT_ID, bytes([command, node]))

    def sync(self) -> None:
        self.send(SYNC_ID)

    def upload(self, node: int, index: int, subindex: int = 0) -> int:
        """SDO expedited upload: the object's value as an unsigned integer."""
        self.drain()
        self.send(SDO_REQUEST + node, struct.pack("<BHB4x", 0x40, index, subindex))
        answer = bytes(self.receive(SDO_RESPONSE + node).data)
        command, got_index, got_subindex = struct.unpack_from("<BHB", answer)
        if command == 0x80:
            raise SdoAbortError(struct.unpack_from("<I", answer, 4)[0])
        assert (got_index, got_subindex) == (index, subindex), answer.hex()
        # Upload response, expedited (bit 1) with its size indicated (bit 0): bits 2-3 are
        # the number of the 4 data bytes that hold no data.
        assert command & 0xE3 == 0x43, f"not an expedited upload response: {answer.hex()}"
        size = 4 - ((command >> 2) & 0x3)
        return int.from_bytes(answer[4 : 4 + size], "little")

    def download(self, node: int, index: int, subindex: int, value: int, size: int) -> None:
        """SDO expedited download of ``value`` as ``size`` bytes."""
        self.drain()
        command = 0x23 | ((4 - size) << 2)  # initiate download, expedited, size indicated
        data = value.to_bytes(size, "little") + bytes(4 - size)
        self.send(SDO_REQUEST + node, struct.pack("<BHB", command, index, subindex) + data)
        answer = bytes(self.receive(SDO_RESPONSE + node).data)
        if answer[0] == 0x80:
            raise SdoAbortError(struct.unpack_from("<I", answer, 4)[0])
        assert answer[:4] == struct.pack("<BHB", 0x60, index, subindex), answer.hex()

    def close(self) -> None:
        self.bus.shutdown()


@dataclass
class Motor:
    """What the drive last told its motor."""

    torque_nm: float = 0.0
    brake_engaged: bool = True

    def apply(self, torque_nm: float, brake_engaged: bool) -> None:
        self.torque_nm, self.brake_engaged = torque_nm, brake_engaged


@dataclass
class Booted:
    master: Master
    drive: EmulatedDrive
    motor: Motor
    boot_up: can.Message


@pytest.fixture
def booted() -> Iterator[Booted]:
    """One emulated drive booted on a new virtual bus, the raw master on it first (so the
    drive's boot-up message is seen)."""
    channel = f"rehabpm-raw-{uuid.uuid4().hex}"
    master = Master(channel)
    network = virtual_network(channel)
    motor = Motor()
    drive = EmulatedDrive(
        NODE, network, motor_angle_rad=lambda: 0.0, motor_speed_rad_s=lambda: 0.0,
        apply=motor.apply, counts_per_rad=1000.0,
    )  # fmt: skip
    try:
        yield Booted(master, drive, motor, master.receive(HEARTBEAT + NODE))
    finally:
        drive.close()
        network.disconnect()
        master.close()


def statusword_by_sdo(master: Master) -> int:
    return master.upload(NODE, 0x6041)


def controlword_by_sdo(master: Master, word: int) -> None:
    master.download(NODE, 0x6040, 0, word, 2)


def configure_tpdo1_with_the_statusword(master: Master) -> None:
    """CiA 301's order: the PDO invalid, its map emptied, the statusword mapped (16 bits),
    the count set, transmitted on every SYNC (type 1), then valid."""
    cob_id = master.upload(NODE, 0x1800, 1)
    master.download(NODE, 0x1800, 1, cob_id | PDO_INVALID, 4)
    master.download(NODE, 0x1A00, 0, 0, 1)
    master.download(NODE, 0x1A00, 1, (0x6041 << 16) | (0x00 << 8) | 16, 4)
    master.download(NODE, 0x1A00, 0, 1, 1)
    master.download(NODE, 0x1800, 2, 1, 1)
    master.download(NODE, 0x1800, 1, TPDO1 + NODE, 4)


def statusword_by_tpdo(master: Master) -> int:
    master.drain()
    master.sync()
    frame = master.receive(TPDO1 + NODE)
    assert frame.dlc == 2, frame
    return struct.unpack("<H", bytes(frame.data))[0]


def test_a_drive_just_booted_reports_switch_on_disabled_by_sdo(booted: Booted) -> None:
    master = booted.master
    assert bytes(booted.boot_up.data) == b"\x00"  # CiA 301's boot-up message
    device_type = master.upload(NODE, 0x1000)
    assert device_type == 0x0002_0192  # CiA 402 (0x192 = 402), a servo drive
    # A master waits for "switch on disabled" (0x0040 under mask 0x004F) before its first
    # controlword: the drive must say so from boot, not only after a controlword.
    statusword = statusword_by_sdo(master)
    assert statusword & 0x004F == 0x0040, f"0x{statusword:04X}"
    assert state_of(statusword) == "switch on disabled"
    assert booted.motor.brake_engaged and booted.motor.torque_nm == 0.0
    # A read-only object refuses a write (CiA 301's abort 0x06010002), and the statusword
    # is unchanged by it.
    with pytest.raises(SdoAbortError) as refused:
        master.download(NODE, 0x6041, 0, 0x0027, 2)
    assert refused.value.code == 0x0601_0002
    assert state_of(statusword_by_sdo(master)) == "switch on disabled"


def test_the_statusword_by_sdo_follows_each_controlword_through_the_state_table(
    booted: Booted,
) -> None:
    master = booted.master
    master.download(NODE, 0x60FE, 1, 0, 4)  # the brake's release asked from the start
    # Enable operation straight from "switch on disabled" is no transition: refused.
    controlword_by_sdo(master, ENABLE_OPERATION)
    assert state_of(statusword_by_sdo(master)) == "switch on disabled"
    steps = (
        (SHUTDOWN, "ready to switch on"),  # 2
        (SWITCH_ON, "switched on"),  # 3
        (ENABLE_OPERATION, "operation enabled"),  # 4
        (DISABLE_OPERATION, "switched on"),  # 5
        (ENABLE_OPERATION, "operation enabled"),  # 4
        (QUICK_STOP, "quick stop active"),  # 11
        (DISABLE_VOLTAGE, "switch on disabled"),  # 12
    )
    for word, expected in steps:
        controlword_by_sdo(master, word)
        statusword = statusword_by_sdo(master)
        assert state_of(statusword) == expected, (f"0x{word:02X}", f"0x{statusword:04X}")
        # Bit 4, voltage enabled: the power stage is on in the states that have it.
        powered = expected in ("ready to switch on", "switched on", "operation enabled",
                               "quick stop active")  # fmt: skip
        assert bool(statusword & 0x0010) == powered, f"0x{statusword:04X}"
        # The drive releases the brake only in "operation enabled", though asked from the start.
        assert booted.motor.brake_engaged == (expected != "operation enabled")


def test_the_tpdo_and_the_sdo_tell_the_same_state_from_the_first_sync(booted: Booted) -> None:
    master = booted.master
    # The EDS ships both TPDOs disabled (bit 31) on their predefined COB-IDs.
    assert master.upload(NODE, 0x1800, 1) == PDO_INVALID | (TPDO1 + NODE)
    assert master.upload(NODE, 0x1801, 1) == PDO_INVALID | (TPDO2 + NODE)
    master.download(NODE, 0x1017, 0, 20, 2)  # producer heartbeat, 20 ms
    assert HEARTBEAT_STATE[master.receive(HEARTBEAT + NODE).data[0]] == "pre-operational"
    configure_tpdo1_with_the_statusword(master)
    master.nmt(NMT_START, NODE)
    deadline = time.monotonic() + ANSWER_TIMEOUT_S
    while HEARTBEAT_STATE[master.receive(HEARTBEAT + NODE).data[0]] != "operational":
        assert time.monotonic() < deadline, "the drive did not become operational"
    # Before any controlword, both say "switch on disabled" (the SDO asked first: a SYNC
    # makes the drive store what it sends).
    by_sdo, by_tpdo = statusword_by_sdo(master), statusword_by_tpdo(master)
    assert state_of(by_tpdo) == state_of(by_sdo) == "switch on disabled"
    assert by_tpdo == by_sdo
    for word, expected in ((SHUTDOWN, "ready to switch on"), (SWITCH_ON, "switched on"),
                           (ENABLE_OPERATION, "operation enabled"),
                           (SHUTDOWN, "ready to switch on")):  # fmt: skip
        controlword_by_sdo(master, word)
        by_tpdo, by_sdo = statusword_by_tpdo(master), statusword_by_sdo(master)
        assert state_of(by_tpdo) == state_of(by_sdo) == expected
        assert by_tpdo == by_sdo
    # Back in pre-operational, no PDO goes out on a SYNC; the SDO still answers.
    master.nmt(NMT_ENTER_PRE_OPERATIONAL, NODE)
    while HEARTBEAT_STATE[master.receive(HEARTBEAT + NODE).data[0]] != "pre-operational":
        assert time.monotonic() < deadline + ANSWER_TIMEOUT_S
    master.drain()
    master.sync()
    with pytest.raises(AssertionError, match="no frame"):
        master.receive(TPDO1 + NODE, timeout_s=0.2)
    assert state_of(statusword_by_sdo(master)) == "ready to switch on"


def test_the_controlword_by_rpdo_moves_the_state_the_tpdo_reports(booted: Booted) -> None:
    master = booted.master
    configure_tpdo1_with_the_statusword(master)
    # RPDO1: the controlword alone (16 bits), applied on receipt (type 255).
    master.download(NODE, 0x1400, 1, PDO_INVALID | (RPDO1 + NODE), 4)
    master.download(NODE, 0x1600, 0, 0, 1)
    master.download(NODE, 0x1600, 1, (0x6040 << 16) | 16, 4)
    master.download(NODE, 0x1600, 0, 1, 1)
    master.download(NODE, 0x1400, 2, 255, 1)
    master.download(NODE, 0x1400, 1, RPDO1 + NODE, 4)
    master.nmt(NMT_START, NODE)
    # NMT has no answer: the first TPDO after the start is the drive's word that it runs.
    assert state_of(statusword_by_tpdo(master)) == "switch on disabled"
    for word, expected in ((SHUTDOWN, "ready to switch on"), (SWITCH_ON, "switched on"),
                           (ENABLE_OPERATION, "operation enabled"),
                           (DISABLE_VOLTAGE, "switch on disabled")):  # fmt: skip
        master.send(RPDO1 + NODE, struct.pack("<H", word))
        # The RPDO and then the SYNC, in that order on one bus: the TPDO answers after it.
        assert state_of(statusword_by_tpdo(master)) == expected, f"0x{word:02X}"
        assert state_of(statusword_by_sdo(master)) == expected


def test_a_lost_consumer_heartbeat_is_told_by_the_sdo_statusword(booted: Booted) -> None:
    master = booted.master
    for word in (SHUTDOWN, SWITCH_ON, ENABLE_OPERATION):
        controlword_by_sdo(master, word)
    assert state_of(statusword_by_sdo(master)) == "operation enabled"
    # The drive consumes the master's heartbeat: 100 ms. Two are sent, then none.
    master.download(NODE, 0x1016, 1, (MASTER << 16) | 100, 4)
    for _ in range(2):
        master.send(HEARTBEAT + MASTER, bytes([0x05]))
    # 0x6007 = 3 (the EDS's default): quick stop. The loss comes 100 ms after the last
    # heartbeat; the master polls until it is told, within ANSWER_TIMEOUT_S.
    assert master.upload(NODE, 0x6007) == 3
    deadline = time.monotonic() + ANSWER_TIMEOUT_S
    while (state := state_of(statusword_by_sdo(master))) == "operation enabled":
        assert time.monotonic() < deadline, "the lost heartbeat was never told"
        time.sleep(0.01)
    assert state == "quick stop active"
    assert booted.drive.heartbeat_lost_at_s is not None
    assert booted.motor.brake_engaged and booted.motor.torque_nm == 0.0
