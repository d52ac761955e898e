"""The paper's printed kinematic equations, kept verbatim as a documented reference.

This module transcribes, term by term, the closed-form equations printed in the
paper (``shared/seed/mechatronic-design-4dof-pm.md``):

* eqs. (5), (6), (7): inverse kinematics of UPS limb 1, giving the actuated
  length ``q13`` and the two universal-joint angles ``q12``, ``q11``;
* eqs. (10)-(13): the four scalar closure equations ``Φ1..Φ4`` the paper's
  forward displacement (Newton-Raphson) solves.

They are **not** the model. Use :mod:`rehabpm.kinematics.inverse` for the
mechanism; this module exists so that tests can show exactly where the
printed equations agree with it and where they do not.

Why they are not the model (MECHANISM.md, "Errata in the paper")
-----------------------------------------------------------------
1. The printed equations were derived with ``R_f_m = Rz(ψ) · Ry(θ)``. The RPU
   leg cannot realise that orientation when both ``θ ≠ 0`` and ``ψ ≠ 0``: the
   orientations it allows are ``Ry(θ) · Rz(ψ)`` (pitch about an axis parallel to
   ``Y_f``, then yaw about the platform normal), which is what the model uses.
   The two agree when ``θ = 0`` or ``ψ = 0`` (both of the paper's test
   trajectories). At ``θ = ψ = 20°`` at the home position (0, 0.635 m) the
   printed equations give leg 2 a length 15.75 mm shorter than the mechanism's.
2. Eq. (13) writes ``q43``; the central leg's actuated coordinate is ``q42``.
   :func:`closure_residuals` reads it as ``q42``.
3. "sen" is sine (Spanish notation).

Further errata found by testing (eqs. (6) and (7))
--------------------------------------------------
The true universal-joint angles of limb 1 follow from Table 1's DH parameters
(Paul's convention, eq. (1)) with the limb's DH base frame ``0`` rotated by
``Rx(+π/2)`` from ``{f}`` (``x0 = X_f``, ``y0 = Z_f``, ``z0 = -Y_f``, so the first
U axis is parallel to the central R axis as the paper states). The leg unit
vector in frame 0 is ``(cos q11 sin q12, sin q11 sin q12, cos q12)``, i.e. with
``L = p + R a_1 - A0_1`` in ``{f}``::

    L_x = q13 cos q11 sin q12,   L_z = q13 sin q11 sin q12,   L_y = -q13 cos q12.

With the paper's ``R = Rz(ψ) Ry(θ)``, ``L = (x_m + r - r_m cθ cψ, -r_m cθ sψ,
z_m + r_m sθ)``, and the printed ``a``, ``b`` are ``a = |L|^2 = q13^2`` and
``-b = L_x^2 + L_z^2`` (both correct; eq. (5) is right).

* **Eq. (6) (q12)**: the first argument ``sqrt(-b/a) = sin q12`` is right; the
  second, ``r_m cθ sψ / sqrt(-b)``, is ``cos q12 / sin q12`` (unnormalised): the
  denominator must be ``sqrt(a)``, not ``sqrt(-b)``. Corrected::

      q12 = atan2(sqrt(-b/a), r_m cos(θ) sin(ψ) / sqrt(a))

  The printed form is exact whenever ``ψ = 0`` (both give ``π/2``, e.g. at
  home) and otherwise overstates the deviation of ``q12`` from ``π/2``: it
  gives ``cot q12 = cos q12 / sin^2 q12`` instead of ``cos q12 / sin q12``, an
  error of about ``cos^3(q12) / 2`` rad. Near home the leg stays almost normal to
  ``Y_f`` so the error is small: at ``(x, z, θ, ψ) = (0, 0.635 m, 0, 0.3 rad)``
  printed 1.482269 rad, true 1.482611 rad (3.4e-4 rad); at
  ``(0, 0.40 m, 0, 1.0 rad)`` printed 1.2262 rad, true 1.2432 rad (0.017 rad).
* **Eq. (7) (q11)**: both arguments are wrong. The first prints
  ``z_m + r_m cos(θ)`` where the mechanism has ``z_m + r_m sin(θ)`` (``= L_z``);
  the second repeats eq. (6)'s ``r_m cθ sψ`` (``= -L_y``) where ``L_x = x_m + r -
  r_m cθ cψ`` belongs. Corrected::

      q11 = atan2((z_m + r_m sin(θ)) / sqrt(-b), (x_m + r - r_m cos(θ) cos(ψ)) / sqrt(-b))

  The printed form returns ``π/2`` for every pose with ``ψ = 0`` (and
  ``z_m + r_m cos θ > 0``), so it is
  wrong even at home, (0, 0.635, 0, 0): printed ``π/2 = 1.5708`` rad, true
  ``atan2(0.635, 0.2) = 1.2657`` rad (0.305 rad, 17.5°), because leg 1 leans
  inwards (``r_m < r``). It is right only where ``ψ = 0`` and leg 1 is vertical
  in the ``X_f``-``Z_f`` plane (``x_m = r_m cos θ - r``, ``L_x = 0``). No choice of
  DH base frame makes (6) and (7) both right: (6) needs the first U axis along
  ``Y_f`` (``sqrt(-b)`` pairs ``L_x`` with ``L_z``), while (7)'s second argument
  ``-L_y`` would need it along ``X_f``.

With the model's ``R = Ry(θ) Rz(ψ)`` the same corrected expressions hold with
``L = (x_m + r - r_m cθ cψ, -r_m sψ, z_m + r_m sθ cψ)``.

Conventions
-----------
SI units (m, rad). Pose arrays have shape ``(..., 4)`` and hold
``(x_m, z_m, θ, ψ)`` = (x, z, pitch, yaw) of ``O_m`` in ``{f}`` (``y_m = 0``).
Actuated coordinates have shape ``(..., 4)`` and hold ``(q13, q23, q33, q42)``.
Leading axes broadcast; a single pose may be a plain sequence of 4 numbers.
Geometry: limb 1 base ``(-r, 0, 0)``, platform ``(-r_m, 0, 0)``; limb 2 base
``(r cos β_FD, r sin β_FD, 0)``, platform ``(r_m cos β_MD, r_m sin β_MD, 0)``;
limb 3 base ``(r cos β_FI, -r sin β_FI, 0)``, platform ``(r_m cos β_MI,
-r_m sin β_MI, 0)``; the central R joint at ``O_f`` (``x4 = 0``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    from rehabpm.geometry import Geometry

__all__ = [
    "PaperParameters",
    "closure_residuals",
    "inverse_printed",
    "paper_parameters",
    "ups_inverse_limb1",
]

_POINT_TOL_M = 1e-9
"""Tolerance (m) when checking that a geometry follows the paper's pattern."""


@dataclass(frozen=True)
class PaperParameters:
    """The six geometric parameters of the printed equations (paper, text after eq. (13)).

    Attributes:
        r: base radius of the UPS universal joints, m.
        r_m: platform radius of the UPS spherical joints, m.
        beta_FD: base angle of limb 2 (towards ``+Y_f``), rad.
        beta_FI: base angle of limb 3 (towards ``-Y_f``), rad.
        beta_MD: platform angle of limb 2 (towards ``+Y_m``), rad.
        beta_MI: platform angle of limb 3 (towards ``-Y_m``), rad.
    """

    r: float
    r_m: float
    beta_FD: float
    beta_FI: float
    beta_MD: float
    beta_MI: float

    @property
    def p_f_A0(self) -> np.ndarray:
        """``(3, 3)`` base points of limbs 1-3 in ``{f}``, m (pairing of eqs. (10)-(12))."""
        r, bfd, bfi = self.r, self.beta_FD, self.beta_FI
        return np.array(
            [
                [-r, 0.0, 0.0],
                [r * math.cos(bfd), r * math.sin(bfd), 0.0],
                [r * math.cos(bfi), -r * math.sin(bfi), 0.0],
            ]
        )

    @property
    def p_m_a(self) -> np.ndarray:
        """``(3, 3)`` platform points of limbs 1-3 in ``{m}``, m (pairing of eqs. (10)-(12))."""
        rm, bmd, bmi = self.r_m, self.beta_MD, self.beta_MI
        return np.array(
            [
                [-rm, 0.0, 0.0],
                [rm * math.cos(bmd), rm * math.sin(bmd), 0.0],
                [rm * math.cos(bmi), -rm * math.sin(bmi), 0.0],
            ]
        )


def paper_parameters(geometry: Geometry) -> PaperParameters:
    """Recover ``(r, r_m, β_FD, β_FI, β_MD, β_MI)`` from a per-limb geometry.

    The printed equations (5)-(7) and (10)-(13) assume one base radius ``r``,
    one platform radius ``r_m``, all points in the ``z = 0`` planes of their
    frames, limb 1 on the ``-X`` axes and the central R joint at ``O_f``
    (``x4 = 0``). See the module docstring for the pattern.

    Args:
        geometry: a :class:`rehabpm.geometry.Geometry` (``p_f_A0`` ``(3, 3)`` in
            ``{f}``, ``p_m_a`` ``(3, 3)`` in ``{m}``, ``x4_m``), m.

    Returns:
        The parameters, m and rad; the β angles lie in ``(-π, π]``.

    Raises:
        ValueError: the geometry does not follow the paper's pattern (e.g. the
            UPV lab's configuration 1, whose central joint sits at
            ``x4 = 0.15 m``); the message lists every mismatch.
    """
    base = np.asarray(geometry.p_f_A0, dtype=float)
    platform = np.asarray(geometry.p_m_a, dtype=float)
    x4 = float(geometry.x4_m)
    problems: list[str] = []
    if abs(x4) > _POINT_TOL_M:
        problems.append(
            f"the central R joint is offset by x4 = {x4:g} m; eqs. (4) and (13) assume x4 = 0"
        )
    r = float(-base[0, 0])
    r_m = float(-platform[0, 0])
    if r <= 0.0 or r_m <= 0.0:
        problems.append(
            f"limb 1 must sit on the -X axes (base (-r, 0, 0), platform (-r_m, 0, 0)); "
            f"got base {base[0].tolist()} m, platform {platform[0].tolist()} m"
        )
    params = PaperParameters(
        r=r,
        r_m=r_m,
        beta_FD=math.atan2(base[1, 1], base[1, 0]),
        beta_FI=math.atan2(-base[2, 1], base[2, 0]),
        beta_MD=math.atan2(platform[1, 1], platform[1, 0]),
        beta_MI=math.atan2(-platform[2, 1], platform[2, 0]),
    )
    for label, given, expected in (
        ("base point A0", base, params.p_f_A0),
        ("platform point a", platform, params.p_m_a),
    ):
        for i in range(3):
            if not np.allclose(given[i], expected[i], rtol=0.0, atol=_POINT_TOL_M):
                radius = "r" if label.startswith("base") else "r_m"
                problems.append(
                    f"limb {i + 1} {label}_{i + 1} = {given[i].tolist()} m does not fit the "
                    f"pattern with one {radius} = {r if radius == 'r' else r_m:g} m "
                    f"(expected {np.round(expected[i], 12).tolist()} m)"
                )
    if problems:
        name = getattr(geometry, "name", "geometry")
        raise ValueError(
            f"{name!r} cannot be described by the paper's printed equations "
            "(one r, one r_m, points in the z = 0 planes, limb 1 on -X, x4 = 0): "
            + "; ".join(problems)
        )
    return params


def _unpack_pose(pose: ArrayLike) -> tuple[np.ndarray, ...]:
    pose = np.asarray(pose, dtype=float)
    if pose.ndim == 0 or pose.shape[-1] != 4:
        raise ValueError(f"pose: expected shape (..., 4) = (x_m, z_m, θ, ψ), got {pose.shape}")
    return pose[..., 0], pose[..., 1], pose[..., 2], pose[..., 3]


def ups_inverse_limb1(
    params: PaperParameters, *, pose: ArrayLike
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Limb 1's ``(q13, q12, q11)`` from eqs. (5), (6), (7), verbatim.

    ``a`` and ``b`` are the printed auxiliaries above eq. (5); ``q13 = sqrt(a)``
    (eq. (5)); ``q12 = atan2(sqrt(-b/a), r_m cθ sψ / sqrt(-b))`` (eq. (6));
    ``q11 = atan2((z_m + r_m cθ)/sqrt(-b), r_m cθ sψ / sqrt(-b))`` (eq. (7)).

    Eq. (5) is right for ``R = Rz(ψ)Ry(θ)`` (hence for the mechanism when
    ``θ = 0`` or ``ψ = 0``); eqs. (6) and (7) are misprinted, see the module
    docstring ("Further errata found by testing") for the corrections.

    Args:
        params: the paper's parameters (:func:`paper_parameters`).
        pose: ``(..., 4)`` poses ``(x_m, z_m, θ, ψ)``, m and rad.

    Returns:
        ``(q13, q12, q11)``, each of shape ``(...)``: m, rad, rad.
    """
    x_m, z_m, theta, psi = _unpack_pose(pose)
    r, r_m = params.r, params.r_m
    sen = np.sin
    cos = np.cos
    a = (
        x_m**2
        + z_m**2
        + r**2
        + r_m**2
        + 2 * r * x_m
        + 2 * r_m * z_m * sen(theta)
        - 2 * r_m * x_m * cos(theta) * cos(psi)
        - 2 * r * r_m * cos(theta) * cos(psi)
    )
    b = (
        -(x_m**2)
        - z_m**2
        - r**2
        - r_m**2
        - 2 * r * x_m
        - 2 * r_m * z_m * sen(theta)
        + 2 * r * r_m * cos(theta) * cos(psi)
        + 2 * r_m * x_m * cos(theta) * cos(psi)
        + r_m**2 * cos(theta) ** 2 * sen(psi) ** 2
    )
    q13 = np.sqrt(a)  # eq. (5)
    q12 = np.arctan2(  # eq. (6)
        np.sqrt(-b / a), r_m * cos(theta) * sen(psi) / np.sqrt(-b)
    )
    q11 = np.arctan2(  # eq. (7)
        (z_m + r_m * cos(theta)) / np.sqrt(-b), r_m * cos(theta) * sen(psi) / np.sqrt(-b)
    )
    return q13, q12, q11


def closure_residuals(params: PaperParameters, *, pose: ArrayLike, q: ArrayLike) -> np.ndarray:
    """The printed closure equations ``Φ1..Φ4`` of eqs. (10)-(13), verbatim.

    Eq. (13)'s ``q43`` is read as ``q42`` (erratum 2). Each ``Φ_i`` is ``q_i^2``
    minus the squared length of limb ``i`` for ``R = Rz(ψ)Ry(θ)`` (erratum 1),
    so it vanishes at the mechanism's ``q`` only when ``θ = 0`` or ``ψ = 0``.

    Args:
        params: the paper's parameters (:func:`paper_parameters`).
        pose: ``(..., 4)`` poses ``(x_m, z_m, θ, ψ)``, m and rad.
        q: ``(..., 4)`` actuated coordinates ``(q13, q23, q33, q42)``, m;
            broadcast against ``pose``.

    Returns:
        ``(..., 4)`` residuals ``(Φ1, Φ2, Φ3, Φ4)``, m².
    """
    x_m, z_m, theta, psi = _unpack_pose(pose)
    q = np.asarray(q, dtype=float)
    if q.ndim == 0 or q.shape[-1] != 4:
        raise ValueError(f"q: expected shape (..., 4) = (q13, q23, q33, q42), got {q.shape}")
    q13, q23, q33, q42 = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    r, r_m = params.r, params.r_m
    b_FD, b_FI, b_MD, b_MI = params.beta_FD, params.beta_FI, params.beta_MD, params.beta_MI
    sin, cos = np.sin, np.cos
    sen = sin
    c_FD, s_FD = math.cos(b_FD), math.sin(b_FD)
    c_FI, s_FI = math.cos(b_FI), math.sin(b_FI)
    c_MD, s_MD = math.cos(b_MD), math.sin(b_MD)
    c_MI, s_MI = math.cos(b_MI), math.sin(b_MI)

    # eq. (10)
    phi1 = (
        q13**2
        - r**2
        - 2 * r * x_m
        + 2 * r * r_m * cos(psi) * cos(theta)
        - x_m**2
        + 2 * x_m * r_m * cos(psi) * cos(theta)
        - z_m**2
        - 2 * z_m * r_m * sin(theta)
        - r_m**2
    )
    # eq. (11)
    phi2 = (
        q23**2
        - r**2
        + 2 * r * r_m * s_FD * c_MD * sin(psi) * cos(theta)
        + 2 * r * r_m * s_FD * s_MD * cos(psi)
        + 2 * r * x_m * c_FD
        + 2 * r * r_m * c_FD * c_MD * cos(psi) * cos(theta)
        - 2 * r * r_m * c_FD * s_MD * sin(psi)
        - x_m**2
        - 2 * x_m * r_m * c_MD * cos(psi) * cos(theta)
        + 2 * x_m * r_m * s_MD * sin(psi)
        - r_m**2
        - z_m**2
        + 2 * z_m * r_m * c_MD * sin(theta)
    )
    # eq. (12)
    phi3 = (
        q33**2
        - r**2
        - r_m**2
        + 2 * r * r_m * c_FI * c_MI * cos(psi) * cos(theta)
        + 2 * z_m * r_m * c_MI * sin(theta)
        + 2 * r * x_m * c_FI
        - 2 * x_m * r_m * s_MI * sin(psi)
        - 2 * r * r_m * s_FI * c_MI * sin(psi) * cos(theta)
        - z_m**2
        + 2 * r * r_m * c_FI * s_MI * sen(psi)
        - x_m**2
        - 2 * x_m * r_m * c_MI * cos(psi) * cos(theta)
        + 2 * r * r_m * s_FI * s_MI * cos(psi)
    )
    # eq. (13), q43 read as q42
    phi4 = q42**2 - x_m**2 - z_m**2
    return np.stack(np.broadcast_arrays(phi1, phi2, phi3, phi4), axis=-1)


def inverse_printed(params: PaperParameters, *, pose: ArrayLike) -> np.ndarray:
    """Actuated coordinates that solve the printed eqs. (10)-(13) at ``pose``.

    Each ``Φ_i`` is ``q_i^2 - E_i(pose)``, so ``q_i = sqrt(-Φ_i(pose, q = 0))``
    (the positive root). This is the paper's inverse for ``R = Rz(ψ)Ry(θ)``;
    it equals the mechanism's only when ``θ = 0`` or ``ψ = 0`` (erratum 1).

    Args:
        params: the paper's parameters (:func:`paper_parameters`).
        pose: ``(..., 4)`` poses ``(x_m, z_m, θ, ψ)``, m and rad.

    Returns:
        ``(..., 4)`` actuated coordinates ``(q13, q23, q33, q42)``, m.
    """
    pose = np.asarray(pose, dtype=float)
    zeros = np.zeros((*pose.shape[:-1], 4))
    return np.sqrt(-closure_residuals(params, pose=pose, q=zeros))
