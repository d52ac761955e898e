"""Twin benchmark: real-time factor of the digital twin alone, advanced in 1 ms steps.

What is measured: the twin of a robot (default ``paper``) advanced in control
periods of 1 ms with a constant DAC output, the watchdog toggled every period
(as a controller must), for ``--seconds`` simulated seconds, in two cases:

1. ``held``: brakes engaged, amplifiers enabled, 0.5 V on every channel (the
   motors push against the brakes; four brake locks in the constraint set).
2. ``sinking``: brakes released, amplifiers enabled, 0 V: the bridges short
   the motors, which brake by back-EMF while the platform sinks on its weight.
   Left alone, the paper's platform then folds through its singular surfaces
   after about 0.9 s (the twin has no end stops on its passive joints), so
   this case restarts from home every 0.6 s (the reset is not timed).

Each ``advance(0.001)`` is timed on its own (``perf_counter_ns``) after a
warm-up; reported: real-time factor (simulated / wall seconds) of the whole
run and of the median period, median, p99 and worst wall time per period,
and the largest loop-closure error seen (m). Target: real-time factor >= 30.

The process is pinned to one CPU where the OS allows (as for the kinematics
benchmark). A missed target only reports (exit 0); a closure error above
1e-6 m exits 1.

Run: ``python benchmarks/bench_twin.py --out out/bench/twin.json`` (``make
bench``); ``--quick`` is a smoke run of about a second.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import sys
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from bench_kinematics import machine_info, pin_to_one_cpu
from rehabpm.robot import Robot
from rehabpm.twin import Twin

PERIOD_S = 1e-3
TARGET_RTF = 30.0
CLOSURE_LIMIT_M = 1e-6
DEFAULT_OUT = Path("out/bench/twin.json")


SINKING_SEGMENT_PERIODS = 600


def start(twin: Twin, case: str) -> None:
    twin.reset(twin.robot.geometry.home_pose)
    twin.dio.write(watchdog=True)
    if case == "held":
        twin.dio.write(amplifier_enable=True)
        twin.dac.write(np.full(4, 0.5))
    else:
        twin.dio.write(amplifier_enable=True, brake_release=True)
        twin.dac.write(np.zeros(4))


def run_case(robot: Robot, case: str, seconds: float) -> dict:
    twin = Twin(robot, seed=0)
    start(twin, case)
    n = round(seconds / PERIOD_S)
    warmup = min(200, n // 10)
    times_ns = np.empty(n, dtype=np.int64)
    closure = 0.0
    toggle = False
    for k in range(n + warmup):
        if case == "sinking" and k > 0 and k % SINKING_SEGMENT_PERIODS == 0:
            start(twin, case)
        toggle = not toggle
        twin.dio.write(watchdog=toggle)
        t0 = time.perf_counter_ns()
        twin.advance(PERIOD_S)
        t1 = time.perf_counter_ns()
        if k >= warmup:
            times_ns[k - warmup] = t1 - t0
        if k % 50 == 0:
            closure = max(closure, twin.state().closure_error_m)
    us = times_ns / 1e3
    wall_s = float(times_ns.sum()) / 1e9
    return {
        "id": case,
        "periods": n,
        "simulated_s": n * PERIOD_S,
        "wall_s": wall_s,
        "rtf": n * PERIOD_S / wall_s,
        "rtf_of_median_period": PERIOD_S / (float(np.median(us)) / 1e6),
        "rtf_of_worst_period": PERIOD_S / (float(us.max()) / 1e6),
        "period_p50_us": float(np.median(us)),
        "period_p99_us": float(np.percentile(us, 99)),
        "period_max_us": float(us.max()),
        "closure_max_m": closure,
        "physics_step_s": twin.options.physics_step_s,
        "target_rtf": TARGET_RTF,
        "met": n * PERIOD_S / wall_s >= TARGET_RTF,
    }


def report(console: Console, cases: list[dict], title: str) -> None:
    table = Table(title=title)
    for column in ("case", "RTF (run)", "RTF (median period)", "p50 µs", "p99 µs", "worst µs",
                   "closure max m", "target", "met"):  # fmt: skip
        table.add_column(column)
    for c in cases:
        table.add_row(
            c["id"], f"{c['rtf']:.1f}", f"{c['rtf_of_median_period']:.1f}",
            f"{c['period_p50_us']:.1f}", f"{c['period_p99_us']:.1f}", f"{c['period_max_us']:.1f}",
            f"{c['closure_max_m']:.2e}", f">= {TARGET_RTF:.0f}", "yes" if c["met"] else "NO",
        )  # fmt: skip
    console.print(table)


def run(*, robot_name: str, seconds: float, out: Path, cpu: int | None) -> int:
    pinning = pin_to_one_cpu(cpu)
    robot = Robot.load(robot_name)
    cases = [run_case(robot, case, seconds) for case in ("held", "sinking")]
    machine = machine_info()
    console = Console()
    report(console, cases, f"twin of '{robot.name}', 1 ms periods, {seconds:g} s simulated")
    console.print(
        f"machine: {machine['cpu_model']}, {machine['cpu_count']} CPUs; pinning: {pinning}"
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "benchmark": "twin",
        "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "robot": robot.name,
        "machine": machine,
        "pinning": pinning,
        "cases": cases,
    }
    out.write_text(json.dumps(payload, indent=2) + "\n")
    console.print(f"wrote {out}")
    bad = [c["id"] for c in cases if c["closure_max_m"] > CLOSURE_LIMIT_M]
    if bad:
        console.print(f"closure error above {CLOSURE_LIMIT_M} m in: {', '.join(bad)}")
        return 1
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default="paper", help="bundled robot name or TOML file")
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per case")
    parser.add_argument("--quick", action="store_true", help="1 simulated second per case")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    parser.add_argument("--cpu", type=int, default=None, help="CPU to pin to (default: the last)")
    args = parser.parse_args(argv)
    seconds = 1.0 if args.quick else args.seconds
    return run(robot_name=args.robot, seconds=seconds, out=args.out, cpu=args.cpu)


if __name__ == "__main__":
    sys.exit(main())
