"""What a run measured, as typed records: :class:`RunSummary` and its parts.

``summary.json`` is :meth:`RunSummary.to_dict`; :meth:`RunSummary.from_dict`
reads it back (files written before these records existed read the same: the
keys did not change)::

    deployment, source, status, fault, fault_kind, fault_component, fault_time_s
    duration_s, wall_s, realtime_factor
    executor {kind, period_s, realtime: what took effect, ...}
    cycle {cycles, compute_us, wakeup_latency_us, overruns, max_consecutive_overruns,
           skipped_cycles, plant_us, components_us}        percentiles in µs
    tracking {measured, reference, joints, mean_error_m, rms_error_m, max_abs_error_m,
              samples}                                       (4,) each, m
    twin_final {brakes_engaged, amplifier_enabled, dac_volts, closure_error_m}
    safety {homing, events, final_mode}
    recording {rows_offered, rows_dropped, ...}
    component_states, software {rehabpm, git}
    <attachment name> {...}    each attachment's report (``ros2``, ``distributed``)
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rehabpm.components.safety_events import (
    FaultCode,
    Reaction,
    SafetyEvent,
    SafetyMode,
    event_header,
)
from rehabpm.rt import ExecutorKind, FaultKind, RunStatus

__all__ = [
    "CycleSummary",
    "ExecutorSummary",
    "Percentiles",
    "RunSummary",
    "SafetyEventRecord",
    "SafetySummary",
    "TrackingSummary",
    "TwinFinal",
]


def _array4(values: Any, what: str) -> np.ndarray:
    array = np.asarray(values, dtype=np.float64)
    if array.shape != (4,):
        raise ValueError(f"summary: {what}: expected 4 numbers, got shape {array.shape}")
    array.setflags(write=False)
    return array


@dataclass(frozen=True)
class Percentiles:
    """Order statistics of per-cycle samples, µs."""

    median: float
    p99: float
    p99_9: float
    max: float
    mean: float
    samples: int

    @classmethod
    def from_dict(cls, raw: Mapping[str, Any]) -> Percentiles:
        return cls(**{name: raw[name] for name in cls.__dataclass_fields__})

    def to_dict(self) -> dict:
        return {name: getattr(self, name) for name in self.__dataclass_fields__}


@dataclass(frozen=True)
class CycleSummary:
    """The loop's timing: compute per cycle and per component, wake-up latency, overruns."""

    cycles: int
    compute_us: Percentiles
    wakeup_latency_us: Percentiles | None
    """Real-time runs only: how late the loop woke after each deadline."""
    overruns: int
    max_consecutive_overruns: int
    skipped_cycles: int
    plant_us: Percentiles
    components_us: dict[str, Percentiles]

    @classmethod
    def from_dict(cls, raw: Mapping[str, Any]) -> CycleSummary:
        wakeup = raw.get("wakeup_latency_us")
        return cls(
            cycles=int(raw["cycles"]),
            compute_us=Percentiles.from_dict(raw["compute_us"]),
            wakeup_latency_us=None if wakeup is None else Percentiles.from_dict(wakeup),
            overruns=int(raw["overruns"]),
            max_consecutive_overruns=int(raw["max_consecutive_overruns"]),
            skipped_cycles=int(raw["skipped_cycles"]),
            plant_us=Percentiles.from_dict(raw["plant_us"]),
            components_us={k: Percentiles.from_dict(v) for k, v in raw["components_us"].items()},
        )

    def to_dict(self) -> dict:
        return {
            "cycles": self.cycles,
            "compute_us": self.compute_us.to_dict(),
            "wakeup_latency_us": (
                None if self.wakeup_latency_us is None else self.wakeup_latency_us.to_dict()
            ),
            "overruns": self.overruns,
            "max_consecutive_overruns": self.max_consecutive_overruns,
            "skipped_cycles": self.skipped_cycles,
            "plant_us": self.plant_us.to_dict(),
            "components_us": {k: v.to_dict() for k, v in self.components_us.items()},
        }


@dataclass(frozen=True)
class ExecutorSummary:
    """Which executor ran, at which period, and what of its real-time setup took effect."""

    kind: ExecutorKind
    period_s: float
    realtime: dict[str, Any]
    """Per measure (``sched_fifo``, ``affinity``, ...): ``{"taken": bool, "detail": str}``."""
    extra: dict[str, Any] = field(default_factory=dict)
    """Anything else the executor reported (e.g. its CPU and priority)."""

    @classmethod
    def from_dict(cls, raw: Mapping[str, Any]) -> ExecutorSummary:
        rest = {k: v for k, v in raw.items() if k not in ("kind", "period_s", "realtime")}
        return cls(ExecutorKind(raw["kind"]), float(raw["period_s"]), dict(raw["realtime"]), rest)

    def to_dict(self) -> dict:
        return {
            "kind": self.kind.value,
            "period_s": self.period_s,
            "realtime": self.realtime,
            **self.extra,
        }


@dataclass(frozen=True)
class TrackingSummary:
    """Tracking error ``measured - reference`` per actuated joint (``q13, q23, q33, q42``), m."""

    measured: str
    """The port traced as the measurement (``component.port``)."""
    reference: str
    joints: tuple[str, ...]
    mean_error_m: np.ndarray
    rms_error_m: np.ndarray
    max_abs_error_m: np.ndarray
    samples: int

    @classmethod
    def from_dict(cls, raw: Mapping[str, Any]) -> TrackingSummary:
        return cls(
            measured=raw["measured"],
            reference=raw["reference"],
            joints=tuple(raw["joints"]),
            mean_error_m=_array4(raw["mean_error_m"], "tracking.mean_error_m"),
            rms_error_m=_array4(raw["rms_error_m"], "tracking.rms_error_m"),
            max_abs_error_m=_array4(raw["max_abs_error_m"], "tracking.max_abs_error_m"),
            samples=int(raw["samples"]),
        )

    def to_dict(self) -> dict:
        return {
            "measured": self.measured,
            "reference": self.reference,
            "joints": list(self.joints),
            "mean_error_m": self.mean_error_m.tolist(),
            "rms_error_m": self.rms_error_m.tolist(),
            "max_abs_error_m": self.max_abs_error_m.tolist(),
            "samples": self.samples,
        }


@dataclass(frozen=True)
class TwinFinal:
    """The twin as the run left it: the safe state it must end in."""

    brakes_engaged: tuple[bool, ...]
    amplifier_enabled: bool
    dac_volts: np.ndarray
    """``(4,)``, V: what the DAC outputs."""
    closure_error_m: float

    @classmethod
    def from_dict(cls, raw: Mapping[str, Any]) -> TwinFinal:
        return cls(
            tuple(bool(b) for b in raw["brakes_engaged"]),
            bool(raw["amplifier_enabled"]),
            _array4(raw["dac_volts"], "twin_final.dac_volts"),
            float(raw["closure_error_m"]),
        )

    def to_dict(self) -> dict:
        return {
            "brakes_engaged": list(self.brakes_engaged),
            "amplifier_enabled": self.amplifier_enabled,
            "dac_volts": self.dac_volts.tolist(),
            "closure_error_m": self.closure_error_m,
        }


@dataclass(frozen=True)
class SafetyEventRecord:
    """One safety event as ``summary.json`` keeps it (the flight recorder's data stays in
    ``safety_events.json``)."""

    time_s: float
    code: FaultCode
    reaction: Reaction
    message: str
    monotonic_ns: int | None = None
    flight_recorder_rows: int = 0

    @classmethod
    def of(cls, event: SafetyEvent) -> SafetyEventRecord:
        """The record of an event of the run's safety log."""
        return cls(
            event.time_s, event.code, event.reaction, event.message, event.monotonic_ns,
            int(event.flight_recorder.shape[0]),
        )  # fmt: skip

    @classmethod
    def from_dict(cls, raw: Mapping[str, Any]) -> SafetyEventRecord:
        return cls(
            time_s=float(raw["time_s"]),
            code=FaultCode[raw["code"]],
            reaction=Reaction[raw["reaction"]],
            message=raw["message"],
            monotonic_ns=raw.get("monotonic_ns"),
            flight_recorder_rows=int(raw.get("flight_recorder_rows", 0)),
        )

    def to_dict(self) -> dict:
        return event_header(
            self.monotonic_ns, self.time_s, self.code, self.reaction, self.message,
            self.flight_recorder_rows,
        )  # fmt: skip


@dataclass(frozen=True)
class SafetySummary:
    """How the robot was homed, what the safety layer reported, and the mode it ended in."""

    homing: str | None
    events: tuple[SafetyEventRecord, ...]
    final_mode: SafetyMode | None
    """``None`` when the deployment has no safety monitor."""

    @classmethod
    def from_dict(cls, raw: Mapping[str, Any]) -> SafetySummary:
        mode = raw.get("final_mode")
        return cls(
            raw.get("homing"),
            tuple(SafetyEventRecord.from_dict(e) for e in raw.get("events", ())),
            None if mode is None else SafetyMode[mode],
        )

    def to_dict(self) -> dict:
        return {
            "homing": self.homing,
            "events": [e.to_dict() for e in self.events],
            "final_mode": None if self.final_mode is None else self.final_mode.name,
        }

    @property
    def codes(self) -> tuple[FaultCode, ...]:
        """The events' codes, in order."""
        return tuple(e.code for e in self.events)


_OWN_KEYS = (
    "deployment",
    "source",
    "status",
    "fault",
    "fault_kind",
    "fault_component",
    "duration_s",
    "wall_s",
    "realtime_factor",
    "executor",
    "cycle",
    "component_states",
    "software",
    "tracking",
    "twin_final",
    "fault_time_s",
    "safety",
    "recording",
)


@dataclass(frozen=True)
class RunSummary:
    """What one run of a deployment measured (``summary.json``)."""

    deployment: str
    source: str | None
    status: RunStatus
    fault: str | None
    """Why the run stopped with :attr:`RunStatus.FAULT`, in words (for people; judge by
    :attr:`fault_kind` and :attr:`fault_component`)."""
    fault_kind: FaultKind | None
    fault_component: str | None
    """The component that raised, for :attr:`FaultKind.COMPONENT`."""
    duration_s: float
    """Simulated (or, real time, wall-clock) time the loop ran, s."""
    wall_s: float
    realtime_factor: float
    executor: ExecutorSummary
    cycle: CycleSummary
    component_states: dict[str, str]
    software: dict[str, Any]
    tracking: TrackingSummary | None
    """``None`` when the deployment names no ``[tracking]`` ports or nothing was traced."""
    twin_final: TwinFinal | None
    """``None`` when the run had no twin (e.g. a distributed group without cards)."""
    fault_time_s: float | None
    safety: SafetySummary
    recording: dict[str, Any] | None = None
    """The writer's report (rows offered, dropped, segments) when the run recorded."""
    attachments: dict[str, Any] = field(default_factory=dict)
    """Each attachment's report under its name (``ros2``, ``distributed``)."""

    @property
    def faulted(self) -> bool:
        return self.status is RunStatus.FAULT

    @property
    def safety_events(self) -> tuple[SafetyEventRecord, ...]:
        """What the safety layer reported, in order (``safety.events``)."""
        return self.safety.events

    @classmethod
    def from_dict(cls, raw: Mapping[str, Any]) -> RunSummary:
        """Read a summary written by :meth:`to_dict` (``summary.json``)."""
        tracking = raw.get("tracking")
        twin = raw.get("twin_final")
        kind = raw.get("fault_kind")
        return cls(
            deployment=raw["deployment"],
            source=raw.get("source"),
            status=RunStatus(raw["status"]),
            fault=raw.get("fault"),
            fault_kind=None if kind is None else FaultKind(kind),
            fault_component=raw.get("fault_component"),
            duration_s=float(raw["duration_s"]),
            wall_s=float(raw["wall_s"]),
            realtime_factor=float(raw["realtime_factor"]),
            executor=ExecutorSummary.from_dict(raw["executor"]),
            cycle=CycleSummary.from_dict(raw["cycle"]),
            component_states=dict(raw.get("component_states", {})),
            software=dict(raw.get("software", {})),
            tracking=None if tracking is None else TrackingSummary.from_dict(tracking),
            twin_final=None if twin is None else TwinFinal.from_dict(twin),
            fault_time_s=raw.get("fault_time_s"),
            safety=SafetySummary.from_dict(raw.get("safety", {})),
            recording=raw.get("recording"),
            attachments={k: v for k, v in raw.items() if k not in _OWN_KEYS},
        )

    def to_dict(self) -> dict:
        """The JSON-ready form, the keys of ``summary.json``."""
        out: dict[str, Any] = {
            "deployment": self.deployment,
            "source": self.source,
            "status": self.status.value,
            "fault": self.fault,
            "fault_kind": None if self.fault_kind is None else self.fault_kind.value,
            "fault_component": self.fault_component,
            "duration_s": self.duration_s,
            "wall_s": self.wall_s,
            "realtime_factor": self.realtime_factor,
            "executor": self.executor.to_dict(),
            "cycle": self.cycle.to_dict(),
            "component_states": self.component_states,
            "software": self.software,
        }
        if self.tracking is not None:
            out["tracking"] = self.tracking.to_dict()
        out["twin_final"] = None if self.twin_final is None else self.twin_final.to_dict()
        out.update(self.attachments)
        out["fault_time_s"] = self.fault_time_s
        out["safety"] = self.safety.to_dict()
        if self.recording is not None:
            out["recording"] = self.recording
        return out
