"""The run's side of a group's transport: start with the other groups, end with them.

:class:`DistributedTransport` is an attachment of one group's run
(``rehabpm node DEPLOYMENT --group NAME``). It creates the shared memory its
remote ports (:mod:`rehabpm.distributed.remote`) and its DDS sidecar
(:mod:`rehabpm.distributed.sidecar`, ``python -m rehabpm.distributed.sidecar``)
meet in, starts the sidecar, and times the loop's start:

- a sending group starts once every group that receives its outputs is
  connected, ``start_lead_s`` ahead, at an instant it announces (wall clock);
- a receiving group starts when every remote input has its first sample: its
  senders' announced start, plus ``input_delay_s`` and a margin.

A group whose sender ends normally announces it; the receiver then stops
normally too (brakes on) rather than by the stale-input protective stop.
"""

from __future__ import annotations

import json
import math
import threading
import time
from typing import Any

import numpy as np

from rehabpm.distributed.plan import GroupPlan, topic_of
from rehabpm.distributed.remote import RemoteInput
from rehabpm.ros2.dds import NetworkOptions
from rehabpm.rt.realtime import helper_setup
from rehabpm.rt.shm import SharedBlock, SharedRing, new_name
from rehabpm.rt.sidecar import Sidecar, SidecarError

__all__ = [
    "CLOSED",
    "MATCHED",
    "READY",
    "START_MARGIN_S",
    "UPSTREAM_FINISHED",
    "DistributedTransport",
]

READY, CLOSED, UPSTREAM_FINISHED, MATCHED = 1, 0, 2, 3
"""Flag bits of a group's control ring."""
START_MARGIN_S = 0.02
"""A receiver's first cycle comes this long after its senders' samples are due."""


class DistributedTransport:
    """Attach one group's run to the others (``run_deployment(attachments=[...])``)."""

    name = "distributed"

    def __init__(
        self,
        plan: GroupPlan,
        group: str,
        network: NetworkOptions | None = None,
        *,
        ends_at_s: float | None = None,
        session: str = "",
    ) -> None:
        if session and not all(ch.isalnum() or ch == "_" for ch in session):
            raise ValueError(f"session {session!r}: letters, digits and '_' only")
        self.session = session
        self.plan = plan
        self.group = group
        self.network = network or NetworkOptions()
        self.network.resolved_domain()
        self.rings: dict[str, SharedRing] = {}
        self.inputs = plan.inputs_of(group)
        self.outputs = plan.outputs_of(group)
        for r in (*self.inputs, *self.outputs):
            # Sent: [monotonic, time, value]; received: [monotonic, received, time, value].
            width = (3 if r in self.inputs else 2) + int(np.prod(r.spec.shape))
            self.rings[r.key] = SharedRing(new_name("port"), 4096, width, create=True)
        self.control = SharedRing(new_name("ctl"), 1, 1, create=True)
        self.report_block = SharedBlock(new_name("rep"), 1 << 14, create=True)
        self.upstream_ends = SharedBlock(new_name("end"), 1 << 12, create=True)
        self.announce = SharedBlock(new_name("ann"), 1 << 10, create=True)
        self.ends_at_s = ends_at_s
        self._sidecar = Sidecar("rehabpm.distributed.sidecar", f"group {group!r}'s DDS sidecar")
        self._stop = threading.Event()
        self._watch: threading.Thread | None = None
        self.startup: dict[str, Any] = {}

    def extras(self):
        return [], []

    def resources(self) -> dict:
        return {"remote_rings": self.rings}

    def start(self, executor) -> None:
        self.executor = executor
        spec = self.plan.spec
        config = {
            "deployment": self.plan.deployment.name,
            "group": self.group,
            "network": self.network.to_dict(),
            "inputs": [
                {
                    "topic": topic_of(self.plan.deployment.name, r, self.session),
                    "ring": self.rings[r.key].spec(),
                    "sender": r.sender,
                }
                for r in self.inputs
            ],
            "outputs": [
                {
                    "topic": topic_of(self.plan.deployment.name, r, self.session),
                    "ring": self.rings[r.key].spec(),
                }
                for r in self.outputs
            ],
            "control": self.control.spec(),
            "report": self.report_block.spec(),
            "upstream": sorted({r.sender for r in self.inputs}),
            "upstream_ends": self.upstream_ends.spec(),
            "announce": self.announce.spec(),
            "ends_at_s": self.ends_at_s,
            "session": self.session,
            "priority": spec.transport_priority,
            "loop_cpu": getattr(executor, "cpu", None),
        }
        self._sidecar.start(config)
        t0 = time.monotonic()
        deadline = t0 + spec.startup_timeout_s
        self._wait(lambda: self.control.flag(READY), deadline, "its DDS sidecar to start")
        if self.outputs:
            self._wait(
                lambda: self.control.flag(MATCHED),
                deadline,
                "the groups that receive its outputs (start them)",
            )
        # When to start: after every sender (their announced first deadline + the playout
        # delay + a margin), or, for a group that only sends, a little ahead of now.
        announced: dict = {}
        if self.inputs:
            senders = {r.sender for r in self.inputs}

            def all_announced() -> bool:
                raw = self.upstream_ends.read_new()
                if raw is not None:
                    announced.update(json.loads(raw))
                return senders <= {g for g, a in announced.items() if "start_at_wall_ns" in a}

            self._wait(all_announced, deadline, f"groups {sorted(senders)} to announce a start")
            # Announced on the wall clock (NTP-synchronised across hosts), started on this
            # host's CLOCK_MONOTONIC: the same instant, converted here.
            wall_minus_mono = time.time_ns() - time.monotonic_ns()
            start_at = max(announced[g]["start_at_wall_ns"] for g in senders) - wall_minus_mono
            start_at += round((spec.input_delay_s + START_MARGIN_S) * 1e9)
        else:
            start_at = time.monotonic_ns() + round(spec.start_lead_s * 1e9)
        self.start_at_ns = start_at
        executor.start_at_ns = start_at
        self.announce.write(
            json.dumps(
                {
                    "start_at_wall_ns": start_at + time.time_ns() - time.monotonic_ns(),
                    "ends_at_s": self.ends_at_s,
                }
            ).encode()
        )
        self._announced = announced
        # The loop prepares (components, real-time setup) while the senders count down to
        # their start; its first cycle comes after their first sample is due, and a remote
        # input that has none then stops the run before any motion (RemoteInput).
        self.startup = {"waited_s": time.monotonic() - t0,
                        "starts_in_s": (start_at - time.monotonic_ns()) / 1e9}  # fmt: skip
        self._watch = threading.Thread(
            target=self._watch_upstream, name="rehabpm-node", daemon=True
        )
        self._watch.start()

    def _wait(self, condition, deadline: float, what: str) -> None:
        try:
            self._sidecar.wait_for(condition, deadline, what)
        except SidecarError as exc:
            self._close_rings()
            raise RuntimeError(f"group {self.group!r}: {exc}") from None

    def _watch_upstream(self) -> None:
        # A sender that ends normally: end normally too (not a stale-input stop), once
        # the last sample it announced has been replayed, or when it says it finished.
        # A helper of the loop (rt.realtime.helper_setup: it takes the GIL every 5 ms).
        helper_setup(self.executor.priority, self.executor.cpu).apply_scheduling()
        proxies = [c for c in self.executor.graph.order if isinstance(c, RemoteInput)]
        last = self.executor.period_s * 1.5
        announced = dict(getattr(self, "_announced", {}))
        while not self._stop.wait(0.005):
            raw = self.upstream_ends.read_new()
            if raw is not None:
                announced.update(json.loads(raw))
            ends = {
                g: a["ends_at_s"] for g, a in announced.items() if a.get("ends_at_s") is not None
            }
            replayed = bool(ends) and all(
                self.plan.group_of[c.name] in ends
                and getattr(c, "replayed_s", -math.inf) >= ends[self.plan.group_of[c.name]] - last
                for c in proxies
            )
            if replayed or self.control.flag(UPSTREAM_FINISHED):
                self.upstream_finished_at_s = self.executor.clock.now_s
                self.executor.request_stop()
                return

    def _shutdown_sidecar(self) -> dict:
        self.control.set_flag(CLOSED)
        killed = self._sidecar.finish(10.0)
        raw = self.report_block.read_new()
        report = json.loads(raw) if raw else {}
        if killed:
            report["error"] = killed
        elif not raw and self._sidecar.process is not None and self._sidecar.process.returncode:
            report["error"] = self._sidecar.stderr_tail()
        self._sidecar.close()
        return report

    def stop(self) -> dict:
        self._stop.set()
        if self._watch is not None:
            self._watch.join()
        report = self._shutdown_sidecar()
        report.update(
            {
                "group": self.group,
                "network": self.network.describe(),
                **self.startup,
                "upstream_finished_at_s": getattr(self, "upstream_finished_at_s", None),
                "late_start_s": getattr(self.executor, "late_start_ns", 0) / 1e9,
                "monotonic_epoch_ns": self.executor.clock.monotonic_epoch_ns,
                "ports": {
                    k: {"offered": r.offered, "dropped": r.dropped} for k, r in self.rings.items()
                },
                "playout": {
                    c.name: {
                        "held_cycles": c.held_cycles,
                        "longest_hold_s": c.longest_hold(),
                        "offset_s": c.offset_s,
                        "delay_s": self.plan.spec.input_delay_s,
                    }
                    for c in self.executor.graph.order
                    if isinstance(c, RemoteInput)
                },
            }
        )
        self._close_rings()
        return report

    def close(self) -> None:
        """Release the shared memory (closing twice does nothing)."""
        self._close_rings()
        self._sidecar.close()

    def _close_rings(self) -> None:
        for ring in (
            *self.rings.values(), self.control, self.report_block, self.upstream_ends,
            self.announce,
        ):  # fmt: skip
            ring.close()
