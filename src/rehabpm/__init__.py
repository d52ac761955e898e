"""rehabpm: software of the 4-DoF 3UPS+RPU parallel manipulator for lower-limb rehabilitation.

The facade: what a user's script needs, importable from ``rehabpm``::

    import rehabpm

    run = rehabpm.run_deployment(rehabpm.PAPER_DEPLOYMENT, duration_s=20.0)
    print(run.summary.status, run.summary.tracking.rms_error_m)

    # A patient on the platform: an exercise planned, checked and run on the twin.
    done = rehabpm.run_exercise("knee_flexion_extension", "patients/healthy_adult.toml",
                                robot="upv_lab_config1", out_dir="runs/knee")
    print(done.metrics["range_of_motion_deg"]["knee_flexion"])

    # The controller study, each run a Dask task (docs/study.md, docs/cluster.md).
    study = rehabpm.run_study("runs/study", controllers=("pid", "labc"), runs=12)

Names are loaded when first used (PEP 562), so ``import rehabpm.kinematics``
does not load MuJoCo, and a sidecar process does not load the twin.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from rehabpm.lazy import lazy_names
from rehabpm.version import __version__

if TYPE_CHECKING:  # what type checkers and IDEs see; at run time, __getattr__ below
    from rehabpm.components.safety_events import FaultCode, Reaction, SafetyMode
    from rehabpm.exercises import EXERCISES, ExerciseError, Mode, prepare_exercise, run_exercise
    from rehabpm.geometry import Geometry
    from rehabpm.kinematics import forward, inverse, inverse_full, jacobian
    from rehabpm.paths import PAPER_DEPLOYMENT, deployment_file
    from rehabpm.patient import Patient
    from rehabpm.patient.loop import LegModel
    from rehabpm.robot import Robot
    from rehabpm.rt import ExecutorKind, FaultKind, RunStatus
    from rehabpm.run import Attachment, Run, RunHooks, load_deployment, run_deployment
    from rehabpm.study.engine import run_study
    from rehabpm.summary import RunSummary
    from rehabpm.twin import Twin

_HOMES = {
    "Geometry": "rehabpm.geometry",
    "Robot": "rehabpm.robot",
    "Twin": "rehabpm.twin",
    "Patient": "rehabpm.patient",
    "LegModel": "rehabpm.patient.loop",
    "EXERCISES": "rehabpm.exercises",
    "ExerciseError": "rehabpm.exercises",
    "Mode": "rehabpm.exercises",
    "prepare_exercise": "rehabpm.exercises",
    "run_exercise": "rehabpm.exercises",
    "forward": "rehabpm.kinematics",
    "inverse": "rehabpm.kinematics",
    "inverse_full": "rehabpm.kinematics",
    "jacobian": "rehabpm.kinematics",
    "PAPER_DEPLOYMENT": "rehabpm.paths",
    "deployment_file": "rehabpm.paths",
    "load_deployment": "rehabpm.run",
    "run_deployment": "rehabpm.run",
    "Run": "rehabpm.run",
    "RunHooks": "rehabpm.run",
    "Attachment": "rehabpm.run",
    "RunSummary": "rehabpm.summary",
    "run_study": "rehabpm.study.engine",
    "RunStatus": "rehabpm.rt",
    "ExecutorKind": "rehabpm.rt",
    "FaultKind": "rehabpm.rt",
    "FaultCode": "rehabpm.components.safety_events",
    "Reaction": "rehabpm.components.safety_events",
    "SafetyMode": "rehabpm.components.safety_events",
}

__all__ = [
    "EXERCISES",
    "PAPER_DEPLOYMENT",
    "Attachment",
    "ExecutorKind",
    "ExerciseError",
    "FaultCode",
    "FaultKind",
    "Geometry",
    "LegModel",
    "Mode",
    "Patient",
    "Reaction",
    "Robot",
    "Run",
    "RunHooks",
    "RunStatus",
    "RunSummary",
    "SafetyMode",
    "Twin",
    "__version__",
    "deployment_file",
    "forward",
    "inverse",
    "inverse_full",
    "jacobian",
    "load_deployment",
    "prepare_exercise",
    "run_deployment",
    "run_exercise",
    "run_study",
]


__getattr__, __dir__ = lazy_names(__name__, globals(), _HOMES)
