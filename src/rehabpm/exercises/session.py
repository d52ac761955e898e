"""Run one exercise with a patient on the twin (``rehabpm exercise run``).

:func:`run_exercise` plans the exercise in the patient's terms
(:func:`~rehabpm.exercises.catalogue.plan_exercise`), checks it before motion
(:func:`~rehabpm.exercises.check.check_exercise`), puts the patient on a twin
of the robot (seat, strapped foot), runs ``deployments/interaction.toml``
with the plan's properties, and writes into ``out_dir``:

- ``recording/``: the paper experiment's topics plus ``/wrench``,
  ``/patient/joint_states``, ``/patient/knee_load`` (and the twin's truth
  of the leg, ``/twin/patient/...``);
- ``experiment.json``: every parameter used (the exercise's, the mode, the
  admittance's ``{mass, damping, stiffness}`` and its ``admittance_box``
  (:func:`admittance_box`), the ``limits: {force_n, torque_nm}``, the patient's code,
  the seat and the foot's placement, the checks' numbers, the software version);
- ``metrics.json`` (:mod:`.metrics`), ``summary.json`` and the run's other
  files; ``report.html`` with figures (knee angle, interaction force, knee load).

The twin starts at rest at the exercise's first pose (the therapist puts
the platform there before strapping the foot; the counters are zeroed there).
The robot, when none is named, is :data:`~rehabpm.exercises.modes.DEFAULT_ROBOT`.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from rehabpm.components.admittance import AdmittanceProperties, braking_distance
from rehabpm.exercises.catalogue import ExercisePlan, effective_admittance, plan_exercise
from rehabpm.exercises.check import ExerciseCheck, check_exercise
from rehabpm.exercises.metrics import exercise_metrics
from rehabpm.exercises.modes import DEFAULT_ROBOT, Mode
from rehabpm.paths import deployment_file
from rehabpm.patient.loop import LegModel
from rehabpm.patient.model import Patient
from rehabpm.robot import Robot
from rehabpm.run import Attachment, Run, RunHooks, run_deployment, software_version
from rehabpm.twin import Twin

__all__ = [
    "ExerciseRun",
    "admittance_box",
    "exercise_properties",
    "prepare_exercise",
    "report_exercise",
    "run_exercise",
]

END_S = 1.0
"""Time run after the program's nominal end, s."""


@dataclass
class ExerciseRun:
    plan: ExercisePlan
    check: ExerciseCheck
    leg: LegModel
    run: Run
    metrics: dict
    experiment: dict


def prepare_exercise(
    name: str,
    patient: Patient | str | Path,
    *,
    robot: Robot | str | Path = DEFAULT_ROBOT,
    mode: Mode | str | None = None,
    parameters: dict | None = None,
) -> tuple[LegModel, ExercisePlan, ExerciseCheck]:
    """The leg on the robot, the exercise's plan and its checks (nothing moves).

    Raises:
        rehabpm.exercises.ExerciseError: the exercise is refused (the reason in the message).
        rehabpm.patient.PatientFileError, rehabpm.robot.RobotFileError: a bad file.
    """
    robot = robot if isinstance(robot, Robot) else Robot.load(robot)
    patient = patient if isinstance(patient, Patient) else Patient.load(patient)
    leg = LegModel.default(patient, robot)
    plan = plan_exercise(name, leg, mode=mode, parameters=parameters)
    leg = leg.starting_at(plan.reference_path[0])
    check = check_exercise(plan, leg)
    return leg, plan, check


def exercise_properties(plan: ExercisePlan, leg: LegModel) -> dict[str, dict[str, Any]]:
    """The deployment's component properties for ``plan`` with ``leg``'s patient."""
    start = plan.reference_path[0].tolist()
    return {
        "reference": {"path": plan.reference_path.tolist(), **plan.program},
        "encoders": {"home_pose": start},
        "pose": {"start_pose": start},
        "admittance": dict(plan.admittance),
        "patient_safety": {
            "force_limit_n": plan.limits.force_n,
            "torque_limit_nm": plan.limits.torque_nm,
            # The patient's own effort is the exercise: no spasm or drift judged on it.
            "spasm_detection": plan.mode in (Mode.PASSIVE, Mode.ACTIVE_ASSISTED),
            # A patient whose file says they push (a [voluntary] profile) pushes at rest
            # too, and a steady push at rest is what a drifting bias looks like.
            "drift_detection": plan.mode is Mode.PASSIVE and leg.patient.voluntary is None,
        },
    }


def admittance_box(settings: dict, period_s: float) -> dict:
    """``{pose_min, pose_max, braking_distance}`` (per axis of ``(x, z, pitch, yaw)``, m and
    rad): the box the admittance with properties ``settings`` keeps the pose in and how
    near its bounds it may brake (:func:`~rehabpm.components.admittance.braking_distance`;
    farther, its law holds)."""
    props = AdmittanceProperties.model_validate(settings)
    return {
        "pose_min": list(props.pose_min), "pose_max": list(props.pose_max),
        "braking_distance": [
            braking_distance(v, a, period_s)
            for v, a in zip(props.max_velocity, props.limit_deceleration, strict=True)
        ],
    }  # fmt: skip


def run_exercise(
    name: str,
    patient: Patient | str | Path,
    *,
    robot: Robot | str | Path = DEFAULT_ROBOT,
    mode: Mode | str | None = None,
    parameters: dict | None = None,
    duration_s: float | None = None,
    out_dir: str | Path | None = None,
    seed: int = 0,
    hooks: RunHooks | None = None,
    properties: dict | None = None,
    report: bool = True,
    force_sensor=None,
    realtime: bool = False,
    attachments: Sequence[Attachment] = (),
) -> ExerciseRun:
    """Plan, check and run ``name`` with ``patient`` on the twin; see the module doc.

    ``duration_s`` (default: the program's) cuts the run short or lengthens it;
    ``hooks`` are the run's (their ``twin`` must then carry the patient);
    ``properties`` merge over the plan's. ``force_sensor`` (a
    :class:`~rehabpm.hardware.force.ForceSensorCard`, e.g. a
    :class:`~rehabpm.hardware.netft.NetFT` driver) replaces the twin's sensor card.
    ``realtime`` runs the loop on the real-time executor (the wall clock's 1 kHz).
    ``attachments`` join the run from outside the loop (e.g. the console's operator link,
    :class:`~rehabpm.run.Attachment`).
    """
    leg, plan, check = prepare_exercise(
        name, patient, robot=robot, mode=mode, parameters=parameters
    )
    duration = check.duration_s + END_S if duration_s is None else float(duration_s)
    hooks = hooks or RunHooks()
    twin = hooks.twin
    if twin is None:
        twin = Twin(leg.robot, seed=seed, patient=leg.patient, seat=leg.seat,
                    placement=leg.placement)  # fmt: skip
        twin.reset(plan.reference_path[0])
        hooks = replace(hooks, twin=twin)
    merged = exercise_properties(plan, leg)
    for component, values in (properties or {}).items():
        merged[component] = {**merged.get(component, {}), **values}
    run = run_deployment(
        deployment_file("interaction"), duration_s=duration, out_dir=out_dir, seed=seed,
        realtime=realtime, attachments=attachments,
        properties=merged, robot=leg.robot, hooks=hooks,
        resources={"leg_model": leg, **({} if force_sensor is None else {
            "force_sensor": force_sensor})},
    )  # fmt: skip
    experiment = {
        "exercise": name,
        "mode": plan.mode.value,
        "parameters": plan.parameters,
        "patient": {"code": leg.patient.code, "source": str(leg.patient.source)},
        "robot": leg.robot.name,
        "seat": leg.describe_seat(),
        # What the admittance applies (in the resistive mode, the resistance included).
        "admittance": effective_admittance(plan.admittance),
        # Where the patient may move the robot, and how near its bounds it may brake.
        "admittance_box": admittance_box(merged["admittance"], run.summary.executor.period_s),
        "limits": plan.limits.to_dict(),
        "program": plan.program,
        "target": None if plan.target is None else plan.target.tolist(),
        "target_windows_s": plan.target_windows_s.tolist(),
        "checks": check.to_dict(),
        "notes": list(plan.notes),
        "duration_s": duration,
        "seed": seed,
        "status": run.summary.status.value,
        "software": software_version(),
    }
    metrics: dict = {}
    if out_dir is not None:
        out = Path(out_dir)
        (out / "experiment.json").write_text(json.dumps(experiment, indent=2) + "\n")
        from rehabpm.recording.reader import read_arrays

        arrays = read_arrays(out / "recording")
        metrics = exercise_metrics(
            arrays, target=plan.target, windows_s=plan.target_windows_s,
            admittance={**plan.admittance, **effective_admittance(plan.admittance),
                        **experiment["admittance_box"]},
        )  # fmt: skip
        metrics["reversals"] = _reversals(run)
        metrics["safety_events"] = [e.code.name for e in run.summary.safety.events]
        (out / "metrics.json").write_text(json.dumps(_plain(metrics), indent=2) + "\n")
        if report:
            from rehabpm.reports.exercise import write_exercise_report

            write_exercise_report(out, arrays, experiment, metrics)
    return ExerciseRun(plan, check, leg, run, metrics, experiment)


def report_exercise(folder: str | Path, out: str | Path | None = None) -> dict:
    """Recompute an exercise run's ``metrics.json`` and report from its recording and its
    ``experiment.json`` (``rehabpm report`` on an exercise's folder); returns the metrics.

    Raises:
        ValueError: ``folder`` holds no exercise (no ``experiment.json`` with an exercise).
    """
    from rehabpm.recording.reader import read_arrays
    from rehabpm.reports.exercise import write_exercise_report

    folder = Path(folder)
    path = folder / "experiment.json"
    experiment = json.loads(path.read_text()) if path.is_file() else {}
    if "exercise" not in experiment:
        raise ValueError(f"{folder}: not an exercise's run (no experiment.json naming one)")
    out = folder if out is None else Path(out)
    out.mkdir(parents=True, exist_ok=True)
    arrays = read_arrays(folder / "recording")
    target = experiment.get("target")
    metrics = exercise_metrics(
        arrays, target=None if target is None else np.asarray(target),
        windows_s=np.asarray(experiment.get("target_windows_s", []), dtype=float).reshape(-1, 2),
        admittance={"mode": experiment["mode"], **experiment["admittance"],
                    **experiment.get("admittance_box", {})},
    )  # fmt: skip
    previous = folder / "metrics.json"
    if previous.is_file():  # what only the run knew (its graph and its events)
        before = json.loads(previous.read_text())
        for key in ("reversals", "safety_events"):
            if key in before:
                metrics[key] = before[key]
    (out / "metrics.json").write_text(json.dumps(_plain(metrics), indent=2) + "\n")
    write_exercise_report(out, arrays, experiment, metrics)
    return metrics


def _reversals(run: Run) -> int:
    if run.graph is None:
        return 0
    for component in run.graph.order:
        if component.name == "reference":
            return int(getattr(component, "reversals", 0))
    return 0


def _plain(value):
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value
