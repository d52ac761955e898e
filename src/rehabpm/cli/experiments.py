"""``rehabpm experiment paper | report | recover | faults``: the paper's experiments, reports
of recordings, recovery of a killed run's recording, the fault-injection campaign."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated

import typer

from rehabpm.cli.format import (
    DEPLOYMENT_ERRORS,
    EXIT_NOT_CONVERGED,
    deployment_path,
    errors_to_exit,
    stderr,
    stdout,
    table,
)
from rehabpm.paths import PAPER_DEPLOYMENT

__all__ = ["experiment_paper", "faults", "recover", "register", "report"]

experiment_app = typer.Typer(help="The paper's experiments on the twin.", no_args_is_help=True)


def register(app: typer.Typer) -> None:
    """``report``, ``recover`` and ``faults`` on ``app``; ``experiment paper`` is in
    :data:`experiment_app`."""
    app.command()(report)
    app.command()(recover)
    app.command()(faults)


def _print_table3(results: dict) -> None:
    errors = table(
        "Table 3: mean joint error (m), measured - reference",
        "movement",
        "joint",
        "this run",
        "paper",
        "rms",
        "max |e|",
    )
    for name, m in results.items():
        for i, joint in enumerate(m["joints"]):
            errors.add_row(
                name,
                joint,
                f"{m['mean_error_m'][i]: .3e}",
                f"{m['paper']['mean_error_m'][i]: .3e}",
                f"{m['rms_error_m'][i]:.3e}",
                f"{m['max_abs_error_m'][i]:.3e}",
            )
    stdout.print(errors)
    phases = table(
        "phase offset (ms), shift registration",
        "movement",
        "per joint",
        "mean ± std",
        "per cycle",
        "paper",
    )
    for name, m in results.items():
        p = m["phase_offset_s"]
        c = p.get("per_cycle")
        paper = m["paper"]["phase_offset_s"]
        phases.add_row(
            name,
            ", ".join(f"{v * 1e3:.1f}" for v in p["per_joint"]),
            f"{p['mean'] * 1e3:.1f} ± {p['std'] * 1e3:.1f}",
            f"{c['mean'] * 1e3:.1f} ± {c['std'] * 1e3:.1f} ({c['cycles']} cycles)" if c else "-",
            f"{paper['mean'] * 1e3:.1f} ± {paper['std'] * 1e3:.1f}",
        )
    stdout.print(phases)


@experiment_app.command("paper")
def experiment_paper(
    out: Annotated[Path, typer.Option("--out", metavar="DIR", help="Output folder.")] = Path(
        "runs/paper"
    ),
    deployment: Annotated[
        Path | None,
        typer.Option(
            "--deployment",
            metavar="FILE",
            callback=deployment_path,
            help="A file or a bundled name. Default: paper_pid.",
        ),
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed of the twin's optional noise.")] = 0,
    exercise: Annotated[
        bool,
        typer.Option(
            "--exercise/--no-exercise",
            help="Also run an exercise with a patient (experiments.paper.DEMO_EXERCISE).",
        ),
    ] = True,
) -> None:
    """Both of the paper's movements on the twin, and an exercise with a patient:
    recordings, metrics, figures, report.html."""
    # MuJoCo, matplotlib and mcap: only for the experiment.
    from rehabpm.experiments.paper import DEMO_EXERCISE, run_paper_experiment

    start = time.perf_counter()
    with errors_to_exit(*DEPLOYMENT_ERRORS, ValueError):
        results = run_paper_experiment(
            out, deployment=deployment or PAPER_DEPLOYMENT, seed=seed,
            exercise=DEMO_EXERCISE if exercise else None,
        )  # fmt: skip
    results.pop("exercise", None)
    _print_table3(results)
    stdout.print(
        f"wrote {out}/report.html and, per movement{' and in exercise/' if exercise else ''}, "
        f"recording/, metrics.json, figures ({time.perf_counter() - start:.1f} s)"
    )


def report(
    recording: Annotated[
        Path,
        typer.Argument(
            metavar="RECORDING", help="A recording folder, a run folder or a .mcap file."
        ),
    ],
    out: Annotated[
        Path | None,
        typer.Option("--out", metavar="DIR", help="Where to write (default: beside it)."),
    ] = None,
) -> None:
    """Recompute metrics.json and the figures from any recording."""
    # MuJoCo, matplotlib and mcap: only for a report.
    from rehabpm.experiments.paper import load_recording, metrics_from_recording
    from rehabpm.reports.experiment import write_figures

    with errors_to_exit(ValueError):
        folder = recording.parent if recording.suffix == ".mcap" else recording
        if (folder / "recording").is_dir():
            folder = folder / "recording"
        target = out or folder.parent
        experiment = folder.parent / "experiment.json"
        if experiment.is_file() and "exercise" in json.loads(experiment.read_text()):
            from rehabpm.exercises import report_exercise  # an exercise's run

            report_exercise(folder.parent, target)
            stdout.print(f"wrote {target / 'metrics.json'} and {target / 'report.html'}")
            return
        extra = {}
        if experiment.is_file():
            info = json.loads(experiment.read_text())
            extra = {
                "steady_interval_s": tuple(info["steady_interval_s"]),
                "period_s": info["cycle_period_s"],
            }
        loaded = load_recording(folder)  # once, for the metrics and the figures
        metrics = metrics_from_recording(loaded, **extra)
        figures = write_figures(loaded, target, title=folder.parent.name)
        target.mkdir(parents=True, exist_ok=True)
        (target / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    stdout.print(f"wrote {target / 'metrics.json'} and {len(figures)} figures")


def recover(
    run_dir: Annotated[
        Path, typer.Argument(metavar="RUN_DIR", help="A run folder or its recording/.")
    ],
) -> None:
    """Rebuild complete recording files from what a killed run flushed."""
    from rehabpm.recording.recovery import recover as recover_bag  # mcap: only when recovering

    with errors_to_exit():
        folder = run_dir / "recording" if (run_dir / "recording").is_dir() else run_dir
        recovered = recover_bag(folder)
    stdout.print(f"recovered {folder}: {json.dumps(recovered, default=str)}")


def faults(
    out: Annotated[Path, typer.Option("--out", metavar="DIR", help="Output folder.")] = Path(
        "runs/faults"
    ),
    fast: Annotated[bool, typer.Option("--fast", help="Only the quick cases.")] = False,
    case: Annotated[
        list[str] | None, typer.Option("--case", help="Run only this case (repeatable).")
    ] = None,
    scheduler: Annotated[
        str | None,
        typer.Option(
            "--scheduler",
            metavar="tcp://HOST:PORT",
            help="Run the simulated-clock cases on this Dask cluster (default: a local one).",
            show_default=False,
        ),
    ] = None,
) -> None:
    """The fault-injection campaign on the twin: DIR/faults.json and a table."""
    from rehabpm.experiments.faults import run_campaign  # MuJoCo and Dask: only for the campaign

    with errors_to_exit():
        results = run_campaign(
            out, only_fast=fast, ids=case, scheduler=scheduler,
            progress=lambda name: stderr.print(f"case {name} ..."),
        )  # fmt: skip
    campaign = table(
        "fault-injection campaign",
        "case",
        "reaction",
        "detected after",
        "overshoot",
        "brakes",
        "DAC",
        "passed",
    )
    for r in results:
        detected = "-" if r["detected_after_s"] is None else f"{r['detected_after_s'] * 1e3:.1f} ms"
        campaign.add_row(
            r["id"],
            r["reaction"],
            detected,
            f"{r['max_overshoot_m'] * 1e3:.2f} mm",
            "on" if r["final_brakes_engaged"] else "off",
            f"{max(abs(v) for v in r['final_dac_volts']):.3f} V",
            "yes" if r["passed"] else "NO",
        )
    stdout.print(campaign)
    passed = sum(r["passed"] for r in results)
    stdout.print(f"{passed} of {len(results)} cases passed; wrote {out / 'faults.json'}")
    if passed != len(results):
        raise typer.Exit(EXIT_NOT_CONVERGED)
