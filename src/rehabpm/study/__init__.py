"""The lab's controller study (issue 16, section 4; docs/study.md).

``metrics`` reduces one run to the protocol's numbers (RMSE, MaxError, IAE,
TVE, TVC, the Cartesian RMSE, the lag, the command above 50 Hz);
``statistics`` compares the controllers' paired runs (Friedman, exact Wilcoxon
with Bonferroni, effect size, bootstrap interval, power); ``engine`` runs the
study, each run a Dask task (``run_study``, ``rehabpm study controllers``);
``report`` renders ``study.json`` as ``report.html`` and ``table.tex``. Protocol: Scaglia et
al. 2025, Lab-Robotica-UPV, CC BY 4.0.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from rehabpm.lazy import lazy_names

if TYPE_CHECKING:
    from rehabpm.study.engine import StudyError, run_study
    from rehabpm.study.metrics import METRIC_KEYS, run_metrics
    from rehabpm.study.report import write_report
    from rehabpm.study.statistics import compare_controllers, paired_values

_HOMES = {
    "METRIC_KEYS": "rehabpm.study.metrics",
    "run_metrics": "rehabpm.study.metrics",
    "compare_controllers": "rehabpm.study.statistics",
    "paired_values": "rehabpm.study.statistics",
    "StudyError": "rehabpm.study.engine",
    "run_study": "rehabpm.study.engine",
    "write_report": "rehabpm.study.report",
}
__all__ = [
    "METRIC_KEYS",
    "StudyError",
    "compare_controllers",
    "paired_values",
    "run_metrics",
    "run_study",
    "write_report",
]

__getattr__, __dir__ = lazy_names(__name__, globals(), _HOMES)
