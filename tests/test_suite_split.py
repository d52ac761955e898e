"""``make test`` runs the wall-clock tests alone: every module that needs it is listed, or
listed as one that only waits for other processes (``PROCESS_MODULES``)."""

from __future__ import annotations

import re
from pathlib import Path

from conftest import PROCESS_MODULES, WALL_CLOCK_MODULES

TESTS = Path(__file__).resolve().parent

USES_THE_WALL_CLOCK = re.compile(
    r"realtime=True|RealtimeExecutor|--realtime|playwright|socket\.|threading\.Thread|Popen"
    r"|time\.sleep|SCHED_FIFO"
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
