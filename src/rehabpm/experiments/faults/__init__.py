"""The fault-injection campaign (``rehabpm faults --out DIR``): every case on the twin.

Each case runs ``deployments/paper_pid.toml`` (movement 1, with the safety
monitor) on a fresh twin, injects one fault (or two), and judges the outcome
against a criterion in numbers, from typed data only (the events'
``FaultCode`` and ``Reaction``, the run's ``RunStatus``, ``FaultKind`` and
``fault_component``, the final ``SafetyMode``, a refusal's exception type,
component and stage). ``DIR/faults.json`` holds one entry per case: ``id``,
``description``, ``injected_at_s``, ``detected_after_s``, ``reaction`` (the
name of a :class:`~rehabpm.components.safety.Reaction` or a
:class:`CaseReaction`), ``max_overshoot_m``, ``final_brakes_engaged``,
``final_dac_volts``, ``passed``, plus the criterion and what was measured, and
the data the verdict was taken from, for re-checking (``events``, ``run``,
``twin``, ``refusal``, ``limits``, and ``trace``: the true joints at every
period, ``DIR/<id>/trace.npz``). ``docs/safety.md`` lists the cases.

``max_overshoot_m`` is the largest distance any joint travelled (the twin's
truth) from where it was when the fault was detected, until the end of the
run; for faults refused before motion it is the motion of the whole run.

- :mod:`.harness`: the probe, one run, the verdicts, :func:`run_case`;
- :mod:`.campaign`: :func:`run_campaign`, the simulated-clock cases on every core;
- :mod:`.cases`: the cases that need more than one injection or a check of their own;
- :mod:`.table`: :data:`CASES`.
"""

from __future__ import annotations

from rehabpm.experiments.faults.campaign import run_campaign
from rehabpm.experiments.faults.cases import kill_a_recording_run
from rehabpm.experiments.faults.harness import (
    Case,
    CaseReaction,
    Outcome,
    Refusal,
    Stage,
    run_case,
)
from rehabpm.experiments.faults.table import CASES

__all__ = [
    "CASES",
    "Case",
    "CaseReaction",
    "Outcome",
    "Refusal",
    "Stage",
    "kill_a_recording_run",
    "run_campaign",
    "run_case",
]
