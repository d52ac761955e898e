"""Which hardware stands behind the card interfaces: a deployment's ``[hardware]`` table.

::

    [hardware]
    backend = "twin"        # the default; or "advantech", "canopen"

Each backend's settings are validated like every other file (pydantic, unknown
keys refused), and :func:`command_limit_problems` refuses, before anything
starts, a component whose command limit (``u_max_v``) is beyond what the
analog outputs can produce (e.g. a PID with ``u_max_v = [50, ...]`` on a
+/-5 V DAC). The components never see the backend: they talk to the card
protocols of :mod:`rehabpm.hardware.cards` whichever stands behind them.

The runner (``run.py``) starts each backend; this module only reads and checks the
table, and :func:`is_real` says whether it names real hardware (which the runner and
the bring-up start only when the person at the robot confirms it).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

__all__ = [
    "BACKENDS",
    "AdvantechSettings",
    "CanopenSettings",
    "HardwareSettings",
    "TwinSettings",
    "command_limit_problems",
    "hardware_settings",
    "is_real",
]

BACKENDS = ("twin", "advantech", "canopen")


class TwinSettings(BaseModel):
    """The digital twin's simulated cards (the default)."""

    model_config = ConfigDict(extra="forbid")
    backend: Literal["twin"] = "twin"


class AdvantechSettings(BaseModel):
    """The paper's PCI-1720 (analog outputs) and PCI-1784 (counters, digital I/O)."""

    model_config = ConfigDict(extra="forbid")
    backend: Literal["advantech"]
    route: Literal["ports", "comedi", "biodaq"] = "ports"
    """``ports``: the cards' registers (root); ``comedi``: libcomedi's ``adv_pci1720`` for the
    outputs; ``biodaq``: Advantech's DAQNavi, where installed."""
    dac_index: Annotated[int, Field(ge=0)] = 0
    """Which PCI-1720 (in the order the PCI bus lists them)."""
    counter_index: Annotated[int, Field(ge=0)] = 0
    """Which PCI-1784."""
    dac_device: str = "PCI-1720,BID#15"
    """The PCI-1720's DAQNavi description (``route = "biodaq"``; the lab's)."""
    counter_device: str = "PCI-1784,BID#0"
    """The PCI-1784's DAQNavi description (``route = "biodaq"``; the lab's)."""


class CanopenSettings(BaseModel):
    """CiA 402 drives over CANopen (one per limb)."""

    model_config = ConfigDict(extra="forbid")
    backend: Literal["canopen"]
    interface: str = "virtual"
    """python-can's interface (``socketcan`` for a real bus)."""
    channel: str | None = None
    """The bus (``can0``); none: a virtual bus with emulated drives started by the run."""
    node_ids: Annotated[list[Annotated[int, Field(ge=1, le=127)]], Field(min_length=4,
                                                                          max_length=4)] = [
        1, 2, 3, 4,
    ]  # fmt: skip
    heartbeat_s: Annotated[float, Field(gt=0.0, le=10.0, allow_inf_nan=False)] = 0.1
    """The controller's heartbeat period; the drives quick-stop when it is lost."""
    bitrate: Annotated[int, Field(gt=0)] = 1_000_000


HardwareSettings = Annotated[
    TwinSettings | AdvantechSettings | CanopenSettings, Field(discriminator="backend")
]


class _Table(BaseModel):
    model_config = ConfigDict(extra="forbid")
    hardware: HardwareSettings


def hardware_settings(raw: object, where: str = "deployment") -> HardwareSettings:
    """The ``[hardware]`` table ``raw`` validated (``None``: the twin).

    Raises:
        ValueError: not a table, an unknown backend or setting, or a value out of range,
            naming ``where`` and the field.
    """
    if raw is None:
        return TwinSettings()
    if not isinstance(raw, Mapping):
        raise ValueError(f"{where}: [hardware] must be a table, got {raw!r}")
    if "backend" not in raw:
        raw = {**raw, "backend": "twin"}
    if raw["backend"] not in BACKENDS:
        raise ValueError(
            f"{where}: [hardware] backend = {raw['backend']!r} is not one of {', '.join(BACKENDS)}"
        )
    try:
        return _Table(hardware=dict(raw)).hardware
    except ValidationError as exc:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in e['loc'][2:]) or 'hardware'}: {e['msg']}"
            for e in exc.errors()
        )
        raise ValueError(f"{where}: [hardware] ({raw['backend']}): {problems}") from None


def is_real(settings: HardwareSettings) -> bool:
    """The settings name real hardware (the Advantech cards, or CANopen drives on a named
    bus), not the twin or drives emulated on it."""
    return settings.backend == "advantech" or (
        settings.backend == "canopen" and settings.channel is not None
    )


def command_limit_problems(
    components: Sequence[tuple[str, Mapping[str, Any]]], dac_range_v: tuple[float, float]
) -> list[str]:
    """What asks the analog outputs for more than ``dac_range_v`` can give.

    ``components``: ``(name, properties)`` of a deployment's components; every
    property ``u_max_v`` (a command's saturation, V) must stay within the range's
    largest magnitude on the side it commands: ``+u_max <= high`` and ``-u_max >= low``.
    """
    low, high = dac_range_v
    problems = []
    for name, properties in components:
        limits = properties.get("u_max_v")
        if limits is None:
            continue
        values = list(limits) if isinstance(limits, Sequence) else [limits]
        for k, value in enumerate(values):
            if not isinstance(value, int | float) or not math.isfinite(value):
                continue  # the component's own validation names it
            if value > high or -value < low:
                problems.append(
                    f"{name}.u_max_v[{k}] = {value:g} V is beyond the analog outputs' range "
                    f"[{low:g}, {high:g}] V"
                )
    return problems
