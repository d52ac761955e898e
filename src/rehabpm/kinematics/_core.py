"""Shared pieces of the kinematics: statuses, errors, input checks, rotations, limb vectors.

Conventions (MECHANISM.md): pose ``p = (x, z, pitch, yaw)`` in m and rad with
``R_f_m = Ry(pitch) @ Rz(yaw)``; actuated coordinates ``q = (q13, q23, q33, q42)``
in m. The centre of the platform is ``p_f_m = (x, 0, z)``.
"""

from __future__ import annotations

import math
from enum import IntEnum

import numpy as np

from rehabpm.geometry import Geometry
from rehabpm.kinematics.rotations import rotation_f_m

__all__ = [
    "JOINT_NAMES",
    "POSE_NAMES",
    "POSE_UNITS",
    "InvalidInputError",
    "KinematicsError",
    "Status",
    "UnreachableError",
]

JOINT_NAMES = ("q13", "q23", "q33", "q42")
"""Actuated coordinates in column order: the three UPS leg lengths, then the RPU leg's, m."""
POSE_NAMES = ("x", "z", "pitch", "yaw")
POSE_UNITS = ("m", "m", "rad", "rad")


class Status(IntEnum):
    """Per-sample outcome of a kinematic computation (batch calls return an array of these)."""

    OK = 0
    NOT_FINITE = 1
    """An input value is NaN or infinite."""
    STROKE_LIMIT = 2
    """A prismatic joint is outside its stroke [q_min, q_max]."""
    UNIVERSAL_LIMIT = 3
    """A universal (or the central R) joint is beyond its cone angle limit."""
    SPHERICAL_LIMIT = 4
    """A spherical joint is beyond its cone angle limit."""
    NOT_CONVERGED = 5
    """Newton-Raphson did not reach the tolerance within its iteration budget."""
    SINGULAR = 6
    """The Jacobian is singular (a Type II singularity) at an iterate."""
    LEFT_WORKING_MODE = 7
    """The solution is not in the working mode connected to the home pose."""


class KinematicsError(ValueError):
    """Base class of the errors raised by scalar kinematic calls."""

    def __init__(self, message: str, status: Status) -> None:
        super().__init__(message)
        self.status = status


class InvalidInputError(KinematicsError):
    """The input has the wrong shape or holds NaN/infinite values."""


class UnreachableError(KinematicsError):
    """The pose (or joint vector) is outside the robot's reachable set."""


# --------------------------------------------------------------------------- #
# Input checks
# --------------------------------------------------------------------------- #


def as_samples(values: object, what: str, names: tuple[str, ...]) -> np.ndarray:
    """Convert to a float array of shape ``(..., 4)``; raise on a wrong shape.

    Non-finite values are not rejected here: scalar callers raise on them,
    batch callers report them per sample.
    """
    try:
        array = np.asarray(values, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(
            f"{what}: expected numbers shaped (..., 4) as {names}, got {values!r} ({exc})",
            Status.NOT_FINITE,
        ) from None
    if array.ndim == 0 or array.shape[-1] != 4:
        raise InvalidInputError(
            f"{what}: expected shape (..., 4) with columns {names}, got shape {array.shape}",
            Status.NOT_FINITE,
        )
    return array


def scalar_floats(values: object, what: str, names: tuple[str, ...]) -> tuple[float, ...] | None:
    """The four values as Python floats if ``values`` is one sample, else ``None``.

    Raises :class:`InvalidInputError` for a single sample holding NaN/inf.
    """
    if isinstance(values, np.ndarray):
        if values.shape != (4,):
            return None
        out = tuple(values.tolist())
    elif (
        isinstance(values, (tuple, list))
        and len(values) == 4
        and all(isinstance(v, (int, float)) for v in values)
    ):
        out = tuple(float(v) for v in values)
    else:
        return None
    if not all(math.isfinite(v) for v in out):
        raise InvalidInputError(
            f"{what}: every value must be finite, got "
            + ", ".join(f"{n}={v}" for n, v in zip(names, out, strict=True)),
            Status.NOT_FINITE,
        )
    return out


def describe_sample(values: tuple[float, ...] | np.ndarray, names: tuple[str, ...]) -> str:
    return "(" + ", ".join(f"{n}={float(v):.6g}" for n, v in zip(names, values, strict=True)) + ")"


# --------------------------------------------------------------------------- #
# Rotations and limb vectors (vectorised)
# --------------------------------------------------------------------------- #


def transform_f_m(pose: np.ndarray) -> np.ndarray:
    """Homogeneous ``T_f_m`` of the platform for poses ``(..., 4)``, shape ``(..., 4, 4)``."""
    pose = np.asarray(pose, dtype=float)
    T = np.zeros((*pose.shape[:-1], 4, 4))
    T[..., :3, :3] = rotation_f_m(pose[..., 2], pose[..., 3])
    T[..., 0, 3] = pose[..., 0]
    T[..., 2, 3] = pose[..., 1]
    T[..., 3, 3] = 1.0
    return T


def leg_vectors(geometry: Geometry, pose: np.ndarray) -> np.ndarray:
    """Leg vectors of the three UPS limbs, ``(..., 3, 3)``.

    ``L[..., i, :] = p_f_m + R_f_m a_i - A0_i`` in ``{f}``, m, for poses ``(..., 4)``.
    """
    return _legs(geometry, pose, derivatives=False)[0]


def leg_vectors_and_derivatives(
    geometry: Geometry, pose: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``L`` as :func:`leg_vectors` and ``dL/dpose`` of shape ``(..., 3, 3, 4)``."""
    return _legs(geometry, pose, derivatives=True)


def _legs(
    geometry: Geometry, pose: np.ndarray, *, derivatives: bool
) -> tuple[np.ndarray, np.ndarray | None]:
    x, z, pitch, yaw = (pose[..., k] for k in range(4))
    ct, st = np.cos(pitch)[..., None], np.sin(pitch)[..., None]
    cp, sp = np.cos(yaw)[..., None], np.sin(yaw)[..., None]
    ax, ay, az = geometry.p_m_a.T  # each (3,)
    # Rz(yaw) a = (u, v, az); Ry(pitch) (u, v, az) = (ct u + st az, v, -st u + ct az).
    u = ax * cp - ay * sp
    v = ax * sp + ay * cp
    L = np.empty((*pose.shape[:-1], 3, 3))
    L[..., 0] = x[..., None] + ct * u + st * az - geometry.p_f_A0[:, 0]
    L[..., 1] = v - geometry.p_f_A0[:, 1]
    L[..., 2] = z[..., None] - st * u + ct * az - geometry.p_f_A0[:, 2]
    if not derivatives:
        return L, None
    dL = np.zeros((*pose.shape[:-1], 3, 3, 4))
    dL[..., 0, 0] = 1.0
    dL[..., 2, 1] = 1.0
    dL[..., 0, 2] = -st * u + ct * az
    dL[..., 2, 2] = -ct * u - st * az
    # d(u, v)/dyaw = (-v, u)
    dL[..., 0, 3] = -ct * v
    dL[..., 1, 3] = u
    dL[..., 2, 3] = st * v
    return L, dL


def actuated_from_pose(geometry: Geometry, pose: np.ndarray) -> np.ndarray:
    """Closed-form ``q = (q13, q23, q33, q42)`` for poses ``(..., 4)``; no checks."""
    L = leg_vectors(geometry, pose)
    q = np.empty(pose.shape)
    q[..., :3] = np.sqrt(np.einsum("...ij,...ij->...i", L, L))
    q[..., 3] = np.hypot(pose[..., 0] - geometry.x4_m, pose[..., 1])
    return q


def limit_status(geometry: Geometry, pose: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Per-sample :class:`Status` of poses ``(..., 4)`` with their ``q`` ``(..., 4)``.

    Checks, in this order: finite values, prismatic strokes, universal joint
    cones (UPS legs from ``Z_f``; central R joint from ``Z_f``; central U joint
    from ``Z_m``), spherical joint cones (UPS legs from ``Z_m``).
    """
    L = leg_vectors(geometry, pose)
    status = np.full(pose.shape[:-1], Status.OK, dtype=np.int8)
    pitch = pose[..., 2]
    n_f = np.stack([np.sin(pitch), np.zeros_like(pitch), np.cos(pitch)], axis=-1)  # Z_m in {f}
    lengths = q[..., :3]
    cos_u = L[..., 2] / lengths  # UPS leg to Z_f
    cos_s = np.einsum("...ij,...j->...i", L, n_f) / lengths  # UPS leg to Z_m
    dx = pose[..., 0] - geometry.x4_m
    cos_r = pose[..., 1] / q[..., 3]  # central leg to Z_f
    cos_cu = (dx * n_f[..., 0] + pose[..., 1] * n_f[..., 2]) / q[..., 3]  # central leg to Z_m
    cu = math.cos(geometry.universal_max_rad)
    cs = math.cos(geometry.spherical_max_rad)
    spherical_bad = np.any(cos_s < cs, axis=-1)
    universal_bad = np.any(cos_u < cu, axis=-1) | (cos_r < cu) | (cos_cu < cu)
    stroke_bad = np.any((q < geometry.q_min_m) | (q > geometry.q_max_m), axis=-1)
    # Later assignments take precedence: the most basic problem is reported.
    status[spherical_bad] = Status.SPHERICAL_LIMIT
    status[universal_bad] = Status.UNIVERSAL_LIMIT
    status[stroke_bad] = Status.STROKE_LIMIT
    status[~np.all(np.isfinite(pose), axis=-1)] = Status.NOT_FINITE
    return status


def limit_violation_message(geometry: Geometry, pose: np.ndarray, q: np.ndarray) -> str:
    """Human-readable reason a single pose violates a limit (for scalar error messages)."""
    reasons = []
    for name, value, lo, hi in zip(JOINT_NAMES, q, geometry.q_min_m, geometry.q_max_m, strict=True):
        if not lo <= value <= hi:
            reasons.append(f"{name} = {value:.6f} m is outside its stroke [{lo}, {hi}] m")
    L = leg_vectors(geometry, pose)
    pitch = pose[2]
    n_f = np.array([math.sin(pitch), 0.0, math.cos(pitch)])
    u_max = math.degrees(geometry.universal_max_rad)
    s_max = math.degrees(geometry.spherical_max_rad)
    for i in range(3):
        length = float(np.linalg.norm(L[i]))
        u = math.degrees(math.acos(np.clip(L[i, 2] / length, -1.0, 1.0)))
        s = math.degrees(math.acos(np.clip(L[i] @ n_f / length, -1.0, 1.0)))
        if u > u_max:
            reasons.append(f"universal joint of limb {i + 1} at {u:.1f} deg > {u_max:.1f} deg")
        if s > s_max:
            reasons.append(f"spherical joint of limb {i + 1} at {s:.1f} deg > {s_max:.1f} deg")
    d = np.array([pose[0] - geometry.x4_m, 0.0, pose[1]]) / q[3]
    r = math.degrees(math.acos(np.clip(d[2], -1.0, 1.0)))
    cu = math.degrees(math.acos(np.clip(d @ n_f, -1.0, 1.0)))
    if r > u_max:
        reasons.append(f"central R joint at {r:.1f} deg from Z_f > {u_max:.1f} deg")
    if cu > u_max:
        reasons.append(f"central U joint at {cu:.1f} deg > {u_max:.1f} deg")
    return "; ".join(reasons) or "no limit violated"


def unreachable_pose_error(what: str, geometry: Geometry, pose: np.ndarray) -> UnreachableError:
    """The error a scalar call raises for one pose ``(4,)`` outside a limit, saying which."""
    q = actuated_from_pose(geometry, pose)
    status = Status(int(limit_status(geometry, pose, q)))
    return UnreachableError(
        f"{what}: pose {describe_sample(pose, POSE_NAMES)} is not reachable "
        f"({status.name}): {limit_violation_message(geometry, pose, q)}",
        status,
    )
