"""Control-loop benchmark: the paper's scheme on the twin, as ratios to a bare physics step.

Every lockstep number is divided by the time of one bare ``mujoco.mj_step`` of
the twin's own model (the MJCF the twin builds, at the home pose set with
``inverse_full``), measured in the same run, between the runs it is compared
with: machines differ by 2-3x, the ratios much less.

Cases (deployment ``deployments/paper_pid.toml``, robot ``paper``), each
repeated ``--repeats`` times, alternated (reference, without recording, with
recording), medians and worst over the repeats reported:

1. ``reference``: one bare ``mj_step``, median over blocks of steps.
2. ``lockstep``: a lockstep run of ``--lockstep-seconds`` without recording:
   the whole cycle (executor loop wall time per simulated period, twin
   included) and the end-to-end wall time of ``run_deployment``.
3. ``lockstep_recording``: the same run with ``out_dir`` (the recorder, its
   hand-off and its writer): the whole cycle, the controller compute per
   cycle (all components, the recorder's hand-off included: median, p99)
   and the end-to-end wall time (setup and the writer's last rows included).
   Recording cost = end-to-end with / without - 1.
4. ``realtime``: the real-time executor at 1 kHz, the twin emulating the
   hardware in the loop, while a busy process loads the other core; with and
   without ``SCHED_FIFO`` (and with a 200 µs spin before each deadline):
   wake-up latency, compute, overruns. No target: these describe the machine.

Targets (issue 13): whole cycle with recording <= 6x, without <= 4x;
compute median <= 2x, p99 <= 4x; recording cost <= 20 %.

Run: ``python benchmarks/bench_rt.py --out out/bench/rt.json`` (``make bench``:
20 s lockstep runs x 3, 60 s per real-time case, about 5 minutes);
``--quick`` runs 1 s per case, once; ``--no-realtime`` skips the real-time
cases. To measure another checkout with this script, put its ``src`` first
on ``PYTHONPATH``. Exit 0 whatever the timings; 1 if a run does not complete.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import mujoco
from rich.console import Console
from rich.table import Table

from bench_kinematics import machine_info
from rehabpm.description.mjcf import build_mjcf
from rehabpm.geometry import robot_file
from rehabpm.kinematics import inverse_full
from rehabpm.paths import DEPLOYMENTS
from rehabpm.robot import Robot
from rehabpm.run import run_deployment
from rehabpm.twin.physics import Physics

REPO = Path(__file__).resolve().parents[1]
DEPLOYMENT = DEPLOYMENTS / "paper_pid.toml"
DEFAULT_OUT = Path("out/bench/rt.json")
TARGETS = {
    "cycle_recording_x": 6.0,
    "cycle_x": 4.0,
    "compute_median_x": 2.0,
    "compute_p99_x": 4.0,
    "recording_cost": 0.20,
}


def load_other_core(cpu: int | None) -> subprocess.Popen | None:
    """A busy Python process pinned to ``cpu`` (the core the loop does not use)."""
    if cpu is None:
        return None
    code = f"import os\nos.sched_setaffinity(0, {{{cpu}}})\nwhile True:\n    pass\n"
    return subprocess.Popen([sys.executable, "-c", code])


class BareStep:
    """``mj_step`` of the twin's own model at the home pose, nothing else."""

    def __init__(self) -> None:
        robot = Robot.load(robot_file("paper"))
        self.physics = Physics.from_mjcf(build_mjcf(robot))
        self.joints = inverse_full(robot.geometry, robot.geometry.home_pose)

    def measure_us(self, steps: int = 2000, blocks: int = 5) -> float:
        """Median over ``blocks`` of the mean step time of ``steps`` steps from home, µs."""
        m, d = self.physics.model, self.physics.data
        step = mujoco.mj_step
        means = []
        for _ in range(blocks):
            self.physics.set_joints(self.joints)
            t0 = time.perf_counter_ns()
            for _ in range(steps):
                step(m, d)
            means.append((time.perf_counter_ns() - t0) / steps / 1e3)
        return statistics.median(means)


def lockstep_case(seconds: float, record: bool) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        run = run_deployment(
            DEPLOYMENT, duration_s=seconds, realtime=False, out_dir=Path(tmp) if record else None
        )
        end_to_end = time.perf_counter() - t0
    s = run.summary.to_dict()
    cycles = s["cycle"]["cycles"]
    recording = s.get("recording") or {}
    return {
        "status": s["status"],
        "cycles": cycles,
        "end_to_end_s": end_to_end,
        "loop_wall_s": s["wall_s"],
        "cycle_us": s["wall_s"] / cycles * 1e6,
        "compute_us": s["cycle"]["compute_us"],
        "plant_us": s["cycle"]["plant_us"],
        "components_us": {k: v["median"] for k, v in s["cycle"]["components_us"].items()},
        "rows_dropped": recording.get("rows_dropped"),
        "rows_written": recording.get("rows_written"),
    }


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


def ratios(reference_us: float, plain: dict, recorded: dict) -> dict:
    """The issue's ratios of one repeat."""
    return {
        "cycle_x": plain["cycle_us"] / reference_us,
        "cycle_recording_x": recorded["cycle_us"] / reference_us,
        "compute_median_x": recorded["compute_us"]["median"] / reference_us,
        "compute_p99_x": recorded["compute_us"]["p99"] / reference_us,
        "recording_cost": recorded["end_to_end_s"] / plain["end_to_end_s"] - 1.0,
        "plant_median_x": recorded["plant_us"]["median"] / reference_us,
    }


def summarise(values: list[float]) -> dict:
    return {"median": statistics.median(values), "min": min(values), "max": max(values)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    parser.add_argument("--quick", action="store_true", help="1 s per case, once")
    parser.add_argument("--lockstep-seconds", type=float, default=20.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--rt-seconds", type=float, default=60.0)
    parser.add_argument("--no-realtime", action="store_true", help="skip the real-time cases")
    parser.add_argument("--cpu", type=int, default=None, help="CPU of the loop (default: the last)")
    parser.add_argument("--label", default="", help="a name for this checkout in the report")
    args = parser.parse_args(argv)
    lockstep_s = 1.0 if args.quick else args.lockstep_seconds
    repeats = 1 if args.quick else args.repeats
    rt_s = 1.0 if args.quick else args.rt_seconds
    allowed = sorted(os.sched_getaffinity(0))
    loop_cpu = allowed[-1] if args.cpu is None else args.cpu
    other = next((c for c in allowed if c != loop_cpu), None)
    console = Console()

    bare = BareStep()
    run_deployment(DEPLOYMENT, duration_s=0.2, realtime=False)  # imports and caches warm
    repeats_out = []
    for k in range(repeats):
        console.print(f"lockstep repeat {k + 1}/{repeats}, {lockstep_s:g} s per run ...")
        before = bare.measure_us()
        plain = lockstep_case(lockstep_s, record=False)
        recorded = lockstep_case(lockstep_s, record=True)
        after = bare.measure_us()
        reference = 0.5 * (before + after)
        repeats_out.append({
            "reference_us": reference, "reference_before_us": before,
            "reference_after_us": after, "lockstep": plain, "lockstep_recording": recorded,
            "ratios": ratios(reference, plain, recorded),
        })  # fmt: skip
    keys = repeats_out[0]["ratios"].keys()
    overall = {key: summarise([r["ratios"][key] for r in repeats_out]) for key in keys}
    met = {key: overall[key]["median"] <= target for key, target in TARGETS.items()}

    cases: dict = {"repeats": repeats_out, "ratios": overall, "targets": TARGETS, "met": met}
    cases["realtime"] = []
    if not args.no_realtime:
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

    table = Table(title=f"paper scheme on the twin, lockstep {lockstep_s:g} s x {repeats}")
    for col in ("quantity", "median", "best", "worst", "target", "met"):
        table.add_column(col)
    yes_no = {True: "yes", False: "NO"}
    labels = {
        "cycle_recording_x": "whole cycle, recording (x mj_step)",
        "cycle_x": "whole cycle, no recording (x mj_step)",
        "compute_median_x": "compute median (x mj_step)",
        "compute_p99_x": "compute p99 (x mj_step)",
        "recording_cost": "recording cost (end to end)",
        "plant_median_x": "twin period median (x mj_step)",
    }
    for key, label in labels.items():
        o = overall[key]
        pct = key == "recording_cost"
        fmt = (lambda v: f"{100 * v:+.0f} %") if pct else (lambda v: f"{v:.1f}")
        target = TARGETS.get(key)
        table.add_row(
            label, fmt(o["median"]), fmt(o["min"]), fmt(o["max"]),
            "" if target is None else (f"<= {100 * target:.0f} %" if pct else f"<= {target:g}"),
            "" if target is None else yes_no[met[key]],
        )  # fmt: skip
    ref = [r["reference_us"] for r in repeats_out]
    table.add_row("bare mj_step (µs)", f"{statistics.median(ref):.1f}", f"{min(ref):.1f}",
                  f"{max(ref):.1f}", "", "")  # fmt: skip
    console.print(table)
    if cases["realtime"]:
        rt = Table(title=f"real-time executor, 1 kHz, {rt_s:g} s, other core loaded")
        rt.add_column("setting", no_wrap=True)
        for col in ("wake p50", "p99", "p99.9", "max", "compute p50", "p99", "overruns"):
            rt.add_column(col)
        for case in cases["realtime"]:
            w, c = case["wakeup_latency_us"], case["compute_us"]
            rt.add_row(
                case["id"], *(f"{w[k]:.1f}" for k in ("median", "p99", "p99_9", "max")),
                f"{c['median']:.1f}", f"{c['p99']:.1f}", str(case["overruns"]),
            )  # fmt: skip
        console.print(rt)
    machine = machine_info()
    console.print(f"machine: {machine['cpu_model']}, {machine['cpu_count']} CPUs")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "benchmark": "rt",
        "label": args.label,
        "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "machine": machine,
        "loop_cpu": loop_cpu,
        "load_cpu": other,
        "lockstep_seconds": lockstep_s,
        "cases": cases,
    }
    args.out.write_text(json.dumps(payload, indent=2) + "\n")
    console.print(f"wrote {args.out}")
    statuses = [r[c]["status"] for r in repeats_out for c in ("lockstep", "lockstep_recording")]
    statuses += [case["status"] for case in cases["realtime"]]
    return 0 if all(s == "completed" for s in statuses) else 1


if __name__ == "__main__":
    sys.exit(main())
