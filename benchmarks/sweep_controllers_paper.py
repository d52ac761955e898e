"""Do gains in the lab's range, with the model-based terms, track the paper's movements?

Runs every controller deployment of the paper's robot
(``deployments/controllers/paper_*.toml``: the 5P study's gains, Kp 27 394 N/m and
Kv 109.75 N s/m for PDG and ILC, CTC at w = 20 rad/s, LABC at the lab's k1 = 0.75,
k2 = 0.5) along the paper's movement 1 (or 2) in lockstep on the twin, at 1 kHz and
at the lab's 100 Hz, plus a few variants, and prints per controller: the safety
events (the first two), the RMS error per joint (mm), the command's total variation
TVC (V) and its share of power above 50 Hz (1 kHz only). docs/control.md and
docs/experiments.md quote its output.

Run: ``python benchmarks/sweep_controllers_paper.py [--movement paper_movement_2]``.
It reports, and asserts nothing.
"""

from __future__ import annotations

import argparse

import numpy as np
from rich.console import Console
from rich.table import Table

from rehabpm.run import run_deployment
from rehabpm.study.metrics import command_high_frequency
from rehabpm.study.runs import controller_deployment
from rehabpm.trajectories import PaperMovement1, PaperMovement2

LAB_PID = {"kp_v_per_m": [962.5] * 4, "kd_v_s_per_m": [3.856] * 4, "ki_v_per_m_s": [0.9625] * 4}
CASES = [
    ("pid", 1000, {}, "the paper's gains"),
    ("pid", 100, {}, "the paper's gains"),
    ("pid", 1000, LAB_PID, "the lab's gains in volts"),
    ("pdg", 1000, {}, ""),
    ("pdg", 1000, {"kd_n_s_per_m": [1000.0] * 4}, "Kd 1000 N s/m"),
    ("pdg", 100, {}, ""),
    ("ctc", 1000, {}, ""),
    ("ctc", 1000, {"natural_frequency_rad_s": [10.0] * 4}, "w = 10 rad/s"),
    ("ctc", 100, {}, ""),
    ("labc", 1000, {}, ""),
    ("labc", 100, {}, ""),
    ("ilc", 1000, {}, ""),
    ("ilc", 100, {}, ""),
]


def run_case(controller: str, rate_hz: float, props: dict, movement: str) -> dict:
    duration = (PaperMovement1() if movement == "paper_movement_1" else PaperMovement2()).duration_s
    run = run_deployment(
        controller_deployment("paper", controller),
        duration_s=duration,
        activity={"period_s": 1.0 / rate_hz},
        properties={
            "controller": props,
            "reference": {"trajectory": {"kind": movement, "parameters": {}}},
        },
    )
    trace = run.result.trace
    u = trace["controller.u"]
    e = trace["encoders.q"] - trace["ik.q_ref"]
    high = command_high_frequency(run.result.trace_time_s, u)["share"]
    return {
        "events": [f"{x.code.name} at {x.time_s:.2f} s" for x in run.summary.safety.events][:2],
        "rms_mm": np.sqrt(np.mean(e**2, axis=0)) * 1e3,
        "tvc": np.abs(np.diff(u, axis=0)).sum(axis=0),
        "hf": high,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--movement", default="paper_movement_1",
                        choices=["paper_movement_1", "paper_movement_2"])  # fmt: skip
    args = parser.parse_args()
    table = Table(title=f"controllers on the paper's robot, {args.movement}")
    for column in ("controller", "rate", "variant", "safety events", "RMS mm", "TVC V", "> 50 Hz"):
        table.add_column(column)
    for controller, rate, props, variant in CASES:
        r = run_case(controller, rate, props, args.movement)
        hf = "-" if np.all(np.isnan(r["hf"])) else " ".join(f"{x:.2f}" for x in r["hf"])
        table.add_row(
            controller, f"{rate} Hz", variant, "; ".join(r["events"]) or "none",
            " ".join(f"{x:.2f}" for x in r["rms_mm"]), " ".join(f"{x:.0f}" for x in r["tvc"]), hf,
        )  # fmt: skip
    Console().print(table)


if __name__ == "__main__":
    main()
