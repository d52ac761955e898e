"""``Recorder``: samples the loop's signals every cycle into a bounded hand-off.

Each cycle it packs one row (the executor's time, the connected signals, the
twin's truth when a ``truth`` resource is given) and offers it to a bounded
ring. Writing the rows to a file (:mod:`rehabpm.recording.writer`) happens
in another process (a shared-memory :class:`~rehabpm.rt.shm.SharedRing`; the
safety events go along through a ``recording_events`` resource) or on
another thread (a :class:`~rehabpm.rt.handoff.SnapshotRing`).

A real-time loop never waits on recording: a full ring drops the row and
counts it. A lockstep run, where waiting costs only wall time, says so with
the resource ``recording_may_wait``: there the recorder waits for room
instead, so that no row is lost. It keeps count of the room it last saw, so
it looks at the ring's counters only when that is used up.

Row layout (``COLUMNS``): ``time_s``, then four values each of ``q`` (m,
measured), ``v`` (m/s, estimated), ``q_ref`` (m), ``u`` (V), ``pose_ref``
(x, z, pitch, yaw), then the truth ``q_true``, ``q_dot_true``,
``current_true`` (NaN when there is no truth resource).
"""

from __future__ import annotations

import time

import numpy as np

from rehabpm.components._common import joints_port, pose_port
from rehabpm.rt import Component, ConnectionSpec, DeploymentError

SIGNALS = ("q", "v", "q_ref", "u", "pose_ref")
TRUTH = ("q_true", "q_dot_true", "current_true")
COLUMNS = ("time_s", *SIGNALS, *TRUTH)
"""Each name after ``time_s`` is four columns."""
WIDTH = 1 + 4 * (len(SIGNALS) + len(TRUTH))
WAIT_POLL_S = 0.001
"""How often a recorder that may wait looks again for room in a full ring, s."""


def wiring(deployment, sink: str, why: str = "[recording]"):
    """Connections from the outputs ``deployment``'s ``[recording]`` names to ``sink``'s inputs.

    Raises:
        DeploymentError: ``[recording]`` does not map each of :data:`SIGNALS` to an output.
    """
    spec = deployment.extra.get("recording")
    if not isinstance(spec, dict) or set(spec) != set(SIGNALS):
        raise DeploymentError(
            f"{deployment.source}: {why}: [recording] must map each of {list(SIGNALS)} to an "
            f"output 'component.port' (got {spec!r})"
        )
    return [ConnectionSpec(source, f"{sink}.{signal}") for signal, source in spec.items()]


def column(name: str) -> slice:
    """Columns of ``name`` in a row (``time_s`` is column 0)."""
    if name == "time_s":
        return slice(0, 1)
    index = COLUMNS.index(name) - 1
    return slice(1 + 4 * index, 5 + 4 * index)


class Recorder(Component):
    inputs = (
        joints_port("q", "m"),
        joints_port("v", "m/s"),
        joints_port("q_ref", "m"),
        joints_port("u", "V"),
        pose_port("pose_ref"),
    )
    requires = ("clock", "recording_ring")
    ring_resource = "recording_ring"
    with_truth = True
    """Record the truth; read the writer's health, forward the events, wait if allowed."""

    def configure_hook(self) -> bool:
        self._ring = self.resources[self.ring_resource]
        if self._ring.width != WIDTH:
            self.error_reason = f"recording ring is {self._ring.width} wide, rows are {WIDTH}"
            return False
        self._truth = self.resources.get("truth") if self.with_truth else None
        self._health = self.resources.get("recording_health") if self.with_truth else None
        # A recorder in another process gets the safety events through shared memory.
        events = self.resources.get("recording_events") if self.with_truth else None
        self._forward_events = events.forward if events is not None else None
        self._may_wait = self.with_truth and bool(self.resources.get("recording_may_wait"))
        self._room = 0  # rows the ring surely takes (known when it was last looked at)
        self._clock = self.resources["clock"]
        self._row = np.full(WIDTH, np.nan)
        self._time = np.zeros(1)
        self._truth_row = np.full(12, np.nan)
        self._reads = tuple(self.input(name).reader() for name in SIGNALS)
        return True

    def update_hook(self) -> None:
        if self._health is not None:
            failure = self._health()
            if failure is not None:
                # The run's record is lost from here on: stop the run (fault handling).
                raise RuntimeError(f"recording failed: {failure}")
        if self._forward_events is not None:
            self._forward_events()
        self._time[0] = self._clock.now_s
        if self._truth is not None:
            self._truth(self._truth_row)
        # One numpy call fills the row (in the order of COLUMNS), not one per signal.
        q, v, q_ref, u, pose_ref = self._reads
        np.concatenate(
            (self._time, q()[1], v()[1], q_ref()[1], u()[1], pose_ref()[1], self._truth_row),
            out=self._row,
        )
        if self._may_wait:
            if self._room == 0:
                self._room = self._wait_for_room()
            self._room -= 1
        self._ring.offer(self._row)

    def _wait_for_room(self) -> int:
        """Free slots of the ring, once there is one (lockstep only: this waits).

        Only this process offers, so the room seen stays until it is used.
        """
        ring = self._ring
        while (free := ring.capacity - ring.pending) == 0:
            if self._health is not None and (failure := self._health()) is not None:
                raise RuntimeError(f"recording failed: {failure}")
            time.sleep(WAIT_POLL_S)
        return free

    @property
    def dropped(self) -> int:
        return self._ring.dropped


class Tap(Recorder):
    """The same row as the recorder, for a bridge (``resources["bridge_ring"]``), without
    truth; it never waits (a bridge's full ring drops)."""

    requires = ("clock", "bridge_ring")
    ring_resource = "bridge_ring"
    with_truth = False
