"""CiA 402 drives over CANopen on python-can's virtual bus: emulated drives, the backend.

Each test has its own virtual channel; the drives' side and the controller's side are
two ``canopen.Network`` objects on it, and a third bus records the frames.

A test waits for what it looks at (a brake applied, a frame recorded, a state reached)
with :func:`wait_until`, which only bounds a hang. Still timed, as the drives' safety
promise, and why the module runs alone (``WALL_CLOCK_MODULES``): a lost controller
heartbeat must engage each brake within one SYNC period (2 ms) of the consumer time
(50 ms); measured here 50.2-50.6 ms idle, 50.2-50.9 ms with every core busy at nice 19.
The heartbeat itself (every 10 ms, 50 ms allowed) must keep flowing while the test runs.
"""

from __future__ import annotations

import struct
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field

import can
import canopen
import numpy as np
import pytest

from rehabpm.hardware.canopen import EDS_PATH
from rehabpm.hardware.canopen.backend import CanopenDrives, DriveError
from rehabpm.hardware.canopen.emulator import EmulatedDrive
from rehabpm.hardware.canopen.statemachine import (
    CW_ENABLE_OPERATION,
    CW_SHUTDOWN,
    State,
    state_from_statusword,
)

NODE_IDS = (1, 2, 3, 4)
SYNC_PERIOD_S = 0.002
"""A 500 Hz loop's period: the slack a lost heartbeat's brake may take past the consumer
time (the one timed assertion)."""
SYNC_WAIT_S = 1.0
"""How long the backend's read waits for the drives' TPDOs after its SYNC (its
``sync_period_s``). The drives answer within a few ms; this bounds a hang only: with
the 2 ms it was, a loaded machine's read found no TPDO yet and returned the old counts."""
HEARTBEAT_S = 0.01
CONSUMER_TIMEOUT_S = 0.05
COUNTS_PER_RAD = 4096 / (2 * np.pi)
NOTIFIER_CYCLE_S = 0.02
RATED_NM = 1.0  # 0x6076 of the shipped EDS: 1000 mN m
WAIT_S = 5.0
"""The longest a test waits for what another thread does (it bounds a hang only)."""


def wait_until(condition, what: str) -> None:
    deadline = time.monotonic() + WAIT_S
    while not condition():
        assert time.monotonic() < deadline, f"not within {WAIT_S} s: {what}"
        time.sleep(0.001)


@dataclass
class Motor:
    """A simple model behind one emulated drive: a fixed angle, the last command kept."""

    angle_rad: float = 0.0
    speed_rad_s: float = 0.0
    torque_nm: float = 0.0
    brake_engaged: bool = True
    brake_engaged_at_s: float | None = None  # time.time() of the last engaging
    commands: list[tuple[float, bool]] = field(default_factory=list)
    index_count: int | None = None  # the position at the last index pulse since arming
    armed: int = 0  # how often the drive armed its touch probe

    def arm(self) -> None:
        self.index_count = None
        self.armed += 1

    def apply(self, torque_nm: float, brake_engaged: bool) -> None:
        if brake_engaged and not self.brake_engaged:
            self.brake_engaged_at_s = time.time()
        self.torque_nm, self.brake_engaged = torque_nm, brake_engaged
        self.commands.append((torque_nm, brake_engaged))


@dataclass
class Bench:
    drives: list[EmulatedDrive]
    motors: list[Motor]
    backend: CanopenDrives
    recorder: can.BufferedReader
    channel: str


def network(channel: str) -> canopen.Network:
    """A network on the virtual ``channel`` whose receive thread stops quickly."""
    net = canopen.Network()
    net.NOTIFIER_CYCLE = NOTIFIER_CYCLE_S
    return net.connect(interface="virtual", channel=channel)


@pytest.fixture
def bench() -> Iterator[Bench]:
    channel = f"rehabpm-{uuid.uuid4().hex}"
    drive_net = network(channel)
    controller_net = network(channel)
    record_bus = can.Bus(interface="virtual", channel=channel)
    recorder = can.BufferedReader()
    notifier = can.Notifier(record_bus, [recorder], timeout=NOTIFIER_CYCLE_S)
    motors = [Motor(angle_rad=0.25 * k) for k in range(len(NODE_IDS))]
    drives = [
        EmulatedDrive(
            node_id,
            drive_net,
            motor_angle_rad=lambda m=m: m.angle_rad,
            motor_speed_rad_s=lambda m=m: m.speed_rad_s,
            apply=m.apply,
            counts_per_rad=COUNTS_PER_RAD,
            index_latch=lambda m=m: m.index_count,
            arm_index=m.arm,
        )
        for node_id, m in zip(NODE_IDS, motors, strict=True)
    ]
    backend = CanopenDrives(
        NODE_IDS,
        network=controller_net,
        sync_period_s=SYNC_WAIT_S,
        heartbeat_s=HEARTBEAT_S,
        consumer_timeout_s=CONSUMER_TIMEOUT_S,
    )
    try:
        yield Bench(drives, motors, backend, recorder, channel)
    finally:
        backend.stop_heartbeat()
        controller_net.disconnect()
        for drive in drives:
            drive.close()
        notifier.stop()
        record_bus.shutdown()
        drive_net.disconnect()


def frames(recorder: can.BufferedReader) -> list[can.Message]:
    out = []
    while (msg := recorder.get_message(timeout=0.0)) is not None:
        out.append(msg)
    return out


def events(messages: list[can.Message]) -> list[tuple]:
    """The bus as a list of what happened: ("nmt", command), ("sdo", node, index, sub,
    value) for each SDO download request, ("sync",)."""
    out: list[tuple] = []
    for msg in messages:
        cob = msg.arbitration_id
        data = bytes(msg.data)
        if cob == 0x000:
            out.append(("nmt", data[0]))
        elif cob == 0x080:
            out.append(("sync",))
        elif 0x600 < cob < 0x680 and data[0] & 0xE0 == 0x20 and data[0] & 0x02:
            index, sub = struct.unpack_from("<HB", data, 1)
            size = 4 - ((data[0] >> 2) & 0x3) if data[0] & 0x01 else 4
            value = int.from_bytes(data[4 : 4 + size], "little")
            out.append(("sdo", cob - 0x600, index, sub, value))
    return out


def positions(seq: list[tuple], wanted: tuple) -> list[int]:
    return [i for i, e in enumerate(seq) if e[: len(wanted)] == wanted]


def test_the_shipped_eds_has_the_objects_of_a_cia402_torque_drive() -> None:
    od = canopen.import_od(str(EDS_PATH), node_id=5)
    indices = [0x1000, 0x1016, 0x1017, 0x1400, 0x1600, 0x1800, 0x1A00, 0x6007, 0x6040]
    indices += [0x6041, 0x6060, 0x6061, 0x6064, 0x6065, 0x606C, 0x6071, 0x6077, 0x60FE]
    for index in indices:
        assert index in od, hex(index)
    assert od[0x1000].default & 0xFFFF == 402  # device profile
    assert od[0x1800][1].default == 0x80000185  # $NODEID resolved, PDO not valid
    assert od[0x60FE][1].default & 0x1  # the brake powers up engaged


def test_a_drive_refuses_enable_operation_without_shutdown_and_switch_on(bench: Bench) -> None:
    bench.backend.start()
    sdo = bench.backend.drives[0].node.sdo
    sdo[0x6040].raw = CW_ENABLE_OPERATION
    assert state_from_statusword(sdo[0x6041].raw) is State.SWITCH_ON_DISABLED
    assert bench.drives[0].state is State.SWITCH_ON_DISABLED
    assert bench.motors[0].brake_engaged and bench.motors[0].torque_nm == 0.0
    sdo[0x6040].raw = CW_SHUTDOWN
    assert state_from_statusword(sdo[0x6041].raw) is State.READY_TO_SWITCH_ON


def test_the_enable_sequence_reaches_operation_enabled_on_four_drives(bench: Bench) -> None:
    bench.backend.start()
    assert [d.node.nmt.state for d in bench.drives] == ["OPERATIONAL"] * 4
    bench.backend.enable()  # its time: benchmarks/bench_canopen.py
    assert [d.state for d in bench.drives] == [State.OPERATION_ENABLED] * 4
    assert bench.backend.states() == [State.OPERATION_ENABLED] * 4
    # Still braked until the brake is released, then free with zero torque.
    assert all(m.brake_engaged for m in bench.motors)
    bench.backend.dio.write(brake_release=True)
    wait_until(lambda: not any(m.brake_engaged for m in bench.motors), "the brakes released")
    assert all(m.torque_nm == 0.0 for m in bench.motors)


def test_the_enable_sequence_names_the_drive_that_does_not_follow(bench: Bench) -> None:
    bench.backend.start()
    bench.drives[2].machine.fault()  # drive 3 is in Fault: it ignores the sequence
    with pytest.raises(DriveError, match=r"drive 3: .*statusword 0x0208 \(FAULT\)"):
        bench.backend.enable()


def test_target_torque_and_position_actual_round_trip_at_sync(bench: Bench) -> None:
    backend = bench.backend
    backend.start()
    backend.enable()
    backend.dio.write(brake_release=True)
    per_mille = backend.dac.write(np.array([1.0, -2.5, 3.3, -10.4]))
    assert per_mille.tolist() == [100, -250, 330, -1000]  # 100 per mille per volt, saturated
    np.testing.assert_allclose(backend.dac.read_back(), [1.0, -2.5, 3.3, -10.0])
    counts = backend.encoder.read()  # sends the SYNC, waits for the TPDOs
    expected = [round(m.angle_rad * COUNTS_PER_RAD) for m in bench.motors]
    assert counts.tolist() == expected
    np.testing.assert_allclose(
        [m.torque_nm for m in bench.motors], np.array([100, -250, 330, -1000]) / 1000 * RATED_NM
    )
    assert [d.torque for d in backend.drives] == [100, -250, 330, -1000]  # torque actual
    # A new angle shows at the next SYNC, with the preset offset and 32-bit wrap.
    bench.motors[1].angle_rad = -0.5
    backend.encoder.preset(np.zeros(4, dtype=np.int64))
    assert backend.encoder.read().tolist()[1] == (round(-0.5 * COUNTS_PER_RAD) - expected[1]) % (
        1 << 32
    )
    # Every drive answers a SYNC (its round trip's time: benchmarks/bench_canopen.py).
    assert backend.sync()
    assert backend.dio.read().watchdog_ok and not backend.dio.read().emergency_stop


def test_start_and_stop_happen_in_the_safe_order_on_the_bus(bench: Bench) -> None:
    backend = bench.backend
    backend.start()
    backend.enable()
    backend.dio.write(brake_release=True)
    backend.dac.write(np.array([1.0, 1.0, 1.0, 1.0]))
    backend.encoder.read()
    backend.close()
    recorded: list[can.Message] = []
    # The recorder's thread may lag: every frame up to the NMT stop, the last of close().
    wait_until(
        lambda: (recorded.extend(frames(bench.recorder)), ("nmt", 0x02) in events(recorded))[1],
        "the NMT stop recorded",
    )
    seq = events(recorded)
    pre_op, start, stop = (
        positions(seq, ("nmt", 0x80)),
        positions(seq, ("nmt", 0x01)),
        positions(seq, ("nmt", 0x02)),
    )
    assert len(pre_op) == len(start) == len(stop) == 1
    sdo = [i for i, e in enumerate(seq) if e[0] == "sdo"]
    pdo_config = [i for i in sdo if 0x1400 <= seq[i][2] < 0x1C00]
    heartbeat = [i for i in sdo if seq[i][2] in (0x1016, 0x1017)]
    # Pre-operational, then heartbeats and PDO maps, then operational.
    assert pre_op[0] < min(pdo_config + heartbeat) and max(pdo_config + heartbeat) < start[0]
    controlwords = [(seq[i][1], seq[i][4]) for i in sdo if seq[i][2] == 0x6040]
    for node in NODE_IDS:  # enable: shutdown, switch on, enable; close: shutdown, disable
        assert [w for n, w in controlwords if n == node] == [0x06, 0x07, 0x0F, 0x06, 0x00]
    first_enable = min(i for i in sdo if seq[i][2] == 0x6040)
    assert start[0] < first_enable
    # Close: zero torque on every drive, then every brake, then disable, then NMT stop.
    after = [i for i in sdo if i > positions(seq, ("sync",))[-1]]
    zero = [i for i in after if seq[i][2] == 0x6071 and seq[i][4] == 0]
    brakes = [i for i in after if seq[i][2] == 0x60FE and seq[i][4] & 0x1]
    disable = [i for i in after if seq[i][2] == 0x6040]
    assert len(zero) == len(brakes) == 4 and len(disable) == 8
    assert max(zero) < min(brakes) and max(brakes) < min(disable) and max(disable) < stop[0]
    assert [d.node.nmt.state for d in bench.drives] == ["STOPPED"] * 4
    assert [d.state for d in bench.drives] == [State.SWITCH_ON_DISABLED] * 4
    assert all(m.brake_engaged and m.torque_nm == 0.0 for m in bench.motors)


def test_a_lost_controller_heartbeat_quick_stops_and_brakes_every_drive(bench: Bench) -> None:
    backend = bench.backend
    backend.start()
    backend.enable()
    backend.dio.write(brake_release=True)
    backend.dac.write(np.array([2.0, 2.0, 2.0, 2.0]))
    wait_until(
        lambda: all(not m.brake_engaged and m.torque_nm == pytest.approx(0.2)
                    for m in bench.motors),
        "the torque applied",
    )  # fmt: skip
    time.sleep(0.05)  # heartbeats flow (every 10 ms, 50 ms allowed); nothing happens
    assert all(not m.brake_engaged and m.torque_nm == pytest.approx(0.2) for m in bench.motors)
    backend.stop_heartbeat()  # the controller dies
    wait_until(lambda: all(m.brake_engaged for m in bench.motors), "every brake engaged")
    recorded: list[can.Message] = []
    heartbeat = 0x700 + 0x7F
    # The recorder's thread may lag: wait until it has the brakes' frames' time behind it.
    wait_until(
        lambda: (recorded.extend(frames(bench.recorder)),
                 recorded and recorded[-1].timestamp >= max(m.brake_engaged_at_s
                                                            for m in bench.motors))[1],
        "the recorder past the brakes",
    )  # fmt: skip
    last_heartbeat_s = max(m.timestamp for m in recorded if m.arbitration_id == heartbeat)
    assert [d.state for d in bench.drives] == [State.QUICK_STOP_ACTIVE] * 4
    assert all(m.brake_engaged and m.torque_nm == 0.0 for m in bench.motors)
    latencies_s = [m.brake_engaged_at_s - last_heartbeat_s for m in bench.motors]
    print(f"heartbeat loss to brake: {[round(x * 1e3, 2) for x in latencies_s]} ms")
    assert all(CONSUMER_TIMEOUT_S <= x <= CONSUMER_TIMEOUT_S + SYNC_PERIOD_S for x in latencies_s)


def test_the_backend_connects_its_own_bus_by_channel_and_closes_it() -> None:
    channel = f"rehabpm-{uuid.uuid4().hex}"
    drive_net = network(channel)
    motor = Motor()
    drive = EmulatedDrive(
        7, drive_net, motor_angle_rad=lambda: 1.0, motor_speed_rad_s=lambda: 0.0,
        apply=motor.apply, counts_per_rad=1000.0,
    )  # fmt: skip
    backend = CanopenDrives(
        [7], channel=channel, interface="virtual", sync_period_s=0.01, heartbeat_s=0.01
    )
    try:
        backend.start()
        backend.enable()
        assert backend.encoder.read().tolist() == [1000]
        assert backend.dio.outputs().amplifier_enable
    finally:
        backend.close()
        drive.close()
        drive_net.disconnect()
    assert backend.network.bus is None  # it owned the network: disconnected
    assert drive.state is State.SWITCH_ON_DISABLED and motor.brake_engaged


def test_the_touch_probe_latches_the_index_pulse_as_the_counter_card_does(bench: Bench) -> None:
    b = bench.backend
    b.start()
    assert [m.armed for m in bench.motors] == [1] * 4  # start arms every drive's probe
    b.encoder.read()
    latch = b.encoder.read_index()
    assert not latch.seen.any() and not latch.counts.any()
    bench.motors[2].index_count = -1234  # axis 2's index pulse, at -1234 counts
    b.encoder.read()  # the drive looks at its probe on the SYNC
    latch = b.encoder.read_index()
    assert latch.seen.tolist() == [False, False, True, False]
    assert int(latch.counts[2]) == 2**32 - 1234  # as a 32-bit counter reports it
    # A preset moves the latched value with the counts, as on the counter card.
    counts = b.encoder.read().astype(np.int64)
    b.encoder.preset(counts + np.array([0, 0, 5000, 0]))
    assert int(b.encoder.read_index().counts[2]) == 5000 - 1234
    b.encoder.clear_index()  # re-arms: the latch is forgotten until the next pulse
    assert [m.armed for m in bench.motors] == [2] * 4
    b.encoder.read()
    assert not b.encoder.read_index().seen.any()
    b.close()
