"""Components distributed over processes (and hosts): cross-process connections as DDS topics.

A deployment names its groups::

    [distributed]
    max_input_age_s = 0.1     # a remote input older than this: protective stop
    input_delay_s = 0.01      # playout delay of remote samples (absorbs transport jitter)
    startup_timeout_s = 30.0
    [distributed.groups]
    reference = ["reference", "ik"]
    loop = ["encoders", "velocity", "safety", "pid", "actuators"]

Each group runs in its own process (``rehabpm node DEPLOYMENT --group NAME``).
A connection between groups becomes a DDS topic
``rt/rehabpm/<deployment>/<component>/<port>`` of
:class:`~rehabpm.ros2.msgs.PortSample` (the sender's executor time, a
sequence number, the value). In the sending process a ``RemoteOutput`` takes
the port's value every cycle; in the receiving one a ``RemoteInput`` named
like the source component gives the same port, so the rest of the file
(connections, ``[tracking]``, ``[recording]``) reads unchanged.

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
- A group whose sender ends normally announces it; the receiver then stops
  normally too (brakes on) rather than by the stale-input protective stop.

Cross-process connections must flow one way between groups (no cycle of
groups): a receiving process starts when every remote input has its first
sample, a sending one when every remote output has its readers.

The DDS side runs in a sidecar process per group (``python -m
rehabpm.distributed.transport``), as for the ROS 2 bridge, and meets the loop
in shared memory (:mod:`rehabpm.rt.shm`).
"""

from __future__ import annotations

import json
import math
import sys
import threading
import time
from dataclasses import dataclass
from typing import Annotated, Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from rehabpm.ros2 import msgs as msg
from rehabpm.ros2.dds import NetworkOptions, participant, ros2_qos
from rehabpm.rt import Component, Deployment, DeploymentError, PortSpec
from rehabpm.rt.realtime import helper_setup
from rehabpm.rt.shm import SharedBlock, SharedRing, new_name
from rehabpm.rt.sidecar import Sidecar, SidecarError, sidecar_main

__all__ = [
    "DistributedSpec",
    "DistributedTransport",
    "GroupPlan",
    "RemotePort",
    "group_deployment",
    "plan_groups",
    "topic_of",
]

READY, CLOSED, UPSTREAM_FINISHED, MATCHED = 1, 0, 2, 3
START_MARGIN_S = 0.02
"""A receiver's first cycle comes this long after its senders' samples are due."""
"""Flag bits of a group's control ring."""
HISTORY = 256
"""Samples a remote input keeps for its playout."""


class DistributedSpec(BaseModel):
    model_config = ConfigDict(extra="forbid")
    groups: Annotated[dict[str, list[str]], Field(min_length=2)]
    max_input_age_s: Annotated[float, Field(gt=0.0, le=10.0)] = 0.1
    input_delay_s: Annotated[float, Field(ge=0.0, le=1.0)] = 0.01
    startup_timeout_s: Annotated[float, Field(gt=0.0)] = 30.0
    start_lead_s: Annotated[float, Field(gt=0.0, le=60.0)] = 2.0
    """A sending group starts its loop this long after its receivers are connected, at an
    instant it announces; each receiver starts ``input_delay_s`` (+20 ms) after it, so its
    first cycle already has a sample to replay (and it replays from the sender's start)."""
    hosts: dict[str, str] = {}
    """Optional: the host each group runs on (informative; DDS finds the peers)."""
    transport_priority: Annotated[int, Field(ge=1, le=98)] | None = 60
    """``SCHED_FIFO`` priority of each group's DDS sidecar (below the loops'): the
    transport is on the control path. ``None``: an ordinary process."""
    activity: dict[str, dict[str, Any]] = {}
    """Per group, fields of ``[activity]`` to override (e.g. its own ``cpu`` and ``priority``)."""


@dataclass(frozen=True)
class RemotePort:
    """An output port whose value crosses from ``sender`` to ``receiver`` groups."""

    component: str
    port: str
    spec: PortSpec
    sender: str
    receivers: tuple[str, ...]

    @property
    def key(self) -> str:
        return f"{self.component}.{self.port}"


@dataclass(frozen=True)
class GroupPlan:
    deployment: Deployment
    spec: DistributedSpec
    group_of: dict[str, str]
    remote: tuple[RemotePort, ...]

    def inputs_of(self, group: str) -> list[RemotePort]:
        return [r for r in self.remote if group in r.receivers]

    def outputs_of(self, group: str) -> list[RemotePort]:
        return [r for r in self.remote if r.sender == group]


def topic_of(deployment_name: str, remote: RemotePort | None, session: str = "") -> str:
    """``rt/rehabpm/<deployment>[/<session>]/<component>/<port>``; ``.../nodes`` for None
    (the groups' announcements: start instant, end, finished)."""
    prefix = f"rt/rehabpm/{deployment_name}" + (f"/{session}" if session else "")
    return f"{prefix}/nodes" if remote is None else f"{prefix}/{remote.component}/{remote.port}"


def plan_groups(deployment: Deployment) -> GroupPlan:
    """Check the ``[distributed]`` section and find the connections that cross groups."""
    where = deployment.source or "deployment"
    raw = deployment.extra.get("distributed")
    if raw is None:
        raise DeploymentError(f"{where}: no [distributed] section: not a distributed deployment")
    try:
        spec = DistributedSpec.model_validate(raw)
    except ValidationError as exc:
        details = "; ".join(
            f"distributed.{'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in exc.errors()
        )
        raise DeploymentError(f"{where}: {details}") from None
    names = [c.name for c in deployment.spec.component]
    group_of: dict[str, str] = {}
    problems = []
    for group, members in spec.groups.items():
        if not group.isidentifier():
            problems.append(f"group name {group!r} must be an identifier")
        for name in members:
            if name not in names:
                problems.append(f"group {group!r}: no component named {name!r}")
            elif name in group_of:
                problems.append(f"{name!r} is in groups {group_of[name]!r} and {group!r}")
            else:
                group_of[name] = group
    missing = [n for n in names if n not in group_of]
    unknown = sorted(set(spec.activity) - set(spec.groups))
    if unknown:
        problems.append(f"distributed.activity names groups that do not exist: {unknown}")
    if missing:
        problems.append(f"components in no group: {missing}")
    if problems:
        raise DeploymentError(f"{where}: [distributed]: " + "; ".join(problems))
    graph = deployment.build()
    remote: dict[str, dict] = {}
    edges: set[tuple[str, str]] = set()
    for c in deployment.connections:
        src_comp, _, src_port = c.source.partition(".")
        dst_comp = c.target.partition(".")[0]
        a, b = group_of[src_comp], group_of[dst_comp]
        if a == b:
            continue
        if c.kind != "latest":
            problems.append(f"{c.source} -> {c.target}: only latest-value connections can cross")
        edges.add((a, b))
        entry = remote.setdefault(
            c.source, {"sender": a, "receivers": set(), "c": src_comp, "p": src_port}
        )
        entry["receivers"].add(b)
    if _has_cycle(edges):
        problems.append(f"connections between groups must flow one way; they form a cycle {edges}")
    if problems:
        raise DeploymentError(f"{where}: [distributed]: " + "; ".join(problems))
    ports = tuple(
        RemotePort(
            e["c"],
            e["p"],
            graph.by_name[e["c"]].output_ports[e["p"]].spec,
            e["sender"],
            tuple(sorted(e["receivers"])),
        )
        for e in remote.values()
    )
    return GroupPlan(deployment, spec, group_of, ports)


def _has_cycle(edges: set[tuple[str, str]]) -> bool:
    nodes = {n for e in edges for n in e}
    seen: dict[str, int] = {}

    def visit(n: str) -> bool:
        seen[n] = 1
        for a, b in edges:
            if a == n and (seen.get(b) == 1 or (b not in seen and visit(b))):
                return True
        seen[n] = 2
        return False

    return any(n not in seen and visit(n) for n in nodes)


# --------------------------------------------------------------------------- #
# The proxies in the loop's process
# --------------------------------------------------------------------------- #


class RemoteProperties(BaseModel):
    model_config = ConfigDict(extra="forbid")
    ports: list[str]
    delay_s: float = 0.01


class _RemoteInputBase(Component):
    """Gives the remote component's ports: samples replayed ``delay_s`` behind the sender."""

    Properties = RemoteProperties
    requires = ("clock", "remote_rings")

    def configure_hook(self) -> bool:
        rings = self.resources["remote_rings"]
        self._clock = self.resources["clock"]
        self._delay = self.properties.delay_s
        self._ports = []
        for spec in self.outputs:
            ring = rings[f"{self.name}.{spec.name}"]
            n = int(np.prod(spec.shape))
            history = np.zeros((HISTORY, 3 + n))  # sender's monotonic, received, its time, value
            self._ports.append(
                [ring, self.output(spec.name), history, spec.dtype == "float64", 0, 0, spec.shape]
            )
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
        # This cycle on CLOCK_MONOTONIC (the executor's time from its epoch), s.
        now = _monotonic_now_s(self._clock)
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
            ongoing = _monotonic_now_s(self._clock) - self._hold_started
        return max(self.longest_hold_s, ongoing)


class _RemoteOutputBase(Component):
    """Sends its inputs' values every cycle (the sidecar publishes them)."""

    Properties = RemoteProperties
    requires = ("clock", "remote_rings")

    def configure_hook(self) -> bool:
        rings = self.resources["remote_rings"]
        self._clock = self.resources["clock"]
        self._ports = []
        source = self.name.removesuffix("__send")
        for spec in self.inputs:
            n = int(np.prod(spec.shape))
            self._ports.append(
                (rings[f"{source}.{spec.name}"], self.input(spec.name), np.zeros(2 + n))
            )
        self._seq = 0
        return True

    def update_hook(self) -> None:
        self._seq += 1
        for ring, port, row in self._ports:
            freshness, value = port.read()
            if int(freshness) == 0:
                continue
            row[0] = _monotonic_now_s(self._clock)
            row[1] = self._clock.now_s
            row[2:] = np.ravel(value)
            ring.offer(row)


def _monotonic_now_s(clock) -> float:
    """The clock's cycle on ``CLOCK_MONOTONIC``, s: remote ports need the real-time executor."""
    epoch = clock.monotonic_epoch_ns
    if epoch is None:
        raise RuntimeError("remote ports need the real-time executor (CLOCK_MONOTONIC time)")
    return epoch / 1e9 + clock.now_s


def _remote_class(base: type, kind: str, component: str, specs: list[PortSpec]) -> type:
    attrs: dict[str, Any] = {"__doc__": base.__doc__}
    if kind == "input":
        attrs["outputs"] = tuple(specs)
    else:
        attrs["inputs"] = tuple(
            PortSpec(s.name, s.shape, s.dtype, s.unit, required=True, doc=s.doc) for s in specs
        )
    return type(f"Remote{kind.title()}_{component}", (base,), attrs)


def group_deployment(plan: GroupPlan, group: str) -> Deployment:
    """The deployment of one group: its components, proxies for what crosses, its connections."""
    deployment = plan.deployment
    if group not in plan.spec.groups:
        raise DeploymentError(
            f"{deployment.source}: no group {group!r} (groups: {sorted(plan.spec.groups)})"
        )
    members = set(plan.spec.groups[group])
    registry = dict(deployment.registry)
    raw_components = [c.model_dump() for c in deployment.spec.component if c.name in members]
    inputs: dict[str, list[PortSpec]] = {}
    outputs: dict[str, list[PortSpec]] = {}
    for r in plan.inputs_of(group):
        inputs.setdefault(r.component, []).append(r.spec)
    for r in plan.outputs_of(group):
        outputs.setdefault(r.component, []).append(r.spec)
    for component, specs in inputs.items():
        cls = _remote_class(_RemoteInputBase, "input", component, specs)
        registry[cls.__name__] = cls
        raw_components.append(
            {
                "name": component,
                "type": cls.__name__,
                "properties": {
                    "ports": [s.name for s in specs],
                    "delay_s": plan.spec.input_delay_s,
                },
            }
        )
    connections = []
    for c in deployment.spec.connection:
        src, dst = c.source.partition(".")[0], c.target.partition(".")[0]
        if dst in members and (src in members or src in inputs):
            connections.append(c.model_dump(by_alias=True))
    for component, specs in outputs.items():
        cls = _remote_class(_RemoteOutputBase, "output", component, specs)
        registry[cls.__name__] = cls
        raw_components.append(
            {
                "name": f"{component}__send",
                "type": cls.__name__,
                "properties": {"ports": [s.name for s in specs]},
            }
        )
        for s in specs:
            connections.append(
                {"from": f"{component}.{s.name}", "to": f"{component}__send.{s.name}"}
            )
    if plan.inputs_of(group):
        # A remote reference that is not renewed: hold, then protective stop.
        for c in raw_components:
            if c["type"] == "SafetyMonitor":
                c["properties"].setdefault("reference_timeout_s", plan.spec.max_input_age_s)
    available = {c["name"] for c in raw_components}
    extra = {k: v for k, v in deployment.extra.items() if k != "distributed"}
    for section in ("tracking", "recording"):
        wiring = extra.get(section)
        if isinstance(wiring, dict) and not all(
            str(v).partition(".")[0] in available for v in wiring.values()
        ):
            extra.pop(section)
    raw = {
        "name": f"{deployment.name}.{group}",
        "description": f"group {group!r} of {deployment.name}",
        "activity": {
            **deployment.activity.model_dump(),
            **plan.spec.activity.get(group, {}),
            "executor": "realtime",
        },
        "component": raw_components,
        "connection": connections,
        "trace": {"ports": [p for p in deployment.trace_ports if p.partition(".")[0] in available]},
        **extra,
    }
    return Deployment.from_mapping(raw, registry, source=deployment.source)


# --------------------------------------------------------------------------- #
# The transport: the run's attachment and its sidecar
# --------------------------------------------------------------------------- #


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
        self._sidecar = Sidecar("rehabpm.distributed.transport", f"group {group!r}'s DDS sidecar")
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
            "network": self.network.describe(),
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
        # input that has none then stops the run before any motion (_RemoteInputBase).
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
        proxies = [c for c in self.executor.graph.order if isinstance(c, _RemoteInputBase)]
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
                    if isinstance(c, _RemoteInputBase)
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


class _Sidecar:
    def __init__(self, config: dict) -> None:
        self.config = config
        n = config["network"]
        self.network = NetworkOptions(
            domain_id=n["domain_id"],
            interface=n["interface"],
            multicast=n["multicast"],
            peers=tuple(n["peers"]),
        )
        self.control = SharedRing.attach(config["control"])
        self.report = SharedBlock.attach(config["report"])
        self.upstream = SharedBlock.attach(config["upstream_ends"])
        self.announce = SharedBlock.attach(config["announce"])
        self.inputs = [(i, SharedRing.attach(i["ring"])) for i in config["inputs"]]
        self.outputs = [(o, SharedRing.attach(o["ring"])) for o in config["outputs"]]
        self.received = [0] * len(self.inputs)
        self.lost = [0] * len(self.inputs)
        self.sent = [0] * len(self.outputs)
        self.latency_ns: list[int] = []

    def run(self) -> None:
        from cyclonedds.pub import DataWriter
        from cyclonedds.sub import DataReader
        from cyclonedds.topic import Topic

        error = None
        self.realtime = "not asked"
        priority = self.config.get("priority")
        if priority is not None:
            import os

            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
                self.realtime = f"SCHED_FIFO {priority}"
            except (OSError, AttributeError) as exc:
                self.realtime = f"not taken: {exc}"
        try:
            dp = participant(self.network)
            # Room for 2 s of samples at 1 kHz on both sides: a sidecar the machine stalls
            # catches up instead of losing samples (reliable delivery).
            qos = ros2_qos(2000)
            writers = [
                DataWriter(dp, Topic(dp, o["topic"], msg.PortSample, qos=qos), qos=qos)
                for o, _ in self.outputs
            ]
            readers = [
                DataReader(dp, Topic(dp, i["topic"], msg.PortSample, qos=qos), qos=qos)
                for i, _ in self.inputs
            ]
            state_qos = ros2_qos(8, transient_local=True)
            node_topic = Topic(
                dp,
                topic_of(self.config["deployment"], None, self.config.get("session", "")),
                msg.String,
                qos=state_qos,
            )
            node_writer = DataWriter(dp, node_topic, qos=state_qos)
            node_reader = DataReader(dp, node_topic, qos=state_qos)
            upstream_ends: dict[str, dict] = {}
            self.control.set_flag(READY)
            last_seq = [0] * len(self.inputs)
            next_seq = [1] * len(self.outputs)
            upstream = set(self.config["upstream"])
            matched = not writers
            while not self.control.flag(CLOSED):
                if not self.parent.alive():
                    return  # the node died (e.g. killed): nothing to send for, say nothing
                busy = False
                if not matched:
                    matched = all(
                        w.get_publication_matched_status().current_count > 0 for w in writers
                    )
                    if matched:
                        self.control.set_flag(MATCHED)
                for k, (_, ring) in enumerate(self.outputs):
                    for row in ring.drain():
                        sample = _sample(row, next_seq[k])
                        next_seq[k] += 1
                        writers[k].write(sample)
                        self.sent[k] += 1
                        busy = True
                for k, reader in enumerate(readers):
                    for sample in reader.take(N=64):
                        if not isinstance(sample, msg.PortSample):
                            continue
                        if last_seq[k] and sample.sequence > last_seq[k] + 1:
                            self.lost[k] += sample.sequence - last_seq[k] - 1
                        last_seq[k] = sample.sequence
                        t = sample.stamp.sec + sample.stamp.nanosec * 1e-9
                        received = time.monotonic()
                        row = np.concatenate([[t, received, sample.time_s], sample.data])
                        self.inputs[k][1].offer(row)
                        self.received[k] += 1
                        busy = True
                for sample in node_reader.take(N=8):
                    if isinstance(sample, msg.String):
                        state = json.loads(sample.data)
                        if state.get("group") not in upstream:
                            continue
                        if state.get("state") == "finished":
                            self.control.set_flag(UPSTREAM_FINISHED)
                        elif (
                            state.get("state") == "starting"
                            and state["start_at_wall_ns"] > time.time_ns() - 1_000_000_000
                        ):
                            # (An announcement of a start long past is another run's.)
                            upstream_ends[state["group"]] = {
                                "start_at_wall_ns": state["start_at_wall_ns"],
                                "ends_at_s": state.get("ends_at_s"),
                            }
                            self.upstream.write(json.dumps(upstream_ends).encode())
                raw = self.announce.read_new()
                if raw is not None:
                    # This group's start instant (CLOCK_MONOTONIC) and end (its executor
                    # time): receivers start after it and end after its last sample.
                    node_writer.write(msg.String(data=json.dumps({
                        "group": self.config["group"], "state": "starting", **json.loads(raw),
                    })))  # fmt: skip
                if not busy:
                    time.sleep(0.0003)
            # Drain what the loop wrote last, then say this group ended normally.
            for k, (_, ring) in enumerate(self.outputs):
                for row in ring.drain():
                    writers[k].write(_sample(row, next_seq[k]))
                    next_seq[k] += 1
                    self.sent[k] += 1
            node_writer.write(
                msg.String(data=json.dumps({"group": self.config["group"], "state": "finished"}))
            )
            time.sleep(0.2)  # let reliable delivery finish before the participant goes
        except BaseException as exc:
            error = f"{type(exc).__name__}: {exc}"
        self.report.write(
            json.dumps(
                {
                    "error": error,
                    "sidecar_scheduling": self.realtime,
                    "sidecar_affinity": getattr(self, "affinity", None),
                    "received": {
                        i["topic"]: n for (i, _), n in zip(self.inputs, self.received, strict=True)
                    },
                    "lost": {
                        i["topic"]: n for (i, _), n in zip(self.inputs, self.lost, strict=True)
                    },
                    "sent": {
                        o["topic"]: n for (o, _), n in zip(self.outputs, self.sent, strict=True)
                    },
                }
            ).encode()
        )
        for ring in (
            self.control,
            self.report,
            self.upstream,
            self.announce,
            *(r for _, r in self.inputs),
            *(r for _, r in self.outputs),
        ):
            ring.close()


def _sample(row: np.ndarray, seq: int) -> msg.PortSample:
    return msg.PortSample(
        stamp=msg.time_from_ns(round(row[0] * 1e9)), sequence=seq, time_s=float(row[1]),
        data=row[2:].tolist(),
    )  # fmt: skip


def main(argv: list[str]) -> None:
    """The sidecar of one group: ``python -m rehabpm.distributed.transport CONFIG.json``."""
    sidecar_main(argv, _Sidecar)


if __name__ == "__main__":
    main(sys.argv[1:])
