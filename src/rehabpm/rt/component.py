"""Components: ports, validated properties, hooks and the lifecycle of Orocos RTT.

States and transitions (as Orocos RTT's ``TaskContext``)::

    PreOperational --configure()--> Stopped --start()--> Running
          ^                            |  ^                 |
          +--------cleanup()-----------+  +-----stop()------+
    Running --error()--> RunTimeError --recover()--> Running
    Running --an exception in update--> Exception --recover()--> PreOperational

- A hook that returns ``False`` refuses the transition: the state is kept.
- In ``Running`` the executor calls :meth:`Component.update` every cycle,
  which calls ``update_hook``. A component that meets a recoverable problem
  calls :meth:`error` (state ``RunTimeError``); from then on ``error_hook``
  runs instead of ``update_hook`` until someone calls :meth:`recover`.
- An exception raised by ``update_hook`` moves the component to
  ``Exception`` (``exception_hook`` runs) and reaches the executor, whose
  fault handling stops the others.

Subclasses declare ``inputs`` and ``outputs`` (:class:`~rehabpm.rt.ports.PortSpec`),
``Properties`` (a pydantic model, validated at construction) and ``requires``
(names of the resources, e.g. cards or a clock, that ``configure`` receives).
``update_hook`` must not allocate what it can preallocate, raise for control
flow, do I/O beyond its card, or block.
"""

from __future__ import annotations

from collections.abc import Mapping
from enum import Enum
from typing import Any, ClassVar

from pydantic import BaseModel, ConfigDict, ValidationError

from rehabpm.rt.ports import InputPort, OutputPort, PortSpec

__all__ = ["Component", "ComponentError", "ComponentState", "NoProperties"]


class ComponentState(Enum):
    PRE_OPERATIONAL = "PreOperational"
    STOPPED = "Stopped"
    RUNNING = "Running"
    RUNTIME_ERROR = "RunTimeError"
    EXCEPTION = "Exception"


_RUNNING = ComponentState.RUNNING
_RUNTIME_ERROR = ComponentState.RUNTIME_ERROR
"""Module constants for :meth:`Component.update`, called every cycle."""


class ComponentError(ValueError):
    """A component was misdeclared, misconfigured or asked for an impossible transition.

    ``component`` names the component when known; ``validation`` is the pydantic
    error of refused properties (its ``errors()`` give each key and why).
    """

    def __init__(
        self,
        message: str,
        *,
        component: str | None = None,
        validation: ValidationError | None = None,
    ) -> None:
        super().__init__(message)
        self.component = component
        self.validation = validation


class NoProperties(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Component:
    """Base class of every component."""

    inputs: ClassVar[tuple[PortSpec, ...]] = ()
    outputs: ClassVar[tuple[PortSpec, ...]] = ()
    Properties: ClassVar[type[BaseModel]] = NoProperties
    requires: ClassVar[tuple[str, ...]] = ()

    def __init__(self, name: str, properties: Mapping[str, Any] | BaseModel | None = None) -> None:
        if not name.isidentifier():
            raise ComponentError(f"component name {name!r} must be an identifier")
        self.name = name
        if isinstance(properties, BaseModel):
            self.properties = properties
        else:
            try:
                self.properties = self.Properties.model_validate(dict(properties or {}))
            except ValidationError as exc:
                details = "; ".join(
                    f"{'.'.join(str(p) for p in e['loc']) or '(all)'}: {e['msg']}"
                    for e in exc.errors()
                )
                raise ComponentError(
                    f"component {name!r} ({type(self).__name__}): {details}",
                    component=name,
                    validation=exc,
                ) from None
        self.state = ComponentState.PRE_OPERATIONAL
        self.error_reason = ""
        names = [p.name for p in (*self.inputs, *self.outputs)]
        if len(set(names)) != len(names):
            raise ComponentError(f"{type(self).__name__}: port names must be unique, got {names}")
        self.input_ports = {spec.name: InputPort(spec, name) for spec in self.inputs}
        self.output_ports = {spec.name: OutputPort(spec, name) for spec in self.outputs}
        self.resources: Mapping[str, Any] = {}

    # -- ports ------------------------------------------------------------- #

    def input(self, name: str) -> InputPort:
        try:
            return self.input_ports[name]
        except KeyError:
            known = ", ".join(self.input_ports) or "none"
            raise ComponentError(f"{self.name}: no input port {name!r} (inputs: {known})") from None

    def output(self, name: str) -> OutputPort:
        try:
            return self.output_ports[name]
        except KeyError:
            known = ", ".join(self.output_ports) or "none"
            raise ComponentError(
                f"{self.name}: no output port {name!r} (outputs: {known})"
            ) from None

    # -- hooks (override) --------------------------------------------------- #

    def configure_hook(self) -> bool:
        return True

    def start_hook(self) -> bool:
        return True

    def update_hook(self) -> None:
        pass

    def error_hook(self) -> None:
        pass

    def stop_hook(self) -> None:
        pass

    def cleanup_hook(self) -> None:
        pass

    def exception_hook(self) -> None:
        """After an exception in ``update_hook``; default: run ``stop_hook`` (safe outputs)."""
        self.stop_hook()

    # -- transitions -------------------------------------------------------- #

    def configure(self, resources: Mapping[str, Any] | None = None) -> bool:
        """PreOperational or Stopped -> Stopped if ``configure_hook`` succeeds."""
        self._expect("configure", ComponentState.PRE_OPERATIONAL, ComponentState.STOPPED)
        resources = dict(resources or {})
        missing = [r for r in self.requires if r not in resources]
        if missing:
            raise ComponentError(
                f"{self.name} ({type(self).__name__}) needs the resources {missing}; "
                f"given: {sorted(resources) or 'none'}"
            )
        self.resources = resources
        if self.configure_hook() is False:
            return False
        self.state = ComponentState.STOPPED
        return True

    def start(self) -> bool:
        """Stopped -> Running if ``start_hook`` succeeds."""
        self._expect("start", ComponentState.STOPPED)
        if self.start_hook() is False:
            return False
        self.error_reason = ""
        self.state = ComponentState.RUNNING
        return True

    def update(self) -> None:
        """One cycle: ``update_hook`` (Running) or ``error_hook`` (RunTimeError)."""
        state = self.state
        if state is _RUNNING:
            try:
                self.update_hook()
            except Exception as exc:
                self.state = ComponentState.EXCEPTION
                self.error_reason = f"{type(exc).__name__}: {exc}"
                try:
                    self.exception_hook()
                finally:
                    raise
        elif state is _RUNTIME_ERROR:
            self.error_hook()

    def error(self, reason: str = "") -> None:
        """Running -> RunTimeError (called by the component itself)."""
        if self.state is ComponentState.RUNNING:
            self.state = ComponentState.RUNTIME_ERROR
            self.error_reason = reason

    def recover(self) -> bool:
        """RunTimeError -> Running; Exception -> PreOperational (``cleanup_hook`` runs)."""
        if self.state is ComponentState.RUNTIME_ERROR:
            self.state = ComponentState.RUNNING
            self.error_reason = ""
            return True
        if self.state is ComponentState.EXCEPTION:
            self.cleanup_hook()
            self.state = ComponentState.PRE_OPERATIONAL
            return True
        return False

    def stop(self) -> bool:
        """Running or RunTimeError -> Stopped (``stop_hook`` runs)."""
        self._expect("stop", ComponentState.RUNNING, ComponentState.RUNTIME_ERROR)
        self.stop_hook()
        self.state = ComponentState.STOPPED
        return True

    def cleanup(self) -> bool:
        """Stopped -> PreOperational (``cleanup_hook`` runs)."""
        self._expect("cleanup", ComponentState.STOPPED)
        self.cleanup_hook()
        self.state = ComponentState.PRE_OPERATIONAL
        return True

    @property
    def is_active(self) -> bool:
        """Running or RunTimeError: the executor calls it every cycle."""
        return self.state in (ComponentState.RUNNING, ComponentState.RUNTIME_ERROR)

    def _expect(self, transition: str, *states: ComponentState) -> None:
        if self.state not in states:
            allowed = " or ".join(s.value for s in states)
            raise ComponentError(
                f"{self.name}: cannot {transition} in state {self.state.value} (needs {allowed})"
            )

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r}, {self.state.value})"
