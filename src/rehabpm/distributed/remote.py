"""The proxies in a group's process: what crosses groups, as components of its graph.

In the sending process a :class:`RemoteOutput` (``<component>__send``) takes
the port's value every cycle and offers it to a shared-memory ring; the
group's DDS sidecar publishes it. In the receiving one a :class:`RemoteInput`
named like the source component gives the same ports. Their classes, one per
component that crosses, are made by :func:`remote_class` (with the ports of
that component) for :func:`~rehabpm.distributed.plan.group_deployment`.

Port semantics across processes:

- **latest value, freshness**: the input is written (``NEW``) every cycle while
  samples arrive, and not written (it *holds*, ``OLD``) when none is due.
- **playout delay**: samples are replayed on the receiver's clock
  ``input_delay_s`` behind the sender, interpolated between samples (float
  ports; others take the newest due sample). The loop sees the sender's
  signal, smooth, delayed by a constant instead of the transport's jitter.
- **stale**: the receiving ``SafetyMonitor``'s ``reference_timeout_s`` is set
  to ``max_input_age_s`` (unless the file sets it): an input that is not
  renewed for that long makes the loop hold its last reference and then stop
  (protective stop, latched).

Both need the real-time executor: samples are stamped and replayed on
``CLOCK_MONOTONIC``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict

from rehabpm.rt import Component, PortSpec

__all__ = [
    "HISTORY",
    "RemoteComponent",
    "RemoteInput",
    "RemoteOutput",
    "RemoteProperties",
    "remote_class",
]

HISTORY = 256
"""Samples a remote input keeps for its playout."""


class RemoteProperties(BaseModel):
    model_config = ConfigDict(extra="forbid")
    ports: list[str]
    delay_s: float = 0.01


class RemoteComponent(Component):
    """What both proxies share: a ring per port that crosses, the real-time clock."""

    Properties = RemoteProperties
    requires = ("clock", "remote_rings")

    def _rings(self, specs, source: str) -> list[tuple[Any, PortSpec, int]]:
        """``(ring, spec, values)`` of each port of ``specs`` (``source``'s ports)."""
        rings = self.resources["remote_rings"]
        return [(rings[f"{source}.{s.name}"], s, int(np.prod(s.shape))) for s in specs]

    def _monotonic_now_s(self) -> float:
        """This cycle on ``CLOCK_MONOTONIC`` (the executor's time from its epoch), s."""
        epoch = self._clock.monotonic_epoch_ns
        if epoch is None:
            raise RuntimeError("remote ports need the real-time executor (CLOCK_MONOTONIC time)")
        return epoch / 1e9 + self._clock.now_s


class RemoteInput(RemoteComponent):
    """Gives the remote component's ports: samples replayed ``delay_s`` behind the sender."""

    def configure_hook(self) -> bool:
        self._clock = self.resources["clock"]
        self._delay = self.properties.delay_s
        # Per port: its ring, its output, the history (sender's monotonic, received, its
        # time, value), whether to interpolate, the playout's cursor, the samples, shape.
        self._ports = [
            [ring, self.output(spec.name), np.zeros((HISTORY, 3 + n)), spec.dtype == "float64",
             0, 0, spec.shape]
            for ring, spec, n in self._rings(self.outputs, self.name)
        ]  # fmt: skip
        self._offset: float | None = None
        self._target_offset = 0.0
        self.held_cycles = 0
        """Cycles in which nothing was due (the input held its value)."""
        self.longest_hold_s = 0.0
        self._hold_started: float | None = None
        self.replayed_s = -math.inf
        """The sender's executor time of the value written last (read by the node's watcher)."""
        self._first = True
        return True

    def update_hook(self) -> None:
        now = self._monotonic_now_s()
        for entry in self._ports:
            ring, out, history, interpolate, cursor, count, shape = entry
            # New samples straight into the history (one or a few per cycle, no allocation).
            # Received minus sent, both on the wall: the clocks' offset (0 on one host)
            # plus the transport's latency. The smallest seen is the best estimate of the
            # offset; a late loop cycle does not enter it.
            lag = math.inf
            while ring.pop_into(history[count % HISTORY]):
                row = history[count % HISTORY]
                count += 1
                lag = min(lag, row[1] - row[0])
            entry[5] = count
            if lag < math.inf:
                if self._offset is None:
                    self._offset = self._target_offset = lag
                elif lag < self._target_offset:
                    self._target_offset = lag
            if count == 0:
                if self._first:
                    # The processes start together so that a sample is due at the first
                    # cycle: none means the sender is not there. Stop before any motion.
                    raise RuntimeError(
                        f"{self.name}.{out.spec.name}: no sample from the sending process "
                        f"at the loop's first cycle"
                    )
                continue
            tau = now - self._offset - self._delay
            if tau > history[(count - 1) % HISTORY][0]:
                # Nothing due yet: hold (the input is not renewed).
                self.held_cycles += 1
                if self._hold_started is None:
                    self._hold_started = now
                continue
            if self._hold_started is not None:
                self.longest_hold_s = max(self.longest_hold_s, now - self._hold_started)
                self._hold_started = None
            # The newest sample due: walk on from last cycle's (usually one step; tau only
            # moves forward), never back past the history kept.
            oldest = max(count - HISTORY, 0)
            k = max(cursor, oldest)
            stamps = history[:, 0]
            while k + 1 < count and stamps[(k + 1) % HISTORY] <= tau:
                k += 1
            entry[4] = k
            a = history[k % HISTORY]
            if a[0] > tau:
                # Before every sample kept: the sender's first sample (it starts at rest)
                # while waiting for the playout to reach it; otherwise hold.
                if oldest == 0:
                    out.write(a[3:].reshape(shape))
                continue
            self.replayed_s = a[2]
            if not interpolate or k == count - 1:
                out.write(a[3:].reshape(shape))
                continue
            b = history[(k + 1) % HISTORY]
            w = (tau - a[0]) / (b[0] - a[0]) if b[0] > a[0] else 1.0
            out.write((a[3:] + w * (b[3:] - a[3:])).reshape(shape))
        self._first = False
        if self._offset is not None and self._offset > self._target_offset:
            # Follow a smaller transport latency slowly (0.5 % of the clock's rate): a
            # jump would be a step in the reference.
            step = 0.005 * self._clock.period_s
            self._offset = max(self._offset - step, self._target_offset)

    @property
    def offset_s(self) -> float | None:
        """The playout's clock offset (receiver minus sender, with the least latency seen), s."""
        return getattr(self, "_offset", None)

    def longest_hold(self) -> float:
        """The longest time the input held, counting a hold still going on (s)."""
        ongoing = 0.0
        if self._hold_started is not None and self._clock.monotonic_epoch_ns is not None:
            ongoing = self._monotonic_now_s() - self._hold_started
        return max(self.longest_hold_s, ongoing)


class RemoteOutput(RemoteComponent):
    """Sends its inputs' values every cycle (the sidecar publishes them)."""

    def configure_hook(self) -> bool:
        self._clock = self.resources["clock"]
        # Per port: its ring, its input, the row offered (monotonic, time, value).
        source = self.name.removesuffix("__send")
        self._ports = [
            (ring, self.input(spec.name), np.zeros(2 + n))
            for ring, spec, n in self._rings(self.inputs, source)
        ]
        self._seq = 0
        return True

    def update_hook(self) -> None:
        self._seq += 1
        for ring, port, row in self._ports:
            freshness, value = port.read()
            if int(freshness) == 0:
                continue
            row[0] = self._monotonic_now_s()
            row[1] = self._clock.now_s
            row[2:] = np.ravel(value)
            ring.offer(row)


def remote_class(base: type, kind: str, component: str, specs: list[PortSpec]) -> type:
    """``base`` (:class:`RemoteInput` or :class:`RemoteOutput`, ``kind`` ``"input"`` or
    ``"output"``) with the ports ``specs`` of ``component``."""
    attrs: dict[str, Any] = {"__doc__": base.__doc__}
    if kind == "input":
        attrs["outputs"] = tuple(specs)
    else:
        attrs["inputs"] = tuple(
            PortSpec(s.name, s.shape, s.dtype, s.unit, required=True, doc=s.doc) for s in specs
        )
    return type(f"Remote{kind.title()}_{component}", (base,), attrs)
