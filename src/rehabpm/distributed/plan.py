"""The plan of a distributed deployment: its groups, the connections that cross them.

A deployment names its groups::

    [distributed]
    max_input_age_s = 0.1     # a remote input older than this: protective stop
    input_delay_s = 0.01      # playout delay of remote samples (absorbs transport jitter)
    startup_timeout_s = 30.0
    [distributed.groups]
    reference = ["reference", "ik"]
    loop = ["encoders", "velocity", "safety", "pid", "actuators"]

:func:`plan_groups` checks that section and finds the connections that cross
groups (:class:`RemotePort`); they must flow one way between groups (no
cycle of groups) and be latest-value connections. Each becomes a DDS topic
(:func:`topic_of`). :func:`group_deployment` is the deployment of one group:
its components, plus a remote input named like each source component in
another group (so the rest of the file, connections, ``[tracking]``,
``[recording]``, reads unchanged) and a remote output for what it sends
(:mod:`rehabpm.distributed.remote`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from rehabpm.distributed.remote import RemoteInput, RemoteOutput, remote_class
from rehabpm.rt import Deployment, DeploymentError, PortSpec

__all__ = [
    "DistributedSpec",
    "GroupPlan",
    "RemotePort",
    "group_deployment",
    "plan_groups",
    "topic_of",
]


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
        cls = remote_class(RemoteInput, "input", component, specs)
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
        cls = remote_class(RemoteOutput, "output", component, specs)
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
