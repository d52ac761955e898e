"""A component framework in the spirit of Orocos RTT; it knows nothing of robots.

- :class:`Component` with typed ports, validated properties, hooks and the
  RTT lifecycle (:mod:`.component`);
- ports and connections with freshness (:mod:`.ports`);
- the graph, checked once, with its data-flow order (:mod:`.graph`);
- deployment files (:mod:`.deployment`);
- the lockstep and real-time executors and their statistics (:mod:`.executors`,
  :mod:`.stats`, :mod:`.realtime`).

Names are loaded when first used (PEP 562): a process that needs only the
shared-memory rings (a sidecar) does not load the executors and pydantic.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from rehabpm.lazy import lazy_names

if TYPE_CHECKING:  # what type checkers see; at run time, __getattr__ below
    from rehabpm.rt.component import Component, ComponentError, ComponentState, NoProperties
    from rehabpm.rt.deployment import Activity, Deployment, DeploymentError
    from rehabpm.rt.executors import (
        Clock,
        Executor,
        ExecutorKind,
        FaultKind,
        LockstepExecutor,
        OverrunPolicy,
        Plant,
        RealtimeExecutor,
        RunError,
        RunResult,
        RunStatus,
    )
    from rehabpm.rt.graph import ConnectionSpec, Graph, GraphError
    from rehabpm.rt.ports import Freshness, InputPort, OutputPort, PortSpec
    from rehabpm.rt.stats import CycleStatistics

_HOMES = {
    "Component": "rehabpm.rt.component",
    "ComponentError": "rehabpm.rt.component",
    "ComponentState": "rehabpm.rt.component",
    "NoProperties": "rehabpm.rt.component",
    "Activity": "rehabpm.rt.deployment",
    "Deployment": "rehabpm.rt.deployment",
    "DeploymentError": "rehabpm.rt.deployment",
    "Clock": "rehabpm.rt.executors",
    "Executor": "rehabpm.rt.executors",
    "ExecutorKind": "rehabpm.rt.executors",
    "FaultKind": "rehabpm.rt.executors",
    "LockstepExecutor": "rehabpm.rt.executors",
    "OverrunPolicy": "rehabpm.rt.executors",
    "Plant": "rehabpm.rt.executors",
    "RealtimeExecutor": "rehabpm.rt.executors",
    "RunError": "rehabpm.rt.executors",
    "RunResult": "rehabpm.rt.executors",
    "RunStatus": "rehabpm.rt.executors",
    "ConnectionSpec": "rehabpm.rt.graph",
    "Graph": "rehabpm.rt.graph",
    "GraphError": "rehabpm.rt.graph",
    "Freshness": "rehabpm.rt.ports",
    "InputPort": "rehabpm.rt.ports",
    "OutputPort": "rehabpm.rt.ports",
    "PortSpec": "rehabpm.rt.ports",
    "CycleStatistics": "rehabpm.rt.stats",
}

__all__ = [
    "Activity",
    "Clock",
    "Component",
    "ComponentError",
    "ComponentState",
    "ConnectionSpec",
    "CycleStatistics",
    "Deployment",
    "DeploymentError",
    "Executor",
    "ExecutorKind",
    "FaultKind",
    "Freshness",
    "Graph",
    "GraphError",
    "InputPort",
    "LockstepExecutor",
    "NoProperties",
    "OutputPort",
    "OverrunPolicy",
    "Plant",
    "PortSpec",
    "RealtimeExecutor",
    "RunError",
    "RunResult",
    "RunStatus",
]


__getattr__, __dir__ = lazy_names(__name__, globals(), _HOMES)
