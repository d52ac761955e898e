"""Run one group of a distributed deployment (``rehabpm node``), or all of them on this host.

:func:`run_node` runs a group in this process: its components and the
proxies of :mod:`rehabpm.distributed.remote`, on the real-time executor,
with the twin if the group has the card components. :func:`launch` starts
every group as its own ``rehabpm node`` process (receivers first) and
collects their summaries: what ``rehabpm run`` does with a deployment that
has a ``[distributed]`` section.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rehabpm.distributed.plan import group_deployment, plan_groups
from rehabpm.distributed.transport import DistributedTransport
from rehabpm.ros2.dds import NetworkOptions
from rehabpm.run import Run, load_deployment, run_deployment

__all__ = ["launch", "launch_order", "run_node"]


def run_node(
    path: str | Path,
    group: str,
    *,
    duration_s: float,
    out_dir: str | Path | None = None,
    network: NetworkOptions | None = None,
    progress: Callable | None = None,
    seed: int = 0,
    session: str = "",
) -> Run:
    """Run ``group`` of the distributed deployment ``path`` here (``rehabpm node``).

    ``session`` separates runs of the same deployment on one DDS domain (its topics
    get it as a level); every group of a run must be given the same.
    """
    plan = plan_groups(load_deployment(path))
    deployment = group_deployment(plan, group)
    transport = DistributedTransport(plan, group, network, ends_at_s=duration_s, session=session)
    return run_deployment(
        deployment,
        duration_s=duration_s,
        realtime=True,
        out_dir=out_dir,
        seed=seed,
        progress=progress,
        attachments=[transport],
        record=out_dir is not None and "recording" in deployment.extra,
    )


def launch_order(path: str | Path) -> list[str]:
    """Groups in start order: receivers before the groups that send to them."""
    plan = plan_groups(load_deployment(path))
    groups = list(plan.spec.groups)
    senders_of = {g: {r.sender for r in plan.inputs_of(g)} for g in groups}
    order: list[str] = []
    while len(order) < len(groups):
        for g in groups:
            if g in order:
                continue
            # g can start once every group it sends to has started.
            receivers = {r2 for r in plan.outputs_of(g) for r2 in r.receivers}
            if receivers <= set(order):
                order.append(g)
                break
        else:  # pragma: no cover - plan_groups refuses cycles
            raise RuntimeError(f"no start order for {senders_of}")
    return order


def launch(
    path: str | Path,
    *,
    duration_s: float,
    out_dir: str | Path,
    extra_args: tuple[str, ...] = (),
    on_started: Callable[[dict[str, subprocess.Popen]], None] | None = None,
    timeout_s: float | None = None,
) -> dict[str, Any]:
    """Start every group as a ``rehabpm node`` process; wait; return their summaries.

    ``on_started`` is called with the processes once all are started (a test
    uses it to kill one). Each group writes into ``out_dir/<group>``.
    """
    import secrets

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    session = f"s{secrets.token_hex(4)}"  # this run's topics only
    processes: dict[str, subprocess.Popen] = {}
    logs = {}
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    for group in launch_order(path):
        logs[group] = open(out / f"{group}.log", "wb")
        processes[group] = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "rehabpm.cli",
                "node",
                str(path),
                "--group",
                group,
                "--duration",
                repr(duration_s),
                "--out",
                str(out / group),
                "--session",
                session,
                *extra_args,
            ],
            stdout=logs[group],
            stderr=subprocess.STDOUT,
            env=env,
        )
    if on_started is not None:
        on_started(processes)
    deadline = time.monotonic() + (timeout_s or duration_s + 120.0)
    codes = {}
    for group, process in processes.items():
        try:
            codes[group] = process.wait(timeout=max(deadline - time.monotonic(), 1.0))
        except subprocess.TimeoutExpired:
            process.kill()
            codes[group] = process.wait()
        logs[group].close()
    summaries = {}
    for group in processes:
        summary = out / group / "summary.json"
        summaries[group] = json.loads(summary.read_text()) if summary.is_file() else None
    return {
        "exit_codes": codes,
        "summaries": summaries,
        "logs": {g: (out / f"{g}.log").read_text(errors="replace") for g in processes},
    }
