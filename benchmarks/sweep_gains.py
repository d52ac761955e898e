"""Gain sweep of the paper's PID on the twin: how deployments/paper_pid.toml's gains were chosen.

For each (kp, kd, ki) of limbs 1-3 (limb 4 takes 5.2 times each: its drive
has 8.7 times the motor turns per metre, and 0.6 x 8.7 was a first trial
that tracked well; it is not swept), runs the deployment's movement for ``--seconds``
in lockstep and prints the tracking error (measured - reference): worst
mean, rms and max |.| over the four joints, and the largest current.

Run: ``python benchmarks/sweep_gains.py [--seconds 12]``. It reports, and
asserts nothing.
"""

from __future__ import annotations

import argparse
import tempfile
import tomllib
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from rehabpm.experiments.runner import run_deployment

REPO = Path(__file__).resolve().parents[1]
DEPLOYMENT = REPO / "deployments" / "paper_pid.toml"
LIMB4 = 5.2
GRID = [
    (5000.0, 200.0, 5000.0),
    (5000.0, 200.0, 500.0),
    (5000.0, 200.0, 100.0),
    (5000.0, 100.0, 200.0),
    (10000.0, 200.0, 300.0),
    (10000.0, 300.0, 300.0),
    (20000.0, 400.0, 500.0),
]


def with_gains(text: str, kp: float, kd: float, ki: float) -> str:
    pid = tomllib.loads(text)
    block = next(c for c in pid["component"] if c["type"] == "PassivityPID")["properties"]
    for key, value in (("kp_v_per_m", kp), ("kd_v_s_per_m", kd), ("ki_v_per_m_s", ki)):
        old = f"{key} = [" + ", ".join(repr(float(v)) for v in block[key]) + "]"
        new = f"{key} = [{value!r}, {value!r}, {value!r}, {value * LIMB4!r}]"
        if old not in text:
            raise SystemExit(f"cannot find {old!r} in {DEPLOYMENT}")
        text = text.replace(old, new)
    return text


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=12.0)
    args = parser.parse_args()
    text = DEPLOYMENT.read_text()
    table = Table(title=f"paper_pid movement, {args.seconds:g} s, worst joint")
    for col in ("kp V/m", "kd V s/m", "ki V/(m s)", "status", "|mean| mm", "rms mm", "max mm"):
        table.add_column(col)
    with tempfile.TemporaryDirectory() as tmp:
        for kp, kd, ki in GRID:
            path = Path(tmp) / "sweep.toml"
            path.write_text(with_gains(text, kp, kd, ki))
            s = run_deployment(path, duration_s=args.seconds).summary
            t = s["tracking"]
            table.add_row(f"{kp:g}", f"{kd:g}", f"{ki:g}", s["status"],
                          f"{np.max(np.abs(t['mean_error_m'])) * 1e3:.3f}",
                          f"{np.max(t['rms_error_m']) * 1e3:.3f}",
                          f"{np.max(t['max_abs_error_m']) * 1e3:.3f}")  # fmt: skip
    Console().print(table)


if __name__ == "__main__":
    main()
