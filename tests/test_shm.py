"""Hand-offs between processes in shared memory: :class:`SharedRing` and :class:`SharedBlock`."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from multiprocessing import resource_tracker, shared_memory

import numpy as np
import pytest

from rehabpm.rt.shm import SharedBlock, SharedRing, new_name


def _attach_here(cls, spec: dict):
    """The other side of a segment, in this process (tests only).

    ``attach`` unregisters the segment from this process's resource tracker,
    which is right in another process; here it would also drop the owner's
    registration and make the owner's ``close`` an unknown name to the tracker.
    """
    other = cls.attach(spec)
    resource_tracker.register(f"/{spec['name']}", "shared_memory")
    return other


def _row(k: int) -> np.ndarray:
    return np.array([k, 2.0 * k, -float(k)])


@pytest.fixture
def ring():
    r = SharedRing(new_name("test"), 4, 3, create=True)
    yield r
    r.close()


def test_new_names_are_fresh_and_prefixed():
    names = {new_name("tap") for _ in range(100)}
    assert len(names) == 100
    mine = f"rehabpm_tap_{os.getpid()}_"  # the maker's pid, then 8 random hex digits
    assert all(n.startswith(mine) and len(n) == len(mine) + 8 for n in names)


def test_fifo_order_and_counters(ring):
    assert (ring.capacity, ring.width, ring.pending, ring.dropped, ring.offered) == (4, 3, 0, 0, 0)
    for k in range(3):
        assert ring.offer(_row(k)) is True
    assert ring.pending == 3
    out = ring.drain()
    np.testing.assert_array_equal(out, np.array([_row(0), _row(1), _row(2)]))
    assert out.dtype == np.float64
    assert (ring.pending, ring.dropped, ring.offered) == (0, 0, 3)
    assert ring.drain().shape == (0, 3)


def test_drain_returns_a_copy(ring):
    ring.offer(_row(1))
    out = ring.drain()
    for k in range(4):  # every slot rewritten, the first one included
        ring.offer(_row(10 + k))
    np.testing.assert_array_equal(out, [_row(1)])


def test_wrap_around_over_many_offers(ring):
    rng = np.random.default_rng(3)
    received = []
    k = 0
    while k < 5000:  # head and tail go round the 4 slots more than a thousand times
        for _ in range(int(rng.integers(1, 5 - ring.pending))):  # up to the free slots
            assert ring.offer(_row(k)) is True
            k += 1
        n = int(rng.integers(1, 5))
        out = ring.drain(n)
        assert out.shape[0] == min(n, out.shape[0] + ring.pending)
        received.append(out)
    received.append(ring.drain())
    rows = np.concatenate(received)
    np.testing.assert_array_equal(rows[:, 0], np.arange(k, dtype=float))
    np.testing.assert_array_equal(rows[:, 1], 2.0 * rows[:, 0])  # no torn rows
    np.testing.assert_array_equal(rows[:, 2], -rows[:, 0])
    assert (ring.pending, ring.dropped, ring.offered) == (0, 0, k)


def test_drain_with_max_rows_across_the_end(ring):
    for k in range(4):
        ring.offer(_row(k))
    np.testing.assert_array_equal(ring.drain(3)[:, 0], [0.0, 1.0, 2.0])
    for k in (4, 5, 6):  # slots 0, 1, 2 again: the pending rows straddle the end
        assert ring.offer(_row(k))
    assert ring.drain(0).shape == (0, 3)
    np.testing.assert_array_equal(ring.drain(10)[:, 0], [3.0, 4.0, 5.0, 6.0])


def test_a_full_ring_counts_drops_and_never_blocks(ring):
    results = [ring.offer(_row(k)) for k in range(10)]
    assert results == [True] * 4 + [False] * 6
    assert (ring.pending, ring.dropped, ring.offered) == (4, 6, 10)
    np.testing.assert_array_equal(ring.drain()[:, 0], [0.0, 1.0, 2.0, 3.0])  # the oldest kept
    assert ring.offer(_row(99)) is True
    np.testing.assert_array_equal(ring.drain()[:, 0], [99.0])
    # offered = accepted + dropped
    assert (ring.dropped, ring.offered) == (6, 11)


def test_bad_sizes_and_bad_rows_raise(ring):
    for capacity, width in ((0, 3), (3, 0), (-1, 3)):
        name = new_name("bad")
        with pytest.raises(ValueError, match="capacity and width must be >= 1"):
            SharedRing(name, capacity, width, create=True)
        assert not os.path.exists(f"/dev/shm/{name}"), "a refused ring leaves no segment"
    with pytest.raises(ValueError):
        ring.offer(np.zeros(4))
    assert (ring.pending, ring.dropped, ring.offered) == (0, 0, 0)


def test_flags_are_independent_bits_seen_by_the_other_side(ring):
    other = _attach_here(SharedRing, ring.spec())
    try:
        assert [ring.flag(b) for b in range(4)] == [False] * 4
        ring.set_flag(1)
        other.set_flag(3)
        assert [other.flag(b) for b in range(4)] == [False, True, False, True]
        assert [ring.flag(b) for b in range(4)] == [False, True, False, True]
        ring.set_flag(1)  # idempotent
        assert [ring.flag(b) for b in range(5)] == [False, True, False, True, False]
        # The flags share the header with the counters and do not disturb them.
        other.offer(_row(5))
        np.testing.assert_array_equal(ring.drain(), [_row(5)])
        assert (ring.dropped, ring.offered, other.pending) == (0, 1, 0)
    finally:
        other.close()
    assert ring.offer(_row(6)), "the other side's close leaves the segment to its owner"


def test_block_returns_a_value_once_until_rewritten():
    block = SharedBlock(new_name("blk"), 64, create=True)
    reader = _attach_here(SharedBlock, block.spec())
    try:
        assert reader.read_new() is None  # nothing written yet
        block.write(b"hello")
        assert block.sequence == 2
        assert reader.read_new() == b"hello"
        assert reader.read_new() is None
        assert reader.read_new() is None
        block.write(np.array([1.5, -2.0]))
        assert block.sequence == 4
        np.testing.assert_array_equal(np.frombuffer(reader.read_new(), dtype=float), [1.5, -2.0])
        assert reader.read_new() is None
        block.write(b"hi")  # shorter than the value before: only its own bytes
        assert reader.read_new() == b"hi"
        block.write(bytes(64))  # exactly the capacity
        assert reader.read_new() == bytes(64)
        with pytest.raises(ValueError, match="65 bytes > 64"):
            block.write(bytes(65))
        assert block.sequence == 8, "a refused write leaves the block as it was"
        assert reader.read_new() is None
    finally:
        reader.close()
        block.close()


def test_block_reader_skips_a_write_in_progress():
    block = SharedBlock(new_name("blk"), 16, create=True)
    try:
        block.write(b"ab")
        block._seq[0] += 1  # odd: what a reader sees while the writer is copying
        assert block.read_new() is None
        block._seq[0] += 1
        assert block.read_new() == b"ab"
    finally:
        block.close()


def test_block_refuses_a_bad_capacity_without_leaving_a_segment():
    name = new_name("bad")
    try:
        with pytest.raises(ValueError):
            SharedBlock(name, -1, create=True)
        assert not os.path.exists(f"/dev/shm/{name}")
    finally:
        if os.path.exists(f"/dev/shm/{name}"):
            leaked = shared_memory.SharedMemory(name=name)
            leaked.close()
            leaked.unlink()


def test_close_of_the_owner_removes_the_segment():
    ring = SharedRing(new_name("own"), 8, 2, create=True)
    block = SharedBlock(new_name("own"), 8, create=True)
    ring_spec, block_spec = ring.spec(), block.spec()
    assert os.path.exists(f"/dev/shm/{ring.name}") and os.path.exists(f"/dev/shm/{block.name}")
    ring.close()
    block.close()
    ring.close()  # twice: nothing more happens
    block.close()
    assert not os.path.exists(f"/dev/shm/{ring_spec['name']}")
    assert not os.path.exists(f"/dev/shm/{block_spec['name']}")
    with pytest.raises(FileNotFoundError):
        SharedRing.attach(ring_spec)
    with pytest.raises(FileNotFoundError):
        SharedBlock.attach(block_spec)


PRODUCER = """
import json, sys
import numpy as np
from rehabpm.rt.shm import SharedRing
ring = SharedRing.attach(json.loads(sys.argv[1]))
n = int(sys.argv[2])
row = np.empty(ring.width)
refused = 0
for k in range(n):
    row[0], row[1], row[2] = k, 3.0 * k + 1.0, float(k % 7)
    refused += not ring.offer(row)
ring.set_flag(2)  # done
ring.close()
sys.exit(1 if refused else 0)
"""


def test_another_process_produces_every_row_once_in_order():
    n_rows = 10_000
    ring = SharedRing(new_name("xproc"), 16_384, 3, create=True)
    try:
        producer = subprocess.Popen(
            [sys.executable, "-c", PRODUCER, json.dumps(ring.spec()), str(n_rows)],
            stderr=subprocess.PIPE,
        )
        batches = []
        guard = time.monotonic() + 60.0  # only against a hang; no duration is asserted
        while time.monotonic() < guard:
            done = ring.flag(2)  # read before draining: after it, nothing more comes
            batches.append(ring.drain(257))
            if done and ring.pending == 0:
                break
            if batches[-1].shape[0] == 0:
                time.sleep(0.0005)  # leave the CPU to the producer
        _, stderr = producer.communicate(timeout=30.0)
        assert producer.returncode == 0, stderr.decode(errors="replace")
        rows = np.concatenate(batches)
        assert rows.shape == (n_rows, 3)
        np.testing.assert_array_equal(rows[:, 0], np.arange(n_rows, dtype=float))
        np.testing.assert_array_equal(rows[:, 1], 3.0 * rows[:, 0] + 1.0)  # no torn rows
        np.testing.assert_array_equal(rows[:, 2], rows[:, 0] % 7)
        assert (ring.dropped, ring.offered, ring.pending) == (0, n_rows, 0)
    finally:
        ring.close()
