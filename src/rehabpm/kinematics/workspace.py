"""Workspace sampling: the reachable set within every joint limit, with singularity indices."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rehabpm.geometry import Geometry
from rehabpm.kinematics._core import Status, actuated_from_pose, limit_status
from rehabpm.kinematics.jacobian import singularity_indices

__all__ = ["WorkspaceMap", "workspace"]


@dataclass(frozen=True)
class WorkspaceMap:
    """Poses on a grid with their reachability and singularity indices.

    Attributes:
        axes: the grid axes ``(x, z, pitch, yaw)``, each 1-D (m, m, rad, rad).
        pose: ``(nx, nz, npitch, nyaw, 4)`` grid poses.
        q: ``(..., 4)`` closed-form actuated coordinates, m.
        status: ``(...)`` :class:`Status` of the limit check.
        det: ``(...)`` determinant of ``J = dq/dpose``.
        cond: ``(...)`` condition number of ``J``.
    """

    axes: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
    pose: np.ndarray
    q: np.ndarray
    status: np.ndarray
    det: np.ndarray
    cond: np.ndarray

    @property
    def reachable(self) -> np.ndarray:
        """Poses within every stroke and joint limit."""
        return self.status == Status.OK


def _axis(values: object, name: str) -> np.ndarray:
    axis = np.atleast_1d(np.asarray(values, dtype=float))
    if axis.ndim != 1 or axis.size == 0 or not np.all(np.isfinite(axis)):
        raise ValueError(f"workspace: {name} must be a finite scalar or 1-D array, got {values!r}")
    return axis


def workspace(
    geometry: Geometry,
    *,
    x: object,
    z: object,
    pitch: object = 0.0,
    yaw: object = 0.0,
) -> WorkspaceMap:
    """Sample poses on the grid ``x x z x pitch x yaw`` (each a scalar or 1-D array).

    Every sample gets the limit status of the closed-form inverse kinematics
    (strokes, universal and spherical cones) and the determinant and condition
    number of the Jacobian, so Type II singular surfaces show as sign changes
    of ``det``.
    """
    axes = (_axis(x, "x"), _axis(z, "z"), _axis(pitch, "pitch"), _axis(yaw, "yaw"))
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    with np.errstate(invalid="ignore"):
        q = actuated_from_pose(geometry, grid)
        status = limit_status(geometry, grid, q)
    det, cond = singularity_indices(geometry, grid)
    return WorkspaceMap(axes=axes, pose=grid, q=q, status=status, det=det, cond=cond)
