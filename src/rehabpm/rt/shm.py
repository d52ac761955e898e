"""Hand-offs between processes in shared memory: the loop never shares its GIL with a bridge.

A bridge (ROS 2, the transport of a distributed deployment) does a lot of
Python work: kinematics for every published state, serialization, DDS calls.
In the loop's process that work holds the GIL, sometimes for milliseconds in
one C call, and the loop's wake-up waits for it (measured in docs/ros2.md).
So bridges run in their own process ("sidecar") and meet the loop here:

- :class:`SharedRing`: :class:`~rehabpm.rt.handoff.SnapshotRing`'s contract
  (single producer, single consumer, bounded, never blocks, counts drops)
  across two processes. The layout is a header of int64 counters (``head``
  stored only by the producer, ``tail`` only by the consumer) and the rows.
- :class:`SharedBlock`: one value (bytes up to a capacity) under a sequence
  lock: the writer makes the sequence odd, writes, makes it even; a reader
  keeps a copy only if the sequence was even and unchanged around its copy.

Ordering: the producer copies a row *before* it stores ``head`` (and the
seqlock writer stores the payload between its two sequence stores). On x86-64
(total store order, the machines this project runs on) stores are seen by
another process in program order, and loads are not reordered with loads.
On a weakly ordered CPU (ARM) these hand-offs need memory barriers, which
Python cannot express: :func:`check_platform` refuses such a machine.

The creator owns the segment (``create=True``) and unlinks it at
:meth:`close`; the other process attaches by name.
"""

from __future__ import annotations

import os
import platform
import secrets
from multiprocessing import shared_memory

import numpy as np

__all__ = [
    "ParentWatch",
    "SharedBlock",
    "SharedRing",
    "check_platform",
    "keep_off_cpu",
    "new_name",
]

_HEADER = 8  # int64 slots
_HEAD, _TAIL, _DROPPED, _FLAGS = 0, 1, 2, 3


def check_platform() -> None:
    machine = platform.machine().lower()
    if machine not in ("x86_64", "amd64", "i686", "i386"):
        raise RuntimeError(
            f"rehabpm.rt.shm: shared-memory hand-offs rely on x86 store ordering; "
            f"this machine is {machine!r}"
        )


class ParentWatch:
    """For a sidecar process: die with the process that started it.

    The kernel sends ``SIGKILL`` when the parent dies (``PR_SET_PDEATHSIG``), and
    :meth:`alive` checks the parent's pid too (in case the parent died before the
    request took effect). A killed run thus leaves no sidecar publishing for it.
    """

    def __init__(self) -> None:
        import os

        self._parent = os.getppid()
        try:
            import ctypes
            import signal

            libc = ctypes.CDLL(None, use_errno=True)
            PR_SET_PDEATHSIG = 1
            libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        except (OSError, AttributeError):  # pragma: no cover - not Linux
            pass

    def alive(self) -> bool:
        import os

        return os.getppid() == self._parent


def keep_off_cpu(cpu: int | None) -> str:
    """Run this process on every CPU but ``cpu`` (the loop's): a sidecar then never
    competes with the loop for its core or its caches. Says what took effect."""
    import os

    if cpu is None:
        return "not asked (the loop has no CPU of its own)"
    try:
        others = set(os.sched_getaffinity(0)) - {int(cpu)}
        if not others:
            return f"not taken: CPU {cpu} is the only one"
        os.sched_setaffinity(0, others)
        return f"CPUs {sorted(others)} (the loop has CPU {cpu})"
    except (OSError, AttributeError) as exc:
        return f"not taken: {exc}"


def new_name(prefix: str) -> str:
    """A fresh segment name (``/dev/shm/<name>``): ``rehabpm_<prefix>_<pid>_<random>``, the
    process that made it named, so a segment left behind tells whose it was."""
    return f"rehabpm_{prefix}_{os.getpid()}_{secrets.token_hex(4)}"


def _attach(name: str, size: int, create: bool) -> shared_memory.SharedMemory:
    check_platform()
    if create:
        return shared_memory.SharedMemory(name=name, create=True, size=size)
    shm = shared_memory.SharedMemory(name=name)
    # The creator unlinks it; this process's resource tracker must not (Python < 3.13).
    try:
        from multiprocessing import resource_tracker

        resource_tracker.unregister(shm._name, "shared_memory")
    except Exception:  # pragma: no cover - best effort, only affects a warning at exit
        pass
    return shm


class SharedRing:
    """Single-producer/single-consumer ring of float64 rows shared by two processes."""

    def __init__(self, name: str, capacity: int, width: int, *, create: bool) -> None:
        if int(capacity) < 1 or int(width) < 1:
            raise ValueError(f"SharedRing: capacity and width must be >= 1 ({capacity}, {width})")
        self.name = name
        self._capacity = int(capacity)
        self._width = int(width)
        size = 8 * (_HEADER + self._capacity * self._width)
        self._shm = _attach(name, size, create)
        self._owner = create
        self._header = np.ndarray((_HEADER,), dtype=np.int64, buffer=self._shm.buf)
        self._rows = np.ndarray(
            (self._capacity, self._width),
            dtype=np.float64,
            buffer=self._shm.buf,
            offset=8 * _HEADER,
        )
        if create:
            self._header[:] = 0

    def spec(self) -> dict:
        """What the other process needs to attach."""
        return {"name": self.name, "capacity": self._capacity, "width": self._width}

    @classmethod
    def attach(cls, spec: dict) -> SharedRing:
        return cls(spec["name"], spec["capacity"], spec["width"], create=False)

    # -- producer ----------------------------------------------------------------------------

    def offer(self, row) -> bool:
        """Copy ``row`` in; ``False`` (a counted drop) if the ring is full. Never blocks."""
        h = self._header
        head = int(h[_HEAD])
        if head - int(h[_TAIL]) >= self._capacity:
            h[_DROPPED] += 1
            return False
        self._rows[head % self._capacity] = row
        h[_HEAD] = head + 1  # publish after the copy
        return True

    # -- consumer ----------------------------------------------------------------------------

    def drain(self, max_rows: int | None = None) -> np.ndarray:
        """A copy of the pending rows (up to ``max_rows``), oldest first; frees their slots."""
        if max_rows is not None and max_rows < 0:
            raise ValueError(f"SharedRing.drain: max_rows must be >= 0, got {max_rows}")
        h = self._header
        tail = int(h[_TAIL])
        n = int(h[_HEAD]) - tail
        if max_rows is not None:
            n = min(n, int(max_rows))
        if n <= 0:
            return np.empty((0, self._width))
        start = tail % self._capacity
        end = start + n
        if end <= self._capacity:
            out = self._rows[start:end].copy()
        else:
            out = np.concatenate((self._rows[start:], self._rows[: end - self._capacity]))
        h[_TAIL] = tail + n  # free after the copy
        return out

    def pop_into(self, out: np.ndarray) -> bool:
        """Copy the oldest pending row into ``out`` (preallocated, ``width`` values) and free
        its slot; ``False`` if none is pending. No allocation: for the real-time side."""
        h = self._header
        tail = int(h[_TAIL])
        if int(h[_HEAD]) == tail:
            return False
        out[:] = self._rows[tail % self._capacity]
        h[_TAIL] = tail + 1  # free after the copy
        return True

    # -- flags and counters ------------------------------------------------------------------

    def set_flag(self, bit: int) -> None:
        """Set a flag bit (e.g. "closed", "ready"); stored by one side only per bit."""
        self._header[_FLAGS] |= 1 << bit

    def flag(self, bit: int) -> bool:
        return bool(int(self._header[_FLAGS]) >> bit & 1)

    @property
    def width(self) -> int:
        return self._width

    @property
    def capacity(self) -> int:
        return self._capacity

    @property
    def pending(self) -> int:
        return int(self._header[_HEAD]) - int(self._header[_TAIL])

    @property
    def dropped(self) -> int:
        return int(self._header[_DROPPED])

    @property
    def offered(self) -> int:
        return int(self._header[_HEAD]) + int(self._header[_DROPPED])

    def close(self) -> None:
        """Unmap; the creator also removes the segment. Closing twice does nothing."""
        if self._header is None:
            return
        self._header = self._rows = None  # drop the views before closing the mapping
        self._shm.close()
        if self._owner:
            try:
                self._shm.unlink()
            except FileNotFoundError:
                pass


class SharedBlock:
    """One value of up to ``capacity`` bytes, written by one process, read by another."""

    def __init__(self, name: str, capacity: int, *, create: bool) -> None:
        self.name = name
        self._capacity = int(capacity)
        if self._capacity < 1:
            raise ValueError(f"SharedBlock: capacity must be >= 1, got {capacity}")
        self._shm = _attach(name, 16 + self._capacity, create)
        self._owner = create
        self._seq = np.ndarray((2,), dtype=np.int64, buffer=self._shm.buf)  # sequence, length
        self._data = np.ndarray((self._capacity,), dtype=np.uint8, buffer=self._shm.buf, offset=16)
        if create:
            self._seq[:] = 0
        self._seen = 0

    def spec(self) -> dict:
        return {"name": self.name, "capacity": self._capacity}

    @classmethod
    def attach(cls, spec: dict) -> SharedBlock:
        return cls(spec["name"], spec["capacity"], create=False)

    def write(self, payload: bytes | np.ndarray) -> None:
        data = np.frombuffer(payload, dtype=np.uint8) if isinstance(payload, bytes) else payload
        data = data.view(np.uint8).ravel()
        if data.size > self._capacity:
            raise ValueError(f"SharedBlock {self.name}: {data.size} bytes > {self._capacity}")
        seq = int(self._seq[0])
        self._seq[0] = seq + 1  # odd: writing
        self._data[: data.size] = data
        self._seq[1] = data.size
        self._seq[0] = seq + 2  # even: complete

    def read_new(self) -> bytes | None:
        """The value if it changed since the last successful read, else ``None``.

        ``None`` too while the writer is in the middle of a write (try again later).
        """
        s1 = int(self._seq[0])
        if s1 == self._seen or s1 & 1:
            return None
        n = int(self._seq[1])
        out = self._data[: min(n, self._capacity)].tobytes()
        if int(self._seq[0]) != s1:
            return None
        self._seen = s1
        return out

    def read_new_into(self, out: np.ndarray) -> int | None:
        """Like :meth:`read_new`, into the preallocated ``out`` (uint8, big enough); no
        allocation. Returns the number of bytes, or ``None``."""
        s1 = int(self._seq[0])
        if s1 == self._seen or s1 & 1:
            return None
        n = min(int(self._seq[1]), self._capacity, out.size)
        out[:n] = self._data[:n]
        if int(self._seq[0]) != s1:
            return None
        self._seen = s1
        return n

    @property
    def sequence(self) -> int:
        return int(self._seq[0])

    def close(self) -> None:
        """Unmap; the creator also removes the segment. Closing twice does nothing."""
        if self._seq is None:
            return
        self._seq = self._data = None
        self._shm.close()
        if self._owner:
            try:
                self._shm.unlink()
            except FileNotFoundError:
                pass
