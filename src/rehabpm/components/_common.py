"""Shared property types and port declarations of the robot's components."""

from __future__ import annotations

from rehabpm.rt import Freshness, PortSpec

NO_DATA, NEW = Freshness.NO_DATA, Freshness.NEW
"""Module constants for the cycle (an enum's attribute lookup costs more)."""

POSE_UNIT = "m,m,rad,rad"
"""Unit of a pose port ``(x, z, pitch, yaw)``."""


def pose_port(name: str, doc: str = "") -> PortSpec:
    return PortSpec(name, (4,), "float64", POSE_UNIT, doc=doc)


def joints_port(name: str, unit: str, doc: str = "", *, required: bool = True) -> PortSpec:
    """A ``(4,)`` port over the actuated joints ``(q13, q23, q33, q42)``."""
    return PortSpec(name, (4,), "float64", unit, required=required, doc=doc)
