"""``rehabpm hardware list | check | home | step``: the bring-up tool (docs/hardware.md).

``list`` says, per backend, what this machine has (``hardware.survey``).
``check --deployment FILE`` runs the safe checks of ``hardware.bringup`` on the
cards the deployment's ``[hardware]`` names: each card answers, the outputs
are at 0 V, the counters hold still at rest, the emergency stop is released,
the watchdog relay closes while toggled and opens when the toggling stops. It
never enables an amplifier or releases a brake. ``home`` homes every axis by
its index pulse; ``step move | brake | watchdog`` are the guided steps
(``rehabpm.commissioning``), each asking before it moves, and ``move`` and ``home``
moving only while a key is held (the dead-man hold). On a real backend every
command refuses to start without ``--real-hardware`` (the person at the robot
confirms it).
"""

from __future__ import annotations

import json
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from rehabpm.cli.format import DEPLOYMENT_ERRORS, deployment_path, errors_to_exit, stdout

__all__ = ["hardware_app"]

hardware_app = typer.Typer(
    help="The bring-up tool: what hardware is here, and the safe first checks.",
    no_args_is_help=True,
)


@hardware_app.command("list")
def list_hardware() -> None:
    """Each backend, whether it can be used here, and what was found."""
    from rehabpm.hardware.survey import survey

    table = Table("backend", "usable", "found", "notes")
    for f in survey():
        table.add_row(f.backend, "yes" if f.usable else "no", "\n".join(f.found),
                      "\n".join(f.notes))  # fmt: skip
    stdout.print(table)


DeploymentOption = Annotated[
    Path,
    typer.Option(
        "--deployment",
        metavar="FILE",
        callback=deployment_path,
        help="Names the robot and hardware (a file, or a bundled name: paper_pid).",
    ),
]
RealOption = Annotated[
    bool,
    typer.Option(
        "--real-hardware",
        help="Confirm that real cards are there and safe to talk to (brakes engaged, "
        "nobody on the platform).",
    ),
]
HoldOption = Annotated[
    str,
    typer.Option(
        "--hold", metavar="key|none",
        help="The dead-man hold: a key held in this terminal (default), or none (the twin "
        "only).",
    ),
]  # fmt: skip
YesOption = Annotated[bool, typer.Option("--yes", help="Do not ask before moving.")]


def _commissioning_errors():
    from rehabpm.commissioning import MotionRefusedError, NoTerminalError

    return (*DEPLOYMENT_ERRORS, ValueError, MotionRefusedError, NoTerminalError)


@contextmanager
def _cards_and_hold(deployment: Path, real_hardware: bool, hold: str):
    """The deployment's cards and the dead-man hold the step runs under."""
    from rehabpm.commissioning import KeyHold, open_cards

    if hold not in ("key", "none"):
        raise ValueError(f"--hold {hold!r}: expected key or none")
    with open_cards(deployment, real_hardware=real_hardware, pace=hold == "key") as cards:
        if hold == "none":
            if cards.real:
                raise ValueError(
                    f"--hold none: {cards.backend} is real hardware; the steps that move it "
                    "need the dead-man hold (--hold key, in a terminal)"
                )
            yield cards, None
            return
        with KeyHold() as key:
            stdout.print("Hold a key (e.g. the space bar) to move; let go to stop.")
            if not key.wait_until_held(timeout_s=10.0):
                raise ValueError("the dead-man hold was not taken within 10 s: nothing moved")
            yield cards, key


def _confirm(question: str, yes: bool) -> None:
    if not yes and not typer.confirm(question):
        raise typer.Exit(1)


def _print_steps(results) -> None:
    table = Table("step", "result", "detail")
    for r in results:
        table.add_row(r.name, "ok" if r.ok else "FAILED", r.detail)
    stdout.print(table)
    if not all(r.ok for r in results):
        raise typer.Exit(1)


@hardware_app.command("check")
def check(deployment: DeploymentOption, real_hardware: RealOption = False) -> None:
    """The safe first checks on the deployment's cards; exit 1 if one fails."""
    from rehabpm.commissioning import open_cards
    from rehabpm.hardware.bringup import check_cards

    with errors_to_exit(*_commissioning_errors()):
        with open_cards(deployment, real_hardware=real_hardware) as cards:
            results = check_cards(
                cards.encoder, cards.dac, cards.dio, watchdog_timeout_s=cards.watchdog_timeout_s,
                wait=cards.wait, watchdog_relay=cards.watchdog_relay,
            )  # fmt: skip
            backend = cards.backend
    table = Table("check", "result", "detail", title=backend)
    for c in results:
        table.add_row(c.name, "ok" if c.ok else "FAILED", c.detail)
    stdout.print(table)
    failed = [c.name for c in results if not c.ok]
    stdout.print(f"{len(results) - len(failed)} of {len(results)} checks passed"
                 + (f"; failed: {', '.join(failed)}" if failed else ""))  # fmt: skip
    if failed:
        raise typer.Exit(1)


@hardware_app.command("home")
def home(
    deployment: DeploymentOption,
    patient_clear: Annotated[
        bool, typer.Option("--patient-clear", help="Confirm that nobody is on the platform.")
    ] = False,
    real_hardware: RealOption = False,
    hold: HoldOption = "key",
    out: Annotated[Path | None, typer.Option("--out", help="Write the result as JSON.")] = None,
) -> None:
    """Home every axis by its index pulse (docs/hardware.md); the counters then read 0 at
    the home pose. Exit 1 if it did not home."""
    from rehabpm.commissioning import home_by_index

    if not patient_clear:
        patient_clear = typer.confirm(
            "Is the platform clear of any person (no leg strapped, no hand on it)?"
        )
    with errors_to_exit(*_commissioning_errors()):
        with _cards_and_hold(deployment, real_hardware, hold) as (cards, key):
            result = home_by_index(cards, patient_clear=patient_clear, hold=key)
    table = Table("axis", "result", "index at (m)", "correction (mm)", "search (mm)")
    for a in result.axes:
        table.add_row(
            str(a.axis), "ok" if a.ok else a.search.stop.value,
            "-" if a.index_at_m is None else f"{a.index_at_m:.6f}",
            "-" if a.correction_m is None else f"{a.correction_m * 1e3:+.4f}",
            f"{a.search.travelled_m[a.axis] * 1e3:+.3f}",
        )  # fmt: skip
    stdout.print(table)
    stdout.print(result.reason)
    if out is not None:
        out.write_text(json.dumps(result.to_dict(), indent=2) + "\n")
    if not result.ok:
        raise typer.Exit(1)


step_app = typer.Typer(
    help="The guided steps: move one axis, test each brake, test the watchdog.",
    no_args_is_help=True,
)
hardware_app.add_typer(step_app, name="step")


@step_app.command("move")
def step_move(
    deployment: DeploymentOption,
    axis: Annotated[int, typer.Option("--axis", help="0-3: q13, q23, q33, q42.")],
    distance_mm: Annotated[float, typer.Option("--distance-mm", help="Signed, a few mm.")],
    speed_mm_s: Annotated[float | None, typer.Option("--speed-mm-s")] = None,
    real_hardware: RealOption = False,
    hold: HoldOption = "key",
    yes: YesOption = False,
) -> None:
    """Move one axis a few millimetres at low speed, the others braked, while held."""
    from rehabpm.commissioning import move_step

    _confirm(f"Move axis {axis} by {distance_mm:g} mm? The platform must be clear.", yes)
    with errors_to_exit(*_commissioning_errors()):
        with _cards_and_hold(deployment, real_hardware, hold) as (cards, key):
            speed = None if speed_mm_s is None else speed_mm_s * 1e-3
            result = move_step(cards, axis, distance_mm * 1e-3, hold=key, speed_m_s=speed)
    _print_steps([result])


@step_app.command("brake")
def step_brake(
    deployment: DeploymentOption,
    axis: Annotated[int | None, typer.Option("--axis", help="One axis (default: each).")] = None,
    real_hardware: RealOption = False,
    yes: YesOption = False,
) -> None:
    """Push each axis against its engaged brake, both ways; exit 1 if one slips."""
    from rehabpm.commissioning import brake_test, open_cards

    _confirm("Test the brakes (the motors push against them)? The platform must be clear.", yes)
    with errors_to_exit(*_commissioning_errors()):
        with open_cards(deployment, real_hardware=real_hardware) as cards:
            axes = range(4) if axis is None else [axis]
            results = [brake_test(cards, k) for k in axes]
    _print_steps(results)


@step_app.command("watchdog")
def step_watchdog(
    deployment: DeploymentOption, real_hardware: RealOption = False, yes: YesOption = False
) -> None:
    """Stop the watchdog with the amplifiers on: the power must go within its timeout."""
    from rehabpm.commissioning import open_cards, watchdog_test

    _confirm("Test the watchdog (the amplifiers are enabled at 0 V, brakes on)?", yes)
    with errors_to_exit(*_commissioning_errors()):
        with open_cards(deployment, real_hardware=real_hardware) as cards:
            result = watchdog_test(cards)
    _print_steps([result])
