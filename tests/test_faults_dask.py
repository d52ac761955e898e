"""The fault campaign's pooled cases as Dask tasks: a local cluster, or ``--scheduler``.

Three fast simulated-clock cases give the same ``faults.json`` entries (all but
``wall_s``, the one field that depends on time, and the output folder's name) in the
table's order, run here one after the other, on a ``LocalCluster`` of two workers,
and by ``rehabpm faults --scheduler`` on a scheduler and two workers started by hand.
Wall clock: processes.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys

import pytest

from rehabpm.experiments.faults import CASES, run_campaign
from test_study_engine import HandStartedCluster

IDS = ["self_test_dac", "config_missing_key", "nan_reference"]


def comparable(entries: list[dict], out) -> list[dict]:
    """Without ``wall_s``, and with the output folder (a refusal's message names the robot
    file it wrote there) as ``<out>``: as ``faults.json`` holds them."""
    timeless = [{k: v for k, v in entry.items() if k != "wall_s"} for entry in entries]
    return json.loads(json.dumps(timeless, default=str).replace(str(out), "<out>"))


def test_the_pooled_cases_on_a_local_cluster_and_a_given_scheduler_match_one_process(
    tmp_path,
) -> None:
    serial = run_campaign(tmp_path / "one", ids=IDS, workers=1)
    assert [e["id"] for e in serial] == [c.id for c in CASES if c.id in IDS]
    assert all(e["passed"] for e in serial)
    local = run_campaign(tmp_path / "local", ids=IDS, workers=2)
    expected = comparable(serial, tmp_path / "one")
    assert comparable(local, tmp_path / "local") == expected

    cluster = HandStartedCluster(tmp_path, 2)
    try:
        out = tmp_path / "remote"
        command = [sys.executable, "-m", "rehabpm.cli", "faults", "--out", str(out)]
        command += [f"--case={case}" for case in IDS] + ["--scheduler", cluster.address]
        done = subprocess.run(command, capture_output=True, text=True, timeout=120)
        assert done.returncode == 0, done.stderr[-3000:]

        # The scheduler ran them: one task per case came to memory there, none ran here.
        # (A nested function: cloudpickle sends it by value, the scheduler cannot import tests.)
        def tasks_by_prefix(dask_scheduler) -> dict[str, int]:
            prefixes = dask_scheduler.task_prefixes.items()
            return {name: p.state_counts["memory"] for name, p in prefixes}

        counts = cluster.client.run_on_scheduler(tasks_by_prefix)
        assert sum(n for name, n in counts.items() if "run_table_case" in name) == len(IDS)
    finally:
        cluster.close()
    remote = json.loads((out / "faults.json").read_text())
    assert comparable(remote, out) == expected
    for entry in remote:  # the workers wrote each case's folder where the client asked
        if entry["trace"] is not None:
            assert (out / entry["trace"]).is_file()


def test_an_unreachable_scheduler_is_an_os_error_naming_it(tmp_path) -> None:
    with socket.socket() as probe:  # a port just taken and released: nothing listens
        probe.bind(("127.0.0.1", 0))
        address = f"tcp://127.0.0.1:{probe.getsockname()[1]}"
    with pytest.raises(OSError, match=f"cannot reach the Dask scheduler at {address} within 1 s"):
        run_campaign(tmp_path, ids=IDS, scheduler=address, connect_timeout_s=1.0)
