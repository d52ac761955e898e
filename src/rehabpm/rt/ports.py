"""Typed ports and the connections between them.

A port has a name, a shape, a dtype and a unit (a string compared exactly,
e.g. ``"m"``, ``"V"``, ``"m,m,rad,rad"`` for a pose). Output ports own a
preallocated value; writing copies into it, so a writer never hands out its
own working array.

Connections (checked at build time, :mod:`rehabpm.rt.graph`):

- **latest value** (the default): the input sees the output's current value;
  each write is one new sample.
- **bounded buffer** of ``n`` samples: every write is queued; a read takes the
  oldest unread sample. When full, the oldest sample is dropped and counted.

An input reports the :class:`Freshness` of what it returns: no data (nothing
was ever written), new data (a sample not read before) or old data (the
sample returned last time, again).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

__all__ = [
    "BufferConnection",
    "Freshness",
    "InputPort",
    "LatestConnection",
    "OutputPort",
    "PortSpec",
]

DTYPES = ("float64", "int64", "uint32", "bool")


class Freshness(IntEnum):
    """What an input's read returned."""

    NO_DATA = 0
    OLD = 1
    NEW = 2


@dataclass(frozen=True)
class PortSpec:
    """Declaration of a port: ``name``, ``shape``, ``dtype`` (one of :data:`DTYPES`), ``unit``.

    ``required`` (inputs only): the graph refuses to build while it is unconnected.
    """

    name: str
    shape: tuple[int, ...]
    dtype: str = "float64"
    unit: str = ""
    required: bool = True
    doc: str = ""

    def __post_init__(self) -> None:
        if not self.name.isidentifier():
            raise ValueError(f"port name {self.name!r} must be an identifier")
        if self.dtype not in DTYPES:
            raise ValueError(f"port {self.name!r}: dtype {self.dtype!r} not one of {DTYPES}")
        if not all(isinstance(n, int) and n > 0 for n in self.shape):
            raise ValueError(f"port {self.name!r}: shape {self.shape!r} must be positive integers")

    def describe(self) -> str:
        shape = "x".join(str(n) for n in self.shape) or "scalar"
        return f"{self.name} [{shape} {self.dtype}, {self.unit or '-'}]"


_NO_DATA, _OLD, _NEW = Freshness.NO_DATA, Freshness.OLD, Freshness.NEW
_FLOAT64 = np.dtype(np.float64)
"""Module constants: read every cycle (an enum's attribute lookup costs more)."""


class OutputPort:
    """An output: a preallocated value and a sample counter."""

    __slots__ = ("_connections", "_real", "owner", "sequence", "spec", "value")

    def __init__(self, spec: PortSpec, owner: str) -> None:
        self.spec = spec
        self.owner = owner
        self.value = np.zeros(spec.shape, dtype=spec.dtype)
        self.sequence = 0
        self._connections: list[BufferConnection] = []
        self._real = spec.dtype == "float64"

    def write(self, value: object) -> None:
        """Copy ``value`` (broadcastable to the port's shape) into the port: one new sample.

        Numbers of a wider kind than the port's (a float into an int port) raise
        ``TypeError``; a value of the wrong shape raises ``ValueError``.
        """
        kind = type(value)
        if self._real and (kind is list or (kind is np.ndarray and value.dtype is _FLOAT64)):
            # Every cycle: a slice store costs half of np.copyto, and a list of
            # numbers or an array of float64 fits a float port as it is.
            self.value[...] = value
        else:
            np.copyto(self.value, value, casting="same_kind")
        self.sequence += 1
        if self._connections:
            for connection in self._connections:
                connection.push(self.value)

    @property
    def full_name(self) -> str:
        return f"{self.owner}.{self.spec.name}"


class LatestConnection:
    """Latest value: the reader sees the writer's value; freshness from the sample counter."""

    kind = "latest"
    __slots__ = ("_seen", "source")

    def __init__(self, source: OutputPort) -> None:
        self.source = source
        self._seen = 0

    def read(self) -> tuple[Freshness, np.ndarray]:
        source = self.source
        seq = source.sequence
        if seq == self._seen:
            return (_OLD if seq else _NO_DATA), source.value
        self._seen = seq
        return _NEW, source.value

    @property
    def dropped(self) -> int:
        return 0


class BufferConnection:
    """Bounded FIFO of ``size`` samples, preallocated; when full the oldest sample is dropped."""

    kind = "buffer"
    __slots__ = ("_count", "_head", "_last", "_ring", "_written", "dropped", "size", "source")

    def __init__(self, source: OutputPort, size: int) -> None:
        if size < 1:
            raise ValueError(f"buffer size must be >= 1, got {size}")
        self.source = source
        self.size = size
        self._ring = np.zeros((size, *source.spec.shape), dtype=source.spec.dtype)
        self._last = np.zeros(source.spec.shape, dtype=source.spec.dtype)
        self._head = 0  # index of the oldest sample
        self._count = 0
        self._written = False
        self.dropped = 0
        source._connections.append(self)

    def push(self, value: np.ndarray) -> None:
        if self._count == self.size:
            self._head = (self._head + 1) % self.size
            self._count -= 1
            self.dropped += 1
        self._ring[(self._head + self._count) % self.size] = value
        self._count += 1
        self._written = True

    def read(self) -> tuple[Freshness, np.ndarray]:
        if self._count:
            self._last[...] = self._ring[self._head]
            self._head = (self._head + 1) % self.size
            self._count -= 1
            return _NEW, self._last
        return (_OLD if self._written else _NO_DATA), self._last

    @property
    def pending(self) -> int:
        return self._count


class InputPort:
    """An input: reads through its connection (none: always no data)."""

    __slots__ = ("_empty", "connection", "owner", "spec")

    def __init__(self, spec: PortSpec, owner: str) -> None:
        self.spec = spec
        self.owner = owner
        self.connection: LatestConnection | BufferConnection | None = None
        self._empty = np.zeros(spec.shape, dtype=spec.dtype)

    def read(self) -> tuple[Freshness, np.ndarray]:
        """``(freshness, value)``; the value is read-only by convention (copy to keep it)."""
        if self.connection is None:
            return _NO_DATA, self._empty
        return self.connection.read()

    def reader(self) -> Callable[[], tuple[Freshness, np.ndarray]]:
        """The function :meth:`read` calls: the connection's ``read``, or one returning no data.

        For a component's cycle (one call instead of two); take it once the graph
        is built, e.g. in ``configure_hook``.
        """
        if self.connection is None:
            return self._unconnected
        return self.connection.read

    def _unconnected(self) -> tuple[Freshness, np.ndarray]:
        return _NO_DATA, self._empty

    @property
    def full_name(self) -> str:
        return f"{self.owner}.{self.spec.name}"
