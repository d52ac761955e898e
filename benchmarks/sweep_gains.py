"""Gain sweep of the paper's PID on the twin: how deployments/paper_pid.toml's gains were chosen.

For each (kp, kd, ki) of limbs 1-3 (limb 4 takes 5.2 times each: its drive
has 8.7 times the motor turns per metre, and 0.6 x 8.7 was a first trial
that tracked well; it is not swept), runs the paper's movements 1 and 2 in
lockstep on the twin and prints the tracking error (measured - reference)
of the worst joint: |mean|, rms and max |.|.

Run: ``python benchmarks/sweep_gains.py``. It reports, and asserts nothing.
"""

from __future__ import annotations

import numpy as np
from rich.console import Console
from rich.table import Table

from rehabpm.experiments.paper import MOVEMENTS, PAPER_PID, run_paper_movement_quick

LIMB4 = 5.2
GRID = [
    (10000.0, 200.0, 300.0),
    (10000.0, 200.0, 0.0),
    (10000.0, 100.0, 30.0),
    (20000.0, 200.0, 0.0),
    (20000.0, 200.0, 20.0),
    (20000.0, 400.0, 0.0),
]


def main() -> None:
    table = Table(title="paper's movements on the twin, worst joint (mm)")
    for col in ("kp V/m", "kd V s/m", "ki V/(m s)", "movement", "status", "|mean|", "rms", "max"):
        table.add_column(col)
    for kp, kd, ki in GRID:
        gains = {
            "kp_v_per_m": [kp, kp, kp, kp * LIMB4],
            "kd_v_s_per_m": [kd, kd, kd, kd * LIMB4],
            "ki_v_per_m_s": [ki, ki, ki, ki * LIMB4],
        }
        for movement in MOVEMENTS:
            s = run_paper_movement_quick(PAPER_PID, movement, pid=gains)
            t = s.tracking
            table.add_row(
                f"{kp:g}",
                f"{kd:g}",
                f"{ki:g}",
                movement,
                s.status.value,
                f"{np.max(np.abs(t.mean_error_m)) * 1e3:.3f}",
                f"{np.max(t.rms_error_m) * 1e3:.3f}",
                f"{np.max(t.max_abs_error_m) * 1e3:.3f}",
            )
    Console().print(table)


if __name__ == "__main__":
    main()
