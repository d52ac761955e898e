"""``rehabpm run | node | inspect``: deployments on the twin, alone or in groups of processes.

What a run gets attached (the ROS 2 bridge, the processes of a distributed
deployment) is decided by :mod:`rehabpm.launch`; these commands parse the
options, call it and :func:`~rehabpm.run.run_deployment`, and print the
:class:`~rehabpm.summary.RunSummary`.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from rehabpm.cli.format import (
    DEPLOYMENT_ERRORS,
    EXIT_NOT_CONVERGED,
    deployment_path,
    errors_to_exit,
    print_error,
    stderr,
    stdout,
    table,
)
from rehabpm.rt import CycleStatistics, Deployment, Graph
from rehabpm.summary import Percentiles, RunSummary

if TYPE_CHECKING:  # the runner loads MuJoCo: only for the commands that run
    from rehabpm.launch import DistributedRun

__all__ = ["inspect", "node", "print_run_summary", "register", "run"]


def register(app: typer.Typer) -> None:
    app.command()(run)
    app.command()(node)
    app.command()(inspect)


DomainOption = Annotated[
    int | None,
    typer.Option("--domain-id", help="DDS domain. Default: ROS_DOMAIN_ID, else 0."),
]
SeedOption = Annotated[int, typer.Option(help="Seed of the twin's optional noise.")]


# --------------------------------------------------------------------------- #
# run
# --------------------------------------------------------------------------- #


def run(
    deployment: Annotated[
        Path,
        typer.Argument(
            metavar="DEPLOYMENT",
            callback=deployment_path,
            help="Deployment file (TOML), or a bundled deployment's name (paper_pid).",
        ),
    ],
    duration: Annotated[
        float, typer.Option("--duration", help="Run time, s (simulated or wall).")
    ] = 20.0,
    out: Annotated[
        Path | None,
        typer.Option("--out", metavar="DIR", help="Write summary.json and trace.npz here."),
    ] = None,
    realtime: Annotated[
        bool | None,
        typer.Option(
            "--realtime/--lockstep", help="Wall clock or simulated clock. Default: the file's."
        ),
    ] = None,
    seed: SeedOption = 0,
    ros2: Annotated[
        bool,
        typer.Option(
            "--ros2", help="Publish on ROS 2 over DDS (docs/ros2.md); implies --realtime."
        ),
    ] = False,
    ros2_rate: Annotated[
        float, typer.Option("--ros2-rate", metavar="HZ", help="Publishing rate of the state.")
    ] = 50.0,
    domain_id: DomainOption = None,
    interface: Annotated[
        str,
        typer.Option(
            "--interface",
            help="Network interface for DDS. Default 'lo': this host only. Another one "
            "leaves loopback.",
        ),
    ] = "lo",
    peers: Annotated[
        list[str] | None,
        typer.Option("--peer", help="A unicast discovery peer (repeat). Default: 127.0.0.1."),
    ] = None,
    multicast: Annotated[
        bool, typer.Option("--multicast", help="Allow DDS multicast (off by default).")
    ] = False,
    real_hardware: Annotated[
        bool,
        typer.Option(
            "--real-hardware",
            help="Confirm that the deployment's real [hardware] may be started (the cards "
            "are there, the brakes engaged, nobody on the platform).",
        ),
    ] = False,
) -> None:
    """Run a deployment on the digital twin and summarise tracking and cycle statistics."""
    # The runner loads MuJoCo (and the bridge cyclonedds): only for the commands that run.
    from rehabpm.launch import is_distributed, launch_distributed, network_options, plan_run
    from rehabpm.run import run_deployment

    with errors_to_exit(*DEPLOYMENT_ERRORS, ValueError):
        if is_distributed(deployment):
            outcome = launch_distributed(
                deployment, duration_s=duration, out_dir=out,
                on_start=lambda folder: stderr.print(
                    f"starting every group of {deployment} on this host; logs in {folder}"
                ),
            )  # fmt: skip
            _print_distributed(outcome)
            return
        network = network_options(
            domain_id=domain_id, interface=interface, peers=peers, multicast=multicast
        )
        plan = plan_run(
            deployment, realtime=realtime, ros2=ros2, ros2_rate_hz=ros2_rate, network=network
        )
        with _progress_bar(f"running {deployment.name}", duration) as progress:
            result = run_deployment(
                plan.deployment, duration_s=duration, realtime=plan.realtime, out_dir=out,
                seed=seed, progress=progress, attachments=plan.attachments,
                real_hardware=real_hardware,
            )  # fmt: skip
    print_run_summary(result.summary, out)
    if result.summary.faulted:
        raise typer.Exit(EXIT_NOT_CONVERGED)


@contextlib.contextmanager
def _progress_bar(
    description: str, duration_s: float
) -> Iterator[Callable[[CycleStatistics, float], None]]:
    """A progress bar on stderr while the loop runs; yields the run's ``progress`` callback."""
    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(),
        console=stderr,
        transient=True,
        # No refresh thread of its own: the executor's waiting thread draws it,
        # as a helper of the loop (rt.realtime.helper_setup).
        auto_refresh=False,
    ) as bar:
        task = bar.add_task(description, total=duration_s, info="")

        def progress(stats: CycleStatistics, now_s: float) -> None:
            bar.update(
                task,
                completed=now_s,
                info=(
                    f"{stats.cycles} cycles, "
                    f"compute {stats.last_compute_ns / 1e3:6.1f} µs, "
                    f"max {stats.max_compute_ns / 1e3:6.1f} µs, overruns {stats.overruns}"
                ),
                refresh=True,
            )

        yield progress


def _print_distributed(outcome: DistributedRun) -> None:
    """Each group's summary (or its log's end); exit 1 if one failed."""
    for group, ended in outcome.groups.items():
        if ended.summary is None:
            print_error(f"group {group!r} ended with code {ended.exit_code} and no summary; log:")
            stderr.print(ended.log[-3000:])
            continue
        stdout.print(f"[bold]group {group}[/bold] (exit code {ended.exit_code})")
        print_run_summary(ended.summary, outcome.out_dir / group)
    if outcome.failed:
        raise typer.Exit(EXIT_NOT_CONVERGED)


# --------------------------------------------------------------------------- #
# node
# --------------------------------------------------------------------------- #


def node(
    deployment: Annotated[
        Path,
        typer.Argument(
            metavar="DEPLOYMENT",
            callback=deployment_path,
            help="A deployment with [distributed] groups (a file, or a bundled name).",
        ),
    ],
    group: Annotated[str, typer.Option("--group", help="Which group to run in this process.")],
    duration: Annotated[float, typer.Option("--duration", help="Run time, s (wall).")] = 20.0,
    out: Annotated[
        Path | None, typer.Option("--out", metavar="DIR", help="Write summary.json here.")
    ] = None,
    domain_id: DomainOption = None,
    interface: Annotated[
        str, typer.Option("--interface", help="Network interface (default 'lo': this host).")
    ] = "lo",
    peers: Annotated[
        list[str] | None, typer.Option("--peer", help="A unicast discovery peer (repeat).")
    ] = None,
    seed: SeedOption = 0,
    session: Annotated[
        str,
        typer.Option(
            "--session", help="Run id shared by every group of one run (separates their topics)."
        ),
    ] = "",
) -> None:
    """Run one group of a distributed deployment; the others run in their own processes."""
    # The runner loads MuJoCo: only for the commands that run.
    from rehabpm.experiments.distributed import run_node
    from rehabpm.launch import network_options

    with errors_to_exit(*DEPLOYMENT_ERRORS, ValueError, RuntimeError):
        network = network_options(domain_id=domain_id, interface=interface, peers=peers)
        result = run_node(
            deployment, group, duration_s=duration, out_dir=out, network=network, seed=seed,
            session=session,
        )  # fmt: skip
    print_run_summary(result.summary, out)
    if result.summary.faulted:
        raise typer.Exit(EXIT_NOT_CONVERGED)


# --------------------------------------------------------------------------- #
# The summary of a run
# --------------------------------------------------------------------------- #


def _percentiles(stats: Percentiles) -> tuple[str, str, str]:
    return f"{stats.median:.1f}", f"{stats.p99:.1f}", f"{stats.max:.1f}"


def print_run_summary(summary: RunSummary, out: Path | None) -> None:
    """What a run measured, as a line and tables; ``out``: where it wrote its files."""
    executor = summary.executor
    stdout.print(
        f"deployment '{summary.deployment}': {summary.status}"
        + (f" ({summary.fault})" if summary.fault else "")
        + f", {executor.kind} executor at {1 / executor.period_s:.0f} Hz, "
        f"{summary.duration_s:.3f} s in {summary.wall_s:.3f} s wall "
        f"(real-time factor {summary.realtime_factor:.1f})"
    )
    tracking = summary.tracking
    if tracking is not None:
        errors = table(
            "tracking error, measured - reference (m)", "joint", "mean", "rms", "max |.|"
        )
        for i, joint in enumerate(tracking.joints):
            errors.add_row(
                joint,
                *(
                    f"{values[i]: .3e}"
                    for values in (
                        tracking.mean_error_m,
                        tracking.rms_error_m,
                        tracking.max_abs_error_m,
                    )
                ),
            )
        stdout.print(errors)
    cycle = summary.cycle
    timing = table("cycle statistics (µs)", "quantity", "median", "p99", "max")
    timing.add_row("compute", *_percentiles(cycle.compute_us))
    if cycle.wakeup_latency_us is not None:
        timing.add_row("wake-up latency", *_percentiles(cycle.wakeup_latency_us))
    for name, stats in cycle.components_us.items():
        timing.add_row(f"  {name}", *_percentiles(stats))
    timing.add_row("overruns", str(cycle.overruns), "", "")
    stdout.print(timing)
    bridge = summary.attachments.get("ros2")
    if bridge:
        commands = bridge["commands"]
        stdout.print(
            f"ROS 2 on domain {bridge['network']['domain_id']} "
            f"({'loopback only' if bridge['network']['loopback_only'] else 'network'}): "
            f"{bridge['published']['/joint_states']} joint states "
            f"({bridge['joint_states_rate_hz']:.1f} Hz of {bridge['rate_hz']:.0f}), "
            f"{bridge['rows_dropped']} rows dropped; commands {commands['accepted']} accepted, "
            f"{commands['refused']} refused" + (f" ({bridge['error']})" if bridge["error"] else "")
        )
    for key, value in executor.realtime.items():
        stdout.print(f"  {key}: {'yes' if value['taken'] else 'no'} ({value['detail']})")
    if out is not None:
        stdout.print(f"wrote {out / 'summary.json'} and {out / 'trace.npz'}")


# --------------------------------------------------------------------------- #
# inspect
# --------------------------------------------------------------------------- #


def inspect(
    deployment: Annotated[
        Path,
        typer.Argument(
            metavar="DEPLOYMENT",
            callback=deployment_path,
            help="Deployment file (TOML), or a bundled deployment's name (paper_pid).",
        ),
    ],
    dot: Annotated[bool, typer.Option("--dot", help="Print a Graphviz diagram instead.")] = False,
) -> None:
    """Components, ports with units, connections and execution order of a deployment."""
    from rehabpm.run import load_deployment  # the runner loads MuJoCo: only when needed

    with errors_to_exit(*DEPLOYMENT_ERRORS):
        loaded = load_deployment(deployment)
        graph = loaded.build()
    if dot:
        typer.echo(_dot(loaded, graph))
        return
    activity = loaded.activity
    stdout.print(
        f"deployment '{loaded.name}': {activity.executor} executor, period {activity.period_s} s"
        + (f", priority {activity.priority}" if activity.priority else "")
        + (f", cpu {activity.cpu}" if activity.cpu is not None else "")
        + f", overruns: {activity.overrun_policy}"
    )
    components = table("components in execution order", "#", "name", "type", "inputs", "outputs")
    for i, c in enumerate(graph.order):
        components.add_row(
            str(i + 1),
            c.name,
            type(c).__name__,
            "\n".join(p.spec.describe() for p in c.input_ports.values()) or "-",
            "\n".join(p.spec.describe() for p in c.output_ports.values()) or "-",
        )
    stdout.print(components)
    connections = table("connections", "from", "to", "kind")
    for spec in graph.connections:
        kind = f"buffer[{spec.size}]" if spec.kind == "buffer" else "latest"
        connections.add_row(spec.source, spec.target, kind + (" delayed" if spec.delayed else ""))
    stdout.print(connections)
    stdout.print("execution order: " + " -> ".join(c.name for c in graph.order), soft_wrap=True)


def _dot(deployment: Deployment, graph: Graph) -> str:
    lines = [f'digraph "{deployment.name}" {{', "  rankdir=LR;", "  node [shape=record];"]
    for c in graph.order:
        ins = "|".join(f"<{p}>{p}" for p in c.input_ports) or " "
        outs = "|".join(f"<{p}>{p}" for p in c.output_ports) or " "
        lines.append(
            f'  {c.name} [label="{{{{{ins}}}|{c.name}\\n{type(c).__name__}|{{{outs}}}}}"];'
        )
    for spec in graph.connections:
        (a, pa), (b, pb) = spec.source.split("."), spec.target.split(".")
        unit = graph.by_name[a].output_ports[pa].spec.unit
        style = ", style=dashed" if spec.delayed else ""
        lines.append(f'  {a}:{pa} -> {b}:{pb} [label="{unit}"{style}];')
    lines.append("}")
    return "\n".join(lines)
