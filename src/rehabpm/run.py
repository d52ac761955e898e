"""Run a deployment on the digital twin and summarise it (``rehabpm run``).

The deployment names its robot (``robot = "paper"``, a bundled name or a
path relative to the deployment file) and which ports are the measured and
the reference joints (``[tracking]``). The twin is reset at the robot's home
pose (brakes engaged, amplifiers off, counters at 0); the components reach
it only through its cards (resources ``encoder``, ``dac``, ``dio``) and the
robot description (``robot``).

:func:`run_deployment` returns a :class:`Run`, whose ``summary`` is a
:class:`~rehabpm.summary.RunSummary` (``summary.json`` is its ``to_dict()``).
What joins a run from outside the loop (the ROS 2 bridge, a distributed
group's transport) is an :class:`Attachment`; what tests and the fault
campaign reach into (the twin, the homing state, a hook before each period,
the recording's bag writer) is a :class:`RunHooks`.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from rehabpm.analysis import tracking_errors
from rehabpm.components import REGISTRY
from rehabpm.components.recorder import Recorder, layout_of, wiring
from rehabpm.components.reference import ReferenceInbox
from rehabpm.components.safety import safety_mode_of
from rehabpm.components.safety_events import Homing, SafetyLog, SafetyMode
from rehabpm.geometry import robot_file
from rehabpm.hardware.backend import (
    HardwareSettings,
    command_limit_problems,
    hardware_settings,
    is_real,
)
from rehabpm.paths import checkout_revision
from rehabpm.robot import Robot
from rehabpm.rt import (
    Component,
    ConnectionSpec,
    CycleStatistics,
    Deployment,
    DeploymentError,
    Executor,
    Graph,
    LockstepExecutor,
    OverrunPolicy,
    RealtimeExecutor,
    RunResult,
    RunStatus,
)
from rehabpm.rt.handoff import SnapshotRing
from rehabpm.rt.sidecar import can_fork
from rehabpm.summary import (
    CycleSummary,
    ExecutorSummary,
    RunSummary,
    SafetyEventRecord,
    SafetySummary,
    TrackingSummary,
    TwinFinal,
)
from rehabpm.twin import Twin
from rehabpm.version import __version__

__all__ = [
    "Attachment",
    "Run",
    "RunHooks",
    "check_hardware",
    "final_safety_mode",
    "load_deployment",
    "movement_properties",
    "robot_of",
    "run_deployment",
]


def load_deployment(path: str | Path) -> Deployment:
    """Load and validate a deployment with the robot's component types (and its
    ``[hardware]`` table, :func:`rehabpm.hardware.backend.hardware_settings`)."""
    deployment = Deployment.load(path, REGISTRY)
    try:
        hardware_settings(deployment.extra.get("hardware"), str(path))
    except ValueError as exc:
        raise DeploymentError(str(exc)) from None
    tracking = deployment.extra.get("tracking", {})
    for key in ("measured", "reference"):
        name = tracking.get(key) if isinstance(tracking, dict) else None
        if name is not None and name not in {
            f"{c.name}.{p}" for c in deployment.build().components for p in c.output_ports
        }:
            raise DeploymentError(
                f"{path}: tracking.{key} = {name!r} is not an output 'component.port'"
            )
    return deployment


def robot_of(deployment: Deployment) -> Robot:
    """The robot a deployment names (``robot = "paper"`` or a path beside the file)."""
    name = deployment.extra.get("robot", "paper")
    if not isinstance(name, str):
        raise DeploymentError(f"{deployment.source}: robot: expected a bundled name or a path")
    candidate = Path(name)
    if deployment.source is not None and not candidate.is_absolute():
        relative = deployment.source.parent / candidate
        if relative.suffix == ".toml" and relative.is_file():
            return Robot.load(relative)
    return Robot.load(name if candidate.suffix == ".toml" else robot_file(name))


def check_hardware(
    deployment: Deployment, robot: Robot, *, real_hardware: bool = False
) -> HardwareSettings:
    """Refuse, before anything starts, what the deployment's hardware cannot do.

    A real backend (the Advantech cards, CANopen drives on a named bus) needs
    ``real_hardware`` (the person at the robot confirmed it); no component's command
    limit may exceed the analog outputs' range (``robot.cards.dac_range_v``).

    Returns:
        The validated ``[hardware]`` settings.

    Raises:
        DeploymentError: naming the setting and the limit.
    """
    where = str(deployment.source or "deployment")
    try:
        settings = hardware_settings(deployment.extra.get("hardware"), where)
    except ValueError as exc:
        raise DeploymentError(str(exc)) from None
    problems = command_limit_problems(
        [(c.name, c.properties) for c in deployment.spec.component], robot.cards.dac_range_v
    )
    if problems:
        raise DeploymentError(f"{where}: " + "; ".join(problems))
    if is_real(settings) and not real_hardware:
        raise DeploymentError(
            f"{where}: [hardware] backend = {settings.backend!r}"
            + (f" on {settings.interface} {settings.channel}" if settings.backend == "canopen"
               else "")
            + " talks to real hardware: confirm with --real-hardware "
            "(run_deployment(real_hardware=True)) once the cards are there, the brakes "
            "engaged and nobody on the platform (docs/hardware.md)"
        )  # fmt: skip
    return settings


def movement_properties(kind: str, **parameters: Any) -> dict:
    """Properties that make the ``reference`` component follow a trajectory ``kind``."""
    return {"reference": {"trajectory": {"kind": kind, "parameters": parameters}}}


def software_version() -> dict:
    """The package's version, and the checkout's git revision when run from one (else None)."""
    return {"rehabpm": __version__, "git": checkout_revision()}


class Attachment(Protocol):
    """Something that joins a run from outside the loop (the ROS 2 bridge, a transport).

    The run adds its components and connections to the graph and its resources
    to the executor's, starts it before the loop and stops it after; ``stop()``'s
    report goes into the summary under ``name``. ``close()`` releases what it
    holds (shared memory) when the run ends before it started.
    """

    name: str

    def extras(self) -> tuple[Sequence[Component], Sequence[ConnectionSpec]]: ...

    def resources(self) -> Mapping[str, Any]: ...

    def start(self, executor: Executor) -> None: ...

    def stop(self) -> dict: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class RunHooks:
    """What tests and the fault campaign reach into; a normal run needs none of it."""

    twin: Twin | None = None
    """Run on this twin instead of a fresh one (to inject faults into it)."""
    homing: Homing | None = None
    """The homing state; default: the operator confirmed the park pose (the twin starts there)."""
    before_period: Callable[[Twin, float], None] | None = None
    """Called with the twin and the time before each period of the plant."""
    on_graph: Callable[[Graph], None] | None = None
    """Called with the built graph before the run starts."""
    bag_writer: Callable[..., Any] | None = None
    """Factory of the recording's bag writer (default ``Ros2BagWriter``); a factory
    lives in this process, so the run given one writes from a thread."""


@dataclass
class Run:
    deployment: Deployment
    result: RunResult
    summary: RunSummary
    graph: Graph | None = None


LOCKSTEP_WRITER_PROCESS_MIN_S = 5.0
"""Simulated seconds from which a lockstep run's recording is written by a process
even when that process must be spawned (another thread runs here): on a 2-vCPU guest
(benchmarks/bench_recording.py --lockstep, medians of 3) a spawned process cost +61 % of
a 4 s run's wall time and the thread +57 %; at 10 s +6 % against +54 %. A forked one
cost +36 % of a 3 s run, the thread +63 %."""

CARD_RESOURCES = ("encoder", "dac", "dio", "current_sense", "force_sensor")
"""Resources the twin provides; a deployment (or group) without components that need
them runs without a twin (e.g. the reference process of a distributed deployment)."""


def run_deployment(
    path: str | Path | Deployment,
    *,
    duration_s: float,
    realtime: bool | None = None,
    out_dir: str | Path | None = None,
    seed: int = 0,
    progress: Callable[[CycleStatistics, float], None] | None = None,
    activity: Mapping[str, Any] | None = None,
    properties: Mapping[str, Mapping[str, Any]] | None = None,
    record: bool | None = None,
    recorder_process: bool | None = None,
    attachments: Sequence[Attachment] = (),
    hooks: RunHooks | None = None,
    robot: Robot | None = None,
    resources: Mapping[str, Any] | None = None,
    trace_file: bool = True,
    real_hardware: bool = False,
) -> Run:
    """Run ``path`` on a fresh twin for ``duration_s``; write ``summary.json`` into ``out_dir``.

    ``realtime`` chooses the executor (default: the file's ``[activity]``);
    ``activity`` overrides fields of the file's ``[activity]`` (e.g. ``priority=None``);
    ``properties`` merges properties over components' (``{"reference": {...}}``).
    ``record`` (default: when ``out_dir`` is given) adds a
    :class:`~rehabpm.components.recorder.Recorder` wired as the file's
    ``[recording]`` says, writing a rosbag2 (MCAP) directory ``out_dir/recording``;
    its writer is a process of its own, or a thread with ``recorder_process=False``
    (the default with ``hooks.bag_writer``, and for a lockstep run shorter than
    :data:`LOCKSTEP_WRITER_PROCESS_MIN_S` in a process with other threads, where the
    writer could not be forked; the bytes are the same either way). A
    lockstep run loses no row: its recorder waits for the writer when the ring is full.
    ``path`` may be an already loaded :class:`~rehabpm.rt.Deployment`.
    ``robot`` replaces the robot the deployment names (``--robot``); ``resources``
    are given to the components besides the run's own (e.g. a patient's leg model).
    ``out_dir`` also gets ``safety_events.json`` and, unless ``trace_file=False`` (when the
    recording holds what is needed), ``trace.npz``.
    ``real_hardware`` confirms that a real ``[hardware]`` backend may be started (the cards
    are there, the brakes engaged, nobody on the platform): then no twin is made and the
    run is on the wall clock.
    """
    hooks = hooks or RunHooks()
    resources_given = dict(resources or {})
    twin = hooks.twin
    recording = None
    drives = None
    try:
        deployment = path if isinstance(path, Deployment) else load_deployment(path)
        for name, values in (properties or {}).items():
            deployment = deployment.with_properties(name, values)
        robot = robot_of(deployment) if robot is None else robot
        hardware = check_hardware(deployment, robot, real_hardware=real_hardware)
        real = is_real(hardware)
        if real and twin is not None:
            raise DeploymentError(f"{deployment.source}: a real backend has no twin behind it")
        extra_components, extra_connections = [], []
        for attachment in attachments:
            components, connections = attachment.extras()
            extra_components.extend(components)
            extra_connections.extend(connections)
        if twin is None and not real:
            types = [deployment.registry[c.type] for c in deployment.spec.component]
            types += [type(c) for c in extra_components]
            needs_cards = any(set(cls.requires) & set(CARD_RESOURCES) for cls in types)
            twin = Twin(robot, seed=seed) if needs_cards else None
        activity_spec = deployment.activity.model_copy(update=dict(activity or {}))
        if hardware.backend == "canopen" and not real:
            if twin is None:
                raise DeploymentError(
                    f"{deployment.source}: [hardware] canopen: no card to emulate"
                )
            from rehabpm.twin.canopen_bench import CanopenOnTwin

            lockstep = (activity_spec.executor != "realtime") if realtime is None else not realtime
            drives = CanopenOnTwin(twin, hardware, activity_spec.period_s, lockstep=lockstep)
        record = out_dir is not None if record is None else record
        use_realtime = activity_spec.executor == "realtime" if realtime is None else realtime
        if real:
            if not use_realtime:
                raise DeploymentError(
                    f"{deployment.source}: [hardware] {hardware.backend} is real hardware: "
                    'it runs on the wall clock ([activity] executor = "realtime")'
                )
            drives = _RealCards(hardware, robot, activity_spec.period_s)
        if recorder_process is None:
            # A short lockstep run is over before a spawned writer process has
            # started (imports, ~0.6 s): a thread writes it sooner. A forked one
            # (this process has no other thread) starts at once (docs/performance.md).
            recorder_process = hooks.bag_writer is None and (
                use_realtime or duration_s >= LOCKSTEP_WRITER_PROCESS_MIN_S or can_fork()
            )
        in_process = not (recorder_process and out_dir is not None)
        if record:
            recording = _Recording(
                deployment, twin, robot, duration_s, activity_spec.period_s,
                in_process=in_process, bag_writer=hooks.bag_writer, realtime=use_realtime,
                writes=out_dir is not None,
            )  # fmt: skip
            components, connections = recording.extras()
            extra_components.extend(components)
            extra_connections.extend(connections)
        graph = deployment.build(extra_components, extra_connections)
        if hooks.on_graph is not None:
            hooks.on_graph(graph)
        tracking = deployment.extra.get("tracking", {})
        trace = list(dict.fromkeys([*deployment.trace_ports, *(v for v in tracking.values())]))
        homing = hooks.homing
        if homing is None:
            # The twin starts at rest at the park (home) pose: the operator confirms it.
            homing = Homing()
            homing.confirm_park_pose()
        safety_log = SafetyLog()
        resources: dict[str, Any] = {"robot": robot, "homing": homing, "safety_log": safety_log}
        if twin is not None:
            resources.update({
                "encoder": twin.encoder, "dac": twin.dac, "dio": twin.dio,
                "current_sense": twin.current_sense,
            })  # fmt: skip
            if twin.force_sensor is not None:
                resources["force_sensor"] = twin.force_sensor
        if drives is not None:
            resources.update(drives.resources())
        resources.update(resources_given)
        for attachment in attachments:
            resources.update(attachment.resources())
        # Nobody sends without an attachment: an ExternalReference holds.
        resources.setdefault("reference_inbox", ReferenceInbox())
        if recording is not None:
            resources.update(recording.resources())
            recording.safety_log = safety_log
        hook = hooks.before_period
        if drives is not None and twin is not None:
            hook = drives.before_period if hook is None else _both(drives.before_period, hook)
        plant = twin if hook is None or twin is None else _HookedPlant(twin, hook)
        common = {
            "period_s": activity_spec.period_s,
            "plant": plant,
            "resources": resources,
            "trace": trace,
        }
        if use_realtime:
            executor = RealtimeExecutor(
                graph, **common, priority=activity_spec.priority, cpu=activity_spec.cpu,
                lock_memory=activity_spec.lock_memory,
                overrun_policy=OverrunPolicy(activity_spec.overrun_policy),
                fault_after=activity_spec.fault_after, spin_s=activity_spec.spin_s,
            )  # fmt: skip
        else:
            executor = LockstepExecutor(graph, **common)
        if recording is not None:
            recording.start(
                Path(out_dir) / "recording" if out_dir is not None else None,
                loop_cpu=activity_spec.cpu if use_realtime else None,
            )
    except BaseException:
        _close(attachments)  # they hold shared memory; none of them started
        if recording is not None:
            recording.close()
        if drives is not None:
            drives.close()
        raise
    started = []
    attached: dict[str, Any] = {}
    try:
        for attachment in attachments:
            attachment.start(executor)
            started.append(attachment)
        result = executor.run(duration_s, progress=progress)
    finally:
        recorded = recording.stop() if recording is not None else None
        for attachment in reversed(started):
            attached[attachment.name] = attachment.stop()
        _close([a for a in attachments if a not in started])
        if drives is not None:
            drives.close()
            attached[drives.name] = drives.report()
    summary = summarise(
        deployment, result, tracking, twin,
        safety=SafetySummary(
            homing.method,
            tuple(SafetyEventRecord.of(e) for e in safety_log.events),
            final_safety_mode(graph),
        ),
        recording=recorded, attachments=attached,
    )  # fmt: skip
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        (out / "summary.json").write_text(json.dumps(summary.to_dict(), indent=2) + "\n")
        (out / "safety_events.json").write_text(json.dumps(
            [e.to_dict(with_data=True) for e in safety_log.events], indent=1) + "\n")  # fmt: skip
        if trace_file:
            # Not compressed: zlib gains little on float samples and took 0.1 s per 20 s run.
            np.savez(out / "trace.npz", time_s=result.trace_time_s, **{
                name.replace(".", "__"): values for name, values in result.trace.items()
            })  # fmt: skip
    return Run(deployment, result, summary, graph)


def summarise(
    deployment: Deployment,
    result: RunResult,
    tracking: Mapping[str, str],
    twin: Twin | None,
    *,
    safety: SafetySummary,
    recording: dict | None = None,
    attachments: Mapping[str, Any] | None = None,
) -> RunSummary:
    """The :class:`RunSummary` of an executor's result."""
    measured = result.trace.get(tracking.get("measured", ""))
    reference = result.trace.get(tracking.get("reference", ""))
    tracked = None
    if measured is not None and reference is not None and measured.shape[0]:
        tracked = TrackingSummary.from_dict({
            "measured": tracking["measured"], "reference": tracking["reference"],
            **tracking_errors(measured, reference),
        })  # fmt: skip
    final = None
    if twin is not None:
        state = twin.state()
        final = TwinFinal(
            tuple(bool(b) for b in state.brakes_engaged),
            bool(state.amplifier_enabled),
            np.asarray(twin.dac.read_back(), dtype=np.float64),
            float(state.closure_error_m),
        )
    faulted = result.status is RunStatus.FAULT
    return RunSummary(
        deployment=deployment.name,
        source=str(deployment.source) if deployment.source else None,
        status=result.status,
        fault=result.fault,
        fault_kind=result.fault_kind,
        fault_component=result.fault_component,
        duration_s=result.simulated_s,
        wall_s=result.wall_s,
        realtime_factor=result.realtime_factor,
        executor=ExecutorSummary.from_dict(result.executor),
        cycle=CycleSummary.from_dict(result.statistics),
        component_states=dict(result.component_states),
        software=software_version(),
        tracking=tracked,
        twin_final=final,
        fault_time_s=result.simulated_s if faulted else None,
        safety=safety,
        recording=recording,
        attachments=dict(attachments or {}),
    )


def final_safety_mode(graph: Graph) -> SafetyMode | None:
    """The mode the graph's safety monitor is in (``None`` without one)."""
    return safety_mode_of(graph.order)


class _Recording:
    """The recorder component, its hand-off ring and its writer, for one run.

    The writer is a process of its own (``in_process=False``): a thread would
    make a real-time loop wait for the GIL and slow a lockstep one down
    (:mod:`rehabpm.recording.writer`). A real-time run starts once the writer
    has opened its bag; a lockstep one at once, and its recorder waits for room
    in a full ring instead of dropping rows (``recording_may_wait``).
    """

    def __init__(
        self,
        deployment: Deployment,
        twin: Twin | None,
        robot: Robot,
        duration_s: float,
        period_s: float,
        *,
        in_process: bool = True,
        bag_writer: Callable[..., Any] | None = None,
        realtime: bool = False,
        writes: bool = True,
    ):
        self.robot = robot
        self.realtime = realtime
        # A lockstep recorder waits for a full ring's writer; with no writer it must not.
        self.may_wait = not realtime and writes
        self.layout = layout_of(deployment, "recording")  # refuses first
        self.connections = wiring(deployment, "recorder", "recording", layout=self.layout)
        # Room for the whole run up to 60 s of rows: a writer that falls behind
        # makes a real-time loop drop rows (counted), never wait.
        rows = min(round(duration_s / period_s) + 10, round(60.0 / period_s))
        self.process = None
        if in_process:
            self.ring = SnapshotRing(rows, self.layout.width)
        else:
            # mcap and rosbags are loaded only by runs that record.
            from rehabpm.recording.writer import RecorderProcess

            self.process = RecorderProcess(rows, period_s, robot, layout=self.layout)
            self.ring = self.process.ring
        self.twin = twin
        self.bag_writer = bag_writer
        self.component = Recorder.for_layout("recorder", self.layout)
        self.writer = None
        self.safety_log = None
        self.started = False

    def extras(self):
        return [self.component], self.connections

    def resources(self) -> dict:
        resources = {
            "recording_ring": self.ring,
            "recording_may_wait": self.may_wait,
            **({"truth": self.twin.actuated_truth} if self.twin is not None else {}),
            **(
                {"patient_truth": self.twin.patient_truth}
                if self.twin is not None and self.twin.patient is not None
                else {}
            ),
        }
        if self.process is not None:
            resources["recording_health"] = self.process.health
            resources["recording_events"] = self.process.mailbox
        else:
            resources["recording_health"] = lambda: (
                None if self.writer is None else self.writer.error_text
            )
        return resources

    def start(self, directory: Path | None, loop_cpu: int | None = None) -> None:
        from rehabpm.recording.writer import RecordingWriter  # as above: only when recording

        if directory is None:
            return
        if self.process is not None:
            self.process.mailbox.log = self.safety_log
            self.process.start(directory, loop_cpu, realtime=self.realtime)
            self.started = True
            return
        options = {} if self.bag_writer is None else {"bag_writer": self.bag_writer}
        self.writer = RecordingWriter(
            directory, self.ring, self.robot.geometry, events=self.safety_log,
            layout=self.layout, **options,
        )  # fmt: skip
        self.writer.start()

    def stop(self) -> dict | None:
        if self.process is not None:
            if self.started:
                return self.process.stop()
            self.close()
            return {"rows_offered": 0, "rows_dropped": 0}
        if self.writer is None:
            return {"rows_offered": self.ring.offered, "rows_dropped": self.ring.dropped}
        report = self.writer.stop()
        report["rows_offered"] = self.ring.offered
        return report

    def close(self) -> None:
        """Release the shared memory of a writer process that did not start."""
        if self.process is not None and not self.started:
            self.process.close()


def _close(attachments: Sequence[Attachment]) -> None:
    for attachment in attachments:
        attachment.close()


def _both(first: Callable[[Twin, float], None], second: Callable[[Twin, float], None]):
    def hook(twin: Twin, time_s: float) -> None:
        first(twin, time_s)
        second(twin, time_s)

    return hook


class _RealCards:
    """A real backend's cards (``hardware.opening``), for one run: opened here, given to
    the components as their encoder, DAC and digital I/O, closed in the safe order."""

    name = "hardware"

    def __init__(self, settings, robot: Robot, period_s: float) -> None:
        from rehabpm.hardware.opening import open_advantech, open_canopen

        if settings.backend == "advantech":
            self.opened = open_advantech(settings, dac_range_v=robot.cards.dac_range_v,
                                         decoding=robot.cards.decoding)  # fmt: skip
        else:
            self.opened = open_canopen(settings, sync_period_s=period_s)

    def resources(self) -> dict:
        o = self.opened
        return {"encoder": o.encoder, "dac": o.dac, "dio": o.dio}

    def report(self) -> dict:
        return {"backend": self.opened.description}

    def close(self) -> None:
        self.opened.close()


class _HookedPlant:
    """The twin, with a function called before each period (fault injection)."""

    def __init__(self, twin: Twin, hook: Callable[[Twin, float], None]) -> None:
        self.twin = twin
        self.hook = hook
        self.time_s = 0.0

    def advance(self, duration_s: float) -> None:
        self.hook(self.twin, self.time_s)
        self.twin.advance(duration_s)
        self.time_s += duration_s
