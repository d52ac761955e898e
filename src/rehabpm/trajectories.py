"""Cartesian references as pure functions of time: ``trajectory.pose(t_s) -> (4,)``.

Poses are ``(x, z, pitch, yaw)`` in m and rad (MECHANISM.md). Every
trajectory starts at its ``start`` pose with zero velocity and acceleration
and blends into its motion with a quintic smoothstep over ``ramp_s``, so
position, velocity and acceleration are continuous: the controller never
sees a step in the reference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

__all__ = ["Hold", "Sinusoid", "Trajectory", "smoothstep"]


class Trajectory(Protocol):
    def pose(self, t_s: float) -> np.ndarray: ...


def smoothstep(u: float) -> float:
    """Quintic ``10u^3 - 15u^4 + 6u^5`` on ``[0, 1]`` (0 outside below, 1 above): C2 blend."""
    if u <= 0.0:
        return 0.0
    if u >= 1.0:
        return 1.0
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))


def _vector(values: object, name: str) -> tuple[float, float, float, float]:
    arr = np.asarray(values, dtype=float)
    if arr.shape != (4,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected 4 finite numbers (x, z, pitch, yaw), got {values!r}")
    return tuple(float(v) for v in arr)


@dataclass(frozen=True)
class Hold:
    """Stay at ``pose``."""

    pose_value: tuple[float, float, float, float]

    def __post_init__(self) -> None:
        object.__setattr__(self, "pose_value", _vector(self.pose_value, "Hold.pose"))

    def pose(self, t_s: float) -> np.ndarray:
        return np.array(self.pose_value)


@dataclass(frozen=True)
class Sinusoid:
    """``center + amplitude * sin(2 pi f t + phase)`` per coordinate, blended in from ``start``.

    ``pose(t) = start + s(t / ramp_s) * (center + amplitude sin(2 pi f t + phase) - start)``
    with ``s`` the quintic :func:`smoothstep`.
    """

    start: tuple[float, float, float, float]
    center: tuple[float, float, float, float]
    amplitude: tuple[float, float, float, float]
    frequency_hz: tuple[float, float, float, float]
    phase_rad: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    ramp_s: float = 1.0

    def __post_init__(self) -> None:
        for name in ("start", "center", "amplitude", "frequency_hz", "phase_rad"):
            object.__setattr__(self, name, _vector(getattr(self, name), f"Sinusoid.{name}"))
        if not (math.isfinite(self.ramp_s) and self.ramp_s > 0.0):
            raise ValueError(f"Sinusoid.ramp_s: expected a positive time, got {self.ramp_s}")

    def pose(self, t_s: float) -> np.ndarray:
        w = smoothstep(t_s / self.ramp_s)
        out = np.empty(4)
        for i in range(4):
            target = self.center[i] + self.amplitude[i] * math.sin(
                2.0 * math.pi * self.frequency_hz[i] * t_s + self.phase_rad[i]
            )
            out[i] = self.start[i] + w * (target - self.start[i])
        return out
