"""A component framework in the spirit of Orocos RTT; it knows nothing of robots.

- :class:`Component` with typed ports, validated properties, hooks and the
  RTT lifecycle (:mod:`.component`);
- ports and connections with freshness (:mod:`.ports`);
- the graph, checked once, with its data-flow order (:mod:`.graph`);
- deployment files (:mod:`.deployment`);
- the lockstep and real-time executors and their statistics (:mod:`.executors`,
  :mod:`.stats`, :mod:`.realtime`).
"""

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
