"""The paper's knee exercises with a patient on the platform (docs/interaction.md).

``plan_exercise`` turns an exercise in the patient's terms into the loop's
path, program and settings; ``check_exercise`` refuses an unsafe one before
motion; ``run_exercise`` runs it on the twin and writes the recording,
``experiment.json``, ``metrics.json`` and a report.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from rehabpm.lazy import lazy_names

if TYPE_CHECKING:
    from rehabpm.exercises.catalogue import EXERCISES, ExerciseError, ExercisePlan, plan_exercise
    from rehabpm.exercises.check import ExerciseCheck, check_exercise
    from rehabpm.exercises.modes import DEFAULT_ROBOT, Mode
    from rehabpm.exercises.session import (
        ExerciseRun,
        prepare_exercise,
        report_exercise,
        run_exercise,
    )

_HOMES = {
    "EXERCISES": "rehabpm.exercises.catalogue",
    "ExerciseError": "rehabpm.exercises.catalogue",
    "ExercisePlan": "rehabpm.exercises.catalogue",
    "plan_exercise": "rehabpm.exercises.catalogue",
    "ExerciseCheck": "rehabpm.exercises.check",
    "check_exercise": "rehabpm.exercises.check",
    "DEFAULT_ROBOT": "rehabpm.exercises.modes",
    "Mode": "rehabpm.exercises.modes",
    "ExerciseRun": "rehabpm.exercises.session",
    "prepare_exercise": "rehabpm.exercises.session",
    "report_exercise": "rehabpm.exercises.session",
    "run_exercise": "rehabpm.exercises.session",
}
__all__ = [
    "DEFAULT_ROBOT",
    "EXERCISES",
    "ExerciseCheck",
    "ExerciseError",
    "ExercisePlan",
    "ExerciseRun",
    "Mode",
    "check_exercise",
    "plan_exercise",
    "prepare_exercise",
    "report_exercise",
    "run_exercise",
]

__getattr__, __dir__ = lazy_names(__name__, globals(), _HOMES)
