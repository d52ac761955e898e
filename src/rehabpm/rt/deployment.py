"""Deployment files: which components, their properties, connections and activity (TOML).

```toml
name = "paper_pid"
[activity]
period_s = 0.001
executor = "lockstep"        # or "realtime"
priority = 80                # SCHED_FIFO priority (realtime)
cpu = 1                      # CPU to pin the loop to (realtime)
overrun_policy = "count"     # "count", "skip" or "fault"
fault_after = 10             # overruns in a row before a fault (policy "fault")
spin_s = 0.0                 # busy-wait this long before each deadline (realtime)

[[component]]
name = "pid"
type = "PassivityPID"        # a name in the registry the application passes
[component.properties]
kp = [1.0, 1.0, 1.0, 1.0]

[[connection]]
from = "encoders.q"
to = "pid.q"
kind = "latest"              # or "buffer" with size = N
delayed = false              # true: an explicit one-cycle delay (allowed in loops)

[trace]
ports = ["encoders.q"]       # outputs recorded every cycle
```

Loading validates everything before anything runs: the file's schema,
every component type and its properties, and the graph (:mod:`.graph`).
Errors name the file and what is wrong. Top-level keys other than these
belong to the application (e.g. which robot), which reads them from
:attr:`Deployment.extra`; the framework knows nothing of robots.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from rehabpm.rt.component import Component, ComponentError
from rehabpm.rt.executors import OverrunPolicy
from rehabpm.rt.graph import ConnectionSpec, Graph, GraphError
from rehabpm.schema import NonNegative, validation_error_text

__all__ = ["Activity", "Deployment", "DeploymentError"]


class DeploymentError(ValueError):
    """A deployment file is missing, invalid, or describes a graph that cannot be built.

    ``component_errors`` holds the :class:`ComponentError` of each component whose
    properties were refused (what a program judges by, rather than the message).
    """

    def __init__(self, message: str, *, component_errors: Sequence[ComponentError] = ()) -> None:
        super().__init__(message)
        self.component_errors = tuple(component_errors)


class Activity(BaseModel):
    model_config = ConfigDict(extra="forbid")
    period_s: Annotated[float, Field(gt=0.0, le=1.0, allow_inf_nan=False)]
    executor: Literal["lockstep", "realtime"] = "lockstep"
    priority: Annotated[int, Field(ge=1, le=99)] | None = None
    cpu: Annotated[int, Field(ge=0)] | None = None
    lock_memory: bool = True
    overrun_policy: Literal["count", "skip", "fault"] = "count"
    fault_after: Annotated[int, Field(ge=1)] = 10
    spin_s: NonNegative = 0.0


class _ComponentSpec(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: str
    type: str
    properties: dict[str, Any] = {}


class _ConnectionSpec(BaseModel):
    model_config = ConfigDict(extra="forbid", populate_by_name=True)
    source: str = Field(alias="from")
    target: str = Field(alias="to")
    kind: Literal["latest", "buffer"] = "latest"
    size: Annotated[int, Field(ge=0)] = 0
    delayed: bool = False


class _TraceSpec(BaseModel):
    model_config = ConfigDict(extra="forbid")
    ports: list[str] = []


class _DeploymentSpec(BaseModel):
    model_config = ConfigDict(extra="allow")
    name: str
    description: str = ""
    activity: Activity
    component: Annotated[list[_ComponentSpec], Field(min_length=1)]
    connection: list[_ConnectionSpec] = []
    trace: _TraceSpec = _TraceSpec()


class Deployment:
    """A validated deployment: build its graph with :meth:`build`."""

    def __init__(
        self, spec: _DeploymentSpec, source: Path | None, registry: Mapping[str, type[Component]]
    ):
        self.spec = spec
        self.source = source
        self.registry = dict(registry)
        self.name = spec.name
        self.description = spec.description
        self.activity = spec.activity
        self.trace_ports = list(spec.trace.ports)
        self.extra: dict[str, Any] = dict(spec.model_extra or {})
        self.connections = [
            ConnectionSpec(c.source, c.target, c.kind, c.size, c.delayed) for c in spec.connection
        ]
        # Validate the components' types and properties, and the graph, now.
        self.build()

    @property
    def overrun_policy(self) -> OverrunPolicy:
        return OverrunPolicy(self.activity.overrun_policy)

    @classmethod
    def load(cls, path: str | Path, registry: Mapping[str, type[Component]]) -> Deployment:
        path = Path(path)
        try:
            raw = tomllib.loads(path.read_text(encoding="utf-8"))
        except OSError as exc:
            raise DeploymentError(f"{path}: cannot read deployment ({exc})") from exc
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise DeploymentError(f"{path}: not valid TOML ({exc})") from exc
        return cls.from_mapping(raw, registry, source=path)

    @classmethod
    def from_mapping(
        cls,
        raw: Mapping[str, Any],
        registry: Mapping[str, type[Component]],
        *,
        source: Path | None = None,
    ) -> Deployment:
        where = str(source) if source is not None else "deployment"
        try:
            spec = _DeploymentSpec.model_validate(dict(raw))
        except ValidationError as exc:
            raise DeploymentError(validation_error_text(where, exc, "deployment")) from None
        try:
            return cls(spec, source, registry)
        except (ComponentError, GraphError, ValueError) as exc:
            raise DeploymentError(
                f"{where}: {exc}", component_errors=_component_errors(exc)
            ) from None

    def with_properties(self, name: str, properties: Mapping[str, Any]) -> Deployment:
        """A copy whose component ``name`` has ``properties`` merged over its own (validated)."""
        spec = self.spec.model_copy(deep=True)
        matches = [c for c in spec.component if c.name == name]
        if not matches:
            raise DeploymentError(f"{self.source or 'deployment'}: no component named {name!r}")
        matches[0].properties = {**matches[0].properties, **dict(properties)}
        try:
            return Deployment(spec, self.source, self.registry)
        except (ComponentError, GraphError, ValueError) as exc:
            raise DeploymentError(
                f"{self.source or 'deployment'}: {exc}", component_errors=_component_errors(exc)
            ) from None

    def build(
        self,
        extra_components: Sequence[Component] = (),
        extra_connections: Sequence[ConnectionSpec] = (),
    ) -> Graph:
        """New component instances with their properties, connected and ordered.

        ``extra_components`` and ``extra_connections`` join the file's (e.g. a
        recorder the application adds); they are checked like the rest.
        """
        components = []
        problems = []
        refused: list[ComponentError] = []
        for i, c in enumerate(self.spec.component):
            cls = self.registry.get(c.type)
            if cls is None:
                known = ", ".join(sorted(self.registry))
                problems.append(
                    f"component[{i}] {c.name!r}: unknown type {c.type!r} (known: {known})"
                )
                continue
            try:
                components.append(cls(c.name, c.properties))
            except ComponentError as exc:
                problems.append(f"component[{i}]: {exc}")
                refused.append(exc)
        if problems:
            raise DeploymentError(
                "\n  ".join(["invalid components:", *problems]), component_errors=refused
            )
        components.extend(extra_components)
        graph = Graph(components, [*self.connections, *extra_connections])
        outputs = {f"{c.name}.{p}" for c in components for p in c.output_ports}
        unknown = [name for name in self.trace_ports if name not in outputs]
        if unknown:
            raise DeploymentError(f"trace.ports: {unknown} are not outputs 'component.port'")
        return graph


def _component_errors(exc: Exception) -> tuple[ComponentError, ...]:
    """The component errors ``exc`` is or carries (kept when an error is re-worded)."""
    if isinstance(exc, DeploymentError):
        return exc.component_errors
    return (exc,) if isinstance(exc, ComponentError) else ()
