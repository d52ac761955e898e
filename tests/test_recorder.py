"""The ``Recorder`` component: one row per cycle; in a lockstep run it waits for room in a
full ring (no row is lost), in a real-time run it drops and counts."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from rehabpm.components.recorder import SIGNALS, WIDTH, Recorder, column
from rehabpm.rt import Clock, OutputPort, PortSpec
from rehabpm.rt.handoff import SnapshotRing
from rehabpm.rt.ports import LatestConnection

PERIOD_S = 1e-3
CYCLES = 60
CAPACITY = 8


def _recorder(ring, **resources):
    """A running recorder on ``ring`` and the test ports that feed its inputs."""
    recorder = Recorder("recorder")
    sources = {}
    for name in SIGNALS:
        port = recorder.input(name)
        sources[name] = OutputPort(PortSpec(name, port.spec.shape, port.spec.dtype), "test")
        port.connection = LatestConnection(sources[name])
    clock = Clock(PERIOD_S)
    assert recorder.configure({"clock": clock, "recording_ring": ring, **resources})
    assert recorder.start()
    return recorder, sources, clock


def _cycles(recorder, sources, clock, n: int) -> None:
    for k in range(n):
        clock.now_s = (k + 1) * PERIOD_S
        for i, name in enumerate(SIGNALS):
            sources[name].write(np.full(4, 100.0 * i + k))
        recorder.update()


def test_a_recorder_that_may_wait_loses_no_row_to_a_slow_writer():
    ring = SnapshotRing(CAPACITY, WIDTH)
    recorder, sources, clock = _recorder(ring, recording_may_wait=True)
    drained = []
    done = threading.Event()

    def slow_writer() -> None:  # drains a few rows every 2 ms, like a writer behind
        while not done.is_set():
            drained.append(ring.drain(3))
            time.sleep(0.002)

    writer = threading.Thread(target=slow_writer)
    writer.start()
    try:
        _cycles(recorder, sources, clock, CYCLES)
    finally:
        done.set()
        writer.join()
    rows = np.concatenate([*drained, ring.drain()])
    assert ring.dropped == 0 and ring.offered == CYCLES
    np.testing.assert_array_equal(rows[:, 0], PERIOD_S * np.arange(1, CYCLES + 1))
    np.testing.assert_array_equal(rows[:, column("u")][:, 0], 300.0 + np.arange(CYCLES))


def test_a_recorder_that_may_not_wait_drops_and_counts():
    ring = SnapshotRing(CAPACITY, WIDTH)
    recorder, sources, clock = _recorder(ring)  # no recording_may_wait: real time
    _cycles(recorder, sources, clock, CYCLES)
    assert (ring.offered, ring.dropped, ring.pending) == (CYCLES, CYCLES - CAPACITY, CAPACITY)
    np.testing.assert_array_equal(ring.drain()[:, 0], PERIOD_S * np.arange(1, CAPACITY + 1))


def test_a_writer_that_fails_while_the_recorder_waits_stops_the_run():
    ring = SnapshotRing(CAPACITY, WIDTH)
    calls = []

    def health() -> str | None:  # fine for the first cycles, then the disk is full
        calls.append(None)
        return "OSError: no space left" if len(calls) > CAPACITY + 3 else None

    recorder, sources, clock = _recorder(ring, recording_may_wait=True, recording_health=health)
    with pytest.raises(RuntimeError, match="recording failed: OSError: no space left"):
        _cycles(recorder, sources, clock, CYCLES)  # nobody drains: it waits, then fails
    assert ring.dropped == 0 and ring.pending == CAPACITY
