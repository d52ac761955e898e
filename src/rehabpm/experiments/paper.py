"""The paper's experiment: both movements on the twin, recordings, metrics, figures, report.

``rehabpm experiment paper --out runs/paper`` (and ``make demo``) runs
movement 1 and movement 2 (:mod:`rehabpm.trajectories`) with
``deployments/paper_pid.toml``, and writes per movement::

    runs/paper/movement_1/recording/   rosbag2 directory (MCAP, ROS 2 schemas)
    runs/paper/movement_1/experiment.json   trajectory, deployment and gains used
    runs/paper/movement_1/metrics.json      errors, phase offset, the paper's values
    runs/paper/movement_1/fig8_cartesian_reference.png ... fig11_joints_and_control.png
    runs/paper/report.html                  everything above, figures embedded

The metrics are computed **from the recording** (:func:`metrics_from_recording`),
so ``rehabpm report RECORDING`` gives the same numbers from any run.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rehabpm import analysis
from rehabpm.paths import PAPER_DEPLOYMENT
from rehabpm.recording.reader import read_bag
from rehabpm.reports.experiment import write_figures, write_report
from rehabpm.run import load_deployment, movement_properties, robot_of, run_deployment
from rehabpm.summary import RunSummary
from rehabpm.trajectories import PaperMovement1, PaperMovement2, paper_movement_1, paper_movement_2

__all__ = [
    "MOVEMENTS",
    "Recording",
    "load_recording",
    "metrics_from_recording",
    "run_paper_experiment",
    "run_paper_movement_quick",
]

PAPER_PID = PAPER_DEPLOYMENT  # the name this module's users know

MOVEMENTS: dict[str, tuple[str, Callable, dict]] = {
    # name: (trajectory kind, checked constructor, parameters; defaults in trajectories.py)
    "movement_1": ("paper_movement_1", paper_movement_1, {}),
    "movement_2": ("paper_movement_2", paper_movement_2, {}),
}


@dataclass(frozen=True)
class Recording:
    """The signals of one recording as arrays over the recorded cycles."""

    time_s: np.ndarray
    q: np.ndarray
    v: np.ndarray
    q_ref: np.ndarray
    u: np.ndarray
    pose_ref: np.ndarray
    pose_measured: np.ndarray
    q_true: np.ndarray | None


def _stamps_equal(a: np.ndarray, b: np.ndarray, what: str) -> None:
    if a.shape != b.shape or not np.array_equal(a, b):
        raise ValueError(f"recording: {what} are not stamped at the same instants as /joint_states")


def load_recording(directory: str | Path) -> Recording:
    """Read a recording written by ``rehabpm run --out`` (a rosbag2 MCAP directory)."""
    directory = Path(directory)
    series: dict[str, list] = {}
    for topic, stamp_ns, msg in read_bag(directory):
        series.setdefault(topic, []).append((stamp_ns, msg))
    missing = [
        t
        for t in (
            "/joint_states",
            "/joint_reference",
            "/joint_command",
            "/pose_reference",
            "/pose_measured",
        )
        if t not in series
    ]
    if missing:
        raise ValueError(f"{directory}: recording has no {', '.join(missing)}")

    def joints(topic: str, field: str) -> tuple[np.ndarray, np.ndarray]:
        rows = series[topic]
        return (
            np.array([s for s, _ in rows], dtype=np.int64),
            np.array([np.asarray(getattr(m, field), dtype=float) for _, m in rows]),
        )

    def poses(topic: str) -> tuple[np.ndarray, np.ndarray]:
        rows = series[topic]
        out = np.empty((len(rows), 4))
        for i, (_, m) in enumerate(rows):
            p, o = m.pose.position, m.pose.orientation
            # R = Ry(pitch) Rz(yaw): q = (sp sy, sp cy, cp sy, cp cy) (x, y, z, w).
            R02 = 2 * (o.x * o.z + o.w * o.y)
            R22 = 1 - 2 * (o.x**2 + o.y**2)
            R10 = 2 * (o.x * o.y + o.w * o.z)
            R11 = 1 - 2 * (o.x**2 + o.z**2)
            out[i] = (p.x, p.z, math.atan2(R02, R22), math.atan2(R10, R11))
        return np.array([s for s, _ in rows], dtype=np.int64), out

    stamps, q = joints("/joint_states", "position")
    _, v = joints("/joint_states", "velocity")
    for topic in ("/joint_reference", "/joint_command"):
        _stamps_equal(joints(topic, "position")[0], stamps, topic)
    q_ref = joints("/joint_reference", "position")[1]
    u = joints("/joint_command", "effort")[1]
    s_ref, pose_ref = poses("/pose_reference")
    _stamps_equal(s_ref, stamps, "/pose_reference")
    s_meas, pose_measured = poses("/pose_measured")
    if s_meas.shape != stamps.shape:
        # Samples whose forward kinematics failed were not recorded.
        full = np.full((stamps.size, 4), np.nan)
        full[np.searchsorted(stamps, s_meas)] = pose_measured
        pose_measured = full
    q_true = joints("/twin/joint_states", "position")[1] if "/twin/joint_states" in series else None
    return Recording(stamps / 1e9, q, v, q_ref, u, pose_ref, pose_measured, q_true)


def metrics_from_recording(
    directory: str | Path,
    *,
    steady_interval_s: tuple[float, float] | None = None,
    period_s: float | None = None,
    geometry=None,
) -> dict:
    """Tracking errors and phase offsets of a recording (what ``metrics.json`` holds).

    Errors are measured − reference over the whole recording. The phase
    offset (shift registration, :func:`rehabpm.analysis.phase_offsets`) is
    computed per joint over the whole recording and, for the periodic part
    (``steady_interval_s``, whole ``period_s`` cycles), per cycle.
    """
    rec = load_recording(directory)
    metrics: dict = {**analysis.tracking_errors(rec.q, rec.q_ref)}
    offsets = analysis.phase_offsets(rec.time_s, rec.q, rec.q_ref)
    metrics["phase_offset_s"] = {k: offsets[k] for k in ("per_joint", "mean", "std")}
    if steady_interval_s is not None and period_s is not None:
        lo, hi = steady_interval_s
        keep = (rec.time_s >= lo) & (rec.time_s < hi)
        if np.count_nonzero(keep) > 2 and (hi - lo) >= period_s:
            cycles = analysis.phase_offsets_per_cycle(
                rec.time_s[keep], rec.q[keep], rec.q_ref[keep], period_s=period_s
            )
            metrics["phase_offset_s"]["per_cycle"] = cycles
    valid = np.all(np.isfinite(rec.pose_measured), axis=1)
    error = rec.pose_measured[valid] - rec.pose_ref[valid]
    metrics["cartesian"] = {
        "names": ["x", "z", "pitch", "yaw"],
        "units": ["m", "m", "rad", "rad"],
        "mean_error": error.mean(axis=0).tolist(),
        "rms_error": np.sqrt((error**2).mean(axis=0)).tolist(),
        "max_abs_error": np.abs(error).max(axis=0).tolist(),
        "samples": int(valid.sum()),
    }
    metrics["samples"] = int(rec.time_s.size)
    metrics["duration_s"] = float(rec.time_s[-1] - rec.time_s[0]) if rec.time_s.size else 0.0
    return metrics


def run_paper_movement_quick(
    deployment: str | Path, movement: str, *, pid: dict | None = None
) -> RunSummary:
    """One movement in lockstep without recording (for sweeps); returns the run summary."""
    kind, make, parameters = MOVEMENTS[movement]
    loaded = load_deployment(deployment)
    trajectory = make(robot_of(loaded).geometry, **parameters)
    period = loaded.activity.period_s
    properties = movement_properties(kind, **parameters)
    if pid:
        properties["pid"] = pid
    duration = math.ceil(trajectory.duration_s / period - 1e-9) * period
    return run_deployment(deployment, duration_s=duration, properties=properties).summary


def _paper_values(movement: str) -> dict:
    mean, std = analysis.PAPER_PHASE_OFFSET_S
    return {
        "mean_error_m": analysis.PAPER_TABLE3[movement],
        "phase_offset_s": {"mean": mean, "std": std},
    }


def run_paper_experiment(
    out_dir: str | Path,
    *,
    deployment: str | Path = PAPER_PID,
    movements: tuple[str, ...] = ("movement_1", "movement_2"),
    parameters: dict[str, dict] | None = None,
    seed: int = 0,
    progress: Callable[[str, object, float], None] | None = None,
) -> dict:
    """Run the movements; write recordings, metrics, figures and ``report.html``; return metrics.

    ``parameters`` overrides trajectory parameters per movement, e.g.
    ``{"movement_1": {"cycles": 1}}`` (defaults: :mod:`rehabpm.trajectories`).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    loaded = load_deployment(deployment)
    robot = robot_of(loaded)
    period = loaded.activity.period_s
    results: dict = {}
    for name in movements:
        if name not in MOVEMENTS:
            raise ValueError(
                f"experiment: unknown movement {name!r} (known: {', '.join(MOVEMENTS)})"
            )
        kind, make, defaults = MOVEMENTS[name]
        chosen = {**defaults, **(parameters or {}).get(name, {})}
        trajectory: PaperMovement1 | PaperMovement2 = make(robot.geometry, **chosen)
        duration = math.ceil(trajectory.duration_s / period - 1e-9) * period
        folder = out / name
        run = run_deployment(
            deployment,
            duration_s=duration,
            out_dir=folder,
            seed=seed,
            properties=movement_properties(kind, **chosen),
            progress=None if progress is None else (lambda s, t, n=name: progress(n, s, t)),
        )
        steady = trajectory.steady_interval_s
        cycle_s = trajectory.period_s
        pid = next(c for c in run.deployment.spec.component if c.type == "PassivityPID")
        experiment = {
            "movement": name,
            "trajectory": trajectory.parameters(),
            "steady_interval_s": list(steady),
            "cycle_period_s": cycle_s,
            "deployment": str(Path(deployment)),
            "robot": robot.name,
            "gains": pid.properties,
            "velocity_filter": next(
                c.properties
                for c in run.deployment.spec.component
                if c.type == "VelocityEstimation"
            ),
            "period_s": period,
            "seed": seed,
            "run": {
                k: v
                for k, v in run.summary.to_dict().items()
                if k in ("status", "fault", "realtime_factor", "recording")
            },
        }
        (folder / "experiment.json").write_text(json.dumps(experiment, indent=2) + "\n")
        metrics = metrics_from_recording(
            folder / "recording", steady_interval_s=steady, period_s=cycle_s
        )
        metrics.update(
            movement=name,
            paper=_paper_values(name),
            trajectory=experiment["trajectory"],
            deployment=experiment["deployment"],
            gains=experiment["gains"],
            velocity_filter=experiment["velocity_filter"],
            status=run.summary.status.value,
        )
        (folder / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
        write_figures(load_recording(folder / "recording"), folder, title=name.replace("_", " "))
        results[name] = metrics
    write_report(out, results)
    return results
