"""``rehabpm study controllers`` on a real Dask cluster started by hand on the loopback.

A scheduler and two workers are ``dask scheduler`` / ``dask worker`` processes, as
docs/cluster.md starts them on several hosts; the study runs through ``--scheduler``
with the real ``run_one`` (short runs), and one test kills a worker that holds a
task. Wall clock: processes, sockets, a study that must finish in time.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from distributed import Client
from typer.testing import CliRunner

from rehabpm.cli import app
from rehabpm.study.engine import json_ready, study_statistics
from rehabpm.study.metrics import METRIC_KEYS

DURATION_S = 3.0
START_TIMEOUT_S = 60.0


class HandStartedCluster:
    """``dask scheduler`` and ``n`` ``dask worker`` processes (each in its own process
    group, killed as a group), a client of it for the test's questions."""

    def __init__(self, folder: Path, n_workers: int) -> None:
        self.folder = folder
        self.groups: list[subprocess.Popen] = []
        self.client: Client | None = None
        scheduler_file = folder / "scheduler.json"
        self._start(
            "scheduler", "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", "0",
            "--no-dashboard", "--scheduler-file", str(scheduler_file),
        )  # fmt: skip
        deadline = time.monotonic() + START_TIMEOUT_S
        while not scheduler_file.is_file() or not scheduler_file.read_text().strip():
            self._check_alive()
            assert time.monotonic() < deadline, "the scheduler did not start"
            time.sleep(0.05)
        self.address = json.loads(scheduler_file.read_text())["address"]
        for i in range(n_workers):
            self._start(
                f"worker{i}", "distributed.cli.dask_worker", self.address, "--nthreads", "1",
                "--nworkers", "1", "--no-dashboard", "--host", "127.0.0.1",
                "--local-directory", str(folder / f"worker{i}"),
            )  # fmt: skip
        self.client = Client(self.address, timeout=10, set_as_default=False)
        self.client.wait_for_workers(n_workers, timeout=START_TIMEOUT_S)

    def _start(self, name: str, module: str, *args: str) -> None:
        log = open(self.folder / f"{name}.log", "wb")  # closed by close()
        process = subprocess.Popen(
            [sys.executable, "-m", module, *args],
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,  # its own group: the nanny and its worker die together
        )
        process.log = log
        self.groups.append(process)

    def _check_alive(self) -> None:
        for process in self.groups:
            assert process.poll() is None, (self.folder / "scheduler.log").read_text()[-2000:]

    def workers(self) -> set[str]:
        """The addresses of the workers the scheduler knows (its identity)."""
        return set(self.client.scheduler_info()["workers"])

    def kill_worker(self, address: str) -> None:
        """SIGKILL the whole group (nanny and worker) of the worker at ``address``."""
        pid = self.client.run(os.getpid, workers=[address])[address]
        group = os.getpgid(pid)
        assert group in [p.pid for p in self.groups[1:]]
        os.killpg(group, signal.SIGKILL)

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
        for process in reversed(self.groups):
            try:
                os.killpg(process.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            process.wait(timeout=10)
            process.log.close()


@pytest.fixture
def cluster(tmp_path):
    started = HandStartedCluster(tmp_path, 2)
    try:
        yield started
    finally:
        started.close()


def study_command(out: Path, address: str, *extra: str) -> list[str]:
    return [
        sys.executable, "-m", "rehabpm.cli", "study", "controllers", "--controllers", "pid,labc",
        "--runs", "2", "--duration", str(DURATION_S), "--rate-hz", "100", "--seed", "3",
        "--out", str(out), "--scheduler", address, *extra,
    ]  # fmt: skip


def test_a_study_on_two_hand_started_workers_names_them_and_writes_every_run(
    cluster, tmp_path
) -> None:
    out = tmp_path / "study"
    done = subprocess.run(study_command(out, cluster.address), capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-3000:]
    study = json.loads((out / "study.json").read_text())
    runs = study["runs"]
    assert [(e["controller"], e["run"]) for e in runs] == [
        ("pid", 0), ("pid", 1), ("labc", 0), ("labc", 1)
    ]  # fmt: skip
    assert all(e["status"] == "completed" for e in runs)
    # Paired: run k of both controllers has the same seed, and the two pairs differ.
    assert runs[0]["seed"] == runs[2]["seed"] != runs[1]["seed"] == runs[3]["seed"]
    # Both workers took a run from the start (one thread each, four runs): the study
    # names exactly the two the scheduler knows.
    workers = cluster.workers()
    assert len(workers) == 2
    assert {e["worker"] for e in runs} == workers == set(study["settings"]["workers"])
    assert study["settings"]["scheduler"] == cluster.address
    for e in runs:
        assert e["recording"] == f"runs/{e['controller']}/{e['run']:02d}/recording"
        assert (out / e["recording"] / "metadata.yaml").is_file()
        assert len(e["metrics"]["rmse_m"]) == 4 and all(v > 0.0 for v in e["metrics"]["rmse_m"])
    rmse = study["statistics"]["metrics"]["rmse_m"]
    assert rmse["n_runs"] == 2 and len(rmse["wilcoxon"]) == 4  # one pair x four joints
    assert (out / "report.html").is_file() and (out / "table.tex").is_file()


def test_a_worker_killed_while_it_holds_a_task_loses_no_run(cluster, tmp_path) -> None:
    out = tmp_path / "study"
    study = subprocess.Popen(
        study_command(out, cluster.address),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + START_TIMEOUT_S
        victim, held = None, []
        while victim is None:
            assert study.poll() is None, study.communicate()[1][-3000:]
            assert time.monotonic() < deadline, "no worker took a task"
            busy = {a: keys for a, keys in cluster.client.processing().items() if keys}
            finished = list(out.glob("runs/*/*/run.json"))  # run_one writes it last
            if busy and not finished:
                victim, held = next(iter(busy.items()))
            else:
                time.sleep(0.02)
        cluster.kill_worker(victim)
        # A run that ended in the few ms between the look and the kill may have been
        # the victim's, legitimately kept: then its address may appear (rare).
        raced = list(out.glob("runs/*/*/run.json"))
        _, stderr = study.communicate(timeout=120)
    finally:
        if study.poll() is None:
            study.kill()
            study.wait()
    assert study.returncode == 0, stderr[-3000:]
    entries = json.loads((out / "study.json").read_text())["runs"]
    assert len(entries) == 4 and all(e["status"] == "completed" for e in entries)
    survivors = cluster.workers()
    assert victim not in survivors and len(survivors) == 1
    if not raced:
        # Every task the dead worker held ran again on the other: no result names it.
        assert {e["worker"] for e in entries} == survivors
        # Keys are study-<token>-<controller>-<run>: the runs it held, done by the other.
        by_run = {(e["controller"], f"{e['run']:02d}"): e for e in entries}
        held_runs = [tuple(str(key).rsplit("-", 2)[1:]) for key in held]
        assert held_runs and all(by_run[r]["worker"] in survivors for r in held_runs)
    else:
        assert {e["worker"] for e in entries} <= survivors | {victim}
    for e in entries:
        assert (out / e["recording"] / "metadata.yaml").is_file()


def _entry(controller: str, run: int, rmse_m: float, status: str = "completed") -> dict:
    metrics = {key: [rmse_m * (1 + j) for j in range(4)] for key in METRIC_KEYS}
    return {"controller": controller, "run": run, "status": status, "metrics": metrics}


def test_a_run_that_did_not_complete_removes_its_pair_from_every_controllers_tests() -> None:
    runs = [_entry("pid", k, 2e-3 + 1e-4 * k) for k in range(6)]
    runs += [_entry("labc", k, 1e-3 + 2e-4 * k) for k in range(6)]
    runs[3] = _entry("pid", 3, math.nan, status="fault")
    stats = study_statistics(runs, ["pid", "labc"], n_runs=6)
    assert stats["paired_runs"] == [0, 1, 2, 4, 5] and stats["excluded_runs"] == [3]
    rmse = stats["metrics"]["rmse_m"]
    assert rmse["n_runs"] == 5
    q13 = rmse["wilcoxon"][0]
    # PID worse in all 5 remaining pairs: W+ = 15, exact p = 2 / 32.
    assert (q13["w_plus"], q13["w_minus"], q13["p_value"]) == (15.0, 0.0, 0.0625)
    # One complete pair is no test: each metric says so instead of a number.
    stats = study_statistics(runs[:1] + runs[6:7], ["pid", "labc"], n_runs=1)
    assert all("error" in result for result in stats["metrics"].values())
    # NaN never reaches study.json: missing values are null.
    assert json_ready({"a": [math.nan, 1.0], "b": (math.inf,)}) == {"a": [None, 1.0], "b": [None]}


def run_cli(*args: str):
    return CliRunner().invoke(app, list(args))


def assert_one_line_error(result, *fragments: str) -> None:
    assert result.exit_code == 2, result.output
    message = result.stderr.strip()
    assert message.startswith("error: ") and "\n" not in message, message
    for fragment in fragments:
        assert fragment in message, (fragment, message)


def test_bad_arguments_and_an_unreachable_scheduler_exit_2_with_one_line(tmp_path) -> None:
    out = str(tmp_path / "study")
    assert_one_line_error(run_cli("study", "controllers", "--out", out, "--runs", "0"), "--runs")
    assert_one_line_error(
        run_cli("study", "controllers", "--out", out, "--controllers", "pid,fuzzy"),
        "unknown controller fuzzy",
    )
    not_a_folder = tmp_path / "file"
    not_a_folder.write_text("")
    assert_one_line_error(
        run_cli("study", "controllers", "--out", str(not_a_folder / "x"), "--runs", "1"),
        f"{not_a_folder / 'x'}: Not a directory",
    )
    # Nothing listens on a port just taken and released; the client gives up after 1 s.
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    start = time.monotonic()
    command = [sys.executable, "-m", "rehabpm.cli", "study", "controllers", "--out", out]
    command += ["--scheduler", f"tcp://127.0.0.1:{port}", "--connect-timeout", "1"]
    done = subprocess.run(command, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2, done.stderr
    line = done.stderr.strip()
    assert line.startswith("error: cannot reach the Dask scheduler at tcp://127.0.0.1:")
    assert "\n" not in line and time.monotonic() - start < 30.0
