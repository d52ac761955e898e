"""The ATI Net F/T driver against the fake RDT server, over real UDP on the loopback.

The driver's statuses are judged with an injected clock (deterministic); the
wall clock only bounds how long a test waits for a datagram to arrive. A polled test
keeps one request in flight at a time: it waits for a request's reply before the clock
moves on to the next poll (:func:`poll`), so a reply late on a loaded machine never
arrives together with the next one. A stream is judged by what the fake counted as
sent, never by how many records came within some time.

Still sensitive to load (why the module runs alone, ``WALL_CLOCK_MODULES``): a stream
at 1 kHz is read by the test's thread, which must not stall longer than the socket's
receive buffer lasts (212 992 bytes here: some 200 records, 0.2 s) or records are lost.
"""

from __future__ import annotations

import itertools
import socket
import time
from collections.abc import Callable

import pytest

from rehabpm.hardware.force import FAULTY, ForceSample, ForceStatus
from rehabpm.hardware.netft import (
    RECORD,
    NetFT,
    NetFTArgumentError,
    NetFTCalibration,
    NetFTMode,
    NetFTStateError,
    RdtCommand,
    pack_record,
    pack_request,
    sequence_after,
)
from rehabpm.hardware.netft_fake import FakeNetFT
from rehabpm.robot import Robot

CALIBRATION = {
    "counts_per_force": 1_000_000.0,
    "counts_per_torque": 1_000_000.0,
    "force_range_n": (660.0, 660.0, 1980.0),
    "torque_range_nm": (60.0, 60.0, 60.0),
}
COUNT_N = 1e-6  # one count, N (and N m)
WALL_WAIT_S = 2.0  # the longest a test waits for a datagram on the loopback


class FakeClock:
    """Seconds that move only when the test says so."""

    def __init__(self) -> None:
        self.now_s = 1000.0

    def __call__(self) -> float:
        return self.now_s

    def advance(self, dt_s: float) -> None:
        self.now_s += dt_s


def wait_until(condition: Callable[[], bool], what: str) -> None:
    deadline = time.monotonic() + WALL_WAIT_S
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"not within {WALL_WAIT_S} s: {what}")
        time.sleep(0.0002)


def read_until_new(driver: NetFT) -> ForceSample:
    """Read until a sample is not STALE/NOT_STARTED; every read before must say it is stale."""
    deadline = time.monotonic() + WALL_WAIT_S
    while True:
        sample = driver.read()
        if not sample.status & (ForceStatus.STALE | ForceStatus.NOT_STARTED):
            return sample
        if time.monotonic() > deadline:
            raise AssertionError(f"no new record within {WALL_WAIT_S} s (last {sample})")
        time.sleep(0.0002)


def poll(driver: NetFT, clock: FakeClock) -> ForceSample:
    """One poll period later: the read that sends the request, then the reply. Call it
    with no request in flight (after the previous request's reply was read)."""
    clock.advance(driver.poll_period_s + 1e-6)  # + 1 us: beyond the float rounding of a sum
    return read_until_new(driver)


def read_all_sent(driver: NetFT, fake: FakeNetFT) -> None:
    """Read until the driver has every record the fake sent: once the fake is silent or
    stopped, none is still on its way (the fake counts a record before sending it)."""
    wait_until(
        lambda: (driver.read(), driver.received + driver.out_of_order)[1]
        >= fake.records_sent,
        "every record the fake sent received",
    )


def assert_wrench_close(got: tuple[float, ...], want: tuple[float, ...]) -> None:
    assert len(got) == 6
    for axis, (g, w) in enumerate(zip(got, want, strict=True)):
        assert abs(g - w) <= COUNT_N * 1.000001, (axis, g, w)


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock()


@pytest.fixture
def fake():
    with FakeNetFT(**CALIBRATION) as server:
        yield server


@pytest.fixture
def polled(fake: FakeNetFT, clock: FakeClock):
    with NetFT("127.0.0.1", fake.port, clock=clock, **CALIBRATION) as driver:
        yield driver


@pytest.fixture
def streaming(fake: FakeNetFT, clock: FakeClock):
    with NetFT("127.0.0.1", fake.port, mode="streaming", clock=clock, **CALIBRATION) as driver:
        yield driver


# -- the protocol's bytes ------------------------------------------------------------------


def test_requests_and_records_have_the_rdt_layout() -> None:
    assert pack_request(RdtCommand.START_REALTIME, 1) == bytes.fromhex("1234000200000001")
    assert pack_request(RdtCommand.START_REALTIME) == bytes.fromhex("1234000200000000")
    assert pack_request(RdtCommand.STOP) == bytes.fromhex("1234000000000000")
    assert pack_request(RdtCommand.SET_BIAS) == bytes.fromhex("1234004200000000")
    record = pack_record(7, 2**32 + 9, 0x80000000, (1, -1, 2**31 - 1, -(2**31), 0, 5))
    assert len(record) == RECORD.size == 36
    assert record[:12] == bytes.fromhex("00000007 00000009 80000000")
    assert record[12:20] == bytes.fromhex("00000001 ffffffff")
    assert RECORD.unpack(record) == (7, 9, 0x80000000, 1, -1, 2**31 - 1, -(2**31), 0, 5)
    assert sequence_after(0, 2**32 - 1) == 1
    assert sequence_after(3, 2**32 - 2) == 5
    assert sequence_after(5, 5) == 0
    assert sequence_after(4, 5) == -1


def test_calibration_rounds_to_counts_and_clips_at_the_range() -> None:
    calibration = NetFTCalibration(**CALIBRATION)
    assert calibration.saturation_counts == (
        660_000_000,
        660_000_000,
        1_980_000_000,
        60_000_000,
        60_000_000,
        60_000_000,
    )
    counts = calibration.to_counts((1.0000004, -2.0000006, 5000.0, -61.0, 0.0, 1e-7))
    assert counts == (1_000_000, -2_000_001, 1_980_000_000, -60_000_000, 0, 0)
    assert calibration.to_wrench(counts) == (1.0, -2.000001, 1980.0, -60.0, 0.0, 0.0)


def test_fake_answers_a_count_n_request_with_n_numbered_records(fake: FakeNetFT) -> None:
    fake.set_wrench((1.0, 2.0, 3.0, 0.1, 0.2, 0.3))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as client:
        client.settimeout(WALL_WAIT_S)
        client.sendto(pack_request(RdtCommand.START_REALTIME, 5), ("127.0.0.1", fake.port))
        records = [RECORD.unpack(client.recv(64)) for _ in range(5)]
        client.settimeout(0.05)
        with pytest.raises(TimeoutError):
            client.recv(64)  # exactly 5
        # A malformed request is counted and not answered.
        client.sendto(b"\x12\x34\x00\x02", ("127.0.0.1", fake.port))
        wait_until(lambda: fake.bad_requests == 1, "the short request counted")
    assert [r[0] for r in records] == [1, 2, 3, 4, 5]  # rdt_sequence
    assert [r[1] for r in records] == [1, 2, 3, 4, 5]  # ft_sequence
    assert {r[2] for r in records} == {0}
    assert {r[3:] for r in records} == {
        (1_000_000, 2_000_000, 3_000_000, 100_000, 200_000, 300_000)
    }
    assert fake.records_sent == 5
    assert not fake.streaming
    assert fake.command_counts[RdtCommand.START_REALTIME] == 1


# -- polled and streaming modes -------------------------------------------------------------


def test_polled_read_returns_a_known_wrench_within_one_count(
    fake: FakeNetFT, polled: NetFT, clock: FakeClock
) -> None:
    wrench = (12.3456789, -0.0000004, 1979.5, -3.1415926, 0.0000016, 59.25)
    fake.set_wrench(wrench)
    first = polled.read()  # sends the first request, nothing has arrived
    assert first.status == ForceStatus.NOT_STARTED
    assert first.wrench == (0.0,) * 6
    # The first request's reply before the next poll: a reply that arrived together with
    # the next one's would be passed over for the newer (a loaded machine read 2 for 1).
    samples = [read_until_new(polled), poll(polled, clock), poll(polled, clock)]
    for expected_sequence, sample in zip((1, 2, 3), samples, strict=True):
        assert sample.status == ForceStatus.OK
        assert sample.sequence == expected_sequence
        assert_wrench_close(sample.wrench, wrench)
    assert polled.received == 3
    assert polled.lost == 0
    assert polled.last_status_word == 0


def test_polled_mode_sends_one_request_per_poll_period(
    fake: FakeNetFT, polled: NetFT, clock: FakeClock
) -> None:
    sample = read_until_new(polled)  # the first read sent a request
    assert sample.status == ForceStatus.OK
    for _ in range(20):  # the clock does not move: no other request
        assert polled.read().status == ForceStatus.STALE
    clock.advance(0.0049)
    assert polled.read().status == ForceStatus.STALE
    assert polled.requests_sent == 1
    clock.advance(0.0002)  # 5 ms after the first: the next request
    assert read_until_new(polled).sequence == 2
    assert polled.requests_sent == 2
    wait_until(lambda: fake.command_counts[RdtCommand.START_REALTIME] == 2, "two requests")


def test_streaming_mode_streams_on_one_request_until_stopped(
    fake: FakeNetFT, streaming: NetFT
) -> None:
    sequences = []
    deadline = time.monotonic() + WALL_WAIT_S
    while streaming.received < 30:  # 30 records of the stream, however fast they come
        assert time.monotonic() < deadline, f"{streaming.received} records in {WALL_WAIT_S} s"
        sample = streaming.read()
        if sample.status == ForceStatus.OK:
            sequences.append(sample.sequence)
        else:
            assert sample.status in (ForceStatus.STALE, ForceStatus.NOT_STARTED)
        time.sleep(0.0005)
    assert all(b > a for a, b in itertools.pairwise(sequences))
    assert streaming.lost == 0
    assert streaming.requests_sent == 1
    streaming.stop()
    wait_until(lambda: not fake.streaming, "the fake stopped")
    read_all_sent(streaming, fake)
    received = streaming.received
    assert received == fake.records_sent
    time.sleep(0.03)  # a record sent after the stop would be here by now
    assert streaming.read().status == ForceStatus.STALE
    assert streaming.received == received
    assert fake.command_counts[RdtCommand.STOP] == 1


def test_bias_zeroes_the_present_load(fake: FakeNetFT, polled: NetFT, clock: FakeClock) -> None:
    load = (10.0, -5.5, 20.25, 1.0, -0.5, 0.125)
    fake.set_wrench(load)
    assert_wrench_close(poll(polled, clock).wrench, load)
    polled.bias()
    wait_until(lambda: fake.command_counts[RdtCommand.SET_BIAS] == 1, "the bias request")
    assert fake.bias_wrench == load
    assert_wrench_close(poll(polled, clock).wrench, (0.0,) * 6)
    fake.set_wrench((11.0, -5.5, 20.25, 1.0, -0.5, 0.625))
    assert_wrench_close(poll(polled, clock).wrench, (1.0, 0.0, 0.0, 0.0, 0.0, 0.5))


# -- losses, order, sequence numbers ---------------------------------------------------------


def test_three_dropped_records_are_flagged_once_and_counted(
    fake: FakeNetFT, streaming: NetFT
) -> None:
    wait_until(lambda: streaming.read().status == ForceStatus.OK, "the stream")
    fake.drop(3)
    statuses = []
    wait_until(lambda: fake.records_dropped == 3, "three records dropped")
    while len(statuses) < 10:
        sample = streaming.read()
        if not sample.status & ForceStatus.STALE:
            statuses.append(sample.status)
        time.sleep(0.0002)
    assert statuses.count(ForceStatus.PACKETS_LOST) == 1
    assert set(statuses) == {ForceStatus.OK, ForceStatus.PACKETS_LOST}
    assert statuses[-1] == ForceStatus.OK
    assert streaming.lost == 3
    assert streaming.read().lost == 3


def test_polled_losses_are_seen_when_the_sensor_numbers_packets_on(clock: FakeClock) -> None:
    with (
        FakeNetFT(**CALIBRATION, continuous_rdt_sequence=True) as fake,
        NetFT("127.0.0.1", fake.port, clock=clock, **CALIBRATION) as driver,
    ):
        assert read_until_new(driver).status == ForceStatus.OK
        fake.drop(3)
        for dropped in (1, 2, 3):
            clock.advance(driver.poll_period_s + 1e-6)
            assert driver.read().status == ForceStatus.STALE  # sends the request
            wait_until(lambda n=dropped: fake.records_dropped == n, f"record {dropped} dropped")
        lossy = poll(driver, clock)
        assert lossy.status == ForceStatus.PACKETS_LOST
        assert lossy.lost == 3
        assert driver.rdt_sequence == 5
        assert poll(driver, clock).status == ForceStatus.OK
        assert driver.lost == 3


def test_a_new_stream_numbering_is_not_a_loss(
    fake: FakeNetFT, polled: NetFT, clock: FakeClock
) -> None:
    # The fake numbers each request's packets from 1, as a stream: every poll's
    # reply is rdt_sequence 1 while ft_sequence moves on.
    samples = [poll(polled, clock) for _ in range(5)]
    assert [s.status for s in samples] == [ForceStatus.OK] * 5
    assert [s.sequence for s in samples] == [1, 2, 3, 4, 5]
    assert polled.rdt_sequence == 1
    assert polled.lost == 0
    assert polled.out_of_order == 0


def test_sequence_numbers_wrap_at_2_to_the_32(clock: FakeClock) -> None:
    with (
        FakeNetFT(
            **CALIBRATION,
            continuous_rdt_sequence=True,
            first_rdt_sequence=2**32 - 2,
            first_ft_sequence=2**32 - 3,
        ) as fake,
        NetFT("127.0.0.1", fake.port, clock=clock, **CALIBRATION) as driver,
    ):
        samples = [poll(driver, clock) for _ in range(4)]
    assert [s.sequence for s in samples] == [2**32 - 2, 2**32 - 1, 0, 1]
    assert [s.status for s in samples] == [ForceStatus.OK] * 4
    assert driver.rdt_sequence == 2
    assert driver.lost == 0
    assert driver.out_of_order == 0


def test_a_reordered_or_repeated_record_is_not_presented_as_new(
    fake: FakeNetFT, polled: NetFT, clock: FakeClock
) -> None:
    fake.set_wrench((1.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    for _ in range(3):
        last = poll(polled, clock)
    assert last.sequence == 3
    big = (999_000_000, 0, 0, 0, 0, 0)
    fake.send_raw(pack_record(2, 2, 0, big))  # late: an older sample
    fake.send_raw(pack_record(1, 3, 0, big))  # repeated: the same sample
    fake.send_raw(pack_record(500, 1, 0, big))  # a previous stream's late packet
    wait_until(lambda: (polled.read(), polled.out_of_order)[1] == 3, "three ignored")
    sample = polled.read()
    assert sample.status == ForceStatus.STALE
    assert sample.sequence == 3
    assert sample.wrench == last.wrench == (1.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert polled.received == 3
    assert polled.lost == 0
    assert poll(polled, clock).sequence == 4


def test_malformed_datagrams_are_counted_and_ignored(
    fake: FakeNetFT, polled: NetFT, clock: FakeClock
) -> None:
    fake.set_wrench((2.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    good = poll(polled, clock)
    for datagram in (b"", b"\x00" * 10, b"\x00" * 35, b"\x00" * 37, b"\xff" * 200):
        fake.send_raw(datagram)
    wait_until(lambda: (polled.read(), polled.malformed)[1] == 5, "five malformed")
    sample = polled.read()
    assert sample.status == ForceStatus.STALE
    assert sample.wrench == good.wrench
    assert polled.received == 1
    assert poll(polled, clock).status == ForceStatus.OK


# -- silence, saturation, sensor errors --------------------------------------------------------


def test_a_silent_sensor_is_stale_then_silent_and_recovers(
    fake: FakeNetFT, polled: NetFT, clock: FakeClock
) -> None:
    assert poll(polled, clock).status == ForceStatus.OK
    fake.go_silent()
    clock.advance(0.001)
    assert polled.read().status == ForceStatus.STALE
    clock.advance(0.0051)  # a request, not answered
    assert polled.read().status == ForceStatus.STALE
    wait_until(lambda: fake.ignored_requests == 1, "the request reached the silent fake")
    clock.advance(0.0188)  # 24.9 ms after the last record: not yet beyond the timeout
    assert polled.read().status == ForceStatus.STALE
    clock.advance(0.0002)
    silent = polled.read()
    assert silent.status == ForceStatus.STALE | ForceStatus.SILENT
    assert silent.status & FAULTY
    assert silent.sequence == 1
    fake.resume()
    recovered = poll(polled, clock)
    assert recovered.status == ForceStatus.OK
    assert recovered.sequence == 2
    assert polled.lost == 0


def test_a_streaming_driver_asks_again_after_silence(
    fake: FakeNetFT, streaming: NetFT, clock: FakeClock
) -> None:
    wait_until(lambda: streaming.read().status == ForceStatus.OK, "the stream")
    fake.go_silent()
    read_all_sent(streaming, fake)  # whatever was in flight
    clock.advance(0.026)
    assert streaming.read().status == ForceStatus.STALE | ForceStatus.SILENT
    assert streaming.requests_sent == 2  # the stream asked for again
    clock.advance(0.01)
    assert streaming.read().status == ForceStatus.STALE | ForceStatus.SILENT
    assert streaming.requests_sent == 2  # not again before another timeout_s
    wait_until(lambda: fake.ignored_requests == 1, "the new request reached the fake")
    fake.resume()
    assert read_until_new(streaming).status == ForceStatus.OK


def test_a_sensor_that_never_answers_is_not_started_then_silent(clock: FakeClock) -> None:
    with FakeNetFT(**CALIBRATION) as fake:
        fake.go_silent()
        with NetFT("127.0.0.1", fake.port, clock=clock, **CALIBRATION) as driver:
            for _ in range(50):  # nothing pending: every read returns at once
                assert driver.read() == ForceSample(ForceStatus.NOT_STARTED, (0.0,) * 6, 0, 0)
            clock.advance(0.0251)
            assert driver.read().status == ForceStatus.NOT_STARTED | ForceStatus.SILENT


def test_read_does_not_raise_when_nobody_listens(clock: FakeClock) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    # Nothing listens on port now: each request comes back as ICMP "port unreachable".
    with NetFT("127.0.0.1", port, clock=clock, **CALIBRATION) as driver:
        for _ in range(20):
            clock.advance(0.0051)
            assert driver.read().status & ForceStatus.NOT_STARTED
            time.sleep(0.0005)
        assert driver.requests_sent + driver.send_failures == 20
        assert driver.received == 0


def test_an_axis_at_its_range_is_saturated(
    fake: FakeNetFT, polled: NetFT, clock: FakeClock
) -> None:
    fake.set_wrench((700.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    sample = poll(polled, clock)
    assert sample.status == ForceStatus.SATURATED
    assert sample.wrench[0] == 660.0
    assert polled.read().status == ForceStatus.STALE | ForceStatus.SATURATED
    fake.set_wrench((0.0, 0.0, 0.0, 0.0, 0.0, -61.0))
    sample = poll(polled, clock)
    assert sample.status == ForceStatus.SATURATED
    assert sample.wrench[5] == -60.0
    fake.set_wrench((659.999, -659.999, 1979.999, 59.999, -59.999, 59.999))
    assert poll(polled, clock).status == ForceStatus.OK


def test_a_status_word_is_a_sensor_error(fake: FakeNetFT, polled: NetFT, clock: FakeClock) -> None:
    assert poll(polled, clock).status == ForceStatus.OK
    fake.set_status(0x80010002)
    sample = poll(polled, clock)
    assert sample.status == ForceStatus.SENSOR_ERROR
    assert sample.status & FAULTY
    assert polled.last_status_word == 0x80010002
    assert polled.read().status == ForceStatus.STALE | ForceStatus.SENSOR_ERROR
    fake.set_status(0)
    assert poll(polled, clock).status == ForceStatus.OK
    assert polled.last_status_word == 0


def test_the_fake_takes_its_load_from_a_source(clock: FakeClock) -> None:
    calls = []

    def source() -> tuple[float, ...]:
        calls.append(None)
        return (float(len(calls)), 0.0, 0.0, 0.0, 0.0, 0.0)

    with (
        FakeNetFT(**CALIBRATION, source=source) as fake,
        NetFT("127.0.0.1", fake.port, clock=clock, **CALIBRATION) as driver,
    ):
        assert [poll(driver, clock).wrench[0] for _ in range(3)] == [1.0, 2.0, 3.0]

    fake = FakeNetFT(**CALIBRATION, source=lambda: (float("nan"),) * 6).start()
    with NetFT("127.0.0.1", fake.port, clock=clock, **CALIBRATION) as driver:
        driver.read()
        wait_until(lambda: fake.error is not None, "the source's error")
    with pytest.raises(NetFTArgumentError, match="source"):
        fake.close()


# -- construction ---------------------------------------------------------------------------


def test_for_sensor_takes_the_robot_files_calibration(clock: FakeClock) -> None:
    sensor = Robot.load("paper").force_sensor
    assert sensor is not None
    with (
        FakeNetFT.for_sensor(sensor) as fake,
        NetFT.for_sensor(sensor, "127.0.0.1", fake.port, clock=clock) as driver,
    ):
        assert driver.calibration == NetFTCalibration(**CALIBRATION)
        assert driver.mode is NetFTMode.POLLED
        fake.set_wrench((-100.0, 0.0, 1979.0, 0.0, 30.0, 0.0))
        sample = poll(driver, clock)
        assert sample.status == ForceStatus.OK
        assert_wrench_close(sample.wrench, (-100.0, 0.0, 1979.0, 0.0, 30.0, 0.0))
    with pytest.raises(NetFTArgumentError, match="no \\[force_sensor\\]"):
        NetFT.for_sensor(None, "127.0.0.1")  # type: ignore[arg-type]


def test_read_before_open_and_open_twice_are_errors(fake: FakeNetFT) -> None:
    driver = NetFT("127.0.0.1", fake.port, **CALIBRATION)
    with pytest.raises(NetFTStateError, match="not open"):
        driver.read()
    with pytest.raises(NetFTStateError, match="not open"):
        driver.bias()
    with driver, pytest.raises(NetFTStateError, match="already open"):
        driver.open()
    assert not driver.is_open
    driver.close()  # idempotent


@pytest.mark.parametrize(
    ("change", "argument"),
    [
        ({"address": ""}, "address"),
        ({"address": None}, "address"),
        ({"port": 0}, "port"),
        ({"port": 70000}, "port"),
        ({"port": True}, "port"),
        ({"counts_per_force": 0.0}, "counts_per_force"),
        ({"counts_per_torque": float("nan")}, "counts_per_torque"),
        ({"counts_per_force": "many"}, "counts_per_force"),
        ({"force_range_n": (660.0, 660.0)}, "force_range_n"),
        ({"force_range_n": 660.0}, "force_range_n"),
        ({"force_range_n": (660.0, -1.0, 1980.0)}, "force_range_n[1]"),
        ({"torque_range_nm": (60.0, 60.0, float("inf"))}, "torque_range_nm[2]"),
        ({"force_range_n": (660.0, 660.0, 3000.0)}, "force_range_n[2]"),  # > int32 counts
        ({"mode": "fast"}, "mode"),
        ({"timeout_s": 0.0}, "timeout_s"),
        ({"poll_period_s": -0.005}, "poll_period_s"),
        ({"poll_period_s": 0.025}, "poll_period_s"),  # not below timeout_s
        ({"clock": 3.0}, "clock"),
    ],
)
def test_invalid_arguments_are_refused_by_name(change: dict, argument: str) -> None:
    kwargs = {"address": "127.0.0.1", "port": 49152, **CALIBRATION, **change}
    with pytest.raises(NetFTArgumentError) as caught:
        NetFT(**kwargs)
    assert caught.value.argument == argument
    assert str(caught.value).startswith(f"{argument}: ")


@pytest.mark.parametrize(
    ("change", "argument"),
    [
        ({"rate_hz": 0.0}, "rate_hz"),
        ({"rate_hz": 1e6}, "rate_hz"),
        ({"port": -1}, "port"),
        ({"source": 5}, "source"),
        ({"first_rdt_sequence": 2**32}, "first_rdt_sequence"),
        ({"counts_per_torque": -1.0}, "counts_per_torque"),
    ],
)
def test_invalid_fake_arguments_are_refused_by_name(change: dict, argument: str) -> None:
    with pytest.raises(NetFTArgumentError) as caught:
        FakeNetFT(**{**CALIBRATION, **change})
    assert caught.value.argument == argument


def test_invalid_fake_commands_are_refused_by_name(fake: FakeNetFT) -> None:
    for call, argument in (
        (lambda: fake.set_wrench((1.0, 2.0)), "wrench"),
        (lambda: fake.set_wrench((float("nan"),) * 6), "wrench"),
        (lambda: fake.drop(-1), "n"),
        (lambda: fake.set_status(2**32), "word"),
    ):
        with pytest.raises(NetFTArgumentError) as caught:
            call()
        assert caught.value.argument == argument
    with pytest.raises(NetFTStateError, match="no client"):
        fake.send_raw(b"x")
