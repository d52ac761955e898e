"""``OperatorLink``: the operator's console in the loop (its stop, pause and heartbeat; live data).

The console (a browser, a web server, its run process) is outside the loop and
may die at any moment; the loop never waits for it. They meet in shared memory
(:mod:`rehabpm.rt.shm`, the channel of :mod:`rehabpm.console.link`):

- the **command block** (console -> loop): float64 ``COMMAND_FIELDS``
  ``[heartbeat_monotonic_s, paused, stop, stop_requested_monotonic_s, end]``,
  read every cycle without allocation (:class:`OperatorCommands`);
- the **live ring** (loop -> console): one row of ``LIVE_COLUMNS`` every
  ``publish_every`` cycles, dropped (and counted) when the console does not drain it;
- the **events block** (loop -> console): the run's safety events as JSON,
  rewritten when the safety log grows (a fault: allocation is acceptable there).

Outputs, wired by the console's attachment (``console.link.OperatorAttachment``)::

    operator.fault -> safety.operator_fault     OPERATOR_STOP (latched), OPERATOR_LOST
    operator.pause -(delayed)-> reference.pause 1 while paused or ending

- ``OPERATOR_STOP`` (category 1): the console's stop button was pressed (``stop``
  set); latched for the run, as every stop is.
- ``OPERATOR_LOST`` (category 2): the heartbeat is older than ``heartbeat_timeout_s``
  (the console's process died, hung or lost the browser): hold with power on.
  The heartbeat is judged on ``time.monotonic()``, the clock the console's and the
  runner's processes share (``time_base = "simulated"``: on the executor's clock, for
  a console driven from the same lockstep run, as the tests do).

No operator, no motion: the component refuses to start without a heartbeat that is
fresh. It ends the run (the ``request_stop`` resource, the executor's) ``linger_s``
after the safety monitor reached ``STOPPED``, or after ``end`` with the reference at
rest, and ``heartbeat_lost_end_s`` after ``OPERATOR_LOST``.

Per cycle: one read of the command block (a sequence number compared when nothing
changed), the clock, the monitor's mode; plain floats. Every ``publish_every``
cycles one row is filled in place from the bound readers and offered to the ring.
"""

from __future__ import annotations

import json
import math
import time
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from rehabpm.components._common import NO_DATA, POSE_UNIT, joints_port
from rehabpm.components.force_sensing import WRENCH_UNIT
from rehabpm.components.safety_events import FaultCode, SafetyEvent, SafetyLog, SafetyMode
from rehabpm.rt import Component, PortSpec
from rehabpm.rt.shm import SharedBlock, SharedRing
from rehabpm.schema import NonNegative, Positive

__all__ = [
    "COMMAND_BYTES",
    "COMMAND_FIELDS",
    "LIVE_COLUMNS",
    "OperatorCommands",
    "OperatorLink",
    "OperatorLinkProperties",
    "events_payload",
]

COMMAND_FIELDS = ("heartbeat_monotonic_s", "paused", "stop", "stop_requested_monotonic_s", "end")
"""The command block's float64 fields, in order (monotonic seconds, flags as 0.0 / 1.0)."""
COMMAND_BYTES = 8 * len(COMMAND_FIELDS)
HEARTBEAT, PAUSED, STOP, STOP_REQUESTED, END = range(len(COMMAND_FIELDS))

LIVE_COLUMNS = (
    "time_s",
    "monotonic_s",
    "mode",
    "events",
    "paused",
    "phase",
    *(f"q{i}" for i in range(4)),
    *(f"q_ref{i}" for i in range(4)),
    "x",
    "z",
    "pitch",
    "yaw",
    "x_ref",
    "z_ref",
    "pitch_ref",
    "yaw_ref",
    "fx",
    "fy",
    "fz",
    "mx",
    "my",
    "mz",
    "hip",
    "knee",
    "knee_rotation",
    "ankle",
)
"""The live ring's columns: executor time (s), the time base's clock (s), ``SafetyMode``,
the number of safety events, the pause output, the reference's phase, the measured and
reference joints (m), the measured and reference pose ``(x, z, pitch, yaw)`` in ``{f}``
(m, rad), the patient's wrench in ``{f}`` (N, N m), the leg's angles (rad). A value whose
input is not connected is NaN."""

_STOPPED = int(SafetyMode.STOPPED)
_SECTIONS = (
    # (input, first column): each input's values go to consecutive columns from there.
    ("phase", "phase"),
    ("q", "q0"),
    ("q_ref", "q_ref0"),
    ("pose", "x"),
    ("pose_ref", "x_ref"),
    ("wrench_f", "fx"),
    ("leg_angles", "hip"),
)


class OperatorCommands:
    """The loop's side of the command block: its latest value, kept across runs.

    A new :class:`OperatorLink` is made for every exercise of a session; this
    reader belongs to the channel, so that the next one starts from the last
    command seen (a :class:`~rehabpm.rt.shm.SharedBlock` reports only changes).
    """

    __slots__ = ("_scratch", "_scratch_f", "block", "received", "values")

    def __init__(self, block: SharedBlock) -> None:
        self.block = block
        self._scratch = np.zeros(COMMAND_BYTES, dtype=np.uint8)
        self._scratch_f = self._scratch.view(np.float64)
        self.values = np.array([math.nan, 0.0, 0.0, math.nan, 0.0])
        """The latest command, ``COMMAND_FIELDS`` (heartbeat NaN: never received)."""
        self.received = False

    def poll(self) -> bool:
        """Take a new command if the console wrote one (``True``); no allocation.

        A write seen half-done (or one of another size) is left for the next poll: the
        scratch buffer may hold torn bytes then, ``values`` never does.
        """
        if self.block.read_new_into(self._scratch) != COMMAND_BYTES:
            return False
        self.values[:] = self._scratch_f
        self.received = True
        return True

    def as_dict(self) -> dict[str, float | None]:
        """The latest command by field; a time never set (NaN) is ``None`` (JSON)."""
        return {
            name: None if math.isnan(value) else value
            for name, value in zip(COMMAND_FIELDS, self.values.tolist(), strict=True)
        }


def events_payload(events: list[SafetyEvent], wall_offset_ns: int, capacity: int) -> bytes:
    """The events block's JSON: each event's ``to_dict()`` plus ``wall_time_s`` (Unix
    seconds: ``monotonic_ns`` plus ``wall_offset_ns``), at most ``capacity`` bytes (long
    messages are shortened first, then the latest events left out)."""
    items = []
    for event in events:
        item = event.to_dict()
        ns = event.monotonic_ns
        item["wall_time_s"] = None if ns is None else (ns + wall_offset_ns) / 1e9
        items.append(item)
    data = json.dumps(items).encode()
    if len(data) > capacity:
        for item in items:
            item["message"] = item["message"][:200]
        data = json.dumps(items).encode()
    while len(data) > capacity and items:
        items.pop()
        data = json.dumps(items).encode()
    return data


class OperatorLinkProperties(BaseModel):
    """The operator's link (docs/safety.md, "The operator's console", says why)."""

    model_config = ConfigDict(extra="forbid")
    publish_every: int = Field(20, ge=1)
    """Cycles between two live rows (20: 50 Hz at 1 kHz, above the console's 20 Hz views)."""
    heartbeat_timeout_s: Positive = 0.5
    """A heartbeat older than this: ``OPERATOR_LOST`` (the console beats at 10 Hz)."""
    linger_s: NonNegative = 0.3
    """Time the run goes on after ``STOPPED`` (or after ``end`` with the reference at rest)
    before it ends: the last rows and events reach the recording and the console."""
    heartbeat_lost_end_s: NonNegative = 1.0
    """Time the run holds after ``OPERATOR_LOST`` before it ends (brakes on at the end)."""
    time_base: Literal["monotonic", "simulated"] = "monotonic"
    """The clock of the heartbeat and the stop's request time: ``time.monotonic()`` (a
    console in another process), or the executor's clock (a console simulated in the
    same lockstep run)."""


def _input(name: str, shape: int, unit: str, doc: str) -> PortSpec:
    return PortSpec(name, (shape,), "float64", unit, required=False, doc=doc)


class OperatorLink(Component):
    """The console's commands in, its live rows and events out (module docstring)."""

    inputs = (
        joints_port("q", "m", "measured joints (encoders.q)", required=False),
        joints_port("q_ref", "m", "reference joints (ik.q_ref)", required=False),
        _input("pose", 4, POSE_UNIT, "measured pose in {f} (pose.pose)"),
        _input("pose_ref", 4, POSE_UNIT, "reference pose in {f} (admittance.pose_ref)"),
        _input("wrench_f", 6, WRENCH_UNIT, "the patient's wrench in {f} (force.wrench_f)"),
        _input("leg_angles", 4, "rad", "hip, knee, knee rotation, ankle"),
        _input("phase", 1, "", "the exercise reference's phase s"),
        PortSpec(
            "mode", (1,), "int64", "", required=False, doc="SafetyMode (safety.mode, delayed)"
        ),
    )
    outputs = (
        PortSpec("fault", (1,), doc="a FaultCode for SafetyMonitor.operator_fault, 0: none"),
        PortSpec("pause", (1,), doc="1: the reference brakes to rest and waits (paused, ending)"),
    )
    Properties = OperatorLinkProperties
    requires = (
        "clock",
        "safety_log",
        "operator_commands",
        "operator_live",
        "operator_events",
        "request_stop",
    )

    def configure_hook(self) -> bool:
        self._clock = self.resources["clock"]
        self._log: SafetyLog = self.resources["safety_log"]
        self._commands: OperatorCommands = self.resources["operator_commands"]
        self._live: SharedRing = self.resources["operator_live"]
        self._events: SharedBlock = self.resources["operator_events"]
        self._request_stop = self.resources["request_stop"]
        if self._live.width != len(LIVE_COLUMNS):
            self.error_reason = (
                f"operator_live has {self._live.width} columns, LIVE_COLUMNS {len(LIVE_COLUMNS)}"
            )
            return False
        self._poll = self._commands.poll
        self._values = self._commands.values
        self._offer = self._live.offer
        simulated = self.properties.time_base == "simulated"
        self._now = self._simulated_now if simulated else time.monotonic
        # The row, filled in place; unconnected inputs stay NaN.
        self._row = np.full(len(LIVE_COLUMNS), math.nan)
        self._sections = []
        for name, first in _SECTIONS:
            port = self.input(name)
            if port.connection is not None:
                start = LIVE_COLUMNS.index(first)
                view = self._row[start : start + port.spec.shape[0]]
                self._sections.append((port.reader(), view))
        self._read_phase = self.input("phase").reader()
        mode = self.input("mode")
        self._read_mode = mode.reader() if mode.connection is not None else None
        self._out_fault = self.output("fault")
        self._out_pause = self.output("pause")
        self._capacity = self._events.spec()["capacity"]
        return True

    def _simulated_now(self) -> float:
        return self._clock.now_s

    def start_hook(self) -> bool:
        p = self.properties
        self._poll()
        hb = float(self._values[HEARTBEAT])
        if not self._commands.received or not math.isfinite(hb):
            self.error_reason = (
                "no heartbeat from the operator's console (its command block was never "
                "written): no operator, no motion"
            )
            return False
        age = self._now() - hb
        if not age <= p.heartbeat_timeout_s:
            self.error_reason = (
                f"the operator's heartbeat is {age:.3f} s old (limit "
                f"{p.heartbeat_timeout_s} s): no operator, no motion"
            )
            return False
        self._wall_offset_ns = time.time_ns() - time.monotonic_ns()
        self.fault_messages: dict[FaultCode, str] = {}
        self._pending: list[FaultCode] = []
        self._raised: set[FaultCode] = set()
        self._fault_value = 0.0
        self._lost_at: float | None = None
        self._stopped_at: float | None = None
        self._rest_since: float | None = None
        self._phase_prev = math.nan
        self._ending = False
        self._countdown = 0
        self._events_written = 0
        self.published = 0
        self.dropped = 0
        self._take_command()
        self._out_fault.write([0.0])
        self._events.write(b"[]")
        return True

    # -- the cycle ----------------------------------------------------------------- #

    def _take_command(self) -> None:
        hb, paused, stop, stop_t, end = self._values.tolist()
        self._hb = hb
        self._end = end > 0.5
        pause = 1.0 if paused > 0.5 or self._end else 0.0
        self._pause_value = pause
        self._out_pause.write([pause])
        if stop > 0.5 and FaultCode.OPERATOR_STOP not in self._raised:
            now = self._now()
            self._raise(
                FaultCode.OPERATOR_STOP,
                f"the console's stop (category 1), requested at {stop_t:.6f} s "
                f"({self.properties.time_base} clock), seen {(now - stop_t) * 1e3:.1f} ms later",
            )

    def _raise(self, code: FaultCode, message: str) -> None:
        self._raised.add(code)
        self.fault_messages[code] = message
        self._pending.append(code)

    def update_hook(self) -> None:
        p = self.properties
        if self._poll():
            self._take_command()
        now = self._now()
        t = self._clock.now_s
        # `not age <= timeout`: a NaN heartbeat is a lost one too.
        if self._lost_at is None and not now - self._hb <= p.heartbeat_timeout_s:
            self._lost_at = t
            self._raise(
                FaultCode.OPERATOR_LOST,
                f"no heartbeat from the operator's console for {now - self._hb:.3f} s "
                f"(limit {p.heartbeat_timeout_s} s)",
            )
        if self._pending:
            self._fault_value = float(self._pending.pop(0))
            self._out_fault.write([self._fault_value])
        n_events = len(self._log.events)
        if n_events != self._events_written:
            self._write_events()
        mode = -1
        if self._read_mode is not None:
            fm, value = self._read_mode()
            if fm is not NO_DATA:
                mode = int(value[0])
        if not self._ending:
            self._judge_end(mode, t, p)
        countdown = self._countdown - 1
        if countdown <= 0:
            countdown = p.publish_every
            self._publish(t, now, mode, n_events)
        self._countdown = countdown

    def _judge_end(self, mode: int, t: float, p: OperatorLinkProperties) -> None:
        if self._stopped_at is None and mode == _STOPPED:
            self._stopped_at = t
        linger = p.linger_s - 1e-9
        if self._end:
            _, value = self._read_phase()
            s = float(value[0])
            if s != self._phase_prev:
                self._rest_since = None
            elif self._rest_since is None:
                self._rest_since = t
            self._phase_prev = s
        if (
            (self._stopped_at is not None and t - self._stopped_at >= linger)
            or (self._lost_at is not None and t - self._lost_at >= p.heartbeat_lost_end_s - 1e-9)
            or (self._end and self._rest_since is not None and t - self._rest_since >= linger)
        ):
            self._ending = True
            self._request_stop()

    def _publish(self, t: float, now: float, mode: int, n_events: int) -> None:
        row = self._row
        row[0] = t
        row[1] = now
        row[2] = mode if mode >= 0 else math.nan
        row[3] = n_events
        row[4] = self._pause_value
        for read, view in self._sections:
            _, value = read()
            view[...] = value
        if self._offer(row):
            self.published += 1
        else:
            self.dropped += 1

    def _write_events(self) -> None:
        events = self._log.events
        self._events_written = len(events)
        self._events.write(events_payload(events, self._wall_offset_ns, self._capacity))

    def stop_hook(self) -> None:
        # The last cycle's events (the monitor runs after this component).
        if hasattr(self, "_events_written") and len(self._log.events) != self._events_written:
            self._write_events()

    @property
    def report(self) -> dict:
        """Rows published and dropped, the last command seen, the faults raised. Also when
        the run failed before this component was configured (the report is read while that
        failure is handled: it must not hide it)."""
        commands = getattr(self, "_commands", None)
        return {
            "rows_published": getattr(self, "published", 0),
            "rows_dropped": getattr(self, "dropped", 0),
            "last_command": None if commands is None else commands.as_dict(),
            "faults": sorted(code.name for code in getattr(self, "_raised", ())),
        }
