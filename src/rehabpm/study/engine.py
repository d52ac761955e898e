"""The controller study on Dask: every run a task, the paired statistics, ``study.json``.

``run_study`` (the ``rehabpm study controllers`` command, docs/study.md) runs
``runs`` paired runs of each controller on the twin, the lab's protocol
(Scaglia et al. 2025, Lab-Robotica-UPV, CC BY 4.0). Run ``k`` of every
controller gets the seed ``run_seed(seed, k)``.

Each run is one ``distributed`` task (``Client.submit``, ``pure=False``,
``retries``) on a ``LocalCluster`` sized to this machine (one single-threaded
worker process per CPU) or on an existing cluster (``scheduler``, docs/cluster.md).
Scheduling, retries and the loss of a worker are Dask's: the scheduler hands a
dead worker's tasks to the others. A task is idempotent: it removes whatever a
lost attempt left in its run folder, then writes the run there.

The workers write into ``out`` themselves (a run's recording is too big to send
back): on a cluster of several hosts ``out`` must be the same shared folder on
every host. What comes back is ``run_one``'s small dict, plus the worker's address.
"""

from __future__ import annotations

import json
import math
import os
import time
import uuid
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from datetime import UTC, datetime
from pathlib import Path

from distributed import Client, as_completed, get_worker

from rehabpm.experiments.cluster import SchedulerUnreachableError, dask_client
from rehabpm.rt import RunStatus
from rehabpm.study.metrics import METRIC_KEYS
from rehabpm.study.report import write_report
from rehabpm.study.runs import CONTROLLERS, LAB_RESULTS, RunSpec, run_one, run_seed
from rehabpm.study.statistics import compare_controllers, paired_values
from rehabpm.version import __version__

__all__ = [
    "CONNECT_TIMEOUT_S",
    "RUNS_FOLDER",
    "STUDY_FILE",
    "TASK_RETRIES",
    "StudyError",
    "json_ready",
    "open_client",
    "run_folder",
    "run_study",
    "run_task",
    "study_statistics",
    "write_json",
]

STUDY_FILE = "study.json"
RUNS_FOLDER = "runs"
CONNECT_TIMEOUT_S = 10.0
"""How long to try to reach a given scheduler before giving up, s."""
TASK_RETRIES = 2
"""Dask's retries of a run that raised (a lost worker is rescheduled without counting here:
the scheduler's ``allowed-failures`` bounds that)."""
COMPLETED = RunStatus.COMPLETED.value
"""``run_one``'s status of a run that reached its end."""
ERROR = "error"
"""This module's status of a run whose task raised on every attempt (or kept killing
its workers): no result, no metrics."""


class StudyError(ValueError):
    """A study that cannot start: a bad argument or an unreachable scheduler."""


def run_folder(controller: str, run: int) -> str:
    """The run's folder relative to the study's: ``runs/labc/03``."""
    return f"{RUNS_FOLDER}/{controller}/{run:02d}"


def run_task(spec: RunSpec, folder: str) -> dict:
    """One run, as a Dask worker runs it: ``run_one`` in ``folder``, plus ``worker``
    (this worker's address).

    Idempotent: ``run_one`` first removes whatever a previous attempt left in
    ``folder`` (a worker killed mid-run, whose task the scheduler gave to another),
    so what is there at the end is one attempt's, whole.
    """
    result = run_one(spec, folder)
    return {**result, "worker": get_worker().address}


@contextmanager
def open_client(
    scheduler: str | None = None,
    *,
    workers: int | None = None,
    connect_timeout_s: float = CONNECT_TIMEOUT_S,
) -> Iterator[Client]:
    """A client of the cluster at ``scheduler``, or of a new local cluster of ``workers``
    single-threaded processes (:func:`rehabpm.experiments.cluster.dask_client`), closed on
    exit. :class:`StudyError` if ``scheduler`` does not answer within ``connect_timeout_s``
    or ``workers`` < 1.
    """
    if workers is not None and workers < 1:
        raise StudyError(f"--workers must be >= 1, got {workers}")
    try:
        with dask_client(scheduler, workers=workers, connect_timeout_s=connect_timeout_s) as client:
            yield client
    except SchedulerUnreachableError as exc:  # only opening the client raises it
        raise StudyError(str(exc)) from None


def json_ready(value: object) -> object:
    """``value`` with tuples as lists, numpy scalars as Python numbers and every
    non-finite float (NaN, ±inf: a value that is missing) as ``None``."""
    if isinstance(value, Mapping):
        return {str(k): json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_ready(v) for v in value]
    if hasattr(value, "item") and callable(value.item) and getattr(value, "ndim", 1) == 0:
        value = value.item()  # a numpy scalar
    if hasattr(value, "tolist") and callable(value.tolist):
        return json_ready(value.tolist())  # a numpy array
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_json(path: Path, payload: object) -> None:
    """``payload`` as indented JSON with NaN refused (missing values are ``null``)."""
    path.write_text(json.dumps(json_ready(payload), indent=2, allow_nan=False) + "\n")


def _finite_metrics(entry: Mapping) -> bool:
    metrics = entry.get("metrics")
    if not isinstance(metrics, Mapping):
        return False
    for key in METRIC_KEYS:
        values = metrics.get(key)
        if not isinstance(values, list | tuple) or not values:
            return False
        if any(not isinstance(v, int | float) or not math.isfinite(v) for v in values):
            return False
    return True


def study_statistics(
    runs: Sequence[Mapping], controllers: Sequence[str], *, n_runs: int, seed: int = 0
) -> dict:
    """The protocol's tests on every per-joint metric of ``study.json``'s ``runs``.

    Only the complete pairs enter: pair ``k`` is used when every controller's run
    ``k`` completed with finite metrics (a fault in one controller's run ``k``
    removes the pair, or the tests would not be paired).

    Returns:
        ``paired_runs`` and ``excluded_runs`` (pair indices) and ``metrics``: per
        key of :data:`METRIC_KEYS`, :func:`compare_controllers` with ``warnings``
        (what scipy warned of on these values, e.g. a degenerate bootstrap), or
        ``{"metric", "error"}`` when the tests cannot be made (fewer than two
        controllers or complete pairs).
    """
    by_key = {(str(e["controller"]), int(e["run"])): e for e in runs}
    complete = [
        k
        for k in range(n_runs)
        if all(
            (c, k) in by_key
            and by_key[c, k].get("status") == COMPLETED
            and _finite_metrics(by_key[c, k])
            for c in controllers
        )
    ]
    used = [by_key[c, k] for c in controllers for k in complete]
    results: dict[str, dict] = {}
    for metric in METRIC_KEYS:
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                result = compare_controllers(paired_values(used, metric), metric=metric, seed=seed)
            result["warnings"] = sorted({f"{w.category.__name__}: {w.message}" for w in caught})
        except ValueError as exc:
            result = {"metric": metric, "error": str(exc)}
        results[metric] = result
    return {
        "paired_runs": complete,
        "excluded_runs": [k for k in range(n_runs) if k not in complete],
        "metrics": results,
    }


def _check_arguments(controllers: Sequence[str], runs: int, workers: int | None) -> None:
    if not controllers:
        raise StudyError("no controller given")
    unknown = [c for c in controllers if c not in CONTROLLERS]
    if unknown:
        raise StudyError(
            f"unknown controller {', '.join(unknown)} (known: {', '.join(CONTROLLERS)})"
        )
    if len(set(controllers)) != len(controllers):
        raise StudyError(f"a controller is named twice: {', '.join(controllers)}")
    if runs < 1:
        raise StudyError(f"--runs must be >= 1, got {runs}")
    if workers is not None and workers < 1:
        raise StudyError(f"--workers must be >= 1, got {workers}")


def _prepare_folder(out: Path) -> None:
    """``out`` created and writable (an ``OSError`` naming it otherwise), before any run."""
    out.mkdir(parents=True, exist_ok=True)
    probe = out / f".write-test-{uuid.uuid4().hex}"
    probe.write_text("")
    probe.unlink()


def run_study(
    out: str | Path,
    *,
    robot: str = "upv_5p_config1",
    controllers: Sequence[str] = ("pid", "pdg", "ctc", "labc"),
    runs: int = 12,
    rate_hz: float = 100.0,
    duration_s: float | None = None,
    trajectory: str = "labc_ellipse",
    seed: int = 0,
    scheduler: str | None = None,
    workers: int | None = None,
    connect_timeout_s: float = CONNECT_TIMEOUT_S,
    progress: Callable[[int, int, dict | None], None] | None = None,
    report: bool = True,
) -> dict:
    """Run the study into ``out``: ``runs/<controller>/<k>/``, ``study.json``, the report.

    ``scheduler``: a running cluster's address (``tcp://HOST:PORT``); default a
    ``LocalCluster`` of ``workers`` processes (:func:`open_client`; no more than
    there are runs).
    ``progress(done, total, entry)`` is called once the runs are submitted (``0``,
    ``None``), then as each run's result arrives (its entry so far).
    ``report``: also write ``report.html`` and ``table.tex``
    (:func:`~rehabpm.study.report.write_report`).

    Returns:
        The contents of ``study.json``: ``runs`` (one entry per run, in the order
        controller then pair index: ``controller``, ``run``, ``seed``, ``status``,
        ``worker``, ``recording`` relative to ``out``, ``metrics``,
        ``safety_events``; ``error`` when the task failed), ``statistics``
        (:func:`study_statistics`), ``settings``, ``lab`` (the lab's published
        real-robot results).

    Raises:
        StudyError: a bad argument or an unreachable scheduler, before any run.
        OSError: ``out`` cannot be created or written.
    """
    controllers = list(controllers)
    _check_arguments(controllers, runs, workers)
    started = time.perf_counter()
    started_utc = datetime.now(UTC).isoformat(timespec="seconds")
    try:  # RunSpec checks the robot, the trajectory, the rate and the duration
        specs = [
            RunSpec(
                controller=c,
                run=k,
                seed=run_seed(seed, k),
                robot=robot,
                rate_hz=rate_hz,
                duration_s=duration_s,
                trajectory=trajectory,
            )
            for c in controllers
            for k in range(runs)
        ]
    except ValueError as exc:
        raise StudyError(str(exc)) from None
    out = Path(out)
    _prepare_folder(out)
    token = uuid.uuid4().hex[:8]  # one study's task keys never meet another's on a shared cluster
    results: dict[tuple[str, int], dict] = {}
    if scheduler is None:  # no more local workers than runs
        workers = min(len(os.sched_getaffinity(0)) if workers is None else workers, len(specs))
    with open_client(scheduler, workers=workers, connect_timeout_s=connect_timeout_s) as client:
        address = client.scheduler.address
        futures = {}
        for spec in specs:
            future = client.submit(
                run_task,
                spec,
                str((out / run_folder(spec.controller, spec.run)).resolve()),
                key=f"study-{token}-{spec.controller}-{spec.run:02d}",
                pure=False,
                retries=TASK_RETRIES,
            )
            futures[future.key] = (spec, future)
        if progress is not None:
            progress(0, len(specs), None)
        pending = as_completed([f for _, f in futures.values()], loop=client.loop)
        for done, future in enumerate(pending, 1):
            spec, _ = futures.pop(future.key)
            try:
                result = future.result()
            except Exception as exc:  # the task raised on every try, or killed its workers
                result = {"status": ERROR, "error": f"{type(exc).__name__}: {exc}", "worker": None}
            # Released at once: else the loss of the worker holding the result would make
            # the scheduler run it again, rewriting a run folder already accounted for.
            future.release()
            results[spec.controller, spec.run] = result
            if progress is not None:
                progress(
                    done, len(specs), {"controller": spec.controller, "run": spec.run, **result}
                )
    entries = []
    for spec in specs:
        result = results[spec.controller, spec.run]
        entry = {
            "controller": spec.controller,
            "run": spec.run,
            "seed": spec.seed,
            "status": result.get("status"),
            "worker": result.get("worker"),
            "recording": f"{run_folder(spec.controller, spec.run)}/recording",
            "metrics": result.get("metrics"),
        }
        if "safety_events" in result:  # what stopped a run that did not complete
            entry["safety_events"] = result["safety_events"]
        if "error" in result:
            entry["error"] = result["error"]
        entries.append(entry)
    study = {
        "runs": entries,
        "statistics": study_statistics(entries, controllers, n_runs=runs, seed=seed),
        "settings": {
            "robot": robot,
            "controllers": controllers,
            "runs": runs,
            "rate_hz": rate_hz,
            "duration_s": duration_s,
            "trajectory": trajectory,
            "seed": seed,
            "scheduler": address,
            "cluster": "external" if scheduler is not None else "local",
            "workers": sorted({e["worker"] for e in entries if e["worker"] is not None}),
            "task_retries": TASK_RETRIES,
            "rehabpm_version": __version__,
            "started_utc": started_utc,
            "elapsed_s": round(time.perf_counter() - started, 3),
        },
        "lab": LAB_RESULTS,
    }
    study = json_ready(study)
    write_json(out / STUDY_FILE, study)
    if report:
        write_report(study, out)
    return study
