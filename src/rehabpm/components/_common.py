"""Shared property types and port declarations of the robot's components."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

from rehabpm.rt import PortSpec

Finite = Annotated[float, Field(allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
Finite4 = Annotated[list[Finite], Field(min_length=4, max_length=4)]
NonNegative4 = Annotated[list[NonNegative], Field(min_length=4, max_length=4)]
Positive4 = Annotated[list[Positive], Field(min_length=4, max_length=4)]

POSE_UNIT = "m,m,rad,rad"
"""Unit of a pose port ``(x, z, pitch, yaw)``."""


def pose_port(name: str, doc: str = "") -> PortSpec:
    return PortSpec(name, (4,), "float64", POSE_UNIT, doc=doc)


def joints_port(name: str, unit: str, doc: str = "", *, required: bool = True) -> PortSpec:
    """A ``(4,)`` port over the actuated joints ``(q13, q23, q33, q42)``."""
    return PortSpec(name, (4,), "float64", unit, required=required, doc=doc)
