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


def fault_port(doc: str = "a FaultCode's value: the last fault reported (0: none)") -> PortSpec:
    """A component's ``fault`` output, read by the safety monitor's fault inputs."""
    return PortSpec("fault", (1,), doc=doc)


class FaultOutput:
    """A component's ``fault`` port (:func:`fault_port`): 0 until the component reports a
    :class:`~rehabpm.components.safety_events.FaultCode`, then that code's value.

    Each code is reported once per run: its message (with the numbers) goes to the run's
    safety log (``safety_log`` resource, :meth:`SafetyLog.report`), where the monitor finds
    it for its event. Reporting is what a component does instead of raising out of its
    cycle; it allocates only on a fault.
    """

    __slots__ = ("_log", "_port", "messages")

    def __init__(self, port, log) -> None:
        self._port = port
        self._log = log
        self.messages: dict = {}
        """The message of each code reported since start."""

    def start(self) -> None:
        self.messages = {}
        self._port.write([0.0])

    def report(self, code, message: str) -> None:
        if code in self.messages:
            return
        self.messages[code] = message
        if self._log is not None:
            self._log.report(code, message)
        self._port.write([float(code)])
