"""The campaign: every case of :data:`~.table.CASES`, on every core where it may.

The cases judged on the simulated clock (lockstep runs, refusals, a
recording process killed once it has written three segments) are
independent and deterministic: each is a Dask task (``distributed``), on a
``LocalCluster`` of as many single-threaded worker processes as the machine
has cores (at most ``workers``), or on a running cluster (``scheduler``,
docs/cluster.md; its workers need this checkout and ``out`` at the same
paths). The cases judged on the wall clock (``Case.wall_clock``: the
real-time executor's overruns, a writer meeting a full disk on a real-time
run) run afterwards in this process, alone, so that no other case takes
their CPU. ``faults.json`` lists the cases in the table's order whichever
finished first.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Sequence
from pathlib import Path

from rehabpm.experiments.cluster import dask_client
from rehabpm.experiments.faults.harness import Case, run_case

__all__ = ["CONNECT_TIMEOUT_S", "run_campaign"]

CONNECT_TIMEOUT_S = 10.0
"""How long to try to reach a given scheduler, s."""


def _run_table_case(case_id: str, folder: str) -> dict:
    """A worker's job: the table's case ``case_id`` (cases hold closures: sent by name)."""
    from rehabpm.experiments.faults.table import CASES

    case = next(c for c in CASES if c.id == case_id)
    return run_case(case, Path(folder))


def _run_on_dask(
    pooled: Sequence[Case],
    out: Path,
    *,
    workers: int,
    scheduler: str | None,
    connect_timeout_s: float,
    progress: Callable[[str], None] | None,
) -> dict[str, dict]:
    """The ``pooled`` cases as Dask tasks (sent by name), their entries by id."""
    results = {}
    # The local cluster: no more workers than cases.
    with dask_client(
        scheduler, workers=min(workers, len(pooled)), connect_timeout_s=connect_timeout_s
    ) as client:
        # A remote worker's working folder is not ours: it gets the absolute path.
        folders = {c.id: (out / c.id).resolve() if scheduler else out / c.id for c in pooled}
        futures = {
            c.id: client.submit(_run_table_case, c.id, str(folders[c.id]), pure=False, retries=1)
            for c in pooled
        }
        for case_id, future in futures.items():
            if progress is not None:
                progress(case_id)
            results[case_id] = future.result()
    return results


def run_campaign(
    out: str | Path,
    *,
    only_fast: bool = False,
    ids: list[str] | None = None,
    progress: Callable[[str], None] | None = None,
    cases: Sequence[Case] | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    connect_timeout_s: float = CONNECT_TIMEOUT_S,
) -> list[dict]:
    """Run the cases (default: :data:`CASES`) and write ``out/faults.json``; returns the entries.

    ``workers``: the local cluster's processes for the table's simulated-clock cases
    (default: as many as the CPUs this process may use); 1 runs every case here, one
    after the other. ``scheduler``: a running Dask cluster's address
    (``tcp://HOST:PORT``) for those cases instead (``workers`` is then ignored);
    ``OSError`` if it does not answer within ``connect_timeout_s``.
    Cases given as ``cases`` always run here, one after the other.
    """
    table = cases is None
    if table:
        from rehabpm.experiments.faults.table import CASES  # the table imports the harness

        cases = CASES
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    chosen = [c for c in cases if not ((only_fast and not c.fast) or (ids and c.id not in ids))]
    if workers is None:
        workers = len(os.sched_getaffinity(0))
    if workers < 1:
        raise ValueError(f"run_campaign: workers must be >= 1, got {workers}")
    remote = table and scheduler is not None
    pooled = [c for c in chosen if table and (remote or workers > 1) and not c.wall_clock]
    results: dict[str, dict] = {}
    if len(pooled) > 1 or (remote and pooled):
        results = _run_on_dask(
            pooled, out, workers=workers, scheduler=scheduler,
            connect_timeout_s=connect_timeout_s, progress=progress,
        )  # fmt: skip
    for case in chosen:
        if case.id in results:
            continue
        if progress is not None:
            progress(case.id)
        results[case.id] = run_case(case, out / case.id)
    entries = [results[c.id] for c in chosen]
    (out / "faults.json").write_text(json.dumps(entries, indent=2, default=str) + "\n")
    return entries
