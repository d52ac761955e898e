"""Every numbered example runs to the end (each asserts its own results)."""

from __future__ import annotations

import runpy
from pathlib import Path

import pytest

EXAMPLES = sorted((Path(__file__).resolve().parents[1] / "examples").glob("[0-9][0-9]_*.py"))
WALL_CLOCK_EXAMPLES = ("03_robot_on_ros2.py", "05_console_session.py")
"""Examples that keep up with the wall clock (a ROS 2 node, a console in a browser): run
alone by ``make test`` (tests/conftest.py)."""


def test_there_are_examples() -> None:
    assert len(EXAMPLES) >= 1
    assert set(WALL_CLOCK_EXAMPLES) <= {p.name for p in EXAMPLES}


@pytest.mark.parametrize(
    "path",
    [
        pytest.param(p, marks=pytest.mark.wall_clock) if p.name in WALL_CLOCK_EXAMPLES else p
        for p in EXAMPLES
    ],
    ids=[p.name for p in EXAMPLES],
)
def test_example_runs(path: Path, capsys) -> None:
    runpy.run_path(str(path), run_name="__main__")
    assert capsys.readouterr().out.strip()
