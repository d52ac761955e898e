"""The paper's printed equations against an independent model of the mechanism.

The reference model lives in this file (it does not use ``rehabpm.kinematics``):
``q_i = |p + R a_i - A0_i|`` with ``p = (x, 0, z)``, ``R = Ry(pitch) Rz(yaw)``
(MECHANISM.md) and ``q42 = |(x - x4, z)|``, with the points of
``Geometry.paper()``. The same formulas with ``R = Rz(yaw) Ry(pitch)`` are the
orientation the paper derived its equations with (MECHANISM.md, erratum 1).

Universal-joint angles of limb 1: Table 1's DH rows 1-3 (Paul's convention,
eq. (1)) on a base frame ``Rx(+pi/2)`` from ``{f}`` at ``A0_1``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rehabpm.geometry import Geometry
from rehabpm.kinematics.paper import (
    PaperParameters,
    closure_residuals,
    inverse_printed,
    paper_parameters,
    ups_inverse_limb1,
)

TOL = 1e-12
HOME = np.array([0.0, 0.635, 0.0, 0.0])


# --------------------------------------------------------------------------- #
# Independent reference model
# --------------------------------------------------------------------------- #


def Rx(angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    o, i = np.zeros_like(c), np.ones_like(c)
    return np.stack([i, o, o, o, c, -s, o, s, c], axis=-1).reshape(*np.shape(c), 3, 3)


def Ry(angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    o, i = np.zeros_like(c), np.ones_like(c)
    return np.stack([c, o, s, o, i, o, -s, o, c], axis=-1).reshape(*np.shape(c), 3, 3)


def Rz(angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    o, i = np.zeros_like(c), np.ones_like(c)
    return np.stack([c, -s, o, s, c, o, o, o, i], axis=-1).reshape(*np.shape(c), 3, 3)


def rotation(pose: np.ndarray, order: str) -> np.ndarray:
    """``Ry(pitch) Rz(yaw)`` for ``order="mechanism"``, ``Rz(yaw) Ry(pitch)`` for ``"paper"``."""
    pose = np.asarray(pose, dtype=float)
    pitch, yaw = pose[..., 2], pose[..., 3]
    if order == "mechanism":
        return Ry(pitch) @ Rz(yaw)
    if order == "paper":
        return Rz(yaw) @ Ry(pitch)
    raise ValueError(order)


def leg_vectors(geometry: Geometry, pose: np.ndarray, order: str = "mechanism") -> np.ndarray:
    """``(..., 3, 3)``: row ``i`` is ``L_i = p + R a_i - A0_i`` in ``{f}``, m."""
    pose = np.asarray(pose, dtype=float)
    p = np.stack([pose[..., 0], np.zeros_like(pose[..., 0]), pose[..., 1]], axis=-1)
    R = rotation(pose, order)
    Ra = np.einsum("...jk,ik->...ij", R, geometry.p_m_a)
    return p[..., None, :] + Ra - geometry.p_f_A0


def model_q(geometry: Geometry, pose: np.ndarray, order: str = "mechanism") -> np.ndarray:
    """``(..., 4)`` actuated coordinates ``(q13, q23, q33, q42)``, m."""
    pose = np.asarray(pose, dtype=float)
    ups = np.linalg.norm(leg_vectors(geometry, pose, order), axis=-1)
    q42 = np.hypot(pose[..., 0] - geometry.x4_m, pose[..., 1])
    return np.concatenate([ups, q42[..., None]], axis=-1)


def true_limb1_angles(leg: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(q13, q12, q11)`` of limb 1 from its leg vector ``L`` in ``{f}`` (q12 in (0, pi)).

    Inverts ``L_x = q13 cos q11 sin q12``, ``L_z = q13 sin q11 sin q12``,
    ``L_y = -q13 cos q12`` (checked against the DH chain below).
    """
    lx, ly, lz = leg[..., 0], leg[..., 1], leg[..., 2]
    return np.linalg.norm(leg, axis=-1), np.arctan2(np.hypot(lx, lz), -ly), np.arctan2(lz, lx)


def dh(alpha: float, a: float, d: float, theta: float) -> np.ndarray:
    """Eq. (1) of the paper (Paul's convention), 4x4."""
    ca, sa, ct, st = math.cos(alpha), math.sin(alpha), math.cos(theta), math.sin(theta)
    return np.array(
        [
            [ct, -ca * st, sa * st, a * ct],
            [st, ca * ct, -sa * ct, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def paper_limb1_corrected(
    params: PaperParameters, pose: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Corrected eqs. (5)-(7) for ``R = Rz(psi) Ry(theta)`` (paper.py docstring)."""
    x, z, th, ps = (np.asarray(pose, dtype=float)[..., k] for k in range(4))
    r, rm = params.r, params.r_m
    a = (
        x**2 + z**2 + r**2 + rm**2 + 2 * r * x + 2 * rm * z * np.sin(th)
        - 2 * rm * x * np.cos(th) * np.cos(ps) - 2 * r * rm * np.cos(th) * np.cos(ps)
    )  # fmt: skip
    b = -a + rm**2 * np.cos(th) ** 2 * np.sin(ps) ** 2
    q13 = np.sqrt(a)
    q12 = np.arctan2(np.sqrt(-b / a), rm * np.cos(th) * np.sin(ps) / np.sqrt(a))
    q11 = np.arctan2(
        (z + rm * np.sin(th)) / np.sqrt(-b), (x + r - rm * np.cos(th) * np.cos(ps)) / np.sqrt(-b)
    )
    return q13, q12, q11


# --------------------------------------------------------------------------- #
# Fixtures
# --------------------------------------------------------------------------- #


@pytest.fixture(scope="module")
def geometry() -> Geometry:
    return Geometry.paper()


@pytest.fixture(scope="module")
def params(geometry: Geometry) -> PaperParameters:
    return paper_parameters(geometry)


def random_poses(n: int, seed: int, angle: float = 0.15) -> np.ndarray:
    """``(n, 4)`` poses near home: x in [-0.05, 0.05], z in [0.62, 0.75], angles in +-angle."""
    rng = np.random.default_rng(seed)
    return np.column_stack(
        [
            rng.uniform(-0.05, 0.05, n),
            rng.uniform(0.62, 0.75, n),
            rng.uniform(-angle, angle, n),
            rng.uniform(-angle, angle, n),
        ]
    )


@pytest.fixture(scope="module")
def one_angle_zero() -> np.ndarray:
    """200 poses near home, the first half with pitch = 0, the second with yaw = 0."""
    poses = random_poses(200, seed=20240611)
    poses[:100, 2] = 0.0
    poses[100:, 3] = 0.0
    return poses


# --------------------------------------------------------------------------- #
# paper_parameters
# --------------------------------------------------------------------------- #


def test_paper_parameters_of_the_paper_geometry(
    geometry: Geometry, params: PaperParameters
) -> None:
    expected = (0.40, 0.20, math.radians(50), math.radians(40), math.radians(40), math.radians(30))
    got = (params.r, params.r_m, params.beta_FD, params.beta_FI, params.beta_MD, params.beta_MI)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(params.p_f_A0, geometry.p_f_A0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(params.p_m_a, geometry.p_m_a, rtol=0, atol=1e-12)


def test_paper_parameters_rejects_lab_config1() -> None:
    with pytest.raises(ValueError, match=r"x4 = 0\.15 m"):
        paper_parameters(Geometry.upv_lab_config1())


def test_paper_parameters_rejects_one_radius_per_limb(geometry: Geometry) -> None:
    platform = geometry.p_m_a.copy()
    platform[1] *= 1.25  # limb 2 platform radius 0.25 m, the others 0.20 m
    odd = Geometry(
        p_f_A0=geometry.p_f_A0,
        p_m_a=platform,
        x4_m=0.0,
        q_min_m=geometry.q_min_m,
        q_max_m=geometry.q_max_m,
        universal_max_rad=geometry.universal_max_rad,
        spherical_max_rad=geometry.spherical_max_rad,
        home_pose=geometry.home_pose,
        name="odd",
    )
    with pytest.raises(ValueError, match=r"limb 2 platform point a_2 .* one r_m = 0\.2 m"):
        paper_parameters(odd)


# --------------------------------------------------------------------------- #
# Eqs. (10)-(13) and the inverse built from them
# --------------------------------------------------------------------------- #


def test_home_values(geometry: Geometry, params: PaperParameters) -> None:
    # MECHANISM.md: q ~ (0.6658, 0.6676, 0.6676, 0.635) m at home.
    np.testing.assert_allclose(model_q(geometry, HOME), [0.6658, 0.6676, 0.6676, 0.635], atol=5e-5)
    np.testing.assert_allclose(
        inverse_printed(params, pose=HOME), model_q(geometry, HOME), atol=TOL
    )


def test_printed_residuals_vanish_when_one_angle_is_zero(
    geometry: Geometry, params: PaperParameters, one_angle_zero: np.ndarray
) -> None:
    q = model_q(geometry, one_angle_zero)
    residuals = closure_residuals(params, pose=one_angle_zero, q=q)
    assert residuals.shape == (200, 4)
    assert np.max(np.abs(residuals)) <= TOL


def test_printed_residuals_do_not_vanish_when_both_angles_are_nonzero(
    geometry: Geometry, params: PaperParameters
) -> None:
    pose = np.array([0.0, 0.70, 0.3, 0.3])
    residuals = closure_residuals(params, pose=pose, q=model_q(geometry, pose))
    assert np.max(np.abs(residuals[:3])) > 1e-3  # m^2
    assert abs(residuals[3]) <= TOL  # eq. (13) does not depend on the orientation


def test_inverse_printed_equals_mechanism_when_one_angle_is_zero(
    geometry: Geometry, params: PaperParameters, one_angle_zero: np.ndarray
) -> None:
    q_printed = inverse_printed(params, pose=one_angle_zero)
    assert q_printed.shape == (200, 4)
    assert np.max(np.abs(q_printed - model_q(geometry, one_angle_zero))) <= TOL


def test_inverse_printed_differs_from_mechanism_when_both_angles_are_nonzero(
    geometry: Geometry, params: PaperParameters
) -> None:
    pose = np.array([0.0, 0.70, 0.3, 0.3])
    error = np.abs(inverse_printed(params, pose=pose) - model_q(geometry, pose))
    assert error.max() > 1e-3  # m
    assert error[3] <= TOL


def test_printed_equations_misplace_leg2_by_about_16mm_at_20deg(
    geometry: Geometry, params: PaperParameters
) -> None:
    # MECHANISM.md, erratum 1: "at pitch = yaw = 20 deg the printed equations
    # misplace leg 2 by about 16 mm" (at the home position).
    pose = np.array([HOME[0], HOME[1], math.radians(20), math.radians(20)])
    error = inverse_printed(params, pose=pose) - model_q(geometry, pose)
    print(f"leg 2 error at pitch = yaw = 20 deg: {error[1] * 1e3:+.2f} mm")
    assert 0.012 <= abs(error[1]) <= 0.020


def test_printed_equations_are_exact_for_rz_ry(geometry: Geometry, params: PaperParameters) -> None:
    # The diagnosis of erratum 1: the printed equations are the closure of
    # R = Rz(yaw) Ry(pitch), at any pose (here angles up to +-0.6 rad).
    poses = random_poses(300, seed=7, angle=0.6)
    q_rz_ry = model_q(geometry, poses, order="paper")
    assert np.max(np.abs(closure_residuals(params, pose=poses, q=q_rz_ry))) <= TOL
    assert np.max(np.abs(inverse_printed(params, pose=poses) - q_rz_ry)) <= TOL
    q13, _, _ = ups_inverse_limb1(params, pose=poses)
    assert np.max(np.abs(q13 - q_rz_ry[:, 0])) <= TOL


def test_shapes_broadcast_and_scalar_pose(params: PaperParameters) -> None:
    poses = random_poses(12, seed=3).reshape(3, 4, 4)
    assert inverse_printed(params, pose=poses).shape == (3, 4, 4)
    assert closure_residuals(params, pose=poses, q=np.ones(4)).shape == (3, 4, 4)
    q13, q12, q11 = ups_inverse_limb1(params, pose=poses)
    assert q13.shape == q12.shape == q11.shape == (3, 4)
    single = ups_inverse_limb1(params, pose=[0.0, 0.635, 0.0, 0.0])
    assert all(np.ndim(v) == 0 for v in single)
    with pytest.raises(ValueError, match=r"\(\.\.\., 4\)"):
        inverse_printed(params, pose=[0.0, 0.635, 0.0])


# --------------------------------------------------------------------------- #
# Eqs. (5)-(7): limb 1
# --------------------------------------------------------------------------- #


def test_dh_chain_reproduces_limb1_with_the_true_angles(geometry: Geometry) -> None:
    # Fix what "true angles" means: with Table 1 rows 1-3 and the base frame
    # Rx(+pi/2) from {f} at A0_1, the angles from true_limb1_angles put the end
    # of the prismatic joint on the platform point p + R a_1.
    base = np.eye(4)
    base[:3, :3] = Rx(np.array(math.pi / 2))
    base[:3, 3] = geometry.p_f_A0[0]
    for pose in random_poses(20, seed=11, angle=0.3):
        leg = leg_vectors(geometry, pose)[0]
        q13, q12, q11 = (float(v) for v in true_limb1_angles(leg))
        chain = base @ dh(-math.pi / 2, 0, 0, q11) @ dh(math.pi / 2, 0, 0, q12) @ dh(0, 0, q13, 0)
        np.testing.assert_allclose(chain[:3, 3], geometry.p_f_A0[0] + leg, rtol=0, atol=TOL)


def test_true_limb1_angles_at_home(geometry: Geometry) -> None:
    # q12 = pi/2 (leg in the X_f-Z_f plane); q11 is NOT pi/2: leg 1 leans inwards
    # because r_m < r, so q11 = atan2(z, r - r_m) = atan2(0.635, 0.2).
    _, q12, q11 = true_limb1_angles(leg_vectors(geometry, HOME)[0])
    assert abs(q12 - math.pi / 2) <= TOL
    assert abs(q11 - math.atan2(0.635, 0.2)) <= TOL
    assert abs(q11 - 1.26567) < 1e-5


def test_eq5_q13_equals_mechanism_when_one_angle_is_zero(
    geometry: Geometry, params: PaperParameters, one_angle_zero: np.ndarray
) -> None:
    q13, _, _ = ups_inverse_limb1(params, pose=one_angle_zero)
    assert np.max(np.abs(q13 - model_q(geometry, one_angle_zero)[:, 0])) <= TOL


def test_eq6_agrees_with_true_q12_when_yaw_is_zero(
    geometry: Geometry, params: PaperParameters, one_angle_zero: np.ndarray
) -> None:
    poses = one_angle_zero[100:]  # yaw = 0, pitch random
    _, q12, _ = ups_inverse_limb1(params, pose=poses)
    _, q12_true, _ = true_limb1_angles(leg_vectors(geometry, poses)[:, 0])
    assert np.max(np.abs(q12 - q12_true)) <= TOL
    assert np.max(np.abs(q12 - math.pi / 2)) <= TOL


def test_eq6_as_printed_is_wrong_when_yaw_is_nonzero(
    geometry: Geometry, params: PaperParameters
) -> None:
    # pitch = 0, so the paper's R and the mechanism's agree: only eq. (6) is at fault.
    for pose, printed, true in (
        ((0.0, 0.635, 0.0, 0.3), 1.482269, 1.482611),
        ((0.0, 0.40, 0.0, 1.0), 1.226183, 1.243195),
    ):
        _, q12, _ = ups_inverse_limb1(params, pose=pose)
        _, q12_true, _ = true_limb1_angles(leg_vectors(geometry, np.array(pose))[0])
        print(f"eq. (6) at {pose}: printed {q12:.6f} rad, true {q12_true:.6f} rad")
        assert abs(q12 - printed) < 1e-6
        assert abs(q12_true - true) < 1e-6
        # The printed second argument is cos(q12)/sin(q12): error ~ cos^3(q12)/2.
        assert abs(q12 - q12_true) > 3e-4
        assert abs(abs(q12 - q12_true) - math.cos(q12_true) ** 3 / 2) < 0.1 * abs(q12 - q12_true)


def test_eq7_as_printed_is_wrong_at_home(geometry: Geometry, params: PaperParameters) -> None:
    _, _, q11 = ups_inverse_limb1(params, pose=HOME)
    _, _, q11_true = true_limb1_angles(leg_vectors(geometry, HOME)[0])
    print(f"eq. (7) at home: printed {q11:.6f} rad, true {q11_true:.6f} rad")
    assert abs(q11 - math.pi / 2) <= TOL
    assert abs(q11 - q11_true) > 0.3  # 0.305 rad = 17.5 deg


def test_eq7_as_printed_is_wrong_across_the_workspace(
    geometry: Geometry, params: PaperParameters, one_angle_zero: np.ndarray
) -> None:
    _, _, q11 = ups_inverse_limb1(params, pose=one_angle_zero)
    _, _, q11_true = true_limb1_angles(leg_vectors(geometry, one_angle_zero)[:, 0])
    assert np.min(np.abs(q11 - q11_true)) > 0.15


def test_eq7_agrees_only_where_leg1_is_vertical_in_the_sagittal_plane(
    geometry: Geometry, params: PaperParameters
) -> None:
    # yaw = 0 and x = r_m cos(pitch) - r make L_x = 0, so the true q11 = pi/2,
    # which is what the printed eq. (7) returns for every yaw = 0 pose.
    for pitch in (-0.2, 0.0, 0.1, 0.3):
        pose = np.array([params.r_m * math.cos(pitch) - params.r, 0.65, pitch, 0.0])
        _, _, q11 = ups_inverse_limb1(params, pose=pose)
        _, _, q11_true = true_limb1_angles(leg_vectors(geometry, pose)[0])
        assert abs(q11 - q11_true) <= TOL
        assert abs(q11_true - math.pi / 2) <= TOL


def test_corrected_eqs_5_to_7_equal_the_true_angles(
    geometry: Geometry, params: PaperParameters, one_angle_zero: np.ndarray
) -> None:
    # For the mechanism where the paper's orientation is realisable ...
    corrected = np.stack(paper_limb1_corrected(params, one_angle_zero), axis=-1)
    true = np.stack(true_limb1_angles(leg_vectors(geometry, one_angle_zero)[:, 0]), axis=-1)
    assert np.max(np.abs(corrected - true)) <= TOL
    # ... and for R = Rz(yaw) Ry(pitch), the orientation they were derived for, everywhere.
    poses = random_poses(300, seed=5, angle=0.6)
    corrected = np.stack(paper_limb1_corrected(params, poses), axis=-1)
    true = np.stack(true_limb1_angles(leg_vectors(geometry, poses, "paper")[:, 0]), axis=-1)
    assert np.max(np.abs(corrected - true)) <= TOL
    # The printed eq. (5) is the corrected one; (6) and (7) are not.
    printed = np.stack(ups_inverse_limb1(params, pose=poses), axis=-1)
    assert np.max(np.abs(printed[:, 0] - true[:, 0])) <= TOL
    assert np.max(np.abs(printed[:, 1] - true[:, 1])) > 1e-4
    assert np.max(np.abs(printed[:, 2] - true[:, 2])) > 0.1
