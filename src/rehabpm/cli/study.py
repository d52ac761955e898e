"""``rehabpm study controllers``: the lab's controller study on the twin, each run a Dask task.

The command parses and prints; the study is :func:`rehabpm.study.engine.run_study`
(docs/study.md; a cluster of several hosts: docs/cluster.md).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from rehabpm.cli.format import EXIT_NOT_CONVERGED, errors_to_exit, stderr, stdout, table
from rehabpm.study.runs import CONTROLLERS, ROBOTS, TRAJECTORIES

__all__ = ["controllers", "study_app"]

study_app = typer.Typer(
    help="The controller study of the lab's protocol, on the twin.", no_args_is_help=True
)


@study_app.command("controllers")
def controllers(
    out: Annotated[
        Path, typer.Option("--out", metavar="DIR", help="Output folder (shared by every worker).")
    ],
    robot: Annotated[
        str, typer.Option("--robot", metavar="NAME", help=f"One of {', '.join(ROBOTS)}.")
    ] = "upv_5p_config1",
    names: Annotated[
        str,
        typer.Option(
            "--controllers",
            metavar="A,B,...",
            help=f"Comma-separated, of {', '.join(CONTROLLERS)}.",
        ),
    ] = "pid,pdg,ctc,labc",
    runs: Annotated[int, typer.Option("--runs", help="Paired runs per controller.")] = 12,
    rate_hz: Annotated[float, typer.Option("--rate-hz", help="Control rate, Hz.")] = 100.0,
    duration: Annotated[
        float | None,
        typer.Option(
            "--duration",
            metavar="S",
            help="Seconds of each run (default: all).",
            show_default=False,
        ),
    ] = None,
    trajectory: Annotated[
        str, typer.Option("--trajectory", metavar="NAME", help=f"One of {', '.join(TRAJECTORIES)}.")
    ] = "labc_ellipse",
    seed: Annotated[int, typer.Option("--seed", help="Study seed; run k's is paired.")] = 0,
    scheduler: Annotated[
        str | None,
        typer.Option(
            "--scheduler",
            metavar="tcp://HOST:PORT",
            help="A running Dask scheduler (default: a local cluster).",
            show_default=False,
        ),
    ] = None,
    workers: Annotated[
        int | None,
        typer.Option(
            "--workers",
            help="Local cluster's worker processes (default: CPUs).",
            show_default=False,
        ),
    ] = None,
    connect_timeout: Annotated[
        float, typer.Option("--connect-timeout", metavar="S", help="Wait for --scheduler, s.")
    ] = 10.0,
) -> None:
    """Paired runs of each controller as Dask tasks: DIR/study.json, report.html, table.tex."""
    # distributed, MuJoCo and matplotlib: only for a study.
    from rehabpm.study.engine import StudyError, run_study

    chosen = [name.strip() for name in names.split(",") if name.strip()]
    bar = Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=stderr,
    )
    task = None

    def advance(done: int, total: int, entry: dict | None) -> None:
        nonlocal task
        if task is None:  # the runs are submitted: only now is there something to show
            bar.start()
            task = bar.add_task("runs submitted", total=total)
        label = (
            "" if entry is None else f"{entry['controller']} {entry['run']:02d} {entry['status']}"
        )
        bar.update(task, completed=done, description=label or "runs submitted")

    try:
        with errors_to_exit(StudyError):
            study = run_study(
                out, robot=robot, controllers=chosen, runs=runs, rate_hz=rate_hz,
                duration_s=duration, trajectory=trajectory, seed=seed, scheduler=scheduler,
                workers=workers, connect_timeout_s=connect_timeout, progress=advance,
            )  # fmt: skip
    finally:
        bar.stop()
    _print_summary(study)
    entries = study["runs"]
    done = sum(e["status"] == "completed" for e in entries)
    stdout.print(
        f"{done} of {len(entries)} runs completed on {len(study['settings']['workers'])} workers; "
        f"wrote {out / 'study.json'}, {out / 'report.html'}, {out / 'table.tex'}"
    )
    if done != len(entries):
        raise typer.Exit(EXIT_NOT_CONVERGED)


def _print_summary(study: dict) -> None:
    stats = study["statistics"]["metrics"]["rmse_m"]
    summary = table(
        "RMSE (mm), mean over the completed runs", "controller", "q13", "q23", "q33", "q42"
    )
    for name in study["settings"]["controllers"]:
        rows = [
            e["metrics"]["rmse_m"]
            for e in study["runs"]
            if e["controller"] == name and e["status"] == "completed" and e.get("metrics")
        ]
        means = [
            math.fsum(r[j] for r in rows) / len(rows) * 1e3 if rows else math.nan for j in range(4)
        ]
        summary.add_row(name, *(f"{m:.3f}" for m in means))
    stdout.print(summary)
    if "error" in stats:
        stdout.print(f"no tests: {stats['error']}")
        return
    significant = [r for r in stats["wilcoxon"] if r["significant"]]
    stdout.print(
        f"exact Wilcoxon, Bonferroni alpha {stats['alpha_corrected']:.4f}: "
        f"{len(significant)} of {len(stats['wilcoxon'])} pair-joint differences significant"
    )
