"""Closed-form inverse kinematics: pose -> actuated coordinates.

For the mechanism's orientation ``R_f_m = Ry(pitch) Rz(yaw)`` (MECHANISM.md,
erratum 1 of the paper) the closure equations (3)-(4) give

    q_i3 = || p_f_m + R_f_m a_i - A0_i ||,  i = 1..3      (UPS limbs, cf. eq. 5)
    q42  = || (x - x4, z) ||                              (RPU limb, eq. 4)

A single pose takes a pure-Python path (a control loop calls it once per
cycle); a batch takes the numpy path. Both check every joint limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rehabpm.geometry import Geometry
from rehabpm.kinematics._core import (
    POSE_NAMES,
    Status,
    UnreachableError,
    as_samples,
    limit_status,
    scalar_floats,
    unreachable_pose_error,
)

__all__ = ["InverseResult", "inverse"]


@dataclass(frozen=True)
class InverseResult:
    """Batch inverse kinematics.

    Attributes:
        q: ``(..., 4)`` actuated coordinates ``(q13, q23, q33, q42)``, m. Rows whose
            status is not OK hold the closed-form value where it is finite (it
            is the length the legs would need) and NaN where the input was not finite.
        status: ``(...)`` :class:`Status` codes (``int8``).
    """

    q: np.ndarray
    status: np.ndarray

    @property
    def ok(self) -> np.ndarray:
        """Boolean mask of the samples within every limit."""
        return self.status == Status.OK

    def raise_if_any(self) -> None:
        """Raise :class:`UnreachableError` naming the first failing sample, if any."""
        bad = np.flatnonzero(self.status.ravel() != Status.OK)
        if bad.size:
            first = int(bad[0])
            code = Status(int(self.status.ravel()[first]))
            raise UnreachableError(
                f"inverse: {bad.size} of {self.status.size} poses are not reachable; "
                f"the first is sample {first} ({code.name})",
                code,
            )


def _inverse_one(g: Geometry, x: float, z: float, pitch: float, yaw: float) -> list[float] | None:
    """Scalar closed form with limit checks; ``None`` when a limit is violated."""
    s = g.scalars
    ct, st = math.cos(pitch), math.sin(pitch)
    cp, sp = math.cos(yaw), math.sin(yaw)
    cos_u, cos_s = s.cos_universal_max, s.cos_spherical_max
    q_min, q_max = s.q_min, s.q_max
    sqrt = math.sqrt
    q = []
    for i, (ax, ay, az, bx, by, bz) in enumerate(s.limbs):
        u = ax * cp - ay * sp
        lx = x + ct * u + st * az - bx
        ly = ax * sp + ay * cp - by
        lz = z - st * u + ct * az - bz
        length = sqrt(lx * lx + ly * ly + lz * lz)
        if not q_min[i] <= length <= q_max[i]:
            return None
        if lz < cos_u * length or lx * st + lz * ct < cos_s * length:
            return None
        q.append(length)
    dx = x - s.x4
    q4 = math.hypot(dx, z)
    if not q_min[3] <= q4 <= q_max[3]:
        return None
    if z < cos_u * q4 or dx * st + z * ct < cos_u * q4:
        return None
    q.append(q4)
    return q


def inverse_one(geometry: Geometry, x: float, z: float, pitch: float, yaw: float) -> list[float]:
    """``q`` of one pose given as four plain floats, as a list: the control loop's form.

    The same closed form and checks as :func:`inverse` (without building arrays).

    Raises:
        InvalidInputError: a value is NaN or infinite.
        UnreachableError: a prismatic stroke, universal or spherical joint limit is
            violated; the message says which.
    """
    if not math.isfinite(x + z + pitch + yaw):
        scalar_floats((x, z, pitch, yaw), "inverse: pose", POSE_NAMES)  # raises, naming it
    q = _inverse_one(geometry, x, z, pitch, yaw)
    if q is None:
        raise unreachable_pose_error("inverse", geometry, np.array([x, z, pitch, yaw]))
    return q


def inverse(geometry: Geometry, pose: object) -> np.ndarray | InverseResult:
    """Actuated coordinates ``q = (q13, q23, q33, q42)`` (m) of poses ``(x, z, pitch, yaw)``.

    Args:
        geometry: the robot.
        pose: one pose ``(4,)`` or a batch ``(..., 4)``; m and rad, ``{f}``.

    Returns:
        For one pose, the ``(4,)`` array ``q``. For a batch, an
        :class:`InverseResult` with ``q`` ``(..., 4)`` and a per-sample ``status``.

    Raises:
        InvalidInputError: wrong shape, or (one pose) a NaN/infinite value.
        UnreachableError: (one pose) a prismatic stroke, universal or spherical
            joint limit is violated; the message says which.
    """
    one = scalar_floats(pose, "inverse: pose", POSE_NAMES)
    if one is not None:
        q = _inverse_one(geometry, *one)
        if q is None:
            raise unreachable_pose_error("inverse", geometry, np.array(one))
        return np.array(q)
    poses = as_samples(pose, "inverse: pose", POSE_NAMES)
    if poses.ndim == 1:  # one sample in a form the fast check did not take (e.g. float32)
        return inverse(geometry, poses)
    flat = poses.reshape(-1, 4)
    q = np.empty_like(flat)
    ok = np.empty(flat.shape[0], dtype=bool)
    scratch = np.empty((10, min(CHUNK, flat.shape[0])))
    with np.errstate(invalid="ignore"):
        for lo in range(0, flat.shape[0], CHUNK):
            hi = min(flat.shape[0], lo + CHUNK)
            _inverse_chunk(geometry, flat[lo:hi], q[lo:hi], ok[lo:hi], scratch)
        status = np.zeros(flat.shape[0], dtype=np.int8)
        bad = np.flatnonzero(~ok)
        if bad.size:  # rare: classify the failures with the detailed (slower) check
            status[bad] = limit_status(geometry, flat[bad], q[bad])
    return InverseResult(q=q.reshape(poses.shape), status=status.reshape(poses.shape[:-1]))


CHUNK = 8192
"""Poses per chunk of the batch path: its temporaries stay in cache."""


def _inverse_chunk(
    g: Geometry, pose: np.ndarray, q: np.ndarray, ok: np.ndarray, scratch: np.ndarray
) -> None:
    """Closed form and a pass/fail limit check for ``(n, 4)`` poses, written into ``q``, ``ok``.

    The same equations and limits as :func:`_inverse_one`. Every operation writes
    into ``scratch`` (``(10, >= n)``) instead of a new array: it measured ~25 %
    faster than the plain expressions. NaN fails every comparison, so
    non-finite poses come out not ``ok``.
    """
    s = g.scalars
    n = pose.shape[0]
    ct, st, cp, sp, u, lx, ly, lz, t, length = (row[:n] for row in scratch)
    x, z = pose[:, 0], pose[:, 1]
    np.cos(pose[:, 2], out=ct)
    np.sin(pose[:, 2], out=st)
    np.cos(pose[:, 3], out=cp)
    np.sin(pose[:, 3], out=sp)
    ok[:] = True
    for i, (ax, ay, az, bx, by, bz) in enumerate(s.limbs):
        # u = ax cp - ay sp; L = (x + ct u + st az - bx, ax sp + ay cp - by, z - st u + ct az - bz)
        np.multiply(cp, ax, out=u)
        u -= np.multiply(sp, ay, out=t)
        np.multiply(ct, u, out=lx)
        lx += x
        lx -= bx
        np.multiply(sp, ax, out=ly)
        ly += np.multiply(cp, ay, out=t)
        ly -= by
        np.multiply(st, u, out=lz)
        np.subtract(z, lz, out=lz)
        lz -= bz
        if az:
            lx += np.multiply(st, az, out=t)
            lz += np.multiply(ct, az, out=t)
        np.multiply(lx, lx, out=length)
        length += np.multiply(ly, ly, out=t)
        length += np.multiply(lz, lz, out=t)
        np.sqrt(length, out=length)
        q[:, i] = length
        ok &= length >= s.q_min[i]
        ok &= length <= s.q_max[i]
        ok &= lz >= np.multiply(length, s.cos_universal_max, out=t)  # leg to Z_f
        lx *= st
        lx += np.multiply(lz, ct, out=t)  # L . Z_m
        ok &= lx >= np.multiply(length, s.cos_spherical_max, out=t)  # leg to Z_m
    np.subtract(x, s.x4, out=u)
    np.hypot(u, z, out=length)
    q[:, 3] = length
    ok &= length >= s.q_min[3]
    ok &= length <= s.q_max[3]
    np.multiply(length, s.cos_universal_max, out=t)
    ok &= z >= t  # central leg to Z_f (R joint)
    u *= st
    u += np.multiply(z, ct, out=lx)
    ok &= u >= t  # central leg to Z_m (U joint)
