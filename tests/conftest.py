"""Test configuration: Hypothesis profile (seeded, reproducible) and shared fixtures."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

sys.path.insert(0, str(Path(__file__).parent))  # the shared strategies module

settings.register_profile(
    "rehabpm",
    derandomize=True,  # seeded: the same examples on every run and in CI
    max_examples=200,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile("rehabpm")

REPO = Path(__file__).resolve().parents[1]
UPV_LAB = REPO.parent / "shared" / "data" / "upv-lab"


@pytest.fixture(scope="session")
def upv_lab_trajectory() -> tuple[np.ndarray, np.ndarray]:
    """The UPV lab's TRR8 reference: Cartesian rows ``(N, 4)`` and joint rows ``(N, 4)``."""
    cart = UPV_LAB / "ref_cart_TRR8_CF1_V1.txt"
    joints = UPV_LAB / "ref_qinde_TRR8_CF1_V1.txt"
    if not (cart.is_file() and joints.is_file()):
        pytest.skip(f"UPV lab reference trajectory not found in {UPV_LAB} (shared/data/upv-lab)")
    return np.loadtxt(cart), np.loadtxt(joints)


# -- which tests run alone -------------------------------------------------------- #

WALL_CLOCK_MODULES = frozenset({
    "test_benchmarks",
    "test_canopen",
    "test_canopen_kill",
    "test_canopen_loop",
    "test_commissioning_canopen",
    "test_commissioning_deadman",
    "test_console_browser",
    "test_console_refusal_browser",
    "test_console_runs",
    "test_distributed",
    "test_netft",
    "test_netft_loop",
    "test_operator_link",
    "test_recording_process",
    "test_ros2_bridge",
    "test_rt_executors",
    "test_run",
})  # fmt: skip
"""Test modules whose results depend on keeping up with the wall clock: real-time loops,
processes and threads that must keep up, a rate or a latency asserted, a browser.
``make test`` (``tests/suite.sh``) runs them alone (``-m wall_clock``, one process, normal
priority), after the others, with nothing else of the suite beside them.

What such a test may assert: a timing property that is itself the point (a loop keeping
its period, a bridge's rate, a stop's latency), with a margin measured and written in
its docstring. What it may not: a state it must catch in time. It holds the state it
needs (a paused run, a program it ends itself, a step it drives). A test here looks only
at its own processes and shared-memory segments (their names carry the maker's pid),
never at the machine's.
``tests/test_suite_split.py`` checks that a module using the wall clock is listed here."""


PROCESS_MODULES = frozenset({
    "test_canopen_raw_frames",
    "test_cli",
    "test_console_config",
    "test_console_fuzz",
    "test_console_security",
    "test_console_security_browser",
    "test_faults_dask",
    "test_handoff",
    "test_hardware_backend",
    "test_install",
    "test_mcap",
    "test_recorder",
    "test_recording_interaction",
    "test_sessions_run",
    "test_shm",
    "test_study_engine",
})  # fmt: skip
"""Test modules that start other processes, threads or sockets, or use the wall clock, only
to wait for them, with timeouts of seconds: nothing they assert depends on how fast the
machine is (no latency, rate or overrun), so they run with the others, on two workers.
``tests/test_suite_split.py`` checks that a module using the wall clock is in one of the
two lists."""


def pytest_collection_modifyitems(config, items) -> None:
    for item in items:
        if item.path.stem in WALL_CLOCK_MODULES:
            item.add_marker(pytest.mark.wall_clock)
