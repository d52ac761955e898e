"""The component graph: connect ports, check everything once, derive the execution order.

Checked at build time, all at once (the error lists every problem):

- every connection names an existing ``component.port``, from an output to an input;
- both ends have the same dtype, shape and unit;
- an input has at most one connection, and every required input has one;
- no algebraic loop: the data flow must be acyclic, except through a
  connection declared ``delayed`` (its reader sees the previous cycle's
  value, an explicit one-sample delay).

The order is a topological sort of the data flow; ties keep the order in
which the components were declared. So one cycle has no hidden sample delay.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from rehabpm.rt.component import Component
from rehabpm.rt.ports import BufferConnection, LatestConnection

__all__ = ["ConnectionSpec", "Graph", "GraphError"]


class GraphError(ValueError):
    """The graph cannot be built; the message lists every problem found."""


@dataclass(frozen=True)
class ConnectionSpec:
    """``source`` output ``"component.port"`` to ``target`` input ``"component.port"``.

    ``kind``: ``"latest"`` (default) or ``"buffer"`` with ``size`` samples.
    ``delayed``: the reader may run before the writer (a one-cycle delay).
    """

    source: str
    target: str
    kind: str = "latest"
    size: int = 0
    delayed: bool = False

    def describe(self) -> str:
        extra = f" buffer[{self.size}]" if self.kind == "buffer" else ""
        return f"{self.source} -> {self.target}{extra}{' (delayed)' if self.delayed else ''}"


class Graph:
    """Components and connections, built once; ``order`` is the execution order."""

    def __init__(
        self, components: Sequence[Component], connections: Sequence[ConnectionSpec]
    ) -> None:
        self.components = list(components)
        self.connections = list(connections)
        self.by_name = {c.name: c for c in self.components}
        self.order: list[Component] = []
        self.links: list[tuple[ConnectionSpec, LatestConnection | BufferConnection]] = []
        self._build()

    def _build(self) -> None:
        problems: list[str] = []
        names = [c.name for c in self.components]
        for name in sorted({n for n in names if names.count(n) > 1}):
            problems.append(f"component name {name!r} is used more than once")
        edges: dict[str, set[str]] = {c.name: set() for c in self.components}
        connected: dict[str, ConnectionSpec] = {}
        accepted: list[tuple[ConnectionSpec, object, object]] = []
        for spec in self.connections:
            source = self._endpoint(spec.source, "output", problems, spec)
            target = self._endpoint(spec.target, "input", problems, spec)
            if source is None or target is None:
                continue
            a, b = source.spec, target.spec
            for field, x, y in (("dtype", a.dtype, b.dtype), ("shape", a.shape, b.shape),
                                ("unit", a.unit, b.unit)):  # fmt: skip
                if x != y:
                    problems.append(
                        f"{spec.describe()}: {field} differs ({spec.source} is {x!r}, "
                        f"{spec.target} is {y!r})"
                    )
            if spec.kind not in ("latest", "buffer"):
                problems.append(
                    f"{spec.describe()}: kind must be 'latest' or 'buffer', got {spec.kind!r}"
                )
            elif spec.kind == "buffer" and spec.size < 1:
                problems.append(f"{spec.describe()}: a buffer needs size >= 1, got {spec.size}")
            if spec.target in connected:
                first = connected[spec.target].source
                problems.append(f"{spec.target} has two connections ({first} and {spec.source})")
            connected[spec.target] = spec
            accepted.append((spec, source, target))
            if not spec.delayed:
                edges[source.owner].add(target.owner)
        for component in self.components:
            for port in component.input_ports.values():
                if port.spec.required and port.full_name not in connected:
                    problems.append(
                        f"required input {port.full_name} ({port.spec.describe()}) is not connected"
                    )
        order, loop = ([], []) if len(set(names)) != len(names) else _topological(names, edges)
        if loop:
            problems.append(
                "algebraic loop " + " -> ".join(loop) + " (declare one of its connections delayed)"
            )
        if problems:
            raise GraphError("the component graph is invalid:\n  " + "\n  ".join(problems))
        for spec, source, target in accepted:
            link = (
                LatestConnection(source)
                if spec.kind == "latest"
                else BufferConnection(source, spec.size)
            )
            target.connection = link
            self.links.append((spec, link))
        self.order = [self.by_name[n] for n in order]

    def _endpoint(self, text: str, direction: str, problems: list[str], spec: ConnectionSpec):
        component_name, _, port_name = text.partition(".")
        component = self.by_name.get(component_name)
        if component is None or not port_name:
            problems.append(
                f"{spec.describe()}: {text!r} is not 'component.port' of a declared component"
            )
            return None
        ports = component.output_ports if direction == "output" else component.input_ports
        port = ports.get(port_name)
        if port is None:
            other = component.input_ports if direction == "output" else component.output_ports
            hint = (
                f" ({port_name!r} is an {'input' if direction == 'output' else 'output'})"
                if port_name in other
                else ""
            )
            problems.append(
                f"{spec.describe()}: {component_name} has no {direction} port {port_name!r}{hint}; "
                f"its {direction}s: {', '.join(ports) or 'none'}"
            )
        return port


def _topological(names: list[str], edges: dict[str, set[str]]) -> tuple[list[str], list[str]]:
    """Kahn's sort keeping declaration order among ready nodes; ``(order, loop)``.

    ``names`` must be unique. When the flow is not acyclic, ``loop`` is one
    cycle of it, first node repeated at the end.
    """
    position = {n: i for i, n in enumerate(names)}
    indegree = dict.fromkeys(names, 0)
    for targets in edges.values():
        for t in targets:
            indegree[t] += 1
    order: list[str] = []
    ready = [n for n in names if indegree[n] == 0]
    while ready:
        node = ready.pop(0)
        order.append(node)
        for t in sorted(edges[node], key=position.__getitem__):
            indegree[t] -= 1
            if indegree[t] == 0:
                ready.append(t)
                ready.sort(key=position.__getitem__)
    if len(order) == len(names):
        return order, []
    # Every remaining node lies on or downstream of a cycle; walk back along
    # incoming edges (each remaining node has one from another remaining
    # node) until a node repeats: that closes a cycle.
    remaining = set(names) - set(order)
    incoming = {n: [m for m in names if m in remaining and n in edges[m]] for n in remaining}
    node = min(remaining, key=position.__getitem__)
    walk: list[str] = []
    while node not in walk:
        walk.append(node)
        node = incoming[node][0]
    cycle = walk[walk.index(node) :]
    cycle.reverse()  # along the data flow
    first = min(range(len(cycle)), key=lambda i: position[cycle[i]])
    cycle = cycle[first:] + cycle[:first]  # start at the first declared component
    return order, [*cycle, cycle[0]]
