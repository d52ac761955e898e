"""``rehabpm hardware list | check``: the bring-up tool (docs/hardware.md).

``list`` says, per backend, what this machine has (``hardware.survey``).
``check --deployment FILE`` runs the safe checks of ``hardware.bringup`` on the
cards the deployment's ``[hardware]`` names: each card answers, the outputs
are at 0 V, the counters hold still at rest, the emergency stop is released,
the watchdog relay closes while toggled and opens when the toggling stops. It
never enables an amplifier or releases a brake. On a real backend it refuses
to start without ``--real-hardware`` (the person at the robot confirms it).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from rehabpm.cli.format import DEPLOYMENT_ERRORS, EXIT_ERROR, errors_to_exit, print_error, stdout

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


def _real_cards(settings, robot):
    """The Advantech register backends of the cards found (root, cards present)."""
    from rehabpm.hardware.advantech.pci1720 import Pci1720Dac
    from rehabpm.hardware.advantech.pci1784 import Pci1784Counter, Pci1784DigitalIO
    from rehabpm.hardware.advantech.ports import DevPortIO, find_pci_cards
    from rehabpm.hardware.advantech.registers import (
        ADVANTECH_VENDOR_ID,
        PCI1720_DEVICE_ID,
        PCI1784_DEVICE_ID,
    )

    dacs = find_pci_cards(ADVANTECH_VENDOR_ID, PCI1720_DEVICE_ID)
    counters = find_pci_cards(ADVANTECH_VENDOR_ID, PCI1784_DEVICE_ID)
    if len(dacs) <= settings.dac_index or len(counters) <= settings.counter_index:
        raise ValueError(
            f"advantech: found {len(dacs)} PCI-1720 and {len(counters)} PCI-1784 on the PCI bus; "
            f"the deployment names PCI-1720 #{settings.dac_index} and "
            f"PCI-1784 #{settings.counter_index}"
        )
    if settings.route != "ports":
        raise ValueError(f"advantech: the {settings.route!r} route has no bring-up check yet")
    dac_card, counter_card = dacs[settings.dac_index], counters[settings.counter_index]
    dac = Pci1720Dac(DevPortIO(dac_card.io_base, dac_card.io_size),
                     range_v=robot.cards.dac_range_v)  # fmt: skip
    ports = DevPortIO(counter_card.io_base, counter_card.io_size)
    encoder = Pci1784Counter(ports, decoding=robot.cards.decoding)
    return encoder, dac, Pci1784DigitalIO(ports)


@hardware_app.command("check")
def check(
    deployment: Annotated[
        Path, typer.Option("--deployment", metavar="FILE", help="Names the robot and hardware.")
    ],
    real_hardware: Annotated[
        bool,
        typer.Option(
            "--real-hardware",
            help="Confirm that real cards are there and safe to talk to (brakes engaged, "
            "amplifier power off for the first day).",
        ),
    ] = False,
) -> None:
    """The safe first checks on the deployment's cards; exit 1 if one fails."""
    from rehabpm.hardware.backend import hardware_settings
    from rehabpm.hardware.bringup import check_cards
    from rehabpm.run import load_deployment, robot_of

    with errors_to_exit(*DEPLOYMENT_ERRORS, ValueError):
        loaded = load_deployment(deployment)
        robot = robot_of(loaded)
        settings = hardware_settings(loaded.extra.get("hardware"), str(deployment))
        if settings.backend == "twin":
            from rehabpm.twin import Twin

            twin = Twin(robot)
            cards, wait = (twin.encoder, twin.dac, twin.dio), twin.advance
        elif not real_hardware:
            print_error(
                f"{deployment}: [hardware] backend = {settings.backend!r} talks to real "
                "hardware: confirm with --real-hardware (brakes engaged, amplifier power off)"
            )
            raise typer.Exit(EXIT_ERROR)
        elif settings.backend == "advantech":
            cards, wait = _real_cards(settings, robot), time.sleep
        else:
            raise ValueError(f"{settings.backend}: no bring-up check for this backend yet")
        results = check_cards(*cards, watchdog_timeout_s=robot.cards.watchdog_timeout_s,
                              wait=wait)  # fmt: skip
    table = Table("check", "result", "detail")
    for c in results:
        table.add_row(c.name, "ok" if c.ok else "FAILED", c.detail)
    stdout.print(table)
    failed = [c.name for c in results if not c.ok]
    stdout.print(f"{len(results) - len(failed)} of {len(results)} checks passed"
                 + (f"; failed: {', '.join(failed)}" if failed else ""))  # fmt: skip
    if failed:
        raise typer.Exit(1)
