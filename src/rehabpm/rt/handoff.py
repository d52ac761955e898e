"""A bounded, non-blocking hand-off of float64 rows from one producer thread to one consumer.

:class:`SnapshotRing` carries snapshots (one row of numbers per cycle) out of a
real-time loop to a slower thread (a recorder, a logger) without ever making
the loop wait:

- :meth:`SnapshotRing.offer` (the producer, e.g. the loop) copies one row into
  a preallocated slot if there is room, else counts a drop and returns
  ``False``. It never blocks, takes no lock and allocates no array.
- :meth:`SnapshotRing.drain` (the consumer) returns a copy of the pending rows,
  oldest first, and frees their slots.

Why this is safe without a lock (CPython with the GIL)
------------------------------------------------------
The ring keeps two counters of rows ever written and ever consumed: ``head``
is stored **only** by the producer, ``tail`` **only** by the consumer; each is
a plain attribute store, which is atomic under the GIL (the other thread sees
the old or the new int, never a torn one). Slot ``k % capacity`` belongs to
the producer while ``head - tail < capacity`` and to the consumer between the
moment ``head`` passes ``k`` and the moment ``tail`` does:

- the producer copies the row into its slot *before* it stores ``head + 1``,
  so a consumer that reads the new ``head`` finds the complete row (the GIL
  hand-over between threads orders the memory accesses);
- the consumer copies rows out *before* it stores the new ``tail``, so the
  producer never overwrites a slot that is still being read.

Counters are unbounded Python ints, so they never wrap. Reading the
properties from the other thread while both run gives a value that was true a
moment ago (e.g. :attr:`SnapshotRing.offered` sums two producer counters);
they are exact once the producer has stopped.

This relies on the GIL: on a free-threaded CPython build (``python3.13t``)
the row copy and the counter store are not ordered for the other thread, and
the ring needs a lock there. Exactly one producer and one consumer thread:
two producers (or two consumers) would race on ``head`` (``tail``).
"""

from __future__ import annotations

import numpy as np

__all__ = ["SnapshotRing"]


class SnapshotRing:
    """Single-producer/single-consumer ring of ``capacity`` rows of ``width`` float64 values."""

    __slots__ = ("_buffer", "_capacity", "_dropped", "_head", "_tail", "_width")

    def __init__(self, capacity: int, width: int) -> None:
        if int(capacity) < 1:
            raise ValueError(f"SnapshotRing: capacity must be >= 1, got {capacity}")
        if int(width) < 1:
            raise ValueError(f"SnapshotRing: width must be >= 1, got {width}")
        self._capacity = int(capacity)
        self._width = int(width)
        self._buffer = np.empty((self._capacity, self._width), dtype=np.float64)
        self._head = 0  # rows ever written; stored by the producer only
        self._tail = 0  # rows ever consumed; stored by the consumer only
        self._dropped = 0  # rows refused; stored by the producer only

    # -- producer side -----------------------------------------------------------------------

    def offer(self, row) -> bool:
        """Copy ``row`` (``width`` numbers) into the ring; ``False`` (and a counted drop) if full.

        Never blocks, never waits for the consumer and allocates no array. A row of
        the wrong length raises numpy's ``ValueError`` and is neither stored nor counted.
        """
        head = self._head
        if head - self._tail >= self._capacity:
            self._dropped += 1
            return False
        self._buffer[head % self._capacity] = row
        self._head = head + 1  # publish only after the copy
        return True

    # -- consumer side -----------------------------------------------------------------------

    def drain(self, max_rows: int | None = None) -> np.ndarray:
        """Return a copy of up to ``max_rows`` pending rows (all if ``None``), oldest first.

        The result has shape ``(n, width)``, ``n`` possibly 0; the rows' slots are
        free for the producer afterwards.
        """
        if max_rows is not None and max_rows < 0:
            raise ValueError(f"SnapshotRing.drain: max_rows must be >= 0, got {max_rows}")
        tail = self._tail
        head = self._head  # read once: rows published up to here are complete
        n = head - tail
        if max_rows is not None:
            n = min(n, int(max_rows))
        if n <= 0:
            return np.empty((0, self._width), dtype=np.float64)
        start = tail % self._capacity
        end = start + n
        if end <= self._capacity:
            out = self._buffer[start:end].copy()
        else:
            out = np.concatenate((self._buffer[start:], self._buffer[: end - self._capacity]))
        self._tail = tail + n  # free the slots only after the copy
        return out

    # -- counters ----------------------------------------------------------------------------

    @property
    def capacity(self) -> int:
        """Number of rows the ring holds."""
        return self._capacity

    @property
    def width(self) -> int:
        """Number of float64 values in a row."""
        return self._width

    @property
    def pending(self) -> int:
        """Rows offered and not yet drained."""
        return self._head - self._tail

    @property
    def dropped(self) -> int:
        """Rows refused because the ring was full."""
        return self._dropped

    @property
    def offered(self) -> int:
        """Rows offered in all (accepted + dropped)."""
        return self._head + self._dropped

    def __repr__(self) -> str:
        return (
            f"SnapshotRing(capacity={self._capacity}, width={self._width}, "
            f"pending={self.pending}, dropped={self._dropped})"
        )
