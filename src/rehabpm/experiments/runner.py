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
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rehabpm.components import REGISTRY
from rehabpm.geometry import robot_file
from rehabpm.robot import Robot
from rehabpm.rt import (
    CycleStatistics,
    Deployment,
    DeploymentError,
    LockstepExecutor,
    RealtimeExecutor,
    RunResult,
)

__all__ = ["Run", "load_deployment", "run_deployment", "tracking_metrics"]

REPO = Path(__file__).resolve().parents[3]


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


def tracking_metrics(measured: np.ndarray, reference: np.ndarray) -> dict:
    """Mean, RMS and max |.| of ``measured - reference`` per joint, m."""
    error = measured - reference
    return {
        "joints": ["q13", "q23", "q33", "q42"],
        "mean_error_m": error.mean(axis=0).tolist(),
        "rms_error_m": np.sqrt((error**2).mean(axis=0)).tolist(),
        "max_abs_error_m": np.abs(error).max(axis=0).tolist(),
        "samples": int(error.shape[0]),
    }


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


def run_deployment(
    path: str | Path,
    *,
    duration_s: float,
    realtime: bool | None = None,
    out_dir: str | Path | None = None,
    seed: int = 0,
    progress: Callable[[CycleStatistics, float], None] | None = None,
    activity: Mapping[str, Any] | None = None,
) -> Run:
    """Run ``path`` on a fresh twin for ``duration_s``; write ``summary.json`` into ``out_dir``.

    ``activity`` overrides fields of the file's ``[activity]`` (e.g. ``priority=None``).
    """
    from rehabpm.twin import Twin

    deployment = load_deployment(path)
    robot = robot_of(deployment)
    twin = Twin(robot, seed=seed)
    graph = deployment.build()
    tracking = deployment.extra.get("tracking", {})
    trace = list(dict.fromkeys([*deployment.trace_ports, *(v for v in tracking.values())]))
    resources = {"robot": robot, "encoder": twin.encoder, "dac": twin.dac, "dio": twin.dio}
    activity = deployment.activity.model_copy(update=dict(activity or {}))
    use_realtime = activity.executor == "realtime" if realtime is None else realtime
    common = {"period_s": activity.period_s, "plant": twin, "resources": resources, "trace": trace}
    if use_realtime:
        executor = RealtimeExecutor(
            graph, **common, priority=activity.priority, cpu=activity.cpu,
            lock_memory=activity.lock_memory, overrun_policy=deployment.overrun_policy,
            fault_after=activity.fault_after, spin_s=activity.spin_s,
        )  # fmt: skip
    else:
        executor = LockstepExecutor(graph, **common)
    result = executor.run(duration_s, progress=progress)
    summary = summarise(deployment, result, tracking, twin)
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        np.savez_compressed(out / "trace.npz", time_s=result.trace_time_s, **{
            name.replace(".", "__"): values for name, values in result.trace.items()
        })  # fmt: skip
    return Run(deployment, result, summary)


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
    state = twin.state()
    summary["twin_final"] = {
        "brakes_engaged": state.brakes_engaged.tolist(),
        "amplifier_enabled": state.amplifier_enabled,
        "dac_volts": twin.dac.read_back().tolist(),
        "closure_error_m": state.closure_error_m,
    }
    return summary
