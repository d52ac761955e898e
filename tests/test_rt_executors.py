"""Executors: the lockstep cycle with a fake plant, fault handling, and short real-time runs.

No test asserts a timing: the real-time runs check what happened (cycles, states,
reports, policies), never how fast.
"""

from __future__ import annotations

import gc
import os
import threading
import time

import numpy as np
import pytest
from pydantic import BaseModel, ConfigDict

from rehabpm.rt import (
    Component,
    ComponentError,
    ConnectionSpec,
    Freshness,
    Graph,
    LockstepExecutor,
    OverrunPolicy,
    PortSpec,
    RealtimeExecutor,
    RunError,
)

PERIOD = 0.001


class FakePlant:
    def __init__(self) -> None:
        self.calls = 0
        self.time_s = 0.0

    def advance(self, duration_s: float) -> None:
        self.calls += 1
        self.time_s += duration_s


class BrokenPlant:
    def advance(self, duration_s: float) -> None:
        raise OSError("plant unplugged")


class Logged(Component):
    """Appends its name to ``resources["log"]`` when stopped."""

    def stop_hook(self) -> None:
        self.resources.get("log", []).append(self.name)


class Source(Logged):
    outputs = (PortSpec("y", (2,), unit="m"),)

    def configure_hook(self) -> bool:
        self.count = 0
        return True

    def update_hook(self) -> None:
        self.count += 1
        self.output("y").write([self.count, -self.count])


class Gain(Logged):
    inputs = (PortSpec("x", (2,), unit="m"),)
    outputs = (PortSpec("y", (2,), unit="m"),)

    def update_hook(self) -> None:
        _, x = self.input("x").read()
        self.output("y").write(10.0 * x)


class Sink(Logged):
    inputs = (PortSpec("x", (2,), unit="m"),)

    def configure_hook(self) -> bool:
        self.seen: list[tuple[Freshness, list[float]]] = []
        return True

    def update_hook(self) -> None:
        fresh, x = self.input("x").read()
        self.seen.append((fresh, x.tolist()))


class Probe(Logged):
    """Writes ``[clock.now_s, plant.time_s, plant.calls]`` as seen during its update."""

    outputs = (PortSpec("t", (3,), unit="s,s,-"),)
    requires = ("plant",)

    def update_hook(self) -> None:
        plant, clock = self.resources["plant"], self.resources["clock"]
        self.output("t").write([clock.now_s, plant.time_s, plant.calls])


class CountedProperties(BaseModel):
    model_config = ConfigDict(extra="forbid")
    at: int = 3


class Faulty(Gain):
    """Raises in its ``at``-th update."""

    Properties = CountedProperties

    def configure_hook(self) -> bool:
        self.count = 0
        return True

    def update_hook(self) -> None:
        self.count += 1
        if self.count == self.properties.at:
            raise RuntimeError(f"boom at cycle {self.count}")
        super().update_hook()


class StopAt(Logged):
    """In its ``at``-th update: sets ``resources["event"]`` and calls ``resources["stop"]``."""

    Properties = CountedProperties

    def configure_hook(self) -> bool:
        self.count = 0
        return True

    def update_hook(self) -> None:
        self.count += 1
        if self.count == self.properties.at:
            self.resources["event"].set()
            self.resources["stop"]()


class RefuseStart(Sink):
    def start_hook(self) -> bool:
        return False


class RefuseConfigure(Sink):
    def configure_hook(self) -> bool:
        return False


class NeedsCard(Logged):
    requires = ("card",)


class SleeperProperties(BaseModel):
    model_config = ConfigDict(extra="forbid")
    sleep_s: float = 0.003


class Sleeper(Logged):
    """Blocks in every update (longer than the period: every cycle overruns)."""

    Properties = SleeperProperties

    def update_hook(self) -> None:
        time.sleep(self.properties.sleep_s)


def chain(*extra: Component, sink: type[Component] = Sink) -> Graph:
    """Declared out of order (sink, gain, source): the graph orders them src, gain, sink."""
    return Graph(
        [sink("sink"), Gain("gain"), Source("src"), *extra],
        [ConnectionSpec("src.y", "gain.x"), ConnectionSpec("gain.y", "sink.x")],
    )


def lockstep(graph: Graph, log: list, plant=None, **kw) -> LockstepExecutor:
    plant = plant if plant is not None else FakePlant()
    return LockstepExecutor(
        graph, period_s=PERIOD, plant=plant, resources={"log": log, "plant": plant}, **kw
    )


def counter_rows(n: int, scale: float = 1.0) -> np.ndarray:
    k = np.arange(1, n + 1, dtype=float)
    return scale * np.column_stack([k, -k])


# -- lockstep ------------------------------------------------------------------ #


def test_lockstep_cycle_plant_first_then_components_in_order() -> None:
    log: list[str] = []
    plant = FakePlant()
    graph = chain(Probe("probe"))
    ex = lockstep(graph, log, plant, trace=["src.y", "gain.y", "probe.t"])
    result = ex.run(0.01)
    n = 10
    k = np.arange(n)
    assert result.status == "completed"
    assert result.fault is None
    assert result.cycles == n
    assert result.simulated_s == pytest.approx(0.01)
    assert plant.calls == n
    assert plant.time_s == pytest.approx(0.01)
    assert [c.name for c in graph.order] == ["src", "gain", "sink", "probe"]
    probe = result.trace["probe.t"]
    assert probe.shape == (n, 3)
    np.testing.assert_array_equal(probe[:, 0], (k + 1) * PERIOD)  # clock.now_s
    np.testing.assert_allclose(probe[:, 1], (k + 1) * PERIOD, rtol=0, atol=1e-15)  # plant first
    np.testing.assert_array_equal(probe[:, 2], k + 1)  # one advance per cycle
    np.testing.assert_array_equal(result.trace_time_s, (k + 1) * PERIOD)
    assert ex.clock.now_s == n * PERIOD
    assert ex.clock.cycle == n - 1
    # data flows within the cycle: no hidden sample delay
    np.testing.assert_array_equal(result.trace["src.y"], counter_rows(n))
    np.testing.assert_array_equal(result.trace["gain.y"], counter_rows(n, 10.0))
    assert graph.by_name["sink"].seen == [
        (Freshness.NEW, [10.0 * i, -10.0 * i]) for i in range(1, n + 1)
    ]


def test_lockstep_result_reports_statistics_states_and_stop_order() -> None:
    log: list[str] = []
    graph = chain(Probe("probe"))
    result = lockstep(graph, log).run(0.005)
    stats = result.statistics
    assert stats["cycles"] == 5
    assert {"median", "p99", "max"} <= set(stats["compute_us"])
    assert stats["compute_us"]["samples"] == 5
    assert stats["plant_us"]["samples"] == 5
    assert list(stats["components_us"]) == ["src", "gain", "sink", "probe"]
    assert (stats["overruns"], stats["skipped_cycles"]) == (0, 0)
    assert stats["wakeup_latency_us"] is None
    assert (result.executor["kind"], result.executor["period_s"]) == ("lockstep", PERIOD)
    assert result.component_states == dict.fromkeys(["src", "gain", "sink", "probe"], "Stopped")
    assert log == ["probe", "sink", "gain", "src"]  # reverse of the execution order
    assert result.trace == {}


def test_lockstep_progress_is_called_every_n_cycles_and_at_the_end() -> None:
    calls = []
    lockstep(chain(), []).run(
        0.01, progress=lambda s, now: calls.append((s.cycles, now)), progress_every=4
    )
    assert [c for c, _ in calls] == [1, 5, 9, 10]
    assert [now for _, now in calls] == pytest.approx([0.001, 0.005, 0.009, 0.010])


@pytest.mark.parametrize("duration", [0.0105, 0.0025, 0.0004, 0.0, -0.01])
def test_lockstep_duration_must_be_a_positive_multiple_of_the_period(duration) -> None:
    log: list[str] = []
    graph = chain()
    with pytest.raises(ValueError, match=r"must be a positive multiple of 0\.001 s"):
        lockstep(graph, log).run(duration)
    assert all(c.state.value == "PreOperational" for c in graph.order)


@pytest.mark.parametrize("period", [0.0, -0.001, float("inf"), float("nan")])
def test_executor_period_must_be_positive_and_finite(period) -> None:
    with pytest.raises(ValueError, match="period_s must be a positive time"):
        LockstepExecutor(chain(), period_s=period)


@pytest.mark.parametrize("name", ["gain.x", "nope.y", "src", "src.z"])
def test_executor_trace_must_name_an_output(name) -> None:
    with pytest.raises(ValueError, match=f"cannot trace '{name}'"):
        LockstepExecutor(chain(), period_s=PERIOD, trace=[name])


def test_lockstep_exception_in_update_faults_and_stops_the_others() -> None:
    log: list[str] = []
    plant = FakePlant()
    graph = Graph(
        [Sink("sink"), Faulty("bad", {"at": 3}), Source("src"), Probe("probe")],
        [ConnectionSpec("src.y", "bad.x"), ConnectionSpec("bad.y", "sink.x")],
    )
    result = lockstep(graph, log, plant, trace=["src.y"]).run(0.01)
    assert result.status == "fault"
    assert result.fault == "bad: RuntimeError: boom at cycle 3"
    assert result.cycles == 3
    assert plant.calls == 3
    assert result.component_states == {
        "src": "Stopped",
        "bad": "Exception",
        "sink": "Stopped",
        "probe": "Stopped",
    }
    assert graph.by_name["bad"].error_reason == "RuntimeError: boom at cycle 3"
    # its exception_hook ran stop_hook first; then the others, last in first out
    assert log == ["bad", "probe", "sink", "src"]
    # the components after the faulty one did not run in the fault cycle
    assert len(graph.by_name["sink"].seen) == 2


def test_lockstep_start_refusal_stops_the_started_ones() -> None:
    log: list[str] = []
    plant = FakePlant()
    graph = chain(sink=RefuseStart)
    with pytest.raises(RunError, match=r"^sink refused to start \(state Stopped\)$"):
        lockstep(graph, log, plant).run(0.01)
    assert {c.name: c.state.value for c in graph.order} == {
        "src": "Stopped",
        "gain": "Stopped",
        "sink": "Stopped",
    }
    assert log == ["gain", "src"]
    assert plant.calls == 0


def test_lockstep_configure_refusal_raises_before_any_cycle() -> None:
    log: list[str] = []
    plant = FakePlant()
    graph = chain(sink=RefuseConfigure)
    with pytest.raises(RunError, match="sink refused to configure: configure_hook returned False"):
        lockstep(graph, log, plant).run(0.01)
    assert [c.state.value for c in graph.order] == ["Stopped", "Stopped", "PreOperational"]
    assert log == []
    assert plant.calls == 0


def test_lockstep_missing_resource_raises_component_error() -> None:
    graph = Graph([Source("src"), NeedsCard("io")], [])
    with pytest.raises(ComponentError, match=r"io \(NeedsCard\) needs the resources \['card'\]"):
        LockstepExecutor(graph, period_s=PERIOD).run(0.01)
    assert graph.by_name["io"].state.value == "PreOperational"


def test_lockstep_request_stop_ends_the_run_after_the_cycle() -> None:
    log: list[str] = []
    holder: list[LockstepExecutor] = []
    plant = FakePlant()
    graph = chain(StopAt("stopper", {"at": 4}))
    ex = LockstepExecutor(
        graph,
        period_s=PERIOD,
        plant=plant,
        trace=["src.y"],
        resources={
            "log": log,
            "event": threading.Event(),
            "stop": lambda: holder[0].request_stop(),
        },
    )
    holder.append(ex)
    result = ex.run(1.0)
    assert result.status == "stopped"
    assert result.fault is None
    assert result.cycles == 4
    assert plant.calls == 4
    np.testing.assert_array_equal(result.trace["src.y"], counter_rows(4))
    assert set(result.component_states.values()) == {"Stopped"}
    assert log == ["stopper", "sink", "gain", "src"]


def test_two_lockstep_runs_of_fresh_graphs_give_identical_traces() -> None:
    names = ["src.y", "gain.y", "probe.t"]
    results = [lockstep(chain(Probe("probe")), [], trace=names).run(0.05) for _ in range(2)]
    a, b = results
    assert a.cycles == b.cycles == 50
    for name in names:
        assert a.trace[name].tobytes() == b.trace[name].tobytes()
    assert a.trace_time_s.tobytes() == b.trace_time_s.tobytes()


def test_lockstep_trace_after_a_fault_holds_only_written_rows() -> None:
    graph = Graph([Source("src"), Faulty("bad", {"at": 3})], [ConnectionSpec("src.y", "bad.x")])
    result = LockstepExecutor(graph, period_s=PERIOD, trace=["src.y"]).run(0.01)
    assert result.status == "fault"
    rows = result.trace_time_s.shape[0]
    np.testing.assert_array_equal(result.trace_time_s, (np.arange(rows) + 1) * PERIOD)
    np.testing.assert_array_equal(result.trace["src.y"], counter_rows(rows))


def test_lockstep_plant_exception_stops_the_components() -> None:
    log: list[str] = []
    graph = chain()
    with pytest.raises(OSError, match="plant unplugged"):
        lockstep(graph, log, BrokenPlant()).run(0.01)
    assert [c.state.value for c in graph.order] == ["Stopped"] * 3
    assert log == ["sink", "gain", "src"]


# -- real time ----------------------------------------------------------------- #

REPORT_KEYS = {"sched_fifo", "affinity", "locked_memory", "gc_frozen", "absolute_sleep"}


def realtime(graph: Graph, log: list, **kw) -> RealtimeExecutor:
    plant = kw.pop("plant", FakePlant())
    resources = {"log": log, "plant": plant, **kw.pop("resources", {})}
    return RealtimeExecutor(
        graph, period_s=PERIOD, plant=plant, resources=resources, lock_memory=False, **kw
    )


def first_allowed_cpu() -> int:
    return min(os.sched_getaffinity(0))


@pytest.mark.parametrize(
    ("priority", "cpu"), [(None, None), (10, "allowed")], ids=["plain", "fifo-pinned"]
)
def test_realtime_short_run_completes_and_reports_its_setup(priority, cpu) -> None:
    cpu = first_allowed_cpu() if cpu == "allowed" else None
    log: list[str] = []
    plant = FakePlant()
    graph = chain()
    gc_enabled = gc.isenabled()
    affinity = os.sched_getaffinity(0)
    ex = realtime(graph, log, plant=plant, priority=priority, cpu=cpu, trace=["src.y"])
    result = ex.run(0.2)
    n = 200
    assert result.status == "completed"
    assert result.fault is None
    assert result.cycles == n
    assert plant.calls == n
    np.testing.assert_array_equal(result.trace["src.y"], counter_rows(n))
    np.testing.assert_allclose(result.trace_time_s, (np.arange(n) + 1) * PERIOD, rtol=0, atol=1e-12)
    report = result.executor["realtime"]
    assert set(report) >= REPORT_KEYS
    for item in report.values():
        assert set(item) == {"taken", "detail"}
        assert isinstance(item["taken"], bool)
        assert isinstance(item["detail"], str)
        assert item["detail"]
    assert report["gc_frozen"] == {"taken": True, "detail": "gc.freeze() and gc.disable()"}
    assert report["locked_memory"] == {"taken": False, "detail": "not asked"}
    if priority is None:
        assert report["sched_fifo"] == {"taken": False, "detail": "not asked (priority not set)"}
        assert report["affinity"] == {"taken": False, "detail": "not asked (cpu not set)"}
    else:
        fifo = report["sched_fifo"]
        expected = "SCHED_FIFO priority 10" if fifo["taken"] else "SCHED_FIFO 10 refused: "
        assert fifo["detail"].startswith(expected)
        assert report["affinity"] == {"taken": True, "detail": f"pinned to CPU {cpu}"}
    assert result.executor["kind"] == "realtime"
    assert result.executor["overrun_policy"] == "count"
    assert result.executor["fault_after"] == 10
    stats = result.statistics
    assert stats["cycles"] == n
    assert stats["wakeup_latency_us"]["samples"] == n
    assert stats["compute_us"]["samples"] == n
    assert stats["skipped_cycles"] == 0
    assert result.component_states == dict.fromkeys(["src", "gain", "sink"], "Stopped")
    assert log == ["sink", "gain", "src"]
    # the settings were for the loop's thread and were undone
    assert gc.isenabled() == gc_enabled
    assert gc.get_freeze_count() == 0
    assert os.sched_getaffinity(0) == affinity


def test_realtime_waiting_thread_is_a_helper_of_the_loop_during_the_run() -> None:
    """The thread that waits (and reports progress) runs SCHED_FIFO one below the loop,
    on the loop's CPU, while the loop runs; it gets its own scheduling back after."""
    cpu = first_allowed_cpu()
    policy, param, affinity = (
        os.sched_getscheduler(0), os.sched_getparam(0).sched_priority, os.sched_getaffinity(0),
    )  # fmt: skip
    seen = []

    def progress(stats, now_s) -> None:
        seen.append(
            (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority, os.sched_getaffinity(0))
        )

    ex = realtime(chain(), [], priority=10, cpu=cpu)
    result = ex.run(0.3, progress=progress, progress_interval_s=0.05)
    report = result.executor["realtime"]["waiting_thread"]
    assert seen, "progress was not called"
    if report["taken"]:  # SCHED_FIFO allowed (root here)
        assert report["detail"] == f"SCHED_FIFO priority 9; pinned to CPU {cpu}"
        assert all(s == (os.SCHED_FIFO, 9, {cpu}) for s in seen), seen
    else:
        assert "refused" in report["detail"]
    assert (
        os.sched_getscheduler(0), os.sched_getparam(0).sched_priority, os.sched_getaffinity(0)
    ) == (policy, param, affinity)  # fmt: skip


def test_helper_priority_is_one_below_the_loop_and_never_below_1() -> None:
    from rehabpm.rt.realtime import helper_priority

    assert helper_priority(None) is None
    assert helper_priority(80) == 79
    assert helper_priority(2) == 1
    assert helper_priority(1) == 1


def test_realtime_fault_policy_stops_after_overruns_in_a_row() -> None:
    log: list[str] = []
    graph = chain(Sleeper("slow"))
    ex = realtime(graph, log, overrun_policy=OverrunPolicy.FAULT, fault_after=3)
    result = ex.run(0.1)
    assert result.status == "fault"
    assert result.fault == "3 deadline overruns in a row (limit 3)"
    assert result.cycles == 3
    assert result.statistics["overruns"] == 3
    assert result.statistics["max_consecutive_overruns"] == 3
    assert result.executor["overrun_policy"] == "fault"
    assert result.executor["fault_after"] == 3
    assert set(result.component_states.values()) == {"Stopped"}
    assert log == ["slow", "sink", "gain", "src"]


def test_realtime_skip_policy_skips_late_cycles() -> None:
    log: list[str] = []
    plant = FakePlant()
    graph = chain(Sleeper("slow"))
    n = 60
    result = realtime(graph, log, plant=plant, overrun_policy="skip").run(n * PERIOD)
    stats = result.statistics
    assert result.status == "completed"
    assert result.executor["overrun_policy"] == "skip"
    assert stats["skipped_cycles"] > 0
    assert result.cycles + stats["skipped_cycles"] == n
    assert stats["cycles"] == result.cycles == plant.calls
    assert stats["overruns"] == result.cycles  # each update outlasts the period
    assert stats["wakeup_latency_us"]["samples"] == result.cycles
    assert graph.by_name["src"].count == result.cycles
    assert set(result.component_states.values()) == {"Stopped"}


def test_realtime_skip_policy_trace_holds_every_executed_cycle() -> None:
    graph = chain(Sleeper("slow"))
    result = realtime(graph, [], overrun_policy="skip", trace=["src.y"]).run(0.06)
    assert result.statistics["skipped_cycles"] > 0
    np.testing.assert_array_equal(result.trace["src.y"], counter_rows(result.cycles))


def test_realtime_request_stop_from_another_thread() -> None:
    log: list[str] = []
    event = threading.Event()
    graph = chain(StopAt("marker", {"at": 5}))
    ex = realtime(graph, log, resources={"event": event, "stop": lambda: None})

    def stopper() -> None:
        if event.wait(5.0):
            ex.request_stop()

    thread = threading.Thread(target=stopper)
    thread.start()
    result = ex.run(5.0)
    thread.join()
    assert result.status == "stopped"
    assert result.fault is None
    assert result.cycles >= 5
    assert graph.by_name["marker"].count == result.cycles
    assert set(result.component_states.values()) == {"Stopped"}
    assert log == ["marker", "sink", "gain", "src"]


def test_realtime_exception_in_update_faults() -> None:
    log: list[str] = []
    graph = Graph(
        [Source("src"), Faulty("bad", {"at": 4}), Sink("sink")],
        [ConnectionSpec("src.y", "bad.x"), ConnectionSpec("bad.y", "sink.x")],
    )
    result = realtime(graph, log).run(0.1)
    assert result.status == "fault"
    assert result.fault == "bad: RuntimeError: boom at cycle 4"
    assert result.cycles == 4
    assert result.component_states == {"src": "Stopped", "bad": "Exception", "sink": "Stopped"}
    assert log == ["bad", "sink", "src"]


def test_realtime_plant_exception_reaches_the_caller_with_components_stopped() -> None:
    log: list[str] = []
    graph = chain()
    with pytest.raises(OSError, match="plant unplugged"):
        realtime(graph, log, plant=BrokenPlant()).run(0.01)
    assert [c.state.value for c in graph.order] == ["Stopped"] * 3
    assert log == ["sink", "gain", "src"]
    assert gc.get_freeze_count() == 0


def test_realtime_start_refusal_raises_before_the_thread() -> None:
    log: list[str] = []
    graph = chain(sink=RefuseStart)
    with pytest.raises(RunError, match="sink refused to start"):
        realtime(graph, log).run(0.01)
    assert log == ["gain", "src"]


@pytest.mark.parametrize(
    ("kwargs", "duration", "message"),
    [
        ({"fault_after": 0}, 0.01, "fault_after must be >= 1, got 0"),
        ({}, 0.0004, "must be a positive multiple"),
        ({}, 0.0, "must be a positive multiple"),
    ],
)
def test_realtime_argument_checks(kwargs, duration, message) -> None:
    with pytest.raises(ValueError, match=message):
        realtime(chain(), [], **kwargs).run(duration)
