"""One run of the controller study: a controller on the twin, varied by its seed, measured.

:func:`run_one` is what a Dask task of the study calls (``study/engine.py``):
a pure function of a :class:`RunSpec` and an output directory, which it
overwrites (a rerun after a lost worker gives the same bytes but for the
recording's timestamps of writing).

The seed of a run sets what differs between sessions on a real robot
(:class:`Variation`): encoder noise (counts), each axis's Coulomb friction,
a payload on the platform (its weight, off-centre) and a small start offset
of the platform. Run ``k`` of every controller shares the seed
:func:`run_seed` ``(study seed, k)``: the paired design of the lab's protocol
(Scaglia et al. 2025, Lab-Robotica-UPV, CC BY 4.0).

The metrics come from the run's recording (``read_arrays``): per joint from
``/joint_states`` (measured), ``/joint_reference`` and ``/joint_command``; the
Cartesian RMSE from the reference pose and the twin's true joints through the
forward kinematics (the twin's "motion capture": its truth, as the lab's
cameras gave the real platform's pose).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from rehabpm.paths import DEPLOYMENTS

__all__ = [
    "CONTROLLERS",
    "LAB_RESULTS",
    "ROBOTS",
    "TRAJECTORIES",
    "RunSpec",
    "Variation",
    "controller_deployment",
    "metrics_from_recording",
    "run_one",
    "run_seed",
]

CONTROLLERS = ("pid", "pdg", "ctc", "labc", "ilc")
"""The controllers with a deployment per robot (``deployments/controllers/<robot>_<name>.toml``)."""

ROBOTS = ("upv_5p_config1", "paper")
"""The robots with controller deployments."""

TRAJECTORIES = ("labc_ellipse", "paper_movement_1", "paper_movement_2")
"""``labc_ellipse``: the lab's ellipse (``ref_cart.txt``), the 5P deployments' reference;
the paper's movements: the paper robot's."""

CONTROLLER_DEPLOYMENTS = DEPLOYMENTS / "controllers"

LAB_RESULTS = {
    "source": (
        "G. Scaglia, M. Valles, M. Diaz-Rodriguez, J. L. Pulloquinga, P. Zamora-Ortiz, "
        "A. Valera, 'Linear algebra-based trajectory control of a 4-DOF parallel robot with "
        "stability analysis and experimental validation', Mechanics Based Design of "
        "Structures and Machines, 2025; data and protocol: Lab-Robotica-UPV, "
        "'Experiments-using-the-actual-4-DOF-robot', CC BY 4.0"
    ),
    "robot": "the lab's 5P robot, configuration 1, real hardware, 10 ms period",
    "runs_per_controller": 12,
    "controllers": ["pid", "ctc", "labc"],
    "wilcoxon_labc_vs_pid_q13": {"w": 78, "p": 0.0005, "r": 0.88},
    "bonferroni_alpha": 0.05 / 12,
    "motion_capture_labc": {
        "valid_runs": 10,
        "rmse": {"x_mm": [6.59, 1.69], "z_mm": [3.17, 1.08], "yaw_mrad": [5.51, 0.96]},
        "max": {"x_mm": [14.18, 4.38], "z_mm": [6.46, 1.92], "yaw_mrad": [11.58, 2.49]},
        "lag_s": 0.020,
        "note": "mean +/- sd over runs, after cross-correlation sync, mean-centring, p95 filter",
    },
    "gains": {"labc": {"k1": 0.75, "k2": 0.5, "period_s": 0.01}, "saturation_v": 5.0},
}
"""The lab's published real-robot numbers (``shared/data/upv-lab-labc/README.md``)."""


@dataclass(frozen=True)
class Variation:
    """How much runs differ (each drawn from the run's seed)."""

    encoder_noise_counts: float = 0.5
    """Standard deviation of a count error at each read."""
    friction_variation: float = 0.1
    """Relative standard deviation of each axis's Coulomb friction."""
    payload_max_kg: float = 2.0
    """A payload of uniform ``[0, payload_max_kg]`` kg on the platform (its weight)."""
    payload_offset_max_m: float = 0.05
    """Its centre of mass uniform within ``+/-`` this along x from ``O_m`` (a moment)."""
    start_offset_m: float = 0.0005
    """The platform starts uniform within ``+/-`` this (x, z) off the reference's start."""
    start_offset_rad: float = 0.001
    """... and within ``+/-`` this in pitch and yaw."""

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"Variation.{name}: expected a finite value >= 0, got {value}")


@dataclass(frozen=True)
class RunSpec:
    """One run of the study (picklable: a Dask task's argument)."""

    controller: str
    run: int
    seed: int
    robot: str = "upv_5p_config1"
    rate_hz: float = 100.0
    duration_s: float | None = None
    """``None``: the whole reference."""
    trajectory: str = "labc_ellipse"
    reference_file: str | None = None
    """The ellipse's rows (default: the bundled copy of the lab's ``ref_cart.txt``)."""
    variation: Variation = field(default_factory=Variation)

    def __post_init__(self) -> None:
        if self.controller not in CONTROLLERS:
            raise ValueError(
                f"RunSpec.controller: unknown {self.controller!r} (known: {', '.join(CONTROLLERS)})"
            )
        if self.robot not in ROBOTS:
            raise ValueError(
                f"RunSpec.robot: no controller deployments for {self.robot!r} "
                f"(robots: {', '.join(ROBOTS)})"
            )
        if self.trajectory not in TRAJECTORIES:
            raise ValueError(
                f"RunSpec.trajectory: unknown {self.trajectory!r} "
                f"(known: {', '.join(TRAJECTORIES)})"
            )
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0.0):
            raise ValueError(f"RunSpec.rate_hz: expected a positive rate, got {self.rate_hz}")
        period_ms = 1000.0 / self.rate_hz
        if abs(period_ms - round(period_ms)) > 1e-9 or round(period_ms) < 1:
            raise ValueError(
                f"RunSpec.rate_hz: {self.rate_hz} Hz is not a whole number of the twin's 1 ms "
                "steps per period (e.g. 1000, 500, 100 Hz)"
            )
        if self.duration_s is not None and not (
            math.isfinite(self.duration_s) and self.duration_s > 0.0
        ):
            raise ValueError(f"RunSpec.duration_s: expected a positive time, got {self.duration_s}")
        if self.run < 0:
            raise ValueError(f"RunSpec.run: expected a pair index >= 0, got {self.run}")

    @property
    def period_s(self) -> float:
        return round(1000.0 / self.rate_hz) / 1000.0


def run_seed(study_seed: int, run: int) -> int:
    """The seed of pair ``run`` of a study seeded ``study_seed`` (every controller's run ``k``)."""
    return int(np.random.SeedSequence([int(study_seed), int(run)]).generate_state(1)[0])


def controller_deployment(robot: str, controller: str) -> Path:
    """``deployments/controllers/<robot>_<controller>.toml``."""
    path = CONTROLLER_DEPLOYMENTS / f"{robot}_{controller}.toml"
    if not path.is_file():
        raise FileNotFoundError(f"no controller deployment {path}")
    return path


def _reference(spec: RunSpec) -> tuple[dict | None, float]:
    """The ``reference`` component's trajectory (``None``: the deployment's) and its duration."""
    from rehabpm.trajectories import PaperMovement1, PaperMovement2, SampledRows, load_rows

    if spec.trajectory == "labc_ellipse":
        from rehabpm.paths import trajectory_file

        file = spec.reference_file or "upv_labc_ref_cart"
        rows = load_rows(trajectory_file(file))
        trajectory = {"kind": "rows", "file": str(trajectory_file(file)), "period_s": 0.01}
        return trajectory, SampledRows(rows, 0.01).duration_s
    movement = PaperMovement1() if spec.trajectory == "paper_movement_1" else PaperMovement2()
    return {"kind": spec.trajectory, "parameters": {}}, movement.duration_s


def _draws(spec: RunSpec, home: np.ndarray) -> dict:
    """The run's payload and start pose, from its seed (noise and friction: the twin's)."""
    rng = np.random.default_rng(spec.seed)
    v = spec.variation
    mass = float(rng.uniform(0.0, v.payload_max_kg))
    offset_x = float(rng.uniform(-v.payload_offset_max_m, v.payload_offset_max_m))
    start = home + np.concatenate([
        rng.uniform(-v.start_offset_m, v.start_offset_m, 2),
        rng.uniform(-v.start_offset_rad, v.start_offset_rad, 2),
    ])  # fmt: skip
    return {"payload_kg": mass, "payload_offset_x_m": offset_x, "start_pose": start.tolist()}


def run_one(spec: RunSpec, out_dir: str | Path) -> dict:
    """Run ``spec`` on a fresh twin; write ``out_dir/recording``, ``summary.json``,
    ``safety_events.json`` and ``run.json`` (no ``trace.npz``: the recording has it);
    return the run's entry (``controller``, ``run``, ``seed``, ``status``, ``metrics``,
    ``settings``).

    Raises:
        ValueError, FileNotFoundError: a deployment, reference or setting is refused.
    """
    import shutil

    from rehabpm.dynamics import GRAVITY_M_S2
    from rehabpm.run import RunHooks, load_deployment, robot_of, run_deployment
    from rehabpm.twin import Twin, TwinOptions

    out = Path(out_dir)
    if out.exists():
        shutil.rmtree(out)  # a rerun (a lost worker's task) starts clean
    out.mkdir(parents=True)
    deployment = load_deployment(controller_deployment(spec.robot, spec.controller))
    robot = robot_of(deployment)
    trajectory, reference_s = _reference(spec)
    duration = reference_s if spec.duration_s is None else min(spec.duration_s, reference_s)
    duration = max(round(duration / spec.period_s), 1) * spec.period_s
    draws = _draws(spec, np.asarray(robot.geometry.home_pose, dtype=float))
    twin = Twin(
        robot,
        seed=spec.seed,
        options=TwinOptions(
            encoder_noise_counts=spec.variation.encoder_noise_counts,
            friction_variation=spec.variation.friction_variation,
        ),
    )
    twin.reset(draws["start_pose"])
    weight = draws["payload_kg"] * GRAVITY_M_S2
    twin.set_external_load((0.0, 0.0, -weight), (0.0, draws["payload_offset_x_m"] * weight, 0.0))
    properties: dict = {
        "encoders": {"home_pose": draws["start_pose"]},
        "pose": {"start_pose": draws["start_pose"]},
    }
    if trajectory is not None:
        properties["reference"] = {"trajectory": trajectory}
    run = run_deployment(
        deployment,
        duration_s=duration,
        realtime=False,
        out_dir=out,
        seed=spec.seed,
        activity={"period_s": spec.period_s},
        properties=properties,
        record=True,
        recorder_process=False,  # a Dask worker is a daemon process: no children
        hooks=RunHooks(twin=twin),
        trace_file=False,  # the recording has it all (a 1 kHz run's trace is 9 MB more)
    )
    metrics = metrics_from_recording(out / "recording", robot)
    summary = run.summary
    entry = {
        "controller": spec.controller,
        "run": spec.run,
        "seed": spec.seed,
        "status": summary.status.value if hasattr(summary.status, "value") else str(summary.status),
        "safety_events": [e.code.name for e in summary.safety.events],
        "metrics": metrics,
        "settings": {
            "robot": spec.robot,
            "rate_hz": spec.rate_hz,
            "duration_s": duration,
            "trajectory": spec.trajectory,
            "deployment": f"deployments/controllers/{spec.robot}_{spec.controller}.toml",
            "variation": asdict(spec.variation),
            **draws,
        },
    }
    (out / "run.json").write_text(json.dumps(entry, indent=1, allow_nan=False) + "\n")
    return entry


def metrics_from_recording(directory: str | Path, robot) -> dict:
    """The study's metrics of the recording in ``directory`` (rehabpm's ``read_arrays``).

    Joints from ``/joint_states`` (measured), ``/joint_reference`` and
    ``/joint_command`` (the controller's volts); the Cartesian RMSE of the
    reference pose (``/pose_reference``) against the true pose, the forward
    kinematics of the twin's joints (``/twin/joint_states``). The messages of
    every topic are taken at the stamps they share (one per control period).
    """
    from rehabpm.kinematics import forward, pitch_yaw_from_quaternion
    from rehabpm.recording.reader import read_arrays
    from rehabpm.study.metrics import run_metrics

    topics = ["/joint_states", "/joint_reference", "/joint_command", "/pose_reference",
              "/twin/joint_states"]  # fmt: skip
    arrays = read_arrays(directory, topics)
    stamps = arrays["/joint_states"].stamp_ns
    for topic in topics:
        if not np.array_equal(arrays[topic].stamp_ns, stamps):
            raise ValueError(f"{directory}: {topic} is not stamped like /joint_states")
    t = (stamps - stamps[0]) * 1e-9
    q = arrays["/joint_states"].fields["position"]
    q_ref = arrays["/joint_reference"].fields["position"]
    u = arrays["/joint_command"].fields["effort"]
    ref = arrays["/pose_reference"].fields
    angles = np.array([pitch_yaw_from_quaternion(*o) for o in ref["orientation"]])
    pose_ref = np.column_stack([ref["position"][:, 0], ref["position"][:, 2], angles])
    true = forward(robot.geometry, arrays["/twin/joint_states"].fields["position"])
    if not np.all(true.converged):
        raise ValueError(f"{directory}: the twin's joints have no pose at some samples")
    return run_metrics(t, q_ref, q, u, pose_reference=pose_ref, pose_measured=true.pose)
