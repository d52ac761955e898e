"""The campaign: every case of :data:`~.table.CASES`, on both cores where it may.

The cases judged on the simulated clock (lockstep runs, refusals, a
recording process killed once it has written three segments) are
independent and deterministic: they run in worker processes
(``concurrent.futures``), as many as the machine has cores (at most
``workers``). The cases judged on the wall clock (``Case.wall_clock``: the
real-time executor's overruns, a writer meeting a full disk on a real-time
run) run afterwards in this process, alone, so that no other case takes
their CPU. ``faults.json`` lists the cases in the table's
order whichever finished first.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from rehabpm.experiments.faults.harness import Case, run_case

__all__ = ["run_campaign"]


def _run_table_case(case_id: str, folder: str) -> dict:
    """A worker's job: the table's case ``case_id`` (cases hold closures: sent by name)."""
    from rehabpm.experiments.faults.table import CASES

    case = next(c for c in CASES if c.id == case_id)
    return run_case(case, Path(folder))


def run_campaign(
    out: str | Path,
    *,
    only_fast: bool = False,
    ids: list[str] | None = None,
    progress: Callable[[str], None] | None = None,
    cases: Sequence[Case] | None = None,
    workers: int | None = None,
) -> list[dict]:
    """Run the cases (default: :data:`CASES`) and write ``out/faults.json``; returns the entries.

    ``workers``: processes for the table's simulated-clock cases (default: as many as
    the CPUs this process may use); 1 runs every case here, one after the other.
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
    pooled = [c for c in chosen if table and workers > 1 and not c.wall_clock]
    results: dict[str, dict] = {}
    if len(pooled) > 1:
        # A fork copies only the calling thread: with other threads (a test session's),
        # a lock one of them held would stay locked in the worker, so spawn then.
        # Alone, fork: the workers start with everything imported (spawn: ~1 s each).
        alone = threading.active_count() == 1
        context = multiprocessing.get_context("fork" if alone else "spawn")
        with ProcessPoolExecutor(min(workers, len(pooled)), mp_context=context) as pool:
            futures = {c.id: pool.submit(_run_table_case, c.id, str(out / c.id)) for c in pooled}
            for case_id, future in futures.items():
                if progress is not None:
                    progress(case_id)
                results[case_id] = future.result()
    for case in chosen:
        if case.id in results:
            continue
        if progress is not None:
            progress(case.id)
        results[case.id] = run_case(case, out / case.id)
    entries = [results[c.id] for c in chosen]
    (out / "faults.json").write_text(json.dumps(entries, indent=2, default=str) + "\n")
    return entries
