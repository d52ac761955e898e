"""The Dask cluster a study or a campaign runs on: an existing one, or a local one.

One home for how this project opens a ``distributed.Client``
(``study/engine.py``, ``experiments/faults/campaign.py``): with a scheduler's
address, a client of that cluster; without, a ``LocalCluster`` of
single-threaded worker processes (a run or a case is single-threaded Python
and MuJoCo: a second thread would only contend for the GIL), its HTTP server
(the dashboard, when bokeh is installed) on any free port (the default 8787
would clash with another cluster on this machine, e.g. a parallel test
session's), and no statistical profiler in the workers (it samples the running
thread every 10 ms: about 7 % of a run's time). Scheduling, retries and the
loss of a worker are Dask's (docs/cluster.md).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

import dask
from distributed import Client, LocalCluster

__all__ = ["SchedulerUnreachableError", "dask_client"]


class SchedulerUnreachableError(OSError):
    """The scheduler named did not answer in time (or the address is not one)."""


@contextmanager
def dask_client(
    scheduler: str | None = None, *, workers: int | None = None, connect_timeout_s: float = 10.0
) -> Iterator[Client]:
    """A client of the cluster at ``scheduler``, or of a new local cluster of ``workers``
    processes (default: the CPUs this process may use), closed on exit.

    Raises:
        SchedulerUnreachableError: ``scheduler`` did not answer within ``connect_timeout_s``.
        ValueError: ``workers`` < 1.
    """
    if scheduler is not None:
        try:
            client = Client(scheduler, timeout=connect_timeout_s, set_as_default=False)
        except (OSError, ValueError) as exc:  # a timeout is an OSError, a bad address not
            raise SchedulerUnreachableError(
                f"cannot reach the Dask scheduler at {scheduler} within {connect_timeout_s:g} s "
                f"({type(exc).__name__}: {exc})"
            ) from None
        with client:
            yield client
        return
    count = len(os.sched_getaffinity(0)) if workers is None else workers
    if count < 1:
        raise ValueError(f"a local Dask cluster needs workers >= 1, got {count}")
    # The config is set before the nannies copy it to their workers.
    with (
        dask.config.set({"distributed.worker.profile.enabled": False}),
        LocalCluster(
            n_workers=count,
            threads_per_worker=1,
            processes=True,
            dashboard_address=":0",
            host="127.0.0.1",
        ) as cluster,
        Client(cluster, set_as_default=False) as client,
    ):
        yield client
