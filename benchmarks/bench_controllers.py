"""The controllers' cost per cycle, as ratios to the paper's PID in the same run.

For each controller deployment of a robot (``deployments/controllers/<robot>_*.toml``),
a lockstep run of ``--seconds`` at 1 kHz along its reference, ``--repeats`` times
alternated: the ``controller`` component's own compute per cycle (median and p99 of
the run's per-component timing) and the whole loop's compute (every component),
each divided by the PID deployment's in the same round. Then each controller on the
real-time executor at 1 kHz for ``--rt-seconds`` (SCHED_FIFO where allowed): its
overruns and compute p99, to show whether it fits the 1 ms period on this machine.

Prints the medians and the worst round, and the machine. It asserts nothing.

Run: ``python benchmarks/bench_controllers.py [--robot upv_5p_config1] [--seconds 5]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics

from rich.console import Console
from rich.table import Table

from bench_kinematics import machine_info
from rehabpm.run import run_deployment
from rehabpm.study.runs import CONTROLLERS, controller_deployment


def machine() -> str:
    info = machine_info()
    return f"{platform.machine()} {info['cpu_model']}, {len(os.sched_getaffinity(0))} CPUs"


def costs(robot: str, controller: str, seconds: float) -> tuple[float, float, float]:
    """``(controller median, controller p99, whole compute median)`` in µs per cycle."""
    run = run_deployment(controller_deployment(robot, controller), duration_s=seconds,
                         realtime=False)  # fmt: skip
    cycle = run.summary.cycle
    own = cycle.components_us["controller"]
    return own.median, own.p99, cycle.compute_us.median


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default="upv_5p_config1")
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--rt-seconds", type=float, default=10.0)
    args = parser.parse_args()
    rounds: dict[str, list[tuple[float, float, float]]] = {c: [] for c in CONTROLLERS}
    for _ in range(args.repeats):
        for controller in CONTROLLERS:
            rounds[controller].append(costs(args.robot, controller, args.seconds))
    table = Table(title=f"controllers on {args.robot}, 1 kHz lockstep, {machine()}")
    columns = (
        "controller", "own median µs", "own p99 µs", "own / PID's (median, worst)",
        "loop / PID loop (median, worst)", "real time: overruns, compute p99 µs",
    )  # fmt: skip
    for column in columns:
        table.add_column(column)
    for controller in CONTROLLERS:
        own = [r[0] / p[0] for r, p in zip(rounds[controller], rounds["pid"], strict=True)]
        loop = [r[2] / p[2] for r, p in zip(rounds[controller], rounds["pid"], strict=True)]
        rt = run_deployment(controller_deployment(args.robot, controller),
                            duration_s=args.rt_seconds, realtime=True)  # fmt: skip
        table.add_row(
            controller,
            f"{statistics.median(r[0] for r in rounds[controller]):.1f}",
            f"{statistics.median(r[1] for r in rounds[controller]):.1f}",
            f"{statistics.median(own):.2f}, {max(own):.2f}",
            f"{statistics.median(loop):.2f}, {max(loop):.2f}",
            f"{rt.summary.cycle.overruns} of {rt.summary.cycle.cycles}, "
            f"{rt.summary.cycle.compute_us.p99:.0f} ({rt.summary.status.value})",
        )
    Console(width=170).print(table)


if __name__ == "__main__":
    main()
