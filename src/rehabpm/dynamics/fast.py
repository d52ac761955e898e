"""The closed-form dynamic model; :class:`DynamicsModel`, one sample per call for the 1 kHz loop.

One derivation serves both forms: :func:`chain_forces` is written in plain
arithmetic, so it runs on Python floats (:class:`DynamicsModel`; on 3- and
4-vectors the per-call cost of numpy exceeds the arithmetic) and on numpy
arrays of samples (the vectorised functions of :mod:`rehabpm.dynamics.model`).
Every robot constant (attachment points, masses, first moments, inertias about
the body frame origins) is computed once, in :class:`ChainConstants`.

Derivation (``docs/dynamics.md`` has it in full). Pose ``(x, z, pitch, yaw)``,
``R_f_m = Ry(pitch) Rz(yaw)`` (MECHANISM.md). Per body, in its own frame's
axes: origin acceleration ``a_O``, angular velocity ``w`` and acceleration
``alpha``, mass ``m``, first moment ``h = m c`` and inertia ``I_O`` about the
frame origin; the wrench of its inertial and gravity forces about ``O`` is

    F = m (a_O - g) + alpha x h + w x (w x h)
    M = I_O alpha + w x (I_O w) + h x (a_O - g)

and its virtual power ``F . v_O + M . w``. The motions, all in closed form:

- platform (and the footplate, one composite body in ``{m}``): ``O_m`` moves
  with ``(x_dot, 0, z_dot)``, ``w_f = pitch_dot Y_f + yaw_dot Z_m``;
- UPS limb ``i``: the lower body (DH frame ``{2}``, origin ``A0_i``, fixed) and
  the rod (``{3}``, origin ``B_i``) share ``R_f_2``, a function of the leg
  vector ``L = p_f_m + R_f_m a_i - A0_i`` alone: the universal joint's angles
  are ``q_i1 = atan2(L_z, L_x)`` about ``z_0 = -Y_f`` and ``q_i2 =
  atan2(hypot(L_x, L_z), -L_y)`` about ``z_1``, so ``w = q_i1' z_0 + q_i2' z_1``
  and ``alpha = q_i1'' z_0 + q_i2'' z_1 + q_i1' q_i2' z_0 x z_1``; the rod's
  origin moves with ``L'``, ``L''``;
- RPU limb: the lower body (``{1}``, origin the R joint) and the rod (``{2}``,
  origin ``O_m``) turn by ``q41 = atan2(x4 - x, z)`` about ``z_0 = -Y_f``.

The generalised force ``Q`` (per pose coordinate) collects the powers; the
actuator forces solve ``J^T f = Q`` (``J = dq/dpose``, eqs. 10-13 re-derived
for ``Ry Rz``), whose last row ``(x - x4, z, 0, 0) / q42`` reduces the solve to
3 x 3 (cofactors).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rehabpm.dynamics.bodies import GRAVITY_M_S2, RigidBody, rigid_bodies
from rehabpm.kinematics import UnreachableError, inverse_one
from rehabpm.robot import Robot

__all__ = ["FLOAT_FUNCTIONS", "NUMPY_FUNCTIONS", "ChainConstants", "DynamicsModel", "chain_forces"]

FLOAT_FUNCTIONS = (math.sqrt, math.cos, math.sin)
"""``(sqrt, cos, sin)`` for :func:`chain_forces` on Python floats."""

NUMPY_FUNCTIONS = (np.sqrt, np.cos, np.sin)
"""``(sqrt, cos, sin)`` for :func:`chain_forces` on numpy arrays of samples."""

SINGULAR_TOLERANCE = 4.0 * float(np.finfo(float).eps)
"""``|det A|`` below this fraction of its Hadamard bound counts as singular (``det J = 0``)."""

_UNIT_ACCELERATIONS = tuple(tuple(float(i == j) for j in range(4)) for i in range(4))


def _about_origin(bodies: list[RigidBody]) -> tuple[float, ...]:
    """``(m, hx, hy, hz, I_O row-major 9)`` of rigidly joined bodies about their frame origin.

    ``h = sum m c`` and ``I_O = sum I_c + m (|c|^2 E - c c^T)`` (parallel axes), body axes.
    """
    mass = sum(b.mass_kg for b in bodies)
    h = sum(b.mass_kg * b.com_b_m for b in bodies)
    inertia = sum(
        b.inertia_b_kg_m2
        + b.mass_kg * (b.com_b_m @ b.com_b_m * np.eye(3) - np.outer(b.com_b_m, b.com_b_m))
        for b in bodies
    )
    return (float(mass), *(float(v) for v in h), *(float(v) for v in np.ravel(inertia)))


@dataclass(frozen=True)
class ChainConstants:
    """The robot's constants for :func:`chain_forces`, as plain floats.

    Attributes:
        ups: per UPS limb ``(a_i in {m}, A0_i in {f}, lower body, rod)``; a body is
            ``(m, h (3), I_O (9))`` about its frame origin in its frame's axes (kg, kg m,
            kg m^2).
        rpu_body, rpu_rod: the RPU limb's bodies in DH frames ``{1}`` and ``{2}``.
        platform: the platform, with the footplate when counted, in ``{m}``.
        x4: the R joint's offset ``x4``, m.
    """

    ups: tuple
    rpu_body: tuple[float, ...]
    rpu_rod: tuple[float, ...]
    platform: tuple[float, ...]
    x4: float

    @classmethod
    def of(cls, robot: Robot, *, footplate: bool = False) -> ChainConstants:
        """The constants of ``robot``'s bodies (:func:`rigid_bodies`) and geometry."""
        geometry = robot.geometry
        by_name = {b.name: b for b in rigid_bodies(robot, footplate=footplate)}
        ups = tuple(
            (
                tuple(float(v) for v in geometry.p_m_a[i]),
                tuple(float(v) for v in geometry.p_f_A0[i]),
                _about_origin([by_name[f"ups{i + 1}_body"]]),
                _about_origin([by_name[f"ups{i + 1}_rod"]]),
            )
            for i in range(3)
        )
        on_platform = [by_name[n] for n in ("platform", "footplate") if n in by_name]
        return cls(
            ups=ups,
            rpu_body=_about_origin([by_name["rpu_body"]]),
            rpu_rod=_about_origin([by_name["rpu_rod"]]),
            platform=_about_origin(on_platform),
            x4=float(geometry.x4_m),
        )


def _wrench(body, wx, wy, wz, ex, ey, ez, ax, ay, az):
    """Inertial-and-gravity wrench ``(F, M)`` about a body's frame origin, body axes.

    ``w`` angular velocity, ``e`` angular acceleration, ``a = a_O - g`` (all body axes);
    ``body`` is ``(m, h, I_O)`` (:class:`ChainConstants`).
    """
    m, hx, hy, hz, i00, i01, i02, i10, i11, i12, i20, i21, i22 = body
    # w x h, then e x h + w x (w x h)
    ux = wy * hz - wz * hy
    uy = wz * hx - wx * hz
    uz = wx * hy - wy * hx
    fx = m * ax + (ey * hz - ez * hy) + (wy * uz - wz * uy)
    fy = m * ay + (ez * hx - ex * hz) + (wz * ux - wx * uz)
    fz = m * az + (ex * hy - ey * hx) + (wx * uy - wy * ux)
    # I w, then I e + w x (I w) + h x a
    jx = i00 * wx + i01 * wy + i02 * wz
    jy = i10 * wx + i11 * wy + i12 * wz
    jz = i20 * wx + i21 * wy + i22 * wz
    mx = i00 * ex + i01 * ey + i02 * ez + (wy * jz - wz * jy) + (hy * az - hz * ay)
    my = i10 * ex + i11 * ey + i12 * ez + (wz * jx - wx * jz) + (hz * ax - hx * az)
    mz = i20 * ex + i21 * ey + i22 * ez + (wx * jy - wy * jx) + (hx * ay - hy * ax)
    return fx, fy, fz, mx, my, mz


def _static_wrench(body, wx, wy, wz, ex, ey, ez, ax, ay, az):
    """:func:`_wrench` at ``w = e = 0`` (the arguments ignored): ``F = m a``, ``M = h x a``."""
    m, hx, hy, hz = body[:4]
    return m * ax, m * ay, m * az, hy * az - hz * ay, hz * ax - hx * az, hx * ay - hy * ax


def chain_forces(
    chain: ChainConstants, x, z, pitch, yaw, rates, accelerations, *,
    joint_rates: bool, g: float, functions=FLOAT_FUNCTIONS,
):  # fmt: skip
    """Actuator forces of the closed chain, on floats or on arrays of samples alike.

    No checks: callers check reachability first and singularity with the returned
    ``det`` and ``scale`` (``|det| <= scale``, Hadamard).

    Args:
        chain: the robot's constants.
        x, z, pitch, yaw: the pose, m and rad (floats, or arrays ``(n,)``).
        rates, accelerations: 4-sequences: the pose's rates (m/s, rad/s) and
            accelerations, or with ``joint_rates`` ``q_dot`` (m/s) and ``q_ddot``
            (m/s^2); ``rates=None`` is at rest (``accelerations`` ignored).
        g: gravity along ``-Z_f``, m/s^2 (0 for the inertial part alone).
        functions: ``(sqrt, cos, sin)``: :data:`FLOAT_FUNCTIONS` or :data:`NUMPY_FUNCTIONS`.

    Returns:
        ``(f, Q, det, scale)``: ``f`` the four forces (N), ``Q`` the generalised force
        per pose coordinate (N, N, N m, N m: ``J^T f = Q``), ``det`` of the reduced 3 x 3
        ``A`` (``det J = det A z / q42`` up to sign) and its Hadamard bound ``scale``.

    Raises:
        ZeroDivisionError: on floats, at an exactly singular pose.
    """
    sqrt, cos, sin = functions
    ct, st = cos(pitch), sin(pitch)
    cp, sp = cos(yaw), sin(yaw)

    # Platform points r_i = R_f_m a_i, legs L_i, and the rows of J = dq/dpose.
    # dL/dpitch = Y_f x r = (r_z, 0, -r_x); dL/dyaw = Z_m x r, Z_m = (st, 0, ct).
    legs = []
    for (ax, ay, az), (bx, by, bz), _, _ in chain.ups:
        u = ax * cp - ay * sp
        v = ax * sp + ay * cp
        rx, ry, rz = ct * u + st * az, v, -st * u + ct * az
        lx, ly, lz = x + rx - bx, ry - by, z + rz - bz
        q = sqrt(lx * lx + ly * ly + lz * lz)
        dyx, dyy, dyz = -ct * ry, ct * rx - st * rz, st * ry  # Z_m x r
        ux, uy, uz = lx / q, ly / q, lz / q
        row = (ux, uz, ux * rz - uz * rx, ux * dyx + uy * dyy + uz * dyz)
        legs.append((rx, ry, rz, lx, ly, lz, q, dyx, dyy, dyz, row))
    dx = x - chain.x4
    q4 = sqrt(dx * dx + z * z)
    k4 = dx / z  # J[3] = (dx, z, 0, 0) / q4: J_4x / J_4z
    # J^T f = Q and J v = b both reduce to A = [J_ix - k4 J_iz, J_ipitch, J_iyaw], i < 3.
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = (
        (r[0] - k4 * r[1], r[2], r[3]) for *_, r in legs
    )
    c00 = a11 * a22 - a12 * a21
    c01 = a12 * a20 - a10 * a22
    c02 = a10 * a21 - a11 * a20
    det = a00 * c00 + a01 * c01 + a02 * c02
    scale = (
        sqrt(a00 * a00 + a01 * a01 + a02 * a02)
        * sqrt(a10 * a10 + a11 * a11 + a12 * a12)
        * sqrt(a20 * a20 + a21 * a21 + a22 * a22)
    )
    # Cofactors of A (inverse = C^T / det).
    c10 = a02 * a21 - a01 * a22
    c11 = a00 * a22 - a02 * a20
    c12 = a01 * a20 - a00 * a21
    c20 = a01 * a12 - a02 * a11
    c21 = a02 * a10 - a00 * a12
    c22 = a00 * a11 - a01 * a10
    jz = [r[1] for *_, r in legs]
    J4z = z / q4

    def solve_j(b0, b1, b2, b3):
        """``v`` with ``J v = b``."""
        t = b3 / J4z
        e0, e1, e2 = b0 - jz[0] * t, b1 - jz[1] * t, b2 - jz[2] * t
        vx = (c00 * e0 + c10 * e1 + c20 * e2) / det
        vp = (c01 * e0 + c11 * e1 + c21 * e2) / det
        vy = (c02 * e0 + c12 * e1 + c22 * e2) / det
        return vx, t - k4 * vx, vp, vy

    # Pose rates and accelerations.
    moving = rates is not None
    wrench = _wrench if moving else _static_wrench  # at rest w = alpha = 0: half the work
    if not moving:
        xd = zd = pd = yd = xdd = zdd = pdd = ydd = 0.0
    elif joint_rates:
        xd, zd, pd, yd = solve_j(*rates)
        # J_dot pose_dot: q_dd with pose_dd = 0 (the velocity product of each length).
        wx, wy, wz = yd * st, pd, yd * ct
        ex, ez = yd * pd * ct, -yd * pd * st
        c = []
        for rx, ry, rz, lx, ly, lz, q, *_ in legs:
            vx = xd + wy * rz - wz * ry
            vy = wz * rx - wx * rz
            vz = zd + wx * ry - wy * rx
            # w x (w x r) + e x r, with e = (ex, 0, ez)
            sx, sy, sz = wy * rz - wz * ry, wz * rx - wx * rz, wx * ry - wy * rx
            ddx = wy * sz - wz * sy - ez * ry
            ddy = wz * sx - wx * sz + ez * rx - ex * rz
            ddz = wx * sy - wy * sx + ex * ry
            qd = (lx * vx + ly * vy + lz * vz) / q
            c.append((lx * ddx + ly * ddy + lz * ddz + vx * vx + vy * vy + vz * vz - qd * qd) / q)
        q4d = (dx * xd + z * zd) / q4
        c.append((xd * xd + zd * zd - q4d * q4d) / q4)
        b = accelerations
        xdd, zdd, pdd, ydd = solve_j(b[0] - c[0], b[1] - c[1], b[2] - c[2], b[3] - c[3])
    else:
        xd, zd, pd, yd = rates
        xdd, zdd, pdd, ydd = accelerations

    # Platform: w_f = pd Y_f + yd Z_m; in {m}: Rz(yaw)^T (0, pd, 0) + (0, 0, yd).
    wmx, wmy, wmz = pd * sp, pd * cp, yd
    emx, emy, emz = pdd * sp + pd * yd * cp, pdd * cp - pd * yd * sp, ydd
    # a_O - g in {m}: R_f_m^T (xdd, 0, zdd + g); rows of R_f_m^T are columns of R_f_m.
    gz = zdd + g
    amx = ct * cp * xdd - st * cp * gz
    amy = -ct * sp * xdd + st * sp * gz
    amz = st * xdd + ct * gz
    fx, fy, fz, mx, my, mz = wrench(chain.platform, wmx, wmy, wmz, emx, emy, emz, amx, amy, amz)
    # Power F_f . (xd, 0, zd) + M . w: Q = (F_f.x, F_f.z, M . Rz^T Y_f, M_z).
    Qx = ct * cp * fx - ct * sp * fy + st * fz
    Qz = -st * cp * fx + st * sp * fy + ct * fz
    Qp = mx * sp + my * cp
    Qy = mz

    # UPS limbs.
    wfx, wfy, wfz = yd * st, pd, yd * ct  # platform w in {f}
    efx, efy, efz = ydd * st + yd * pd * ct, pdd, ydd * ct - yd * pd * st
    for (_, _, body, rod), (rx, ry, rz, lx, ly, lz, q, dyx, dyy, dyz, _) in zip(
        chain.ups, legs, strict=True
    ):
        rho2 = lx * lx + lz * lz
        rho = sqrt(rho2)
        q2 = q * q
        c1, s1, s2, c2 = lx / rho, lz / rho, rho / q, -ly / q
        if moving:
            # L' = p' + w x r, L'' = p'' + e x r + w x (w x r)
            sx, sy, sz = wfy * rz - wfz * ry, wfz * rx - wfx * rz, wfx * ry - wfy * rx
            vx, vy, vz = xd + sx, sy, zd + sz
            ddx = xdd + efy * rz - efz * ry + wfy * sz - wfz * sy
            ddy = efz * rx - efx * rz + wfz * sx - wfx * sz
            ddz = zdd + efx * ry - efy * rx + wfx * sy - wfy * sx
            # Universal joint rates: q1 = atan2(lz, lx), q2 = atan2(rho, -ly).
            d1 = (lx * vz - lz * vx) / rho2
            rho_d = (lx * vx + lz * vz) / rho
            d2 = (ly * -rho_d + rho * vy) / q2
            dd1 = (lx * ddz - lz * ddx) / rho2 - 2.0 * d1 * rho_d / rho
            rho_dd = (vx * vx + vz * vz + lx * ddx + lz * ddz - rho_d * rho_d) / rho
            l_ld = lx * vx + ly * vy + lz * vz
            dd2 = (-ly * rho_dd + rho * ddy) / q2 - 2.0 * d2 * l_ld / q2
            # In {2} axes: z0 = -Y_f -> (-s2, 0, c2), z1 = y2 -> (0, 1, 0),
            # z0 x z1 = -x1 -> -(c2, 0, s2).
            w2x, w2y, w2z = -d1 * s2, d2, d1 * c2
            e2x = -dd1 * s2 - d1 * d2 * c2
            e2y = dd2
            e2z = dd1 * c2 - d1 * d2 * s2
        else:
            ddx = ddy = ddz = w2x = w2y = w2z = e2x = e2y = e2z = 0.0
        # R_f_2 columns.
        x2x, x2y, x2z = c2 * c1, s2, c2 * s1
        y2x, y2z = -s1, c1
        z2x, z2y, z2z = s2 * c1, -c2, s2 * s1
        # The lower body's origin is fixed: a_O - g = (0, 0, g) in {f}.
        b1 = wrench(body, w2x, w2y, w2z, e2x, e2y, e2z, x2z * g, y2z * g, z2z * g)
        # The rod's origin B_i moves with L''.
        gz = ddz + g
        b2 = wrench(
            rod, w2x, w2y, w2z, e2x, e2y, e2z,
            x2x * ddx + x2y * ddy + x2z * gz,
            y2x * ddx + y2z * gz,
            z2x * ddx + z2y * ddy + z2z * gz,
        )  # fmt: skip
        # Power: F_rod . L' + M . (d1 z0 + d2 z1), M the two moments about their origins.
        mx, my, mz = b1[3] + b2[3], b1[4] + b2[4], b1[5] + b2[5]
        m0 = -s2 * mx + c2 * mz  # M . z0
        m1 = my  # M . z1
        fx, fy, fz = b2[0], b2[1], b2[2]
        # F_L = R_f_2 F_rod + m0 d(d1)/dL' + m1 d(d2)/dL'
        k0 = m0 / rho2
        k1 = m1 / q2
        Fx = x2x * fx + y2x * fy + z2x * fz - k0 * lz - k1 * ly * lx / rho
        Fy = x2y * fx + z2y * fz + k1 * rho
        Fz = x2z * fx + y2z * fy + z2z * fz + k0 * lx - k1 * ly * lz / rho
        Qx += Fx
        Qz += Fz
        Qp += Fx * rz - Fz * rx
        Qy += Fx * dyx + Fy * dyy + Fz * dyz

    # RPU limb: q41 = atan2(-dx, z) about z0 = -Y_f.
    q42s = q4 * q4
    d41 = (dx * zd - z * xd) / q42s
    dd41 = (dx * zdd - z * xdd) / q42s - 2.0 * d41 * (z * zd + dx * xd) / q42s
    cq, sq = z / q4, -dx / q4
    # {1}: x1 = (cq, 0, sq), y1 = Y_f, z1 = (-sq, 0, cq); z0 -> (0, -1, 0); fixed origin.
    b1 = wrench(chain.rpu_body, 0.0, -d41, 0.0, 0.0, -dd41, 0.0, sq * g, 0.0, cq * g)
    # {2}: x2 = -x1, y2 = z1, z2 = y1; z0 -> (0, 0, -1); origin O_m, a_O = (xdd, 0, zdd).
    gz = zdd + g
    b2 = wrench(
        chain.rpu_rod, 0.0, 0.0, -d41, 0.0, 0.0, -dd41,
        -cq * xdd - sq * gz, -sq * xdd + cq * gz, 0.0,
    )  # fmt: skip
    moment = -b1[4] - b2[5]  # (M1 + M2) . z0: the power per unit d41
    Qx += -cq * b2[0] - sq * b2[1] - moment * z / q42s
    Qz += -sq * b2[0] + cq * b2[1] + moment * dx / q42s

    # J^T f = Q: A^T f_123 = (Qx - k4 Qz, Qp, Qy), f4 = (Qz - sum J_iz f_i) / J4z.
    e0 = Qx - k4 * Qz
    f1 = (c00 * e0 + c01 * Qp + c02 * Qy) / det
    f2 = (c10 * e0 + c11 * Qp + c12 * Qy) / det
    f3 = (c20 * e0 + c21 * Qp + c22 * Qy) / det
    f4 = (Qz - jz[0] * f1 - jz[1] * f2 - jz[2] * f3) / J4z
    return (f1, f2, f3, f4), (Qx, Qz, Qp, Qy), det, scale


class DynamicsModel:
    """Inverse dynamics of one robot, one sample per call (plain floats in, lists out).

    Constructed once per robot (it precomputes :class:`ChainConstants`); each
    call costs a few tens of microseconds (``docs/dynamics.md``, "Speed").

    Args:
        robot: the robot (geometry and bodies, as :func:`rehabpm.dynamics.rigid_bodies`).
        footplate: count the boot of ``[force_sensor]`` as a body on the platform.

    Poses are ``(x, z, pitch, yaw)`` (m, rad), their rates m/s and rad/s; joint
    rates ``(q13, q23, q33, q42)`` m/s. Forces are N, positive extending, in
    the order ``(q13, q23, q33, q42)``. Inputs are trusted to be four finite
    numbers each (no checks beyond that). An unreachable pose (a stroke or
    joint cone limit, as :func:`rehabpm.kinematics.inverse_one`) or a singular
    one (``det J = 0`` to working precision) raises :class:`ValueError`, and so
    does a result that is not finite: nothing returns NaN.
    """

    def __init__(self, robot: Robot, *, footplate: bool = False) -> None:
        self.robot = robot
        self.footplate = footplate
        self.chain = ChainConstants.of(robot, footplate=footplate)
        self._geometry = robot.geometry

    def gravity(self, pose) -> list[float]:
        """Actuator forces (N) that hold the platform at rest at ``pose`` (= ``gravity_forces``)."""
        return self._forces("gravity", pose, None, None, False, GRAVITY_M_S2)

    def inverse(self, pose, pose_dot, pose_ddot) -> list[float]:
        """Actuator forces (N) for a pose, its rates and accelerations (= ``inverse_dynamics``)."""
        return self._forces("inverse", pose, pose_dot, pose_ddot, False, GRAVITY_M_S2)

    def joint_forces(self, pose, q_dot, q_ddot) -> list[float]:
        """Actuator forces (N) for a pose and the JOINT rates ``q_dot`` (m/s), ``q_ddot`` (m/s^2).

        ``pose_dot = J^-1 q_dot`` and ``pose_ddot = J^-1 (q_ddot - J_dot pose_dot)``
        with ``J = dq/dpose``: what a joint-space computed-torque law calls with the
        measured pose and its desired joint acceleration.
        """
        return self._forces("joint_forces", pose, q_dot, q_ddot, True, GRAVITY_M_S2)

    def joint_mass_matrix(self, pose) -> list[list[float]]:
        """``M_q = J^-T M_x J^-1`` (kg), 4 rows of 4: the mass the drives see.

        Column ``j`` is the force for the unit joint acceleration ``e_j`` at rest
        without gravity (symmetrised: the columns agree to rounding).
        """
        zero = (0.0, 0.0, 0.0, 0.0)
        columns = [
            self._forces("joint_mass_matrix", pose, zero, unit, True, 0.0)
            for unit in _UNIT_ACCELERATIONS
        ]
        return [[0.5 * (columns[j][i] + columns[i][j]) for j in range(4)] for i in range(4)]

    def _forces(self, what, pose, rates, accelerations, joint_rates, g) -> list[float]:
        """:func:`chain_forces` on floats with the checks that keep NaN out; ``what`` names
        the method in the messages."""
        x, z, pitch, yaw = pose = tuple(map(float, pose))  # numpy scalars are slow
        if rates is not None:
            rates, accelerations = tuple(map(float, rates)), tuple(map(float, accelerations))
        try:
            inverse_one(self._geometry, x, z, pitch, yaw)
        except UnreachableError as exc:
            raise ValueError(f"DynamicsModel.{what}: pose is unreachable: {exc}") from None
        except ValueError as exc:  # not finite: inputs are trusted, but never NaN out
            raise ValueError(f"DynamicsModel.{what}: pose is not valid: {exc}") from None
        try:
            f, _, det, scale = chain_forces(
                self.chain, x, z, pitch, yaw, rates, accelerations,
                joint_rates=joint_rates, g=g,
            )  # fmt: skip
        except ZeroDivisionError:
            det = scale = 0.0
        if not abs(det) > SINGULAR_TOLERANCE * scale:  # also catches NaN
            raise ValueError(
                f"DynamicsModel.{what}: pose {pose} is singular (det J = 0 to working precision)"
            )
        f1, f2, f3, f4 = f
        if not math.isfinite(f1 + f2 + f3 + f4):
            raise ValueError(
                f"DynamicsModel.{what}: the forces are not finite at pose {pose} "
                "(non-finite rates?)"
            )
        return [f1, f2, f3, f4]
