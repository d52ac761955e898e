"""The console's link to a running session: a shared-memory channel and the run's attachment.

The console (web server, browser) and the session's runner (the control loop) are
two processes; the console never blocks the loop and the loop never waits for the
console. They meet in four shared-memory parts (:mod:`rehabpm.rt.shm`), created
by the **runner** (:meth:`OperatorChannel.create`, which owns and unlinks them) and
attached by the console from :attr:`OperatorChannel.spec` (a JSON-able dict):

===========  =====================  =====================================================
part         direction              content
===========  =====================  =====================================================
commands     console -> loop        float64 ``COMMAND_FIELDS``: heartbeat, paused, stop,
                                    the stop's request time, end (one block, seqlock)
live         loop -> console        rows of ``LIVE_COLUMNS``, one every ``publish_every``
                                    cycles (a bounded ring; a full ring drops, counted)
events       loop -> console        JSON list of the exercise's safety events so far
status       runner -> console      JSON dict the runner writes between exercises
===========  =====================  =====================================================

Console side: :meth:`~OperatorChannel.heartbeat`, :meth:`~OperatorChannel.pause`,
:meth:`~OperatorChannel.stop`, :meth:`~OperatorChannel.end`,
:meth:`~OperatorChannel.read_live`, :meth:`~OperatorChannel.read_events`,
:meth:`~OperatorChannel.read_status`, :meth:`~OperatorChannel.runner_alive`. One process
writes the commands (its methods are thread-safe within it); one reader drains the live
ring (fan the rows out from there).

Runner side: :meth:`~OperatorChannel.create`, :meth:`~OperatorChannel.write_status`,
:meth:`~OperatorChannel.attachment` (a new :class:`OperatorAttachment` per exercise run),
:meth:`~OperatorChannel.close`. The loop's component is
:class:`~rehabpm.components.operator.OperatorLink` (docs/safety.md, "The operator's
console").
"""

from __future__ import annotations

import json
import math
import os
import threading
import time
from collections.abc import Mapping
from dataclasses import replace
from multiprocessing import shared_memory
from typing import Any

import numpy as np

from rehabpm.components.operator import (
    COMMAND_BYTES,
    COMMAND_FIELDS,
    END,
    HEARTBEAT,
    LIVE_COLUMNS,
    PAUSED,
    STOP,
    STOP_REQUESTED,
    OperatorCommands,
    OperatorLink,
)
from rehabpm.rt import ConnectionSpec
from rehabpm.rt.shm import SharedBlock, SharedRing, new_name
from rehabpm.rt.sidecar import process_alive

__all__ = [
    "COMMAND_FIELDS",
    "CONNECTIONS",
    "LIVE_COLUMNS",
    "OperatorAttachment",
    "OperatorChannel",
]

SPEC_VERSION = 1

CONNECTIONS = (
    ConnectionSpec("encoders.q", "{name}.q"),
    ConnectionSpec("ik.q_ref", "{name}.q_ref"),
    ConnectionSpec("pose.pose", "{name}.pose"),
    ConnectionSpec("admittance.pose_ref", "{name}.pose_ref"),
    ConnectionSpec("force.wrench_f", "{name}.wrench_f"),
    ConnectionSpec("patient_safety.leg_angles", "{name}.leg_angles"),
    ConnectionSpec("reference.phase", "{name}.phase"),
    # The link runs before the monitor (its fault acts in the same cycle), after the
    # reference (its phase is live): the mode and the pause reach back one cycle.
    ConnectionSpec("safety.mode", "{name}.mode", delayed=True),
    ConnectionSpec("{name}.fault", "safety.operator_fault"),
    ConnectionSpec("{name}.pause", "reference.pause", delayed=True),
)
"""The link's wiring into ``deployments/interaction.toml`` (``{name}``: the component's)."""


class OperatorChannel:
    """The four shared-memory parts between a session's runner and its console.

    Make it with :meth:`create` (the runner) or :meth:`attach` (the console); the
    runner's :meth:`close` unlinks the segments, the console's only unmaps them.
    """

    def __init__(
        self,
        commands: SharedBlock,
        live: SharedRing,
        events: SharedBlock,
        status: SharedBlock,
        *,
        owner: bool,
        runner_pid: int,
    ) -> None:
        self._commands = commands
        self._live = live
        self._events = events
        self._status = status
        self.owner = owner
        self.runner_pid = runner_pid
        self._lock = threading.Lock()
        self._command = np.array([math.nan, 0.0, 0.0, math.nan, 0.0])
        if not owner:
            # A console attaching again (it restarted): go on from what was commanded,
            # so that its first heartbeat does not clear a pause or an end.
            data = commands.read_new()
            if data is not None and len(data) == COMMAND_BYTES:
                self._command[:] = np.frombuffer(data, dtype=np.float64)
        self._loop_commands = OperatorCommands(commands) if owner else None
        self._closed = False

    # -- making and attaching ------------------------------------------------------------

    @classmethod
    def create(
        cls,
        *,
        live_rows: int = 1024,
        events_bytes: int = 1 << 16,
        status_bytes: int = 1 << 16,
    ) -> OperatorChannel:
        """The runner's channel: new segments in ``/dev/shm``, owned (and unlinked) by it.

        ``live_rows``: the live ring's capacity (1024: 20 s at 50 Hz before a console
        that stopped draining loses rows); ``events_bytes``, ``status_bytes``: the JSON
        blocks' capacities.

        Raises:
            ValueError: a capacity below 1.
        """
        for name, value in (("live_rows", live_rows), ("events_bytes", events_bytes),
                            ("status_bytes", status_bytes)):  # fmt: skip
            if not (isinstance(value, int) and value >= 1):
                raise ValueError(f"OperatorChannel.create: {name} must be >= 1, got {value!r}")
        made: list[Any] = []
        try:
            made.append(SharedBlock(new_name("opcmd"), COMMAND_BYTES, create=True))
            made.append(SharedRing(new_name("oplive"), live_rows, len(LIVE_COLUMNS), create=True))
            made.append(SharedBlock(new_name("opevents"), events_bytes, create=True))
            made.append(SharedBlock(new_name("opstatus"), status_bytes, create=True))
        except BaseException:
            for part in made:
                part.close()
            raise
        return cls(*made, owner=True, runner_pid=os.getpid())

    @property
    def spec(self) -> dict:
        """What the console needs to :meth:`attach` (JSON-able)."""
        return {
            "version": SPEC_VERSION,
            "runner_pid": self.runner_pid,
            "columns": list(LIVE_COLUMNS),
            "commands": self._commands.spec(),
            "live": self._live.spec(),
            "events": self._events.spec(),
            "status": self._status.spec(),
        }

    @classmethod
    def attach(cls, spec: Mapping[str, Any]) -> OperatorChannel:
        """The console's view of a runner's channel.

        Raises:
            ValueError: ``spec`` is not a channel's (a missing part, another version or
                other live columns), naming what differs.
            FileNotFoundError: the segments are gone (the runner closed them or died).
        """
        if not isinstance(spec, Mapping):
            raise ValueError(f"operator channel spec: expected a mapping, got {type(spec)}")
        missing = [k for k in ("version", "runner_pid", "columns", "commands", "live",
                               "events", "status") if k not in spec]  # fmt: skip
        if missing:
            raise ValueError(f"operator channel spec: missing {missing}")
        if spec["version"] != SPEC_VERSION:
            raise ValueError(
                f"operator channel spec: version {spec['version']!r}, this console reads "
                f"{SPEC_VERSION}"
            )
        if list(spec["columns"]) != list(LIVE_COLUMNS):
            raise ValueError("operator channel spec: columns differ from LIVE_COLUMNS")
        if spec["commands"].get("capacity") != COMMAND_BYTES:
            raise ValueError(
                f"operator channel spec: commands.capacity must be {COMMAND_BYTES} bytes"
            )
        made: list[Any] = []
        try:
            made.append(SharedBlock.attach(spec["commands"]))
            made.append(SharedRing.attach(spec["live"]))
            made.append(SharedBlock.attach(spec["events"]))
            made.append(SharedBlock.attach(spec["status"]))
        except BaseException:
            for part in made:
                part.close()
            raise
        return cls(*made, owner=False, runner_pid=int(spec["runner_pid"]))

    @staticmethod
    def remove_segments(spec: Mapping[str, Any]) -> list[str]:
        """Unlink the segments of a channel whose runner died (it could not close them);
        returns the names removed.

        Raises:
            RuntimeError: the runner (``spec["runner_pid"]``) is still alive: it owns them.
        """
        pid = int(spec["runner_pid"])
        if process_alive(pid):
            raise RuntimeError(f"operator channel: runner {pid} is alive and owns its segments")
        removed = []
        for part in ("commands", "live", "events", "status"):
            name = spec[part]["name"]
            try:
                segment = shared_memory.SharedMemory(name=name)
            except FileNotFoundError:
                continue
            segment.close()
            segment.unlink()
            removed.append(name)
        return removed

    @property
    def segment_names(self) -> tuple[str, ...]:
        """The segments' names (``/dev/shm/<name>``)."""
        return (self._commands.name, self._live.name, self._events.name, self._status.name)

    # -- console side -----------------------------------------------------------------------

    def _send(self, index: int | None = None, value: float = 0.0, *, heartbeat: bool = False):
        with self._lock:
            if index is not None:
                self._command[index] = value
            if heartbeat:
                self._command[HEARTBEAT] = time.monotonic()
            self._commands.write(self._command)

    def heartbeat(self, at_s: float | None = None) -> None:
        """The operator is there: stamp the heartbeat with ``time.monotonic()`` (or ``at_s``,
        seconds on the link's clock: the executor's for a ``simulated`` time base).

        Send it at 10 Hz or faster: the loop holds (``OPERATOR_LOST``) when it is older
        than ``heartbeat_timeout_s`` (0.5 s), and refuses to start without a fresh one.
        """
        if at_s is None:
            self._send(heartbeat=True)
        else:
            self._send(HEARTBEAT, float(at_s))

    def pause(self, flag: bool) -> None:
        """``True``: the exercise reference brakes to rest and waits (timers frozen);
        ``False``: it goes on. No safety event; the operator's pause lasts until changed."""
        self._send(PAUSED, 1.0 if flag else 0.0)

    def stop(self, at_s: float | None = None) -> float:
        """The stop button (category 1, latched for the session: ``OPERATOR_STOP``).

        Returns the time of the request (``time.monotonic()`` s, or ``at_s``), which the
        event's message and the latency measurements compare against.
        """
        requested = time.monotonic() if at_s is None else float(at_s)
        with self._lock:
            self._command[STOP_REQUESTED] = requested
            self._command[STOP] = 1.0
            self._commands.write(self._command)
        return requested

    def end(self) -> None:
        """End the exercise and the session gracefully: the reference brakes to rest,
        then the run ends (``linger_s`` later). No safety event."""
        self._send(END, 1.0)

    def read_live(self, max_rows: int | None = None) -> np.ndarray:
        """The live rows published since the last call, ``(rows, len(LIVE_COLUMNS))``,
        oldest first (up to ``max_rows``). Never blocks."""
        return self._live.drain(max_rows)

    def read_events(self) -> list[dict] | None:
        """The current exercise's safety events (each ``SafetyEvent.to_dict()`` plus
        ``wall_time_s``, Unix seconds) if they changed since the last call, else ``None``.
        The list restarts empty at each exercise's start."""
        data = self._events.read_new()
        return None if data is None else json.loads(data)

    def read_status(self) -> dict | None:
        """The runner's status if it changed since the last call, else ``None``."""
        data = self._status.read_new()
        return None if data is None else json.loads(data)

    def runner_alive(self, pid: int | None = None) -> bool:
        """Whether the runner's process (``pid``, default the channel's) still exists."""
        return process_alive(self.runner_pid if pid is None else int(pid))

    @property
    def live_dropped(self) -> int:
        """Rows the loop could not publish because the ring was full (the console fell
        behind)."""
        return self._live.dropped

    # -- runner side ------------------------------------------------------------------------

    def write_status(self, status: Mapping[str, Any]) -> None:
        """Write the runner's status (JSON), e.g. ``{"state": "running", "session_id": 3,
        "exercise_index": 0, "exercise": ..., "mode": ..., "plan": {...}}``.

        Raises:
            ValueError: not JSON-able, or larger than the status block.
        """
        try:
            data = json.dumps(dict(status)).encode()
        except (TypeError, ValueError) as exc:
            raise ValueError(f"operator channel status: not JSON-able: {exc}") from None
        capacity = self._status.spec()["capacity"]
        if len(data) > capacity:
            raise ValueError(f"operator channel status: {len(data)} bytes > the block's {capacity}")
        self._status.write(data)

    def command(self) -> dict[str, float | None]:
        """The runner's view of the latest command (``COMMAND_FIELDS``; a time never
        set is ``None``). Between runs only: during a run the loop polls the same reader
        (read the attachment's report or the live rows instead)."""
        commands = self._runner_commands()
        commands.poll()
        return commands.as_dict()

    def heartbeat_age_s(self) -> float:
        """Seconds since the console's last heartbeat (``time.monotonic()``); inf: none.
        Between runs only, as :meth:`command`."""
        hb = self.command()["heartbeat_monotonic_s"]
        return math.inf if hb is None else time.monotonic() - hb

    def wait_for_operator(self, timeout_s: float, *, fresh_s: float = 0.5) -> bool:
        """Wait up to ``timeout_s`` for a heartbeat younger than ``fresh_s``; whether one
        came (the loop refuses to start without it). Between runs only, as :meth:`command`."""
        deadline = time.monotonic() + timeout_s
        while True:
            if self.heartbeat_age_s() <= fresh_s:
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.01)

    def attachment(
        self, *, name: str = "operator", properties: Mapping[str, Any] | None = None
    ) -> OperatorAttachment:
        """A new attachment for one exercise run (``run_exercise(..., attachments=[...])``);
        ``properties``: the :class:`~rehabpm.components.operator.OperatorLink`'s."""
        return OperatorAttachment(self, name=name, properties=properties)

    def _runner_commands(self) -> OperatorCommands:
        if self._loop_commands is None:
            raise RuntimeError("operator channel: the loop's side is the runner's (create())")
        return self._loop_commands

    def loop_resources(self) -> dict[str, Any]:
        """The parts the loop's component uses (without ``request_stop``)."""
        return {
            "operator_commands": self._runner_commands(),
            "operator_live": self._live,
            "operator_events": self._events,
        }

    def close(self) -> None:
        """Unmap the parts; the runner's channel also removes the segments. Twice: nothing."""
        if self._closed:
            return
        self._closed = True
        for part in (self._commands, self._live, self._events, self._status):
            part.close()

    def __enter__(self) -> OperatorChannel:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class OperatorAttachment:
    """The operator link in one run (:class:`rehabpm.run.Attachment`): the component, its
    connections into the interaction deployment, the channel's parts as resources and
    ``request_stop`` (the executor's, bound at :meth:`start`)."""

    def __init__(
        self,
        channel: OperatorChannel,
        *,
        name: str = "operator",
        properties: Mapping[str, Any] | None = None,
    ) -> None:
        self.name = name
        self.channel = channel
        self.component = OperatorLink(name, dict(properties or {}))
        self.connections = [
            replace(c, source=c.source.format(name=name), target=c.target.format(name=name))
            for c in CONNECTIONS
        ]
        self._executor = None
        self._stop_asked = False

    def extras(self):
        return [self.component], list(self.connections)

    def resources(self) -> dict[str, Any]:
        return {
            **self.channel.loop_resources(),
            "operator_link": self.component,
            "request_stop": self.request_stop,
        }

    def request_stop(self) -> None:
        """End the run after this cycle (the component calls it; the executor's own)."""
        self._stop_asked = True
        if self._executor is not None:
            self._executor.request_stop()

    def start(self, executor) -> None:
        self._executor = executor

    def stop(self) -> dict:
        """Rows published and dropped, the last command seen, the faults raised, whether
        the link ended the run."""
        return {**self.component.report, "ended_run": self._stop_asked}

    def close(self) -> None:
        """Nothing: the channel is the runner's, across the session's runs."""
