"""Run a deployment on the digital twin and summarise it (``rehabpm run``).

The deployment names its robot (``robot = "paper"``, a bundled name or a
path relative to the deployment file) and which ports are the measured and
the reference joints (``[tracking]``). The twin is reset at the robot's home
pose (brakes engaged, amplifiers off, counters at 0); the components reach
it only through its cards (resources ``encoder``, ``dac``, ``dio``) and the
robot description (``robot``).

``summary.json``::

    tracking.{mean,rms,max_abs}_error_m   four numbers each, measured - reference
    cycle.compute_us {median, p99, p99_9, max}; cycle.wakeup_latency_us (realtime)
    cycle.overruns, executor {kind, period_s, realtime: what took effect}
    realtime_factor, status, fault, software {rehabpm, git}
"""

from __future__ import annotations

import json
import subprocess
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rehabpm.components import REGISTRY
from rehabpm.geometry import robot_file
from rehabpm.paths import REPO
from rehabpm.robot import Robot
from rehabpm.rt import (
    CycleStatistics,
    Deployment,
    DeploymentError,
    LockstepExecutor,
    OverrunPolicy,
    RealtimeExecutor,
    RunResult,
)

__all__ = [
    "Run",
    "load_deployment",
    "movement_properties",
    "run_deployment",
    "tracking_metrics",
]


def load_deployment(path: str | Path) -> Deployment:
    """Load and validate a deployment with the robot's component types."""
    deployment = Deployment.load(path, REGISTRY)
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
    name = deployment.extra.get("robot", "paper")
    if not isinstance(name, str):
        raise DeploymentError(f"{deployment.source}: robot: expected a bundled name or a path")
    candidate = Path(name)
    if deployment.source is not None and not candidate.is_absolute():
        relative = deployment.source.parent / candidate
        if relative.suffix == ".toml" and relative.is_file():
            return Robot.load(relative)
    return Robot.load(name if candidate.suffix == ".toml" else robot_file(name))


def movement_properties(kind: str, **parameters: Any) -> dict:
    """Properties that make the ``reference`` component follow a trajectory ``kind``."""
    return {"reference": {"trajectory": {"kind": kind, "parameters": parameters}}}


def tracking_metrics(measured: np.ndarray, reference: np.ndarray) -> dict:
    """Mean, RMS and max |.| of ``measured - reference`` per joint, m (:mod:`rehabpm.analysis`)."""
    from rehabpm.analysis import tracking_errors

    return tracking_errors(measured, reference)


def software_version() -> dict:
    from rehabpm import __version__

    try:
        git = subprocess.run(
            ["git", "describe", "--always", "--dirty"], capture_output=True, text=True,
            check=True, timeout=10, cwd=REPO,
        ).stdout.strip()  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        git = None
    return {"rehabpm": __version__, "git": git}


@dataclass
class Run:
    deployment: Deployment
    result: RunResult
    summary: dict
    graph: Any = None


CARD_RESOURCES = ("encoder", "dac", "dio", "current_sense")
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
    twin=None,
    homing=None,
    plant_hook: Callable[[Any, float], None] | None = None,
    context: dict | None = None,
    attachments: Sequence[Any] = (),
    recorder_process: bool | None = None,
) -> Run:
    """Run ``path`` on a fresh twin for ``duration_s``; write ``summary.json`` into ``out_dir``.

    ``activity`` overrides fields of the file's ``[activity]`` (e.g. ``priority=None``);
    ``properties`` merges properties over components' (``{"reference": {...}}``).
    ``record`` (default: when ``out_dir`` is given) adds a
    :class:`~rehabpm.components.recorder.Recorder` wired as the file's
    ``[recording]`` says, writing a rosbag2 (MCAP) directory ``out_dir/recording``;
    its writer is a process of its own in a real-time run and a thread in a
    lockstep one (``recorder_process`` chooses otherwise, e.g. to measure both).
    ``path`` may be an already loaded :class:`~rehabpm.rt.Deployment`.

    ``attachments`` join the run from outside the loop (the ROS 2 bridge, the
    transport of a distributed deployment): each has ``extras()`` (components
    and connections), ``resources()``, ``start(executor)`` and ``stop() -> dict``,
    whose result goes into the summary under its ``name``, and ``close()``, which
    releases what it holds if the run ends before it started.
    """
    from rehabpm.twin import Twin

    recording = None
    try:
        deployment = path if isinstance(path, Deployment) else load_deployment(path)
        for name, values in (properties or {}).items():
            deployment = deployment.with_properties(name, values)
        robot = robot_of(deployment)
        extra_components, extra_connections = [], []
        for attachment in attachments:
            components, connections = attachment.extras()
            extra_components.extend(components)
            extra_connections.extend(connections)
        if twin is None:
            types = [deployment.registry[c.type] for c in deployment.spec.component]
            types += [type(c) for c in extra_components]
            needs_cards = any(set(cls.requires) & set(CARD_RESOURCES) for cls in types)
            twin = Twin(robot, seed=seed) if needs_cards else None
        activity_spec = deployment.activity.model_copy(update=dict(activity or {}))
        record = out_dir is not None if record is None else record
        use_realtime = activity_spec.executor == "realtime" if realtime is None else realtime
        if recorder_process is None:
            recorder_process = use_realtime
        in_process = not (recorder_process and out_dir is not None)
        if record:
            recording = _Recording(
                deployment, twin, robot, duration_s, activity_spec.period_s, in_process=in_process
            )
        if recording is not None:
            components, connections = recording.extras()
            extra_components.extend(components)
            extra_connections.extend(connections)
        graph = deployment.build(extra_components, extra_connections)
        if context is not None:
            context["graph"] = graph
        tracking = deployment.extra.get("tracking", {})
        trace = list(dict.fromkeys([*deployment.trace_ports, *(v for v in tracking.values())]))
        from rehabpm.components.safety import Homing, SafetyLog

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
        for attachment in attachments:
            resources.update(attachment.resources())
        if "reference_inbox" not in resources:
            from rehabpm.components.reference import ReferenceInbox

            resources["reference_inbox"] = (
                ReferenceInbox()
            )  # nobody sends: an ExternalReference holds
        if recording is not None:
            resources.update(recording.resources())
            recording.safety_log = safety_log
        activity = activity_spec
        plant = twin if plant_hook is None or twin is None else _HookedPlant(twin, plant_hook)
        common = {
            "period_s": activity.period_s,
            "plant": plant,
            "resources": resources,
            "trace": trace,
        }
        if use_realtime:
            executor = RealtimeExecutor(
                graph, **common, priority=activity.priority, cpu=activity.cpu,
                lock_memory=activity.lock_memory,
                overrun_policy=OverrunPolicy(activity.overrun_policy),
                fault_after=activity.fault_after, spin_s=activity.spin_s,
            )  # fmt: skip
        else:
            executor = LockstepExecutor(graph, **common)
        if recording is not None:
            recording.start(
                Path(out_dir) / "recording" if out_dir is not None else None,
                loop_cpu=activity.cpu if use_realtime else None,
            )
    except BaseException:
        _close(attachments)  # they hold shared memory; none of them started
        if recording is not None:
            recording.close()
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
    summary = summarise(deployment, result, tracking, twin)
    summary.update(attached)
    summary["fault_time_s"] = result.simulated_s if result.status == "fault" else None
    summary["safety"] = {
        "homing": homing.method,
        "events": safety_log.to_dict(),
        "final_mode": _final_mode(graph),
    }
    if recorded is not None:
        summary["recording"] = recorded
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        (out / "safety_events.json").write_text(json.dumps(
            [e.to_dict(with_data=True) for e in safety_log.events], indent=1) + "\n")  # fmt: skip
        np.savez_compressed(out / "trace.npz", time_s=result.trace_time_s, **{
            name.replace(".", "__"): values for name, values in result.trace.items()
        })  # fmt: skip
    return Run(deployment, result, summary, graph)


def summarise(deployment: Deployment, result: RunResult, tracking: dict, twin) -> dict:
    stats = result.statistics
    summary: dict = {
        "deployment": deployment.name,
        "source": str(deployment.source) if deployment.source else None,
        "status": result.status,
        "fault": result.fault,
        "duration_s": result.simulated_s,
        "wall_s": result.wall_s,
        "realtime_factor": result.realtime_factor,
        "executor": result.executor,
        "cycle": {
            "cycles": stats["cycles"],
            "compute_us": stats["compute_us"],
            "wakeup_latency_us": stats["wakeup_latency_us"],
            "overruns": stats["overruns"],
            "max_consecutive_overruns": stats["max_consecutive_overruns"],
            "skipped_cycles": stats["skipped_cycles"],
            "plant_us": stats["plant_us"],
            "components_us": stats["components_us"],
        },
        "component_states": result.component_states,
        "software": software_version(),
    }
    measured = result.trace.get(tracking.get("measured", ""))
    reference = result.trace.get(tracking.get("reference", ""))
    if measured is not None and reference is not None and measured.shape[0]:
        summary["tracking"] = {
            "measured": tracking["measured"], "reference": tracking["reference"],
            **tracking_metrics(measured, reference),
        }  # fmt: skip
    if twin is None:
        summary["twin_final"] = None
        return summary
    state = twin.state()
    summary["twin_final"] = {
        "brakes_engaged": state.brakes_engaged.tolist(),
        "amplifier_enabled": state.amplifier_enabled,
        "dac_volts": twin.dac.read_back().tolist(),
        "closure_error_m": state.closure_error_m,
    }
    return summary


class _Recording:
    """The recorder component, its hand-off ring and its writer, for one run.

    The writer is a thread of this process in a lockstep run, and a process of
    its own in a real-time run (``in_process=False``): a thread there would make
    the loop wait for the GIL (:mod:`rehabpm.recording.writer`).
    """

    def __init__(
        self,
        deployment: Deployment,
        twin,
        robot: Robot,
        duration_s: float,
        period_s: float,
        *,
        in_process: bool = True,
    ):
        from rehabpm.components.recorder import WIDTH, Recorder, wiring
        from rehabpm.rt.handoff import SnapshotRing

        self.robot = robot
        self.connections = wiring(deployment, "recorder", "recording")  # refuses first
        # Room for the whole run up to 60 s of rows: a writer that falls behind
        # makes the loop drop rows (counted), never wait.
        rows = min(round(duration_s / period_s) + 10, round(60.0 / period_s))
        self.process = None
        if in_process:
            self.ring = SnapshotRing(rows, WIDTH)
        else:
            from rehabpm.recording.writer import RecorderProcess

            self.process = RecorderProcess(rows, period_s, robot)
            self.ring = self.process.ring
        self.twin = twin
        self.component = Recorder("recorder")
        self.writer = None
        self.safety_log = None
        self.started = False

    def extras(self):
        return [self.component], self.connections

    def resources(self) -> dict:
        resources = {
            "recording_ring": self.ring,
            **({"truth": self.twin.actuated_truth} if self.twin is not None else {}),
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
        from rehabpm.recording.writer import RecordingWriter

        if directory is None:
            return
        if self.process is not None:
            self.process.mailbox.log = self.safety_log
            self.process.start(directory, loop_cpu)
            self.started = True
            return
        self.writer = RecordingWriter(
            directory, self.ring, self.robot.geometry, events=self.safety_log
        )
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


def _close(attachments) -> None:
    for attachment in attachments:
        attachment.close()


class _HookedPlant:
    """The twin, with a function called before each period (fault injection)."""

    def __init__(self, twin, hook) -> None:
        self.twin = twin
        self.hook = hook
        self.time_s = 0.0

    def advance(self, duration_s: float) -> None:
        self.hook(self.twin, self.time_s)
        self.twin.advance(duration_s)
        self.time_s += duration_s


def _final_mode(graph) -> str | None:
    from rehabpm.components.safety import SafetyMode, SafetyMonitor

    for component in graph.order:
        if isinstance(component, SafetyMonitor) and hasattr(component, "mode"):
            return SafetyMode(component.mode).name
    return None
