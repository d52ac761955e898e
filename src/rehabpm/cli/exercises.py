"""``rehabpm exercise list | run``: the paper's knee exercises with a patient on the twin."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated

import typer

from rehabpm.cli.format import DEPLOYMENT_ERRORS, EXIT_NOT_CONVERGED, errors_to_exit, stdout, table
from rehabpm.exercises.modes import DEFAULT_ROBOT
from rehabpm.reports.readable import metric_rows

__all__ = ["exercise_app", "exercise_list", "exercise_run"]

exercise_app = typer.Typer(
    help="The paper's knee exercises with a patient's leg on the twin.", no_args_is_help=True
)


@exercise_app.command("list")
def exercise_list() -> None:
    """The exercises, their modes and their parameters (in the patient's terms)."""
    from rehabpm.exercises import EXERCISES

    listing = table("exercises", "name", "modes (default first)", "what")
    parameters = []
    for exercise in EXERCISES.values():
        modes = [exercise.default_mode.value] + [
            m.value for m in exercise.modes if m is not exercise.default_mode
        ]
        listing.add_row(exercise.name, ", ".join(modes), exercise.description)
        defaults = ", ".join(
            f"{name}={field.default}" for name, field in exercise.Parameters.model_fields.items()
        )
        parameters.append(f"{exercise.name}: {defaults}")
    stdout.print(listing)
    stdout.print("parameters (None: fitted to the robot and the patient; --set JSON):")
    for line in parameters:
        stdout.print(f"  {line}", soft_wrap=True)


@exercise_app.command("run")
def exercise_run(
    name: Annotated[
        str, typer.Argument(metavar="NAME", help="An exercise (rehabpm exercise list).")
    ],
    patient: Annotated[
        str, typer.Option("--patient", metavar="FILE", help="patients/NAME.toml or a bundled name.")
    ],
    out: Annotated[Path, typer.Option("--out", metavar="DIR", help="Output folder.")],
    mode: Annotated[
        str | None,
        typer.Option("--mode", help="passive, active_assisted, active, resistive or isometric."),
    ] = None,
    robot: Annotated[
        str,
        typer.Option(
            "--robot",
            help=f"A robot file or a bundled name. The default, {DEFAULT_ROBOT}, runs every "
            "exercise in every mode with every bundled patient; the paper's robot refuses "
            "most with a leg on it.",
        ),
    ] = DEFAULT_ROBOT,
    duration: Annotated[
        float | None, typer.Option("--duration", metavar="S", help="Default: the program's.")
    ] = None,
    parameters: Annotated[
        str | None,
        typer.Option(
            "--set", metavar="JSON", help="Exercise parameters, e.g. '{\"repetitions\": 2}'."
        ),
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed of the twin's noise.")] = 0,
) -> None:
    """Plan, check and run one exercise: DIR/recording, experiment.json, metrics.json and
    report.html."""
    from rehabpm.exercises import ExerciseError, run_exercise  # MuJoCo: only when running
    from rehabpm.patient.model import PatientFileError

    start = time.perf_counter()
    with errors_to_exit(*DEPLOYMENT_ERRORS, ExerciseError, PatientFileError, ValueError):
        given = json.loads(parameters) if parameters else None
        if given is not None and not isinstance(given, dict):
            raise ValueError(f"--set: expected a JSON object, got {parameters!r}")
        result = run_exercise(
            name, patient, robot=robot, mode=mode, parameters=given, duration_s=duration,
            out_dir=out, seed=seed,
        )  # fmt: skip
    # The same rows as the exercise's report.html (labels, units, rounded values).
    summary = table(f"{name} ({result.plan.mode.value}), patient {result.leg.patient.code}",
                    "metric", "value")  # fmt: skip
    group = None
    for row in metric_rows(result.metrics):
        if group is not None and row.group != group:
            summary.add_section()
        group = row.group
        summary.add_row(row.label, row.value)
    summary.add_section()
    summary.add_row("status", result.run.summary.status.value)
    stdout.print(summary)
    stdout.print(f"wrote {out} ({time.perf_counter() - start:.1f} s)")
    if result.run.summary.status.value == "fault":
        raise typer.Exit(EXIT_NOT_CONVERGED)
