"""Control-architecture benchmark: the paper's scheme (six components) on the twin.

Cases (deployment ``deployments/paper_pid.toml``, robot ``paper``):

1. ``cycle``: compute time of one cycle of the six components (the twin's
   own step is timed apart), from a lockstep run. Target: p99 <= 100 µs
   (10 % of the 1 kHz period).
2. ``lockstep``: simulated seconds per wall second of the same run, the
   twin included. Target: >= 10.
3. ``realtime``: the real-time executor at 1 kHz, the twin emulating the
   hardware in the loop, while a busy process loads the other core.
   Reported with and without ``SCHED_FIFO`` (and, for comparison, with
   ``SCHED_FIFO`` and a 200 µs spin before each deadline): wake-up latency
   p50 / p99 / p99.9 / max, overruns, compute time. No target: these numbers
   describe the machine.

Run: ``python benchmarks/bench_rt.py --out out/bench/rt.json`` (60 s per
real-time case, about 4 minutes in all; ``make bench``); ``--quick`` runs 1 s
per case. Exit 0 whatever the timings; 1 if a run does not complete.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import subprocess
import sys
from pathlib import Path

from rich.console import Console
from rich.table import Table

from bench_kinematics import machine_info
from rehabpm.run import run_deployment

REPO = Path(__file__).resolve().parents[1]
DEPLOYMENT = REPO / "deployments" / "paper_pid.toml"
DEFAULT_OUT = Path("out/bench/rt.json")
TARGET_CYCLE_P99_US = 100.0
TARGET_LOCKSTEP_RTF = 10.0


def load_other_core(cpu: int | None) -> subprocess.Popen | None:
    """A busy Python process pinned to ``cpu`` (the core the loop does not use)."""
    if cpu is None:
        return None
    code = f"import os\nos.sched_setaffinity(0, {{{cpu}}})\nwhile True:\n    pass\n"
    return subprocess.Popen([sys.executable, "-c", code])


def realtime_case(label: str, seconds: float, activity: dict) -> dict:
    run = run_deployment(DEPLOYMENT, duration_s=seconds, realtime=True, activity=activity)
    s = run.summary.to_dict()
    return {
        "id": label,
        "status": s["status"],
        "seconds": seconds,
        "activity": activity,
        "wakeup_latency_us": s["cycle"]["wakeup_latency_us"],
        "compute_us": s["cycle"]["compute_us"],
        "plant_us": s["cycle"]["plant_us"],
        "overruns": s["cycle"]["overruns"],
        "cycles": s["cycle"]["cycles"],
        "took_effect": {k: v["taken"] for k, v in s["executor"]["realtime"].items()},
        "details": {k: v["detail"] for k, v in s["executor"]["realtime"].items()},
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    parser.add_argument("--quick", action="store_true", help="1 s per case")
    parser.add_argument("--lockstep-seconds", type=float, default=20.0)
    parser.add_argument("--rt-seconds", type=float, default=60.0)
    parser.add_argument("--cpu", type=int, default=None, help="CPU of the loop (default: the last)")
    args = parser.parse_args(argv)
    lockstep_s = 1.0 if args.quick else args.lockstep_seconds
    rt_s = 1.0 if args.quick else args.rt_seconds
    allowed = sorted(os.sched_getaffinity(0))
    loop_cpu = allowed[-1] if args.cpu is None else args.cpu
    other = next((c for c in allowed if c != loop_cpu), None)
    console = Console()

    lock = run_deployment(DEPLOYMENT, duration_s=lockstep_s, realtime=False).summary.to_dict()
    cases: dict = {
        "cycle": {
            "compute_us": lock["cycle"]["compute_us"],
            "components_us": lock["cycle"]["components_us"],
            "target_p99_us": TARGET_CYCLE_P99_US,
            "met": lock["cycle"]["compute_us"]["p99"] <= TARGET_CYCLE_P99_US,
        },
        "lockstep": {
            "realtime_factor": lock["realtime_factor"],
            "plant_us": lock["cycle"]["plant_us"],
            "target": TARGET_LOCKSTEP_RTF,
            "met": lock["realtime_factor"] >= TARGET_LOCKSTEP_RTF,
            "status": lock["status"],
        },
        "realtime": [],
    }
    load = load_other_core(other)
    try:
        for label, activity in (
            ("no SCHED_FIFO", {"priority": None, "cpu": loop_cpu, "spin_s": 0.0}),
            ("SCHED_FIFO 80", {"priority": 80, "cpu": loop_cpu, "spin_s": 0.0}),
            ("SCHED_FIFO 80 + 200 µs spin", {"priority": 80, "cpu": loop_cpu, "spin_s": 2e-4}),
        ):
            console.print(f"real-time case '{label}', {rt_s:g} s ...")
            cases["realtime"].append(realtime_case(label, rt_s, activity))
    finally:
        if load is not None:
            load.kill()
            load.wait()

    table = Table(title="paper scheme on the twin, 1 kHz")
    for col in ("case", "median", "p99", "p99.9", "max", "overruns", "target", "met"):
        table.add_column(col)

    def stats_row(label: str, st: dict, *extra: str) -> None:
        cells = [f"{st[k]:.1f}" for k in ("median", "p99", "p99_9", "max")]
        table.add_row(label, *cells, *extra)

    yes_no = {True: "yes", False: "NO"}
    stats_row(
        "cycle compute (µs), lockstep",
        cases["cycle"]["compute_us"],
        "",
        "p99 <= 100",
        yes_no[cases["cycle"]["met"]],
    )
    table.add_row(
        "lockstep real-time factor",
        f"{lock['realtime_factor']:.1f}",
        "",
        "",
        "",
        "",
        ">= 10",
        yes_no[cases["lockstep"]["met"]],
    )
    for case in cases["realtime"]:
        stats_row(
            f"wake-up latency (µs), {case['id']}",
            case["wakeup_latency_us"],
            str(case["overruns"]),
            "",
            "",
        )
        stats_row(f"  compute (µs), {case['id']}", case["compute_us"], "", "", "")
    console.print(table)
    machine = machine_info()
    console.print(f"machine: {machine['cpu_model']}, {machine['cpu_count']} CPUs")
    console.print(f"loop on CPU {loop_cpu}, load on CPU {other}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "benchmark": "rt",
        "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "machine": machine,
        "loop_cpu": loop_cpu,
        "load_cpu": other,
        "cases": cases,
    }
    args.out.write_text(json.dumps(payload, indent=2) + "\n")
    console.print(f"wrote {args.out}")
    statuses = [lock["status"], *(case["status"] for case in cases["realtime"])]
    return 0 if all(s == "completed" for s in statuses) else 1


if __name__ == "__main__":
    sys.exit(main())
