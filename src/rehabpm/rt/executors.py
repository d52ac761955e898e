"""Executors: run a built graph every period, with a simulated or a wall clock.

Both run the same cycle: the plant (the twin, standing in for the hardware)
advances one period, then every active component updates in the graph's
order. Both configure and start the components first (a component that
refuses stops the run before any cycle) and stop them at the end in
reverse order, so the cards go to their safe state last in, first out.

- :class:`LockstepExecutor`: simulated clock, as fast as the machine allows;
  deterministic (same graph, plant and seed give the same values).
- :class:`RealtimeExecutor`: absolute deadlines on the monotonic clock, on
  its own thread with ``SCHED_FIFO``, CPU affinity, locked memory and a
  frozen garbage collector where the OS permits (:mod:`.realtime` reports
  which took effect), and an overrun policy.

Fault handling: an exception in a component's ``update`` (the component
goes to ``Exception``), or too many overruns in a row under the ``fault``
policy, stops every component at once and ends the run with
``status = RunStatus.FAULT`` and the reason.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import Enum, StrEnum
from typing import Any, Protocol

import numpy as np

from rehabpm.rt.component import ComponentError, ComponentState
from rehabpm.rt.graph import Graph
from rehabpm.rt.realtime import RealtimeSetup, helper_setup, sleep_until_ns
from rehabpm.rt.stats import CycleStatistics

__all__ = [
    "Clock",
    "Executor",
    "ExecutorKind",
    "FaultKind",
    "LockstepExecutor",
    "OverrunPolicy",
    "Plant",
    "RealtimeExecutor",
    "RunError",
    "RunResult",
    "RunStatus",
]


GIL_SWITCH_INTERVAL_S = 1e-4
"""How long another Python thread may keep the GIL while the real-time loop waits for it."""


class Plant(Protocol):
    """What stands behind the cards: advanced by the executor every period."""

    def advance(self, duration_s: float) -> None: ...


class RunError(RuntimeError):
    """The run could not start (a component refused to configure or start)."""


class RunStatus(StrEnum):
    """How a run ended."""

    COMPLETED = "completed"
    """It ran for the whole duration."""
    FAULT = "fault"
    """It stopped early on a fault (:class:`FaultKind` says which)."""
    STOPPED = "stopped"
    """It was asked to stop (:meth:`Executor.request_stop`)."""


class FaultKind(StrEnum):
    """What stopped a run with :attr:`RunStatus.FAULT`."""

    COMPONENT = "component"
    """A component's update raised (``RunResult.fault_component`` names it)."""
    OVERRUNS = "overruns"
    """Too many deadline overruns in a row (``OverrunPolicy.FAULT``)."""


class ExecutorKind(StrEnum):
    LOCKSTEP = "lockstep"
    """Simulated clock: the plant advances one period, then one cycle runs."""
    REALTIME = "realtime"
    """Wall clock: absolute deadlines on a real-time thread."""


class OverrunPolicy(Enum):
    COUNT = "count"
    """Count overruns, run every cycle (late)."""
    SKIP = "skip"
    """Count, and skip the cycles whose deadline has already passed."""
    FAULT = "fault"
    """Count, and stop the run with a fault after ``fault_after`` overruns in a row."""


class Clock:
    """The executor's time, a resource components read (``resources["clock"]``)."""

    __slots__ = ("cycle", "monotonic_epoch_ns", "now_s", "period_s")

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self.now_s = 0.0
        self.cycle = 0
        self.monotonic_epoch_ns: int | None = None
        """Real time only: ``CLOCK_MONOTONIC`` (ns) at ``now_s = 0``, for other processes."""


@dataclass
class RunResult:
    status: RunStatus
    fault: str | None
    """Why the run faulted, in words (for people; judge by ``fault_kind``)."""
    cycles: int
    simulated_s: float
    wall_s: float
    statistics: dict
    executor: dict
    component_states: dict[str, str]
    trace: dict[str, np.ndarray] = field(default_factory=dict)
    trace_time_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    fault_kind: FaultKind | None = None
    fault_component: str | None = None

    @property
    def realtime_factor(self) -> float:
        return self.simulated_s / self.wall_s if self.wall_s > 0 else float("inf")


class Executor:
    """Common part of both executors."""

    kind: ExecutorKind

    def __init__(
        self,
        graph: Graph,
        *,
        period_s: float,
        plant: Plant | None = None,
        resources: Mapping[str, Any] | None = None,
        trace: Sequence[str] = (),
    ) -> None:
        if not (period_s > 0.0 and np.isfinite(period_s)):
            raise ValueError(f"executor: period_s must be a positive time, got {period_s}")
        self.graph = graph
        self.period_s = float(period_s)
        self.plant = plant
        self.clock = Clock(self.period_s)
        self.resources = {**dict(resources or {}), "clock": self.clock}
        self.trace_names = list(trace)
        for name in self.trace_names:
            component, _, port = name.partition(".")
            if component not in graph.by_name or port not in graph.by_name[component].output_ports:
                raise ValueError(f"executor: cannot trace {name!r}: not an output 'component.port'")
        self.statistics: CycleStatistics | None = None
        self._stop_requested = False
        self._fault: str | None = None
        self._fault_kind: FaultKind | None = None
        self._fault_component: str | None = None

    # -- lifecycle ---------------------------------------------------------- #

    def _prepare(self, n_cycles: int) -> None:
        order = self.graph.order
        self.statistics = CycleStatistics(n_cycles, [c.name for c in order])
        self._trace = {
            name: np.zeros(
                (n_cycles, *self._port(name).spec.shape), dtype=self._port(name).spec.dtype
            )
            for name in self.trace_names
        }
        self._trace_ports = [(self._trace[n], self._port(n)) for n in self.trace_names]
        self._trace_time = np.zeros(n_cycles)
        self._trace_rows = n_cycles
        self._traced_rows = 0
        # Bound once: the cycle calls each component's update with no lookups.
        self._updates = [component.update for component in order]
        self._fault = None
        self._fault_kind = None
        self._fault_component = None
        self._stop_requested = False
        self.clock.now_s = 0.0
        self.clock.cycle = 0
        for component in order:
            if component.state is ComponentState.PRE_OPERATIONAL:
                if not component.configure(self.resources):
                    why = component.error_reason or "configure_hook returned False"
                    raise RunError(f"{component.name} refused to configure: {why}")
        started = []
        for component in order:
            try:
                ok = component.start()
            except ComponentError:
                ok = False
            if not ok:
                for other in reversed(started):
                    other.stop()
                why = f": {component.error_reason}" if component.error_reason else ""
                raise RunError(
                    f"{component.name} refused to start (state {component.state.value}){why}"
                )
            started.append(component)

    def _cycles(self, duration_s: float) -> int:
        """``duration_s`` in periods; it must be a positive whole number of them."""
        n = round(duration_s / self.period_s)
        if n < 1 or abs(n * self.period_s - duration_s) > 1e-9 * max(duration_s, 1.0):
            raise ValueError(
                f"run: duration {duration_s} s must be a positive multiple of {self.period_s} s"
            )
        return n

    def _port(self, name: str):
        component, _, port = name.partition(".")
        return self.graph.by_name[component].output_ports[port]

    def _shutdown(self) -> None:
        for component in reversed(self.graph.order):
            if component.is_active:
                component.stop()

    def request_stop(self) -> None:
        """Ask the loop to end after the current cycle (thread-safe)."""
        self._stop_requested = True

    def _cycle(self, row: int) -> bool:
        """One cycle of the components; ``False`` on a fault (the components are stopped)."""
        component_ns = self.statistics.component_ns[row]
        clock = time.perf_counter_ns
        i = 0
        start = t0 = clock()
        try:
            for update in self._updates:
                update()
                t1 = clock()
                component_ns[i] = t1 - t0
                t0 = t1
                i += 1
        except Exception as exc:  # the component is in Exception; fault handling
            component = self.graph.order[i]
            self._fault = f"{component.name}: {type(exc).__name__}: {exc}"
            self._fault_kind = FaultKind.COMPONENT
            self._fault_component = component.name
            self._shutdown()
            return False
        self._compute_ns = t0 - start
        # Traced rows are the completed cycles, in order (none for a fault cycle).
        traced = self._traced_rows
        if traced < self._trace_rows:
            self._trace_time[traced] = self.clock.now_s
            for array, port in self._trace_ports:
                array[traced] = port.value
            self._traced_rows = traced + 1
        return True

    def _result(self, status: RunStatus, wall_s: float, extra: dict) -> RunResult:
        stats = self.statistics
        n = self._traced_rows if self._trace_ports else 0
        return RunResult(
            status=status,
            fault=self._fault,
            fault_kind=self._fault_kind,
            fault_component=self._fault_component,
            cycles=stats.cycles,
            simulated_s=stats.cycles * self.period_s,
            wall_s=wall_s,
            statistics=stats.summary(),
            executor={"kind": self.kind.value, "period_s": self.period_s, **extra},
            component_states={c.name: c.state.value for c in self.graph.order},
            trace={name: array[:n].copy() for name, array in self._trace.items()},
            trace_time_s=self._trace_time[:n].copy(),
        )


class LockstepExecutor(Executor):
    """Simulated clock: advance the plant one period, run one cycle; as fast as possible."""

    kind = ExecutorKind.LOCKSTEP

    def run(
        self,
        duration_s: float,
        *,
        progress: Callable[[CycleStatistics, float], None] | None = None,
        progress_every: int = 250,
    ) -> RunResult:
        n = self._cycles(duration_s)
        self._prepare(n)
        stats = self.statistics
        clock = time.perf_counter_ns
        wall_start = clock()
        status = RunStatus.COMPLETED
        # Bound once: the loop below runs every period.
        advance = self.plant.advance if self.plant is not None else None
        period_s, sim_clock, plant_ns = self.period_s, self.clock, stats.plant_ns
        cycle, close = self._cycle, stats.close_cycle
        for k in range(n):
            t0 = clock()
            if advance is not None:
                try:
                    advance(period_s)
                except BaseException:
                    self._shutdown()  # the cards go safe before the error leaves
                    raise
            plant_ns[k] = clock() - t0
            sim_clock.cycle = k
            sim_clock.now_s = (k + 1) * period_s
            if not cycle(k):
                close(k, clock() - t0, False)
                status = RunStatus.FAULT
                break
            close(k, self._compute_ns, False)
            if self._stop_requested:
                status = RunStatus.STOPPED
                break
            if progress is not None and k % progress_every == 0:
                progress(stats, sim_clock.now_s)
        wall_s = (clock() - wall_start) / 1e9
        if status is not RunStatus.FAULT:
            self._shutdown()
        if progress is not None:
            progress(stats, self.clock.now_s)
        simulated = {"taken": False, "detail": "lockstep executor: simulated clock"}
        keys = (
            "absolute_sleep",
            "sched_fifo",
            "affinity",
            "locked_memory",
            "timer_slack",
            "gc_frozen",
        )
        return self._result(status, wall_s, {"realtime": {key: simulated for key in keys}})


class RealtimeExecutor(Executor):
    """Wall clock: absolute deadlines on the monotonic clock, on a real-time thread."""

    kind = ExecutorKind.REALTIME

    def __init__(
        self,
        graph: Graph,
        *,
        period_s: float,
        plant: Plant | None = None,
        resources: Mapping[str, Any] | None = None,
        trace: Sequence[str] = (),
        priority: int | None = None,
        cpu: int | None = None,
        lock_memory: bool = True,
        overrun_policy: OverrunPolicy = OverrunPolicy.COUNT,
        fault_after: int = 10,
        spin_s: float = 0.0,
    ) -> None:
        super().__init__(graph, period_s=period_s, plant=plant, resources=resources, trace=trace)
        if fault_after < 1:
            raise ValueError(f"executor: fault_after must be >= 1, got {fault_after}")
        if not 0.0 <= spin_s < period_s:
            raise ValueError(f"executor: spin_s must be in [0, period_s), got {spin_s}")
        self.spin_ns = round(spin_s * 1e9)
        self.start_at_ns: int | None = None
        """``CLOCK_MONOTONIC`` (ns) of the first deadline, when processes start together;
        ``None``: one period after the loop is ready. A time already past starts at once."""
        self.priority = priority
        self.cpu = cpu
        self.lock_memory = lock_memory
        self.overrun_policy = OverrunPolicy(overrun_policy)
        self.fault_after = fault_after

    def run(
        self,
        duration_s: float,
        *,
        progress: Callable[[CycleStatistics, float], None] | None = None,
        progress_interval_s: float = 0.25,
    ) -> RunResult:
        n = self._cycles(duration_s)
        self._prepare(n)
        outcome: dict[str, Any] = {}
        # Other Python threads (recorder, bridges) hold the GIL for up to the
        # switch interval (5 ms by default) before the loop can take it back.
        switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
        # This thread waits for the loop and reports progress: a helper of the loop
        # (realtime.helper_setup: a normal-class thread asking for the GIL would make
        # the loop wait on the fair scheduler).
        helper = helper_setup(self.priority, self.cpu)
        helper_report = helper.apply_scheduling()
        thread = threading.Thread(
            target=self._loop, args=(n, outcome), name="rehabpm-rt", daemon=True
        )
        try:
            thread.start()
            while thread.is_alive():
                thread.join(progress_interval_s if progress is not None else None)
                if progress is not None:
                    progress(self.statistics, self.clock.now_s)
        finally:
            helper.undo()
            sys.setswitchinterval(switch_interval)
        setup = outcome.setdefault("setup", {})
        setup["gil_switch_interval"] = {
            "taken": True,
            "detail": f"sys.setswitchinterval({GIL_SWITCH_INTERVAL_S}) during the run",
        }
        setup["waiting_thread"] = {
            "taken": helper_report["sched_fifo"]["taken"],
            "detail": f"{helper_report['sched_fifo']['detail']}; "
            f"{helper_report['affinity']['detail']}",
        }
        if "error" in outcome:
            raise outcome["error"]
        return self._result(outcome["status"], outcome["wall_s"], {
            "realtime": outcome["setup"], "overrun_policy": self.overrun_policy.value,
            "fault_after": self.fault_after, "spin_s": self.spin_ns / 1e9,
        })  # fmt: skip

    def _loop(self, n: int, outcome: dict) -> None:
        setup = RealtimeSetup(priority=self.priority, cpu=self.cpu, lock_memory=self.lock_memory)
        try:
            outcome["setup"] = setup.apply()
            outcome["status"], outcome["wall_s"] = self._timed_loop(n)
        except BaseException as exc:
            self._shutdown()
            outcome["error"] = exc
        finally:
            setup.undo()

    def _timed_loop(self, n: int) -> tuple[str, float]:
        stats = self.statistics
        period_ns = round(self.period_s * 1e9)
        now = time.monotonic_ns
        perf = time.perf_counter_ns
        start = now() + period_ns
        if self.start_at_ns is not None and self.start_at_ns > start:
            start = self.start_at_ns
        self.late_start_ns = max(start - (self.start_at_ns or start), 0)
        self.clock.monotonic_epoch_ns = start - period_ns
        status = RunStatus.COMPLETED
        k = 0
        deadline = start
        spin_ns = self.spin_ns
        while k < n:
            if spin_ns:
                # Sleep to shortly before the deadline, then spin: the CPU stays
                # awake (no C-state exit, warm caches) at the cost of spin_s per cycle.
                sleep_until_ns(deadline - spin_ns)
                while now() < deadline:
                    pass
            else:
                sleep_until_ns(deadline)
            woke = now()
            row = stats.slot()  # executed cycles, not deadlines (skips leave no gaps)
            stats.record_wakeup(row, woke - deadline)
            t0 = perf()
            if self.plant is not None:
                self.plant.advance(self.period_s)
            stats.plant_ns[row] = perf() - t0
            self.clock.cycle = k
            self.clock.now_s = (deadline - start) / 1e9 + self.period_s
            ok = self._cycle(row)
            next_deadline = deadline + period_ns
            overrun = now() > next_deadline
            stats.close_cycle(row, self._compute_ns if ok else perf() - t0, overrun)
            if not ok:
                status = RunStatus.FAULT
                break
            if self._stop_requested:
                status = RunStatus.STOPPED
                break
            k += 1
            deadline = next_deadline
            if overrun:
                if (
                    self.overrun_policy is OverrunPolicy.FAULT
                    and stats.consecutive_overruns >= self.fault_after
                ):
                    self._fault_kind = FaultKind.OVERRUNS
                    self._fault = (
                        f"{stats.consecutive_overruns} deadline overruns in a row "
                        f"(limit {self.fault_after})"
                    )
                    self._shutdown()
                    status = RunStatus.FAULT
                    break
                if self.overrun_policy is OverrunPolicy.SKIP:
                    late = now() - deadline
                    if late > 0:
                        skip = late // period_ns + 1
                        skip = min(skip, n - k)
                        stats.skipped_cycles += skip
                        k += skip
                        deadline += skip * period_ns
        wall_s = (now() - start + period_ns) / 1e9
        if status is not RunStatus.FAULT:
            self._shutdown()
        return status, wall_s
