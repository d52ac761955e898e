"""The single-producer/single-consumer hand-off :class:`rehabpm.rt.handoff.SnapshotRing`."""

from __future__ import annotations

import sys
import threading

import numpy as np
import pytest

from rehabpm.rt.handoff import SnapshotRing


def _row(k: int, width: int = 3) -> np.ndarray:
    return np.array([k, 2.0 * k, -float(k)][:width])


def test_fifo_order_and_counters():
    ring = SnapshotRing(4, 3)
    assert (ring.capacity, ring.width, ring.pending, ring.dropped, ring.offered) == (4, 3, 0, 0, 0)
    for k in range(3):
        assert ring.offer(_row(k)) is True
    assert ring.pending == 3
    out = ring.drain()
    np.testing.assert_array_equal(out, np.array([_row(0), _row(1), _row(2)]))
    assert out.dtype == np.float64
    assert (ring.pending, ring.dropped, ring.offered) == (0, 0, 3)
    empty = ring.drain()
    assert empty.shape == (0, 3)


def test_drain_returns_a_copy():
    ring = SnapshotRing(2, 3)
    ring.offer(_row(1))
    out = ring.drain()
    ring.offer(_row(7))
    ring.offer(_row(8))  # overwrites the slot the first row was in
    np.testing.assert_array_equal(out, [_row(1)])


def test_wrap_around_keeps_order():
    ring = SnapshotRing(4, 3)
    received = []
    k = 0
    for batch in (3, 3, 4, 1, 4, 2):  # head and tail go round the buffer several times
        for _ in range(batch):
            assert ring.offer(_row(k))
            k += 1
        received.extend(ring.drain()[:, 0].tolist())
    assert received == [float(i) for i in range(17)]
    assert (ring.pending, ring.dropped, ring.offered) == (0, 0, 17)


def test_drops_are_counted_when_full():
    ring = SnapshotRing(3, 3)
    results = [ring.offer(_row(k)) for k in range(5)]
    assert results == [True, True, True, False, False]
    assert (ring.pending, ring.dropped, ring.offered) == (3, 2, 5)
    np.testing.assert_array_equal(ring.drain()[:, 0], [0.0, 1.0, 2.0])  # the oldest are kept
    assert ring.offer(_row(9)) is True
    np.testing.assert_array_equal(ring.drain()[:, 0], [9.0])
    assert (ring.dropped, ring.offered) == (2, 6)


def test_drain_with_max_rows():
    ring = SnapshotRing(5, 3)
    for k in range(5):
        ring.offer(_row(k))
    np.testing.assert_array_equal(ring.drain(2)[:, 0], [0.0, 1.0])
    assert ring.pending == 3
    assert ring.drain(0).shape == (0, 3)
    for k in (5, 6):  # wraps: slots 0 and 1 again
        ring.offer(_row(k))
    np.testing.assert_array_equal(ring.drain(4)[:, 0], [2.0, 3.0, 4.0, 5.0])
    np.testing.assert_array_equal(ring.drain(10)[:, 0], [6.0])
    with pytest.raises(ValueError, match="max_rows"):
        ring.drain(-1)


def test_bad_construction_and_bad_rows():
    with pytest.raises(ValueError, match="capacity"):
        SnapshotRing(0, 3)
    with pytest.raises(ValueError, match="width"):
        SnapshotRing(3, 0)
    ring = SnapshotRing(3, 3)
    with pytest.raises(ValueError):
        ring.offer(np.zeros(4))
    assert (ring.pending, ring.dropped, ring.offered) == (0, 0, 0)


def test_concurrent_producer_and_consumer():
    n_rows = 100_000
    ring = SnapshotRing(256, 3)
    received: list[np.ndarray] = []
    done = threading.Event()

    def produce():
        row = np.empty(3)
        for k in range(n_rows):
            row[0], row[1], row[2] = k, 2.0 * k, -float(k)
            ring.offer(row)
        done.set()

    def consume():
        while not done.is_set():
            received.append(ring.drain(100))
        received.append(ring.drain())

    old_interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-5)  # many thread switches, inside offer and drain too
    try:
        threads = [threading.Thread(target=produce), threading.Thread(target=consume)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    finally:
        sys.setswitchinterval(old_interval)

    rows = np.concatenate(received)
    assert rows.shape[1] == 3
    # no torn rows: every row is one complete snapshot
    np.testing.assert_array_equal(rows[:, 1], 2.0 * rows[:, 0])
    np.testing.assert_array_equal(rows[:, 2], -rows[:, 0])
    # in order, each at most once
    assert np.all(np.diff(rows[:, 0]) > 0)
    assert rows.shape[0] + ring.dropped == ring.offered == n_rows
    assert ring.pending == 0
