"""``make test`` runs the wall-clock tests alone: every module that needs it is listed, or
listed as one that only waits for other processes (``PROCESS_MODULES``)."""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

import pytest

from conftest import PROCESS_MODULES, WALL_CLOCK_MODULES

TESTS = Path(__file__).resolve().parent
SUITE = TESTS / "suite.sh"

USES_THE_WALL_CLOCK = re.compile(
    r"realtime=True|RealtimeExecutor|--realtime|playwright|socket\.|threading\.Thread|Popen"
    r"|time\.sleep|SCHED_FIFO|can\.Bus|can\.Notifier"
)
"""What makes a test's result depend on keeping up with time (a loop on the wall clock,
another process or thread that must answer, a socket, a browser)."""


def test_every_module_that_uses_the_wall_clock_runs_alone() -> None:
    found = {
        path.stem
        for path in TESTS.glob("test_*.py")
        if path.name != Path(__file__).name and USES_THE_WALL_CLOCK.search(path.read_text())
    }
    assert found, "the pattern finds nothing: it is out of date"
    assert sorted(found - WALL_CLOCK_MODULES - PROCESS_MODULES) == []
    assert sorted(WALL_CLOCK_MODULES & PROCESS_MODULES) == []


def test_every_listed_module_exists() -> None:
    present = {path.stem for path in TESTS.glob("test_*.py")}
    assert sorted((WALL_CLOCK_MODULES | PROCESS_MODULES) - present) == []


FAKE_PYTHON = """#!/usr/bin/env python3
import json, os, sys, time
log = os.environ["SUITE_LOG"]
started = time.monotonic()
wall = "wall_clock" in sys.argv and "not wall_clock" not in sys.argv
print("output of the " + ("wall-clock" if wall else "time-independent") + " part")
time.sleep(0.3)
with open(log, "a") as out:
    out.write(json.dumps({"argv": sys.argv[1:], "wall": wall, "started": started,
                          "ended": time.monotonic()}) + "\\n")
sys.exit(int(os.environ["SUITE_WALL_EXIT" if wall else "SUITE_OTHER_EXIT"]))
"""
"""Stands in for the interpreter: notes how ``tests/suite.sh`` called pytest and when."""


@pytest.mark.parametrize(("other_exit", "wall_exit"), [(0, 0), (1, 0), (0, 1), (5, 0)])
def test_the_wall_clock_tests_run_alone_after_the_others_and_both_decide(
    tmp_path: Path, other_exit: int, wall_exit: int
) -> None:
    python = tmp_path / "python"
    python.write_text(FAKE_PYTHON)
    python.chmod(0o755)
    log = tmp_path / "calls.jsonl"
    done = subprocess.run(
        ["bash", str(SUITE), str(python)], capture_output=True, text=True, timeout=60,
        env={"PATH": "/usr/bin:/bin", "SUITE_LOG": str(log),
             "SUITE_OTHER_EXIT": str(other_exit), "SUITE_WALL_EXIT": str(wall_exit)},
    )  # fmt: skip
    calls = [json.loads(line) for line in log.read_text().splitlines()]
    assert [c["wall"] for c in calls] == [False, True]  # both parts, whatever the first did
    other, wall = calls
    assert other["argv"][:4] == ["-m", "pytest", "-m", "not wall_clock"]
    assert "-n" in other["argv"] and other["argv"][other["argv"].index("-n") + 1] == "2"
    # A module's tests stay on one worker, in file order (some share one console in order).
    assert other["argv"][other["argv"].index("--dist") + 1] == "loadfile"
    assert wall["argv"] == ["-m", "pytest", "-m", "wall_clock"]  # one process, no workers
    assert wall["started"] >= other["ended"]  # nothing of the suite beside them
    assert "output of the time-independent part" in done.stdout
    assert "output of the wall-clock part" in done.stdout
    assert done.returncode == (0 if other_exit == wall_exit == 0 else 1), done.stdout
