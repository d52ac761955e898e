"""The benchmark scripts run and their answer checks pass (timings are not judged here).

They run with the wall-clock modules (``WALL_CLOCK_MODULES``) because their real-time
runs must not drop a row: the recorder's ring holds the whole quick run, the ROS 2
bridge's 1024 rows (1 s at 1 kHz, drained every 20 ms), so a drop would take a stall of
its reader that long."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import UPV_LAB

REPO = Path(__file__).resolve().parents[1]


def quick_run(script: str, out: Path, timeout_s: float = 180) -> dict:
    """Run ``benchmarks/<script> --quick --out <out>``; the report it wrote."""
    env = {**os.environ, "PYTHONPATH": str(REPO / "src")}
    run = subprocess.run(
        [sys.executable, str(REPO / "benchmarks" / script), "--quick", "--out", str(out)],
        capture_output=True,
        text=True,
        env=env,
        timeout=timeout_s,
        check=False,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    return json.loads(out.read_text())


def test_kinematics_benchmark_quick_run(tmp_path: Path) -> None:
    if not UPV_LAB.is_dir():
        pytest.skip(f"UPV lab data not found in {UPV_LAB}")
    report = quick_run("bench_kinematics.py", tmp_path / "kinematics.json", timeout_s=120)
    assert report["checks"]["ok"] and not report["checks"]["failures"]
    assert len(report["checks"]["items"]) >= 15
    assert {case["id"] for case in report["cases"]} >= {"inverse_batch", "forward_batch_guess"}
    for case in report["cases"]:
        assert case["median"] > 0


def test_twin_benchmark_quick_run(tmp_path: Path) -> None:
    report = quick_run("bench_twin.py", tmp_path / "twin.json", timeout_s=120)
    assert [case["id"] for case in report["cases"]] == ["held", "sinking"]
    for case in report["cases"]:
        assert case["periods"] == 1000
        assert case["rtf"] > 0 and case["physics_step_s"] == 1e-3
        assert case["closure_max_m"] <= 1e-6
    assert report["machine"]["cpu_count"] >= 1


def test_interaction_benchmark_quick_run(tmp_path: Path) -> None:
    report = quick_run("bench_interaction.py", tmp_path / "interaction.json")
    (repeat,) = report["repeats"]
    assert repeat["bare_step_us"] > 0 and repeat["bare_step_patient_us"] > 0
    for case in repeat["cases"].values():
        assert case["status"] == "completed" and case["cycles"] == 1000
    components = set(repeat["cases"]["interaction"]["components_us"])
    assert {"pose", "force", "admittance", "knee", "patient_safety", "reference"} <= components
    for name in ("paper", "interaction"):
        assert report["summary"][name]["cycle_x"]["median"] > 1.0
    assert set(report["targets"]) <= set(report["summary"]["interaction"])


def test_rt_benchmark_quick_run(tmp_path: Path) -> None:
    report = quick_run("bench_rt.py", tmp_path / "rt.json")
    cases = report["cases"]
    (repeat,) = cases["repeats"]
    assert repeat["reference_us"] > 0
    for name in ("lockstep", "lockstep_recording"):
        assert repeat[name]["status"] == "completed" and repeat[name]["cycles"] == 1000
    recorded = repeat["lockstep_recording"]
    assert recorded["compute_us"]["samples"] == 1000
    assert recorded["rows_written"] == 1000 and recorded["rows_dropped"] == 0
    assert "recorder" in recorded["components_us"]
    assert set(cases["ratios"]) >= set(cases["targets"]) and set(cases["met"]) == set(
        cases["targets"]
    )
    assert cases["ratios"]["cycle_x"]["median"] > 1.0  # a cycle costs more than the bare step
    assert [c["id"] for c in cases["realtime"]] == [
        "no SCHED_FIFO",
        "SCHED_FIFO 80",
        "SCHED_FIFO 80 + 200 µs spin",
    ]
    for case in cases["realtime"]:
        assert case["status"] == "completed"
        assert case["wakeup_latency_us"]["samples"] == case["cycles"]
    assert cases["realtime"][0]["took_effect"]["sched_fifo"] is False


def test_ros2_benchmark_quick_run_shows_the_flood_absorbed(tmp_path: Path) -> None:
    report = quick_run("bench_ros2.py", tmp_path / "ros2.json", timeout_s=300)
    runs = {r["case"]: r for r in report["runs"]}
    assert set(runs) == {"no bridge", "bridge", "bridge + commands", "bridge + flood"}
    for run in runs.values():
        assert run["status"] == "completed" and run["cycles"] == 1500  # 1.5 s at 1 kHz
        assert run["safety_events"] == 0
    for case in ("bridge", "bridge + commands", "bridge + flood"):
        assert runs[case]["bridge"]["error"] is None
        assert runs[case]["bridge"]["rows_dropped"] == 0
        assert runs[case]["peer"]["joint_states_received"] > 0
    flood = runs["bridge + flood"]
    # A flood far above what the bridge takes in went out (how much a Python loop sends
    # is the machine's speed: 35 000 a second here, with other work beside it; the test
    # asks ten times the poll rate), and the bridge took in at most one per command poll
    # (20 Hz): the rest never reached Python, let alone the loop.
    assert flood["peer"]["commands_sent_per_s"] >= 10 * 20
    assert flood["bridge"]["commands"]["received"] <= 20 * 1.5 + 5
    assert flood["bridge"]["commands"]["accepted"] >= 1
    assert report["summary"]["flood_vs_bridge"]["compute_p99_ratio"] > 0
    # At 20 Hz every command was taken in (one per poll) and followed.
    commands = runs["bridge + commands"]
    assert commands["peer"]["commands_sent_per_s"] < 25
    assert commands["bridge"]["commands"]["accepted"] >= 1
    assert report["summary"]["flood_vs_commands"]["compute_p99_ratio"] > 0


def test_recording_benchmark_quick_run_records_from_both_writers(tmp_path: Path) -> None:
    report = quick_run("bench_recording.py", tmp_path / "recording.json", timeout_s=300)
    runs = {r["case"]: r for r in report["runs"]}
    assert set(runs) == {"no recording", "writer thread", "writer process"}
    for run in runs.values():
        assert run["status"] == "completed" and run["cycles"] == 1500
        assert run["wakeup_latency_us"]["samples"] == 1500
    assert runs["no recording"]["rows_written"] is None
    for case in ("writer thread", "writer process"):
        assert runs[case]["recording_error"] is None
        assert runs[case]["rows_written"] == 1500 and runs[case]["rows_dropped"] == 0
    assert set(report["summary"]) == set(runs)  # no load in a quick run
