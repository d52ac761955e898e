"""ROS 2 bridge benchmark: what the bridge, and a 10 kHz flood of commands, cost the loop.

Runs ``deployments/paper_pid_ros2.toml`` on the real-time executor (1 kHz,
the twin in the loop) in three cases, interleaved and repeated (the machine is
shared and noisy: compare within one run of this script):

1. ``no bridge``: the loop alone;
2. ``bridge``: ``--ros2`` at 50 Hz, a separate process subscribed to every topic;
3. ``bridge + commands``: the same, while that process publishes
   ``/pose_command`` at 20 Hz (small moves around the home pose: x follows
   2 mm sin(10 t));
4. ``bridge + flood``: the same moves, published at 10 kHz.

The bridge takes in at most one command per 20 Hz poll, so cases 3 and 4 make
the loop follow the same kind of motion; 4 against 3 is what the flood itself
costs, 4 against 2 adds what following commands costs (a moving reference
and an adopted plan 20 times a second, against a reference at rest).

The other process (``tests/ros2_peer.py``) stays off the loop's CPU, as the
bridge's sidecar does: what is measured is what the bridge's handling of the
traffic costs the loop, not what generating 10 kHz in Python costs this
2-vCPU machine.

For each: overruns, compute time p99 and wake-up latency p99 (median and worst
over the repetitions), and for the bridge cases its latency (from the loop's
cycle to the last DDS write of that state), the joint states received by the
other process and the commands the bridge actually took in. The issue's target:
the flood raises neither overruns nor compute p99 by more than 10 %; both
ratios are reported (flood / commands and flood / bridge).

Run: ``python benchmarks/bench_ros2.py --out out/bench/ros2.json`` (3 x 4 runs of
20 s, about 5 minutes; ``make bench``); ``--quick``: one run of 1.5 s per case.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from rich.console import Console
from rich.table import Table

from bench_kinematics import machine_info
from rehabpm.paths import DEPLOYMENTS
from rehabpm.ros2.bridge import Ros2Bridge, Ros2Options
from rehabpm.run import load_deployment, robot_of, run_deployment

REPO = Path(__file__).resolve().parents[1]
DEPLOYMENT = DEPLOYMENTS / "paper_pid_ros2.toml"
PEER = REPO / "tests" / "ros2_peer.py"
DEFAULT_OUT = Path("out/bench/ros2.json")
FLOOD_HZ = 10_000.0
COMMANDS_HZ = 20.0
CASES = ("no bridge", "bridge", "bridge + commands", "bridge + flood")


QUICK_S = 1.5
"""A quick run's length per case (``--quick``: what the tests run), s."""


def one_run(case: str, duration_s: float) -> dict:
    deployment = load_deployment(DEPLOYMENT)
    attachments = []
    peer = None
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "peer.json"
        if case != "no bridge":
            attachments.append(Ros2Bridge(deployment, robot_of(deployment), Ros2Options()))
            rate = {"bridge + flood": FLOOD_HZ, "bridge + commands": COMMANDS_HZ}.get(case)
            flood = ["--flood-hz", str(rate)] if rate else []
            # The other node stays off the loop's CPU, as another process on this host
            # would be placed (on the real robot it is another machine).
            flood += (
                ["--avoid-cpu", str(deployment.activity.cpu)] if deployment.activity.cpu else []
            )
            peer = subprocess.Popen(
                [sys.executable, str(PEER), "--seconds", str(max(duration_s - 0.5, 0.5)),
                 "--out", str(out), *flood],
                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
            )  # fmt: skip
        run = run_deployment(
            deployment, duration_s=duration_s, realtime=True, attachments=attachments,
            record=False,
        )  # fmt: skip
        peer_report = None
        if peer is not None:
            peer.communicate(timeout=120)
            peer_report = json.loads(out.read_text()) if out.is_file() else None
    s = run.summary.to_dict()
    result = {
        "case": case,
        "status": s["status"],
        "cycles": s["cycle"]["cycles"],
        "overruns": s["cycle"]["overruns"],
        "compute_us": s["cycle"]["compute_us"],
        "wakeup_latency_us": s["cycle"]["wakeup_latency_us"],
        "safety_events": len(s["safety"]["events"]),
    }
    bridge = s.get("ros2")
    if bridge is not None:
        result["bridge"] = {
            "error": bridge["error"],
            "latency_us": bridge["latency_us"],
            "published_joint_states": bridge["published"]["/joint_states"],
            "rows_dropped": bridge["rows_dropped"],
            "commands": bridge["commands"],
        }
    if peer_report is not None:
        result["peer"] = {
            "joint_states_received": peer_report["/joint_states"]["count"],
            "commands_sent": peer_report["commands_sent"],
            "commands_sent_per_s": peer_report["commands_sent"] / max(duration_s - 0.5, 0.5),
        }
    return result


def summarise(runs: list[dict]) -> dict:
    out = {}
    for case in CASES:
        mine = [r for r in runs if r["case"] == case]
        if not mine:
            continue

        def stat(values):
            return {"median": statistics.median(values), "worst": max(values)}

        entry = {
            "runs": len(mine),
            "overruns": stat([r["overruns"] for r in mine]),
            "compute_p99_us": stat([r["compute_us"]["p99"] for r in mine]),
            "wakeup_p99_us": stat([r["wakeup_latency_us"]["p99"] for r in mine]),
        }
        if "bridge" in mine[0]:
            entry["bridge_latency_median_us"] = stat(
                [r["bridge"]["latency_us"]["median"] for r in mine if r["bridge"]["latency_us"]]
            )
            entry["bridge_latency_p99_us"] = stat(
                [r["bridge"]["latency_us"]["p99"] for r in mine if r["bridge"]["latency_us"]]
            )
            entry["commands_taken_in"] = stat([r["bridge"]["commands"]["received"] for r in mine])
        if "peer" in mine[0]:
            entry["commands_sent_per_s"] = stat([r["peer"]["commands_sent_per_s"] for r in mine])
        out[case] = entry
    for base_case, key in (
        ("bridge + commands", "flood_vs_commands"),
        ("bridge", "flood_vs_bridge"),
    ):
        if base_case in out and "bridge + flood" in out:
            base, flood = out[base_case], out["bridge + flood"]
            out[key] = {
                "compute_p99_ratio": flood["compute_p99_us"]["median"]
                / base["compute_p99_us"]["median"],
                "overruns_ratio": (flood["overruns"]["median"] + 1)
                / (base["overruns"]["median"] + 1),
                "target": "<= 1.10 each",
            }
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    parser.add_argument("--quick", action="store_true", help="One 1.5 s run per case.")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--duration", type=float, default=20.0)
    args = parser.parse_args()
    repeats, duration = (1, QUICK_S) if args.quick else (args.repeats, args.duration)
    runs = []
    for k in range(repeats):
        for case in CASES:  # interleaved: drifts of the machine hit every case alike
            print(f"run {k + 1}/{repeats}: {case} ({duration:.0f} s)", file=sys.stderr)
            runs.append(one_run(case, duration))
    report = {
        "benchmark": "ros2",
        "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "machine": machine_info(),
        "deployment": str(DEPLOYMENT.relative_to(REPO)),
        "flood_hz": FLOOD_HZ,
        "duration_s": duration,
        "summary": summarise(runs),
        "runs": runs,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n")
    table = Table(title=f"ROS 2 bridge, {repeats} x {duration:.0f} s per case (median / worst)")
    for col in ("case", "overruns", "compute p99 µs", "wake-up p99 µs", "bridge latency p50 µs",
                "commands in / sent per s"):  # fmt: skip
        table.add_column(col)
    for case in CASES:
        e = report["summary"].get(case)
        if e is None:
            continue
        lat = e.get("bridge_latency_median_us")
        cmd = e.get("commands_taken_in")
        sent = e.get("commands_sent_per_s")
        table.add_row(
            case,
            f"{e['overruns']['median']:.0f} / {e['overruns']['worst']:.0f}",
            f"{e['compute_p99_us']['median']:.0f} / {e['compute_p99_us']['worst']:.0f}",
            f"{e['wakeup_p99_us']['median']:.0f} / {e['wakeup_p99_us']['worst']:.0f}",
            f"{lat['median']:.0f}" if lat else "-",
            f"{cmd['median']:.0f} / {sent['median']:.0f}" if cmd and sent else "-",
        )
    Console().print(table)
    for key in ("flood_vs_commands", "flood_vs_bridge"):
        ratio = report["summary"].get(key)
        if ratio:
            print(
                f"{key.replace('_vs_', ' / ')}: compute p99 x{ratio['compute_p99_ratio']:.2f}, "
                f"overruns x{ratio['overruns_ratio']:.2f} (target <= 1.10)"
            )
    print(f"wrote {args.out}")
    return 0 if all(r["status"] == "completed" for r in runs) else 1


if __name__ == "__main__":
    sys.exit(main())
