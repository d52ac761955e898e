"""Command line: ``rehabpm ik | fk | workspace | demo | twin export | urdf | render | run | ...``.

Every command that needs a robot takes ``--robot``: a robot description file
(TOML) or the name of a bundled one (``paper``, ``upv_lab_config1``,
``upv_5p_config1``); the default is the paper's robot. Units are SI: m for ``x``, ``z`` and the
actuated coordinates ``q = (q13, q23, q33, q42)``, rad for ``pitch`` and ``yaw``.

Positional numbers may be negative (``rehabpm ik 0 0.635 -0.1 0``; see
:class:`~rehabpm.cli.format.NumbersCommand`).

Expected failures (an unreachable pose, a broken robot or deployment file, a
value that is not a number or not finite, a file that cannot be written)
print one line ``error: ...`` on stderr and exit with code 2; ``fk`` exits
with 1 when Newton-Raphson does not converge, ``run``, ``node``,
``faults`` and ``study controllers`` when the run (a group, a case, a study's run)
ended in a fault.

One module per command group, registered here in the order ``--help`` lists them:
:mod:`.kinematics` (ik, fk, workspace, demo), :mod:`.twin` (twin export, urdf,
render), :mod:`.run` (run, node, inspect), :mod:`.experiments` (experiment
paper, report, recover, faults), :mod:`.exercises` (exercise list, run),
:mod:`.sessions` (patient, program, session), :mod:`.study` (study controllers),
:mod:`.hardware` (hardware list, check),
:mod:`.console` (console);
:mod:`.format` holds what they share.
Importing this package loads neither MuJoCo, matplotlib, mcap, cyclonedds nor Dask:
the commands that need them import them when they run.
"""

from __future__ import annotations

import typer

from rehabpm.cli import (
    console,
    exercises,
    experiments,
    hardware,
    kinematics,
    run,
    sessions,
    study,
    twin,
)

__all__ = ["app", "main"]

app = typer.Typer(
    name="rehabpm",
    help="Kinematics, workspace and digital twin of the 3UPS+RPU rehabilitation manipulator "
    "(SI units).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_show_locals=False,
)

kinematics.register(app)
twin.register(app)
run.register(app)
experiments.register(app)
app.add_typer(twin.twin_app, name="twin")
app.add_typer(experiments.experiment_app, name="experiment")
app.add_typer(exercises.exercise_app, name="exercise")
app.add_typer(sessions.patient_app, name="patient")
app.add_typer(sessions.program_app, name="program")
app.add_typer(sessions.session_app, name="session")
app.add_typer(study.study_app, name="study")
app.add_typer(hardware.hardware_app, name="hardware")
console.register(app)


def main() -> None:
    """The ``rehabpm`` command (``python -m rehabpm.cli``)."""
    app()
