"""Recording benchmark: what the recorder's writer costs a run, thread or process.

Runs ``deployments/paper_pid.toml`` on the real-time executor (1 kHz, the twin
in the loop, ``SCHED_FIFO`` 80 on CPU 1) in three cases, interleaved and
repeated (the machine is shared and noisy: compare within one run of this
script):

1. ``no recording``: the loop alone;
2. ``writer thread``: ``--out`` with the writer as a thread of the loop's
   process (what every run did before issue 13; runs given a bag-writer factory
   still do);
3. ``writer process``: ``--out`` with the writer in a sidecar process (what a
   real-time run does now).

``--load`` adds two busy normal-class processes (one per CPU) for the whole
run: a shared machine. For each case: overruns, their longest run in a row,
and the wake-up latency p99 and worst (median and worst over the
repetitions), and the rows the writer wrote and dropped.

Run: ``python benchmarks/bench_recording.py --out out/bench/recording.json``
(3 x 3 runs of 10 s, without and with load: about 4 minutes; ``make bench``);
``--quick``: one run of 1.5 s per case, without load.

``--lockstep`` measures lockstep runs instead (issue 13): the wall time of
``run_deployment`` for a 20 s run (``--duration``) without ``out_dir``, with
it but ``record=False`` (the run's own files: ``summary.json``,
``trace.npz``), with it (the writer process) and with the writer thread,
alternated ``--repeats`` times; the medians, each one's cost relative to the
run without ``out_dir``, and the loop's own wall time.

``--writer`` measures the writer alone: the rows of a 5 s lockstep run
written into a bag by ``RecordingWriter`` (a thread, the ring filled
beforehand, so every block has ``BLOCK_ROWS`` rows), with each serializer;
the writer's CPU time per row.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rich.console import Console
from rich.table import Table

from bench_kinematics import machine_info
from rehabpm.components.recorder import WIDTH
from rehabpm.paths import DEPLOYMENTS
from rehabpm.recording.writer import RecordingWriter, Serializer
from rehabpm.rt.handoff import SnapshotRing
from rehabpm.run import RunHooks, robot_of, run_deployment

REPO = Path(__file__).resolve().parents[1]
DEPLOYMENT = DEPLOYMENTS / "paper_pid.toml"
DEFAULT_OUT = Path("out/bench/recording.json")
CASES = ("no recording", "writer thread", "writer process")
HOG = "while True: pass"


QUICK_S = 1.5
"""A quick run's length per case (``--quick``: what the tests run), s."""


def one_run(case: str, duration_s: float, load: bool) -> dict:
    hogs = []
    if load:
        hogs = [subprocess.Popen([sys.executable, "-c", HOG]) for _ in range(2)]
    try:
        with tempfile.TemporaryDirectory() as tmp:
            out = None if case == "no recording" else Path(tmp) / "run"
            run = run_deployment(
                DEPLOYMENT, duration_s=duration_s, realtime=True, out_dir=out,
                recorder_process=case == "writer process",
            )  # fmt: skip
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()
    s = run.summary.to_dict()
    recording = s.get("recording") or {}
    return {
        "case": case,
        "load": load,
        "status": s["status"],
        "cycles": s["cycle"]["cycles"],
        "overruns": s["cycle"]["overruns"],
        "max_consecutive_overruns": s["cycle"]["max_consecutive_overruns"],
        "wakeup_latency_us": s["cycle"]["wakeup_latency_us"],
        "compute_us": s["cycle"]["compute_us"],
        "rows_written": recording.get("rows_written"),
        "rows_dropped": recording.get("rows_dropped"),
        "recording_error": recording.get("error"),
    }


def summarise(runs: list[dict]) -> dict:
    out = {}
    for load in (False, True):
        for case in CASES:
            mine = [r for r in runs if r["case"] == case and r["load"] == load]
            if not mine:
                continue

            def stat(values):
                return {"median": statistics.median(values), "worst": max(values)}

            out[f"{case}{' + load' if load else ''}"] = {
                "runs": len(mine),
                "overruns": stat([r["overruns"] for r in mine]),
                "max_consecutive_overruns": stat([r["max_consecutive_overruns"] for r in mine]),
                "wakeup_p99_us": stat([r["wakeup_latency_us"]["p99"] for r in mine]),
                "wakeup_max_us": stat([r["wakeup_latency_us"]["max"] for r in mine]),
                "compute_p99_us": stat([r["compute_us"]["p99"] for r in mine]),
                "rows_dropped": stat([r["rows_dropped"] or 0 for r in mine]),
            }
    return out


LOCKSTEP_CASES = {
    # case: (out_dir given, record, recorder_process)
    "no recording": (False, False, None),
    "out_dir, no recording": (True, False, None),  # summary.json, trace.npz: not recording
    "writer process": (True, True, True),
    "writer thread": (True, True, False),
}


def lockstep_runs(duration_s: float, repeats: int) -> dict:
    """Wall times of lockstep runs without and with recording, alternated."""
    runs = []
    for k in range(repeats):
        for case, (files, record, process) in LOCKSTEP_CASES.items():
            print(f"run {k + 1}/{repeats}: lockstep, {case} ({duration_s:.0f} s)", file=sys.stderr)
            with tempfile.TemporaryDirectory() as tmp:
                out = Path(tmp) / "run" if files else None
                start = time.perf_counter()
                run = run_deployment(
                    DEPLOYMENT, duration_s=duration_s, realtime=False, out_dir=out,
                    record=record, recorder_process=process,
                )  # fmt: skip
                wall = time.perf_counter() - start
            recording = run.summary.recording or {}
            runs.append({
                "case": case, "wall_s": wall, "loop_wall_s": run.summary.wall_s,
                "rows_written": recording.get("rows_written"),
                "rows_dropped": recording.get("rows_dropped"),
                "recording_error": recording.get("error"),
                "status": run.summary.status.value,
            })  # fmt: skip
    summary = {}
    for case in LOCKSTEP_CASES:
        mine = [r for r in runs if r["case"] == case]
        summary[case] = {
            "wall_s": statistics.median(r["wall_s"] for r in mine),
            "loop_wall_s": statistics.median(r["loop_wall_s"] for r in mine),
        }
    base = summary["no recording"]["wall_s"]
    for case in LOCKSTEP_CASES:
        summary[case]["cost"] = summary[case]["wall_s"] / base - 1.0
    return {"duration_s": duration_s, "repeats": repeats, "summary": summary, "runs": runs}


def writer_costs(duration_s: float = 5.0, repeats: int = 3) -> dict:
    """CPU time per row of ``RecordingWriter`` on a run's rows, per serializer."""
    graphs = []
    # No out_dir: the rows stay in the recorder's ring.
    run = run_deployment(
        DEPLOYMENT, duration_s=duration_s, realtime=False, record=True,
        hooks=RunHooks(on_graph=graphs.append),
    )  # fmt: skip
    recorder = next(c for c in graphs[0].order if c.name == "recorder")
    rows = recorder.resources["recording_ring"].drain()
    geometry = robot_of(run.deployment).geometry
    out = {}
    for serializer in Serializer:
        per_row = []
        for _ in range(repeats):
            ring = SnapshotRing(rows.shape[0], WIDTH)
            for row in rows:
                ring.offer(row)
            with tempfile.TemporaryDirectory() as tmp:
                writer = RecordingWriter(Path(tmp) / "bag", ring, geometry, serializer=serializer)
                writer.start()
                report = writer.stop()
            if report["error"] is not None or report["rows_written"] != rows.shape[0]:
                raise RuntimeError(f"writer: {report}")
            per_row.append(1e6 * writer.cpu_s / rows.shape[0])
        out[serializer.value] = {"median_us_per_row": statistics.median(per_row),
                                 "us_per_row": per_row}  # fmt: skip
    return {"rows": int(rows.shape[0]), "serializers": out}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    parser.add_argument("--quick", action="store_true", help="One 1.5 s run per case, no load.")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--duration", type=float, default=None)
    parser.add_argument("--lockstep", action="store_true", help="Lockstep runs (see the doc).")
    parser.add_argument("--writer", action="store_true", help="The writer alone (see the doc).")
    args = parser.parse_args()
    if args.lockstep or args.writer:
        return lockstep_main(args)
    args.duration = 10.0 if args.duration is None else args.duration
    repeats, duration = (1, QUICK_S) if args.quick else (args.repeats, args.duration)
    loads = (False,) if args.quick else (False, True)
    runs = []
    for load in loads:
        for k in range(repeats):
            for case in CASES:  # interleaved: drifts of the machine hit every case alike
                what = f"{case}{' + load' if load else ''}"
                print(f"run {k + 1}/{repeats}: {what} ({duration:.0f} s)", file=sys.stderr)
                runs.append(one_run(case, duration, load))
    report = {
        "benchmark": "recording",
        "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "machine": machine_info(),
        "deployment": str(DEPLOYMENT.relative_to(REPO)),
        "duration_s": duration,
        "summary": summarise(runs),
        "runs": runs,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n")
    table = Table(title=f"Recording, {repeats} x {duration:.0f} s per case (median / worst)")
    for col in ("case", "overruns", "in a row", "wake-up p99 µs", "wake-up max µs", "dropped"):
        table.add_column(col)
    for name, e in report["summary"].items():
        table.add_row(
            name,
            f"{e['overruns']['median']:.0f} / {e['overruns']['worst']:.0f}",
            f"{e['max_consecutive_overruns']['median']:.0f} / "
            f"{e['max_consecutive_overruns']['worst']:.0f}",
            f"{e['wakeup_p99_us']['median']:.0f} / {e['wakeup_p99_us']['worst']:.0f}",
            f"{e['wakeup_max_us']['median']:.0f} / {e['wakeup_max_us']['worst']:.0f}",
            f"{e['rows_dropped']['median']:.0f} / {e['rows_dropped']['worst']:.0f}",
        )
    Console().print(table)
    print(f"wrote {args.out}")
    ok = all(r["status"] == "completed" and r["recording_error"] is None for r in runs)
    return 0 if ok else 1


def lockstep_main(args) -> int:
    report = {
        "benchmark": "recording (lockstep)",
        "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "machine": machine_info(),
        "deployment": str(DEPLOYMENT.relative_to(REPO)),
    }
    console = Console()
    ok = True
    if args.writer:
        report["writer"] = writer_costs(repeats=1 if args.quick else args.repeats)
        table = Table(title=f"The writer alone, {report['writer']['rows']} rows")
        table.add_column("serializer")
        table.add_column("writer CPU µs per row (median)")
        for name, e in report["writer"]["serializers"].items():
            table.add_row(name, f"{e['median_us_per_row']:.1f}")
        console.print(table)
    if args.lockstep:
        duration = args.duration or (QUICK_S if args.quick else 20.0)
        lockstep = lockstep_runs(duration, 1 if args.quick else args.repeats)
        report["lockstep"] = lockstep
        table = Table(title=f"Lockstep runs of {duration:.0f} s, {lockstep['repeats']} each "
                            f"(medians)")  # fmt: skip
        for col in ("case", "wall s", "cost", "loop wall s"):
            table.add_column(col)
        for name, e in lockstep["summary"].items():
            table.add_row(name, f"{e['wall_s']:.3f}", f"{100 * e['cost']:+.0f} %",
                          f"{e['loop_wall_s']:.3f}")  # fmt: skip
        console.print(table)
        ok = all(
            r["status"] == "completed" and r["recording_error"] is None
            and r["rows_dropped"] in (None, 0) for r in lockstep["runs"]
        )  # fmt: skip
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
