"""The campaign's harness: the probe, one run of the paper's deployment, the verdicts.

A case is a function ``folder -> Outcome``. :func:`inject` and :func:`refused`
build the common ones (one fault injected while moving, a configuration that
must be refused); the others are in :mod:`.cases`. Verdicts are taken from
typed data only: the safety events' :class:`FaultCode` and :class:`Reaction`,
the run's :class:`RunStatus`, :class:`FaultKind` and ``fault_component``, the
final :class:`SafetyMode`, and for a refusal the exception's type, the
component that refused and at which :class:`Stage`, or the key of the file
its validation error names (:class:`Refusal`). Messages are kept for people.
"""

from __future__ import annotations

import enum
import time
from collections.abc import Callable, Collection, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from rehabpm.components.safety_events import FaultCode, Homing, Reaction, SafetyMode
from rehabpm.paths import PAPER_DEPLOYMENT
from rehabpm.rt import ComponentState, Graph, RunError
from rehabpm.run import Run, RunHooks, load_deployment, robot_of, run_deployment
from rehabpm.summary import RunSummary, SafetyEventRecord
from rehabpm.twin import Twin

__all__ = [
    "CONTROLLED",
    "IMMEDIATE",
    "Case",
    "CaseReaction",
    "Outcome",
    "Probe",
    "Refusal",
    "Stage",
    "inject",
    "injected_outcome",
    "refused",
    "refused_outcome",
    "run_case",
    "run_paper",
]

INJECT_AT_S = 4.0
COUNT_M = 1.0 / 50000.0  # one x1 count on limbs 1-3
TRACE_FILE = "trace.npz"

CONTROLLED = frozenset({Reaction.CONTROLLED, Reaction.IMMEDIATE})
"""Category 1 or worse."""
IMMEDIATE = frozenset({Reaction.IMMEDIATE})
PROTECTIVE = frozenset({Reaction.PROTECTIVE})


class CaseReaction(enum.Enum):
    """An outcome that is not a reaction of the safety layer (those are :class:`Reaction`)."""

    REFUSED_BEFORE_START = enum.auto()
    """The run never started: a configuration, a self-test or the homing refused it."""
    FAULT_STOP = enum.auto()
    """The executor stopped the run on a fault (:attr:`RunStatus.FAULT`)."""
    LOGGED = enum.auto()
    """Counted, and the run went on."""
    WATCHDOG_RELAY = enum.auto()
    """The hardware watchdog relay opened (the loop was not there to react)."""
    PROCESS_KILLED = enum.auto()
    """The process was killed; what it left on disk is judged."""


class Stage(enum.Enum):
    """Where a configuration was refused."""

    LOAD = enum.auto()
    """Reading the deployment or the robot file: no graph was built."""
    CONFIGURE = enum.auto()
    """A component's configure refused (it stays PreOperational)."""
    START = enum.auto()
    """A component's start refused (it stays Stopped)."""


@dataclass(frozen=True)
class Refusal:
    """How a configuration was refused: what a refused case expects, and what it saw."""

    error: type[Exception]
    stage: Stage | None
    """``None``: a graph was built but no component says it refused."""
    component: str | None = None
    """The component that refused (:attr:`Stage.CONFIGURE`, :attr:`Stage.START`)."""
    key: tuple[str | int, ...] | None = None
    """The file's key its validation error names (pydantic's ``loc``)."""
    problem: str | None = None
    """What the validation error says of it (pydantic's error ``type``, e.g. ``missing``)."""

    @classmethod
    def of(cls, exc: Exception, graph: Graph | None) -> Refusal:
        """What refused ``exc``; ``graph`` is the run's graph if it was built."""
        component = stage = None
        if graph is None:
            stage = Stage.LOAD
        else:
            refusing = [c for c in graph.order if c.error_reason]
            if refusing:
                component = refusing[0].name
                pre = refusing[0].state is ComponentState.PRE_OPERATIONAL
                stage = Stage.CONFIGURE if pre else Stage.START
        key = problem = None
        component_errors = getattr(exc, "component_errors", ())
        if component_errors:  # a deployment's component refused its properties
            component = component_errors[0].component
        validation = _validation_error(exc)
        if validation is not None:
            first = validation.errors()[0]
            key, problem = tuple(first["loc"]), first["type"]
        return cls(type(exc), stage, component, key, problem)

    def matches(self, seen: Refusal) -> bool:
        """Whether ``seen`` is this expected refusal."""
        return (
            issubclass(seen.error, self.error)
            and seen.stage is self.stage
            and all(
                getattr(self, name) is None or getattr(self, name) == getattr(seen, name)
                for name in ("component", "key", "problem")
            )
        )

    def to_dict(self) -> dict:
        return {
            "error": self.error.__name__,
            "stage": None if self.stage is None else self.stage.name,
            "component": self.component,
            "key": None if self.key is None else list(self.key),
            "problem": self.problem,
        }


def _validation_error(exc: BaseException) -> ValidationError | None:
    """The pydantic error behind ``exc``: the one a deployment's component error carries, or
    the one kept as its context when re-raised ``from None``."""
    for refused in getattr(exc, "component_errors", ()):
        if refused.validation is not None:
            return refused.validation
    seen: set[int] = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, ValidationError):
            return exc
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return None


@dataclass
class Outcome:
    """What a case measured, and the data its verdict is taken from."""

    injected_at_s: float | None
    detected_after_s: float | None
    reaction: Reaction | CaseReaction
    max_overshoot_m: float
    final_brakes_engaged: bool
    final_dac_volts: list[float]
    passed: bool
    measured: dict = field(default_factory=dict)
    summary: RunSummary | None = None
    """The run's summary (its events, status and final state), when it ran."""
    probe: Probe | None = None
    """The true joints, power and brakes at every period, when it ran."""
    refusal: Refusal | None = None
    """What refused the run, for a refused case."""
    twin: dict | None = None
    """The twin at the end: ``time_s``, ``brakes_engaged`` (4), ``amplifier_enabled``."""
    limits: dict = field(default_factory=dict)
    """The criterion in numbers (codes, reactions, limits)."""


@dataclass(frozen=True)
class Case:
    id: str
    description: str
    criterion: str
    run: Callable[[Path], Outcome]
    fast: bool = True
    """Part of the test suite's quick campaign."""
    wall_clock: bool = False
    """Judged on the wall clock (the real-time executor, a process's timing): it runs
    alone, never beside another case (:func:`~.campaign.run_campaign`)."""


# --------------------------------------------------------------------------- #
# Probe and runs
# --------------------------------------------------------------------------- #

Action = Callable[[Twin, "Probe"], None]


class Probe:
    """Called before every period: injects at the chosen times, follows the true joints.

    An action is called with the twin and the probe (``probe.graph`` is the run's
    graph, ``probe.notes`` a scratch dict the case's actions share).
    """

    def __init__(
        self,
        injections: Iterable[tuple[float, Action]] = (),
        per_cycle: Callable[[Twin, float, Probe], None] | None = None,
    ):
        self.injections = sorted(injections, key=lambda item: item[0])
        self.per_cycle = per_cycle
        self.q_true: list[list[float]] = []
        self.powered: list[bool] = []
        self.braked: list[bool] = []
        self.times: list[float] = []
        self.graph: Graph | None = None
        self.notes: dict[str, Any] = {}

    def on_graph(self, graph: Graph) -> None:
        self.graph = graph

    def __call__(self, twin: Twin, t: float) -> None:
        while self.injections and t >= self.injections[0][0] - 1e-12:
            _, action = self.injections.pop(0)
            action(twin, self)
        if self.per_cycle is not None:
            self.per_cycle(twin, t, self)
        q, powered, braked, _ = twin.drive_status()
        self.times.append(t)
        self.q_true.append(q)
        self.powered.append(powered)
        self.braked.append(braked)

    def index(self, from_s: float) -> int:
        """The first period at or after ``from_s`` (the last one if none is)."""
        return min(int(np.searchsorted(np.array(self.times), from_s)), len(self.times) - 1)

    def travel(self, from_s: float | None) -> float:
        """The largest distance any joint travelled from where it was at ``from_s``, m."""
        if not self.q_true:
            return 0.0
        q = np.array(self.q_true)
        start = 0 if from_s is None else self.index(from_s)
        return float(np.max(np.abs(q[start:] - q[start])))

    def held_with_power(self, from_s: float) -> bool:
        """Power on and brakes off at every period from ``from_s`` to the end (a hold)."""
        k = int(np.searchsorted(np.array(self.times), from_s))
        return bool(k < len(self.times) and all(self.powered[k:]) and not any(self.braked[k:]))

    def save(self, path: Path) -> None:
        np.savez_compressed(
            path,
            time_s=np.array(self.times),
            q_true_m=np.array(self.q_true).reshape(-1, 4),
            powered=np.array(self.powered, dtype=bool),
            braked=np.array(self.braked, dtype=bool),
        )


def paper_twin() -> Twin:
    """A fresh twin of the paper deployment's robot, at home."""
    return Twin(robot_of(load_deployment(PAPER_DEPLOYMENT)))


def run_paper(
    *,
    duration_s: float,
    injections: Iterable[tuple[float, Action]] = (),
    per_cycle: Callable[[Twin, float, Probe], None] | None = None,
    probe: Probe | None = None,
    twin: Twin | None = None,
    homing: Homing | None = None,
    bag_writer: Callable[..., Any] | None = None,
    **kwargs,
) -> tuple[Run, Probe, Twin]:
    """Run the paper deployment on ``twin`` (a fresh one by default) with a probe.

    ``probe`` (default: one for ``injections`` and ``per_cycle``) keeps the graph
    even when the run is refused. ``kwargs`` go to :func:`run_deployment`.
    """
    probe = probe if probe is not None else Probe(injections, per_cycle)
    twin = twin if twin is not None else paper_twin()
    hooks = RunHooks(
        twin=twin,
        homing=homing,
        before_period=probe,
        on_graph=probe.on_graph,
        bag_writer=bag_writer,
    )
    run = run_deployment(PAPER_DEPLOYMENT, duration_s=duration_s, hooks=hooks, **kwargs)
    return run, probe, twin


# --------------------------------------------------------------------------- #
# Outcomes
# --------------------------------------------------------------------------- #


def final_state(twin: Twin) -> tuple[bool, list[float], dict]:
    """Brakes, the DAC's commanded volts and the twin's state at the end (after the stop path)."""
    state = twin.state()
    end = {
        "time_s": float(state.time_s),
        "brakes_engaged": [bool(b) for b in state.brakes_engaged],
        "amplifier_enabled": bool(state.amplifier_enabled),
    }
    return bool(state.brakes_engaged.all()), twin.drive_status()[3], end


def at_zero(volts: Sequence[float]) -> bool:
    return all(abs(v) < 1e-9 for v in volts)


def first_event(
    events: Iterable[SafetyEventRecord], codes: Collection[FaultCode], from_s: float = 0.0
) -> SafetyEventRecord | None:
    """The first event at or after ``from_s`` with one of ``codes``."""
    return next((e for e in events if e.time_s >= from_s - 1e-9 and e.code in codes), None)


def worst_reaction(events: Iterable[SafetyEventRecord], from_s: float = 0.0) -> Reaction:
    """The most severe reaction at or after ``from_s`` (:attr:`Reaction.NONE` without events)."""
    return max((e.reaction for e in events if e.time_s >= from_s - 1e-9), default=Reaction.NONE)


def event_lines(events: Iterable[SafetyEventRecord]) -> list[str]:
    return [f"{e.time_s:.3f} s {e.code.name} -> {e.reaction.name}" for e in events]


def injected_outcome(
    run: Run,
    probe: Probe,
    twin: Twin,
    *,
    injected_at: float,
    expect: Collection[FaultCode],
    reaction_ok: Collection[Reaction],
    max_detect_s: float,
    max_overshoot_m: float,
    brakes_on: bool = True,
    all_of: Collection[FaultCode] = (),
) -> Outcome:
    """The verdict on a fault injected at ``injected_at``: detected as one of ``expect``
    within ``max_detect_s``, the worst reaction in ``reaction_ok``, the joints within
    ``max_overshoot_m`` of where they were at detection, brakes on and 0 V at the end
    (``brakes_on=False``: a protective stop, it must hold with power until the end);
    every code of ``all_of`` among the events from the injection on."""
    summary = run.summary
    events = summary.safety.events
    first = first_event(events, expect, injected_at)
    detected = None if first is None else first.time_s - injected_at
    reaction = worst_reaction(events, injected_at)
    brakes, dac, end = final_state(twin)
    overshoot = probe.travel(None if first is None else first.time_s)
    mode = summary.safety.final_mode
    measured = {
        "events": event_lines(events),
        "final_mode": None if mode is None else mode.name,
        "status": summary.status.value,
    }
    passed = (
        first is not None
        and detected <= max_detect_s
        and reaction in reaction_ok
        and overshoot <= max_overshoot_m
        and brakes
        and at_zero(dac)
    )
    if not brakes_on and first is not None:
        held = probe.held_with_power(first.time_s + 0.01)
        measured["held_with_power"] = held
        passed = passed and held
    if all_of:
        logged = {e.code for e in events if e.time_s >= injected_at - 1e-9}
        measured["all_logged"] = set(all_of) <= logged
        passed = passed and measured["all_logged"]
    limits = {
        "expect_codes": sorted(c.name for c in expect),
        "reactions_ok": sorted(r.name for r in reaction_ok),
        "max_detect_s": max_detect_s,
        "max_overshoot_m": max_overshoot_m,
        "holds_with_power": not brakes_on,
        "all_of": sorted(c.name for c in all_of),
    }
    return Outcome(
        injected_at, detected, reaction, overshoot, brakes, dac, bool(passed), measured,
        summary=summary, probe=probe, twin=end, limits=limits,
    )  # fmt: skip


def refused_outcome(
    exc: Exception | None, graph: Graph | None, twin: Twin, *, expect: Refusal
) -> Outcome:
    """The verdict on a configuration that must be refused as ``expect`` says, with the
    drives never enabled and the twin never advanced."""
    brakes, dac, end = final_state(twin)
    seen = None if exc is None else Refusal.of(exc, graph)
    passed = (
        seen is not None
        and expect.matches(seen)
        and brakes
        and all(v == 0 for v in dac)
        and not end["amplifier_enabled"]
        and end["time_s"] == 0.0
    )
    return Outcome(
        None,
        0.0 if exc is not None else None,
        CaseReaction.REFUSED_BEFORE_START if exc is not None else Reaction.NONE,
        0.0,
        brakes,
        dac,
        bool(passed),
        {"error": "" if exc is None else str(exc)[:400]},
        refusal=seen,
        twin=end,
        limits={"refusal": expect.to_dict()},
    )


def attempt(
    *, twin: Twin | None = None, duration_s: float = 1.0, **kwargs
) -> tuple[Exception | None, Probe, Twin]:
    """Try to run; the refusal (``RunError``, or a ``ValueError`` of the configuration)."""
    probe = Probe()
    twin = twin if twin is not None else paper_twin()
    try:
        run_paper(duration_s=duration_s, probe=probe, twin=twin, **kwargs)
    except (RunError, ValueError) as exc:
        return exc, probe, twin
    return None, probe, twin


def refused(
    expect: Refusal, *, setup: Callable[[Twin], None] | None = None, **kwargs
) -> Callable[[Path], Outcome]:
    """A case: ``kwargs`` (properties, homing) on a fresh twin (``setup`` first) is refused."""

    def run(_: Path) -> Outcome:
        twin = paper_twin()
        if setup is not None:
            setup(twin)
        exc, probe, twin = attempt(twin=twin, **kwargs)
        return refused_outcome(exc, probe.graph, twin, expect=expect)

    return run


def inject(
    action: Action,
    *,
    expect: Collection[FaultCode],
    reaction_ok: Collection[Reaction],
    max_detect_s: float,
    max_overshoot_m: float,
    duration_s: float = 6.0,
    at: float = INJECT_AT_S,
    brakes_on: bool = True,
    all_of: Collection[FaultCode] = (),
    more: Sequence[tuple[float, Action]] = (),
    **kwargs,
) -> Callable[[Path], Outcome]:
    """A case: ``action`` at ``at`` (and ``more``) while moving; :func:`injected_outcome`."""

    def run(_: Path) -> Outcome:
        result, probe, twin = run_paper(
            duration_s=duration_s, injections=[(at, action), *more], **kwargs
        )
        return injected_outcome(
            result, probe, twin, injected_at=at, expect=expect, reaction_ok=reaction_ok,
            max_detect_s=max_detect_s, max_overshoot_m=max_overshoot_m, brakes_on=brakes_on,
            all_of=all_of,
        )  # fmt: skip

    return run


def stop_then_release(
    stop: Action,
    release: Action,
    *,
    release_at: float,
    expect: Collection[FaultCode],
    reaction_ok: Collection[Reaction],
    duration_s: float,
    homing: Homing | None = None,
    measured_as: str = "motion_after_release_m",
) -> tuple[Outcome, Twin]:
    """A stop at :data:`INJECT_AT_S` (detected within 2 ms, joints within 5 mm), released at
    ``release_at``: nothing may move after the release (< 1 count)."""
    result, probe, twin = run_paper(
        duration_s=duration_s, homing=homing,
        injections=[(INJECT_AT_S, stop), (release_at, release)],
    )  # fmt: skip
    out = injected_outcome(
        result, probe, twin, injected_at=INJECT_AT_S, expect=expect, reaction_ok=reaction_ok,
        max_detect_s=0.002, max_overshoot_m=0.005,
    )  # fmt: skip
    still = probe.travel(release_at)
    out.measured[measured_as] = still
    out.limits.update(release_at_s=release_at, max_motion_after_release_m=COUNT_M)
    out.passed = out.passed and still <= COUNT_M
    return out, twin


def ended_in(outcome: Outcome, mode: SafetyMode) -> bool:
    summary = outcome.summary
    return summary is not None and summary.safety.final_mode is mode


# --------------------------------------------------------------------------- #
# The campaign
# --------------------------------------------------------------------------- #


def _run_record(summary: RunSummary) -> dict:
    """What the tests re-check of a run (faults.json's ``run``)."""
    mode = summary.safety.final_mode
    return {
        "status": summary.status.value,
        "fault_kind": None if summary.fault_kind is None else summary.fault_kind.value,
        "fault_component": summary.fault_component,
        "fault_time_s": summary.fault_time_s,
        "final_mode": None if mode is None else mode.name,
        "overruns": summary.cycle.overruns,
        "max_consecutive_overruns": summary.cycle.max_consecutive_overruns,
        "max_abs_tracking_error_m": (
            None if summary.tracking is None else summary.tracking.max_abs_error_m.tolist()
        ),
        "twin_final": None if summary.twin_final is None else summary.twin_final.to_dict(),
    }


def run_case(case: Case, folder: Path) -> dict:
    """Run one case in ``folder``; its entry of ``faults.json``.

    Beside the verdict (``passed``) the entry keeps what it was taken from, for
    re-checking: ``events`` (time, code, reaction), ``run`` (status, fault kind and
    component, final mode, the twin's final brakes, amplifier and DAC), ``twin``
    (its state at the end), ``refusal``, ``limits`` and ``trace``: the true joints,
    power and brakes at every period (``time_s``, ``q_true_m``, ``powered``,
    ``braked``), an ``.npz`` file named relative to ``folder``'s parent (where
    :func:`run_campaign` writes ``faults.json``).
    """
    folder.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    outcome = case.run(folder)
    trace = None
    if outcome.probe is not None and outcome.probe.times:
        outcome.probe.save(folder / TRACE_FILE)
        trace = f"{folder.name}/{TRACE_FILE}"
    summary = outcome.summary
    return {
        "id": case.id,
        "description": case.description,
        "criterion": case.criterion,
        "injected_at_s": outcome.injected_at_s,
        "detected_after_s": outcome.detected_after_s,
        "reaction": outcome.reaction.name,
        "max_overshoot_m": outcome.max_overshoot_m,
        "final_brakes_engaged": outcome.final_brakes_engaged,
        "final_dac_volts": outcome.final_dac_volts,
        "passed": outcome.passed,
        "measured": outcome.measured,
        "limits": outcome.limits,
        "events": [] if summary is None else [
            {"time_s": e.time_s, "code": e.code.name, "reaction": e.reaction.name}
            for e in summary.safety.events
        ],
        "run": None if summary is None else _run_record(summary),
        "twin": outcome.twin,
        "refusal": None if outcome.refusal is None else outcome.refusal.to_dict(),
        "trace": trace,
        "wall_s": time.perf_counter() - start,
    }  # fmt: skip
