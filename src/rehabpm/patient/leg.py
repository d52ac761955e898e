"""The leg on the robot: where the patient sits, where the foot is strapped, and the
maps between the platform's pose and the leg's joints (docs/patient.md).

Frames and signs (all in the sagittal plane ``x_f``-``z_f``, the patient behind the
robot facing ``+x_f``):

- A segment's *elevation* is the angle of its direction (hip -> knee, knee ->
  ankle, heel -> toe) above ``+x_f``, positive up.
- hip flexion = thigh elevation - (trunk elevation - pi), the trunk elevation
  being ``pi/2 + trunk_recline_rad`` (0: the thigh along the trunk line);
  knee flexion = thigh elevation - shank elevation (0: straight knee);
  ankle dorsiflexion = foot elevation - shank elevation - pi/2 (0: sole at right
  angles to the shank, positive toes up); knee rotation = rotation of the shank
  about its own axis, ``+z`` of the shank frame.
- Shank frame (:data:`~rehabpm.patient.KNEE_LOAD_FRAME`): ``R_f_shank = Ry(phi)
  Rz(knee_rotation)``, ``phi = knee_flexion - hip_flexion - trunk_recline_rad``;
  origin at the knee joint centre.
- Foot frame (:mod:`rehabpm.patient.model`): ``R_f_foot = R_f_m R_m_s
  Ry(foot_pitch_rad)``, origin at the ankle joint centre, strapped to the plate.

The leg has four joints, the platform four degrees of freedom; they agree
exactly when the yaw is 0. With a yaw the 4-joint leg cannot follow the foot's
orientation exactly unless the shank is along ``z_m``: :func:`leg_angles` takes
``knee_rotation = yaw`` and the ankle from the pitch, and the twin's compliant
strap takes the remainder.

Wrenches are ``(Fx, Fy, Fz, Mx, My, Mz)``, N and N m.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from rehabpm.dynamics.bodies import GRAVITY_M_S2
from rehabpm.kinematics import Status, inverse
from rehabpm.kinematics.rotations import rotate_f_m_one, ry, rz
from rehabpm.patient.model import Patient
from rehabpm.robot import Robot

__all__ = [
    "FOOTPLATE_TOP_M",
    "GRAVITY_M_S2",
    "KNEE_FLEXION_AT_HOME_DEG",
    "THIGH_ELEVATION_AT_HOME_DEG",
    "TRUNK_RECLINE_DEG",
    "FootPlacement",
    "LegUnreachableError",
    "Seat",
    "knee_load",
    "knee_load_one",
    "leg_angles",
    "leg_angles_one",
    "leg_effort_plate_wrench",
    "leg_static_plate_wrench",
    "pose_for",
    "reachable_knee_range",
    "scalar_maps",
]

FOOTPLATE_TOP_M = 0.02
"""Height of the footplate's top (where the sole rests) above the origin of ``{s}``
(assumed: the lab gives the boot's mass and CoM, not its shape)."""
KNEE_FLEXION_AT_HOME_DEG = 50.0
THIGH_ELEVATION_AT_HOME_DEG = -20.0
TRUNK_RECLINE_DEG = 20.0

_HALF_PI = 0.5 * math.pi


class LegUnreachableError(ValueError):
    """The leg cannot put its foot there (ankle farther than thigh + shank, or too close)."""


@dataclass(frozen=True, eq=False)
class Seat:
    """Where the patient sits: the hip joint centre in ``{f}`` and the trunk's inclination.

    Attributes:
        p_f_hip_m: ``(3,)`` hip joint centre in ``{f}`` (``y = 0``: the leg's plane is the
            platform's).
        trunk_recline_rad: trunk line from the vertical, positive leaning back
            (towards ``-x_f``); hip flexion is measured from that line.
    """

    p_f_hip_m: tuple[float, float, float]
    trunk_recline_rad: float = math.radians(TRUNK_RECLINE_DEG)

    def __post_init__(self) -> None:
        p = tuple(float(v) for v in self.p_f_hip_m)
        if len(p) != 3 or not all(math.isfinite(v) for v in p) or p[1] != 0.0:
            raise ValueError(f"Seat.p_f_hip_m: expected 3 finite numbers with y = 0, got {p}")
        if not math.isfinite(self.trunk_recline_rad):
            raise ValueError(f"Seat.trunk_recline_rad: not finite ({self.trunk_recline_rad})")
        object.__setattr__(self, "p_f_hip_m", p)

    @classmethod
    def default_for(
        cls,
        patient: Patient,
        robot: Robot,
        placement: FootPlacement | None = None,
        *,
        knee_flexion_at_home_deg: float = KNEE_FLEXION_AT_HOME_DEG,
        thigh_elevation_at_home_deg: float = THIGH_ELEVATION_AT_HOME_DEG,
        trunk_recline_deg: float = TRUNK_RECLINE_DEG,
    ) -> Seat:
        """The default seat: at the robot's home pose the knee is flexed
        ``knee_flexion_at_home_deg`` with the thigh at ``thigh_elevation_at_home_deg``
        above the horizontal (negative: the knee below the hip), the foot strapped as ``placement``
        (default :meth:`FootPlacement.default_for`). docs/patient.md gives the
        knee range this leaves inside each robot's workspace.
        """
        placement = placement or FootPlacement.default_for(patient, robot)
        a, b = patient.thigh.length_m, patient.shank.length_m
        ankle = _ankle_f(placement, robot, robot.geometry.home_pose)
        alpha_t = math.radians(thigh_elevation_at_home_deg)
        alpha_s = alpha_t - math.radians(knee_flexion_at_home_deg)
        hx = ankle[0] - a * math.cos(alpha_t) - b * math.cos(alpha_s)
        hz = ankle[2] - a * math.sin(alpha_t) - b * math.sin(alpha_s)
        return cls((hx, 0.0, hz), math.radians(trunk_recline_deg))


@dataclass(frozen=True, eq=False)
class FootPlacement:
    """Where the foot is strapped on the footplate.

    Attributes:
        p_s_ankle_m: ``(3,)`` the ankle joint centre in the sensor frame ``{s}``.
        foot_pitch_rad: the foot frame's rotation about ``y_s``: ``R_s_foot =
            Ry(foot_pitch_rad)`` (0: sole flat on the plate, toes towards ``+x_s``).
    """

    p_s_ankle_m: tuple[float, float, float]
    foot_pitch_rad: float = 0.0

    def __post_init__(self) -> None:
        p = tuple(float(v) for v in self.p_s_ankle_m)
        if len(p) != 3 or not all(math.isfinite(v) for v in p):
            raise ValueError(f"FootPlacement.p_s_ankle_m: expected 3 finite numbers, got {p}")
        if not math.isfinite(self.foot_pitch_rad):
            raise ValueError(f"FootPlacement.foot_pitch_rad: not finite ({self.foot_pitch_rad})")
        object.__setattr__(self, "p_s_ankle_m", p)

    @classmethod
    def default_for(cls, patient: Patient, robot: Robot) -> FootPlacement:
        """Sole flat on the plate's top (:data:`FOOTPLATE_TOP_M`), the ankle joint centre
        on the platform's axis ``z_m`` (so a yaw turns the foot about the ankle)."""
        mount_p, R = _mount(robot)
        z_s = FOOTPLATE_TOP_M + patient.ankle_height_m
        # x_s such that the ankle's x in {m} is 0 (R_m_s is a rotation about y).
        x_s = -(mount_p[0] + R[0][2] * z_s) / R[0][0]
        return cls((x_s, 0.0, z_s), 0.0)


# --------------------------------------------------------------------------- #
# The leg's constants, once per (patient, seat, placement, robot)
# --------------------------------------------------------------------------- #


def _mount(robot: Robot) -> tuple[tuple[float, float, float], list[list[float]]]:
    sensor = robot.force_sensor
    if sensor is None:
        raise ValueError(f"robot {robot.name!r} has no [force_sensor]: nothing to strap a foot to")
    R = sensor.mount_rotation.tolist()
    if max(abs(R[0][1]), abs(R[1][0]), abs(R[1][2]), abs(R[2][1])) > 1e-12:
        raise ValueError(
            f"robot {robot.name!r}: force_sensor.mount_rotation_deg must be a rotation about y"
            " only (the leg moves in the sagittal plane)"
        )
    p = sensor.mount_position_m.tolist()
    return (p[0], p[1], p[2]), R


def _ankle_f(placement: FootPlacement, robot: Robot, pose: object) -> tuple[float, float, float]:
    leg = _Leg.of_placement(placement, robot)
    x, z, th, ps = (float(v) for v in np.asarray(pose, dtype=float))
    r = rotate_f_m_one(th, ps, leg.p_m_ankle)
    return x + r[0], r[1], z + r[2]


class _Leg:
    """Plain-float constants and the scalar maps (per-cycle code; numpy overhead avoided)."""

    def __init__(
        self, patient: Patient | None, seat: Seat | None, placement: FootPlacement, robot: Robot
    ) -> None:
        mount_p, R = _mount(robot)
        ps = placement.p_s_ankle_m
        self.p_m_ankle = tuple(
            mount_p[i] + sum(R[i][k] * ps[k] for k in range(3)) for i in range(3)
        )
        # R_m_foot = R_m_s Ry(foot_pitch) = Ry(c).
        self.c = math.atan2(R[0][2], R[0][0]) + placement.foot_pitch_rad
        if patient is None or seat is None:
            return
        self.patient = patient
        self.a = patient.thigh.length_m
        self.b = patient.shank.length_m
        self.hx, _, self.hz = seat.p_f_hip_m
        self.recline = seat.trunk_recline_rad
        sh, ft, th = patient.shank, patient.foot, patient.thigh
        self.m_t, self.c_t = th.mass_kg, th.com_from_proximal_m
        self.m_s, self.c_s, self.I_s = sh.mass_kg, sh.com_from_proximal_m, sh.inertia_kg_m2
        self.m_f, self.I_f = ft.mass_kg, ft.inertia_kg_m2
        self.com_foot = ft.com_m
        cc, sc = math.cos(self.c), math.sin(self.c)
        fx, fy, fz = ft.com_m
        rotated = (cc * fx + sc * fz, fy, -sc * fx + cc * fz)  # Ry(c) com
        self.p_m_footcom = tuple(self.p_m_ankle[i] + rotated[i] for i in range(3))

    @classmethod
    def of_placement(cls, placement: FootPlacement, robot: Robot) -> _Leg:
        return cls(None, None, placement, robot)

    def planar(self, ax: float, az: float) -> tuple[float, float, float]:
        """``(thigh elevation, shank elevation, knee flexion)`` with the ankle at ``(ax, az)``."""
        a, b = self.a, self.b
        dx, dz = ax - self.hx, az - self.hz
        cos_k = (dx * dx + dz * dz - a * a - b * b) / (2.0 * a * b)
        if not -1.0 <= cos_k <= 1.0:
            dist = math.hypot(dx, dz)
            raise LegUnreachableError(
                f"the ankle at ({ax:.4f}, {az:.4f}) m is {dist:.4f} m from the hip; the leg "
                f"reaches {abs(a - b):.4f} to {a + b:.4f} m"
            )
        knee = math.acos(cos_k)
        alpha_t = math.atan2(dz, dx) + math.atan2(b * math.sin(knee), a + b * cos_k)
        return alpha_t, alpha_t - knee, knee

    def angles(self, x: float, z: float, th: float, ps: float) -> tuple[float, float, float, float]:
        r = rotate_f_m_one(th, ps, self.p_m_ankle)
        alpha_t, alpha_s, knee = self.planar(x + r[0], z + r[2])
        hip = alpha_t + _HALF_PI - self.recline
        phi = -(alpha_s + _HALF_PI)
        return hip, knee, ps, phi - th - self.c

    def pose(self, hip: float, knee: float, dorsi: float | None, rot: float, pitch: float):
        alpha_t = hip - _HALF_PI + self.recline
        alpha_s = alpha_t - knee
        ax = self.hx + self.a * math.cos(alpha_t) + self.b * math.cos(alpha_s)
        az = self.hz + self.a * math.sin(alpha_t) + self.b * math.sin(alpha_s)
        phi = -(alpha_s + _HALF_PI)
        th = pitch if dorsi is None else phi - dorsi - self.c
        r = rotate_f_m_one(th, rot, self.p_m_ankle)
        return ax - r[0], az - r[2], th, rot

    def knee_load(self, pose, pose_dot, pose_ddot, wrench) -> tuple[float, ...]:
        """Newton-Euler of shank + foot (see :func:`knee_load`), plain floats."""
        x, z, th, ps = pose
        xd, zd, thd, psd = pose_dot
        xdd, zdd, thdd, psdd = pose_ddot
        fpx, fpy, fpz, mpx, mpy, mpz = wrench
        a, b = self.a, self.b
        cth, sth = math.cos(th), math.sin(th)
        # Platform angular velocity and acceleration in {f} (R_f_m = Ry(th) Rz(ps)).
        wx, wy, wz = psd * sth, thd, psd * cth
        ex = psdd * sth + thd * psd * cth
        ey = thdd
        ez = psdd * cth - thd * psd * sth
        # Ankle: position, velocity, acceleration.
        rx, ry, rz = rotate_f_m_one(th, ps, self.p_m_ankle)
        wr = _cross(wx, wy, wz, rx, ry, rz)
        vax, vaz = xd + wr[0], zd + wr[2]
        er = _cross(ex, ey, ez, rx, ry, rz)
        wwr = _cross(wx, wy, wz, *wr)
        aax, aaz = xdd + er[0] + wwr[0], zdd + er[2] + wwr[2]
        Ax, Ay, Az = x + rx, ry, z + rz
        alpha_t, alpha_s, _ = self.planar(Ax, Az)
        ct, st, cs, ss = math.cos(alpha_t), math.sin(alpha_t), math.cos(alpha_s), math.sin(alpha_s)
        # v_A = a w_t n_t + b w_s n_s with n = (-sin, cos): a 2x2 system (det = -a b sin knee).
        m11, m12, m21, m22 = -a * st, -b * ss, a * ct, b * cs
        det = m11 * m22 - m12 * m21
        if abs(det) < 1e-9:
            raise LegUnreachableError("the knee is straight: its angular rates are undefined")
        w_t = (vax * m22 - m12 * vaz) / det
        w_s = (m11 * vaz - m21 * vax) / det
        qx = aax + a * w_t * w_t * ct + b * w_s * w_s * cs
        qz = aaz + a * w_t * w_t * st + b * w_s * w_s * ss
        wd_t = (qx * m22 - m12 * qz) / det
        wd_s = (m11 * qz - m21 * qx) / det
        # Knee and shank centre of mass (y = 0), their accelerations.
        Kx, Kz = self.hx + a * ct, self.hz + a * st
        akx = a * (-wd_t * st - w_t * w_t * ct)
        akz = a * (wd_t * ct - w_t * w_t * st)
        c_s = self.c_s
        Sx, Sz = Kx + c_s * cs, Kz + c_s * ss
        asx = akx + c_s * (-wd_s * ss - w_s * w_s * cs)
        asz = akz + c_s * (wd_s * cs - w_s * w_s * ss)
        # Foot centre of mass, rigid with the platform.
        fx, fy, fz = rotate_f_m_one(th, ps, self.p_m_footcom)
        wf = _cross(wx, wy, wz, fx, fy, fz)
        ef = _cross(ex, ey, ez, fx, fy, fz)
        wwf = _cross(wx, wy, wz, *wf)
        afx, afy, afz = xdd + ef[0] + wwf[0], ef[1] + wwf[1], zdd + ef[2] + wwf[2]
        Fx, Fy, Fz = x + fx, fy, z + fz
        # Rate of change of each body's angular momentum about its CoM, in {f}.
        phi = -(alpha_s + _HALF_PI)
        hs = _euler(phi, -w_s, -wd_s, ps, psd, psdd, 0.0, self.I_s)
        hf = _euler(th, thd, thdd, ps, psd, psdd, self.c, self.I_f)
        g = GRAVITY_M_S2
        ms, mf = self.m_s, self.m_f
        ps_x, ps_y, ps_z = ms * asx, 0.0, ms * (asz + g)  # m (a - g), g = (0, 0, -9.81)
        pf_x, pf_y, pf_z = mf * afx, mf * afy, mf * (afz + g)
        force = (ps_x + pf_x - fpx, ps_y + pf_y - fpy, ps_z + pf_z - fpz)
        m_s_k = _cross(Sx - Kx, 0.0, Sz - Kz, ps_x, ps_y, ps_z)
        m_f_k = _cross(Fx - Kx, Fy, Fz - Kz, pf_x, pf_y, pf_z)
        m_p_k = _cross(Ax - Kx, Ay, Az - Kz, fpx, fpy, fpz)
        moment = tuple(
            m_s_k[i] + m_f_k[i] + hs[i] + hf[i] - m_p_k[i] - (mpx, mpy, mpz)[i] for i in range(3)
        )
        # Into the shank frame Ry(phi) Rz(ps): R^T v = Rz(-ps) Ry(-phi) v.
        return (*_to_shank(phi, ps, force), *_to_shank(phi, ps, moment))


def _cross(ax, ay, az, bx, by, bz) -> tuple[float, float, float]:
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


def _to_shank(phi: float, ps: float, v) -> tuple[float, float, float]:
    cp, sp = math.cos(phi), math.sin(phi)
    ux, uy, uz = cp * v[0] - sp * v[2], v[1], sp * v[0] + cp * v[2]  # Ry(-phi) v
    cps, sps = math.cos(ps), math.sin(ps)
    return cps * ux + sps * uy, -sps * ux + cps * uy, uz


def _euler(phi, phid, phidd, ps, psd, psdd, c, inertia) -> tuple[float, float, float]:
    """``d/dt (I w)`` in ``{f}`` of a body with ``R_f_b = Ry(phi) Rz(ps) Ry(c)`` (``c`` fixed),
    principal inertia ``inertia`` along the body axes."""
    cps, sps = math.cos(ps), math.sin(ps)
    # In the frame Ry(phi) Rz(ps): w = (phid sps, phid cps, psd), dw/dt likewise.
    w = (phid * sps, phid * cps, psd)
    e = (phidd * sps + phid * psd * cps, phidd * cps - phid * psd * sps, psdd)
    cc, sc = math.cos(c), math.sin(c)

    def to_body(v):  # Ry(-c) v
        return cc * v[0] - sc * v[2], v[1], sc * v[0] + cc * v[2]

    wb, eb = to_body(w), to_body(e)
    ix, iy, iz = inertia
    lw = (ix * wb[0], iy * wb[1], iz * wb[2])
    gyro = _cross(*wb, *lw)
    hb = (ix * eb[0] + gyro[0], iy * eb[1] + gyro[1], iz * eb[2] + gyro[2])
    # Back: Ry(phi) Rz(ps) Ry(c) hb.
    h1 = (cc * hb[0] + sc * hb[2], hb[1], -sc * hb[0] + cc * hb[2])
    return rotate_f_m_one(phi, ps, h1)


@functools.lru_cache(maxsize=32)
def _leg(patient: Patient, seat: Seat, placement: FootPlacement, robot: Robot) -> _Leg:
    # Keyed by identity (the dataclasses compare by identity): built once per leg.
    return _Leg(patient, seat, placement, robot)


def scalar_maps(patient: Patient, seat: Seat, placement: FootPlacement, robot: Robot):
    """``(angles, knee_load)``: the scalar maps of :func:`leg_angles_one` and
    :func:`knee_load_one` bound to this leg once (``angles(x, z, pitch, yaw)``,
    ``knee_load(pose, pose_dot, pose_ddot, wrench_f_on_foot)``): the per-cycle path."""
    core = _leg(patient, seat, placement, robot)
    return core.angles, core.knee_load


# --------------------------------------------------------------------------- #
# Public maps
# --------------------------------------------------------------------------- #


def _poses(pose: object, what: str) -> np.ndarray:
    p = np.asarray(pose, dtype=float)
    if p.shape[-1:] != (4,) or not np.all(np.isfinite(p)):
        raise ValueError(f"{what}: expected finite poses of shape (..., 4), got {p.shape}")
    return p


def leg_angles_one(
    patient: Patient, seat: Seat, placement: FootPlacement, robot: Robot, pose: object
) -> tuple[float, float, float, float]:
    """:func:`leg_angles` of one pose, as plain floats (the fast path: no validation)."""
    x, z, th, ps = pose
    return _leg(patient, seat, placement, robot).angles(x, z, th, ps)


def leg_angles(
    patient: Patient, seat: Seat, placement: FootPlacement, robot: Robot, pose: object
) -> np.ndarray:
    """The leg's joint angles ``(4,)`` (or ``(n, 4)``) with the foot on the plate at ``pose``.

    Order LEG_JOINT_NAMES, rad. Hip and knee from the ankle's position (planar
    two-link, knee bent forwards), the ankle from the platform pitch, the knee
    rotation from the yaw (module docstring).

    Raises:
        LegUnreachableError: the ankle is out of the leg's reach.
    """
    p = _poses(pose, "leg_angles")
    leg = _leg(patient, seat, placement, robot)
    rows = [leg.angles(*row) for row in p.reshape(-1, 4).tolist()]
    return np.array(rows, dtype=float).reshape(p.shape)


def pose_for(
    patient: Patient,
    seat: Seat,
    placement: FootPlacement,
    robot: Robot,
    hip_flexion: float,
    knee_flexion: float,
    ankle_dorsiflexion: float | None = None,
    knee_rotation: float = 0.0,
) -> np.ndarray:
    """The platform pose ``(4,)`` that puts the leg at these angles (rad): the inverse of
    :func:`leg_angles`.

    ``ankle_dorsiflexion=None`` keeps the platform's pitch at the robot's home
    pitch (the ankle follows). The pose is not checked against the robot's
    limits (:func:`rehabpm.kinematics.inverse` does that).
    """
    values = (hip_flexion, knee_flexion, knee_rotation)
    if not all(math.isfinite(v) for v in values) or (
        ankle_dorsiflexion is not None and not math.isfinite(ankle_dorsiflexion)
    ):
        raise ValueError(f"pose_for: angles must be finite, got {values}, {ankle_dorsiflexion}")
    leg = _leg(patient, seat, placement, robot)
    pitch = float(robot.geometry.home_pose[2])
    return np.array(leg.pose(hip_flexion, knee_flexion, ankle_dorsiflexion, knee_rotation, pitch))


def knee_load_one(
    patient: Patient,
    seat: Seat,
    placement: FootPlacement,
    robot: Robot,
    pose,
    pose_dot,
    pose_ddot,
    wrench_f_on_foot,
) -> tuple[float, float, float, float, float, float]:
    """:func:`knee_load` of one sample, plain floats in and out (per cycle, no validation)."""
    return _leg(patient, seat, placement, robot).knee_load(
        pose, pose_dot, pose_ddot, wrench_f_on_foot
    )


def knee_load(
    patient: Patient,
    seat: Seat,
    placement: FootPlacement,
    robot: Robot,
    pose: object,
    pose_dot: object,
    pose_ddot: object,
    wrench_f_on_foot: object,
) -> np.ndarray:
    """The knee load ``(6,)`` (or ``(n, 6)``): the wrench the thigh exerts on the shank
    (shank + foot) at the knee joint centre, in the shank frame (KNEE_LOAD_FRAME).

    Newton-Euler of shank and foot, gravity 9.81 m/s^2 along ``-z_f``: the foot
    moves with the platform (``pose``, ``pose_dot``, ``pose_ddot``, each ``(4,)``
    ``(x, z, pitch, yaw)`` and its derivatives), the shank with the leg's
    kinematics. ``wrench_f_on_foot`` ``(6,)``: the wrench the footplate exerts on
    the foot, in ``{f}``, its moment about the ankle joint centre.
    """
    arrays = [_poses(v, "knee_load") for v in (pose, pose_dot, pose_ddot)]
    w = np.asarray(wrench_f_on_foot, dtype=float)
    if w.shape[-1:] != (6,) or not np.all(np.isfinite(w)):
        raise ValueError(f"knee_load: expected finite wrenches of shape (..., 6), got {w.shape}")
    leg = _leg(patient, seat, placement, robot)
    n = max(a.size // 4 for a in arrays)
    p, v, acc = (np.broadcast_to(a, (n, 4)).tolist() if a.ndim > 1 else [a.tolist()] * n
                 for a in arrays)  # fmt: skip
    ws = np.broadcast_to(w, (n, 6)).tolist() if w.ndim > 1 else [w.tolist()] * n
    out = np.array([leg.knee_load(p[i], v[i], acc[i], ws[i]) for i in range(n)])
    return out[0] if all(a.ndim == 1 for a in arrays) and w.ndim == 1 else out


def leg_static_plate_wrench(
    patient: Patient, seat: Seat, placement: FootPlacement, robot: Robot, pose: object
) -> np.ndarray:
    """The wrench ``(6,)`` the resting, relaxed leg exerts on the footplate at ``pose``.

    Quasi-static: gravity on every segment and the passive joint torques (linear
    stiffness about the rest angles and the end stops; no spasticity at rest, no
    voluntary effort) balanced by the plate. In ``{f}``: force, then the moment
    about ``O_m`` (what :meth:`rehabpm.twin.Twin.set_external_load` takes). The
    planar part is exact; of the out-of-plane part (which the four joints
    cannot tell apart) the smallest wrench is taken.
    """
    leg, x, z, angles = _leg_at(patient, seat, placement, robot, pose, "leg_static_plate_wrench")
    # Passive torques of the relaxed leg at rest (no voluntary effort).
    tau_p = np.zeros(4)
    stops = patient.nonlinear_torques_one(list(angles), [0.0] * 4, 0.0, [0.0] * 4)
    for j, joint in enumerate(patient.joints):
        tau_p[j] = -joint.stiffness_nm_per_rad * (angles[j] - joint.rest_angle_rad) + stops[j]
    if patient.voluntary is not None:  # nonlinear_torques_one included it: take it out
        tau_p[1] += patient.voluntary.torque_nm(0.0)
    return _plate_wrench(leg, x, z, angles, tau_p, gravity=True)


def leg_effort_plate_wrench(
    patient: Patient,
    seat: Seat,
    placement: FootPlacement,
    robot: Robot,
    pose: object,
    knee_extension_nm: float,
) -> np.ndarray:
    """The wrench ``(6,)`` a knee extension torque ``knee_extension_nm`` (N m; negative:
    flexion) adds to the leg's load on the footplate at ``pose``, the other joints relaxed.

    Quasi-static, as :func:`leg_static_plate_wrench` (``{f}``, moment about ``O_m``) with
    only that torque to balance (no gravity, no passive torques): with the hip free, the
    force is along the hip-ankle line, ``|F| = tau / d`` (``d`` the knee's distance from
    that line), so it grows without bound as the knee straightens.
    """
    leg, x, z, angles = _leg_at(patient, seat, placement, robot, pose, "leg_effort_plate_wrench")
    tau = np.zeros(4)
    tau[1] = -float(knee_extension_nm)  # the joint's positive angle is flexion
    return _plate_wrench(leg, x, z, angles, tau, gravity=False)


def _leg_at(patient, seat, placement, robot, pose, what: str):
    p = _poses(pose, what)
    if p.ndim != 1:
        raise ValueError(f"{what}: one pose (4,) at a time")
    leg = _leg(patient, seat, placement, robot)
    x, z, th, ps = p.tolist()
    return leg, x, z, leg.angles(x, z, th, ps)


def _plate_wrench(leg: _Leg, x: float, z: float, angles, tau_joints, *, gravity: bool):
    """The leg's wrench on the plate that balances the joint torques ``tau_joints`` (and
    gravity on the segments if ``gravity``) at the joint ``angles``: ``{f}``, about ``O_m``."""
    hip, knee, rot, dorsi = angles
    # The leg chain's own geometry (module docstring: exact for yaw 0).
    alpha_t = hip - _HALF_PI + leg.recline
    alpha_s = alpha_t - knee
    phi = -(alpha_s + _HALF_PI)
    H = np.array([leg.hx, 0.0, leg.hz])
    u_t = np.array([math.cos(alpha_t), 0.0, math.sin(alpha_t)])
    u_s = np.array([math.cos(alpha_s), 0.0, math.sin(alpha_s)])
    K = H + leg.a * u_t
    A = K + leg.b * u_s
    R_shank = ry(phi) @ rz(rot)
    R_foot = R_shank @ ry(-dorsi)
    coms = {
        "thigh": (H + leg.c_t * u_t, leg.m_t),
        "shank": (K + leg.c_s * u_s, leg.m_s),
        "foot": (A + R_foot @ np.array(leg.com_foot), leg.m_f),
    }
    y = np.array([0.0, 1.0, 0.0])
    joints = (  # axis, point, bodies beyond the joint
        (-y, H, ("thigh", "shank", "foot")),
        (y, K, ("shank", "foot")),
        (R_shank[:, 2], K, ("shank", "foot")),
        (R_shank @ -y, A, ("foot",)),
    )
    gravity_f = np.array([0.0, 0.0, -GRAVITY_M_S2 if gravity else 0.0])
    JT = np.zeros((4, 6))
    rhs = np.zeros(4)
    for j, (axis, point, bodies) in enumerate(joints):
        tau_g = sum(axis @ np.cross(coms[n][0] - point, coms[n][1] * gravity_f) for n in bodies)
        JT[j, :3] = np.cross(axis, A - point)
        JT[j, 3:] = axis
        rhs[j] = -(tau_joints[j] + tau_g)
    on_foot = np.linalg.lstsq(JT, rhs, rcond=None)[0]  # the plate on the foot, about A
    force = -on_foot[:3]
    origin = np.array([x, 0.0, z])
    moment = -on_foot[3:] + np.cross(A - origin, force)
    return np.concatenate([force, moment])


def reachable_knee_range(
    patient: Patient,
    seat: Seat,
    placement: FootPlacement,
    robot: Robot,
    *,
    step_m: float = 0.005,
    within_rom: bool = True,
) -> tuple[float, float]:
    """The knee flexion range (rad) the robot can move this leg through at its home
    pitch and yaw: over a grid of platform positions (``step_m``) every pose the
    robot reaches (:func:`rehabpm.kinematics.inverse`) and the leg reaches, with
    the hip and ankle inside their range of motion if ``within_rom``.

    Raises:
        ValueError: no such pose.
    """
    home = robot.geometry.home_pose
    xs = np.arange(-0.4, 0.4 + 1e-12, step_m)
    zs = np.arange(home[1] - 0.3, home[1] + 0.4 + 1e-12, step_m)
    X, Z = np.meshgrid(xs, zs, indexing="ij")
    poses = np.stack([X, Z, np.full_like(X, home[2]), np.full_like(X, home[3])], axis=-1)
    poses = poses.reshape(-1, 4)
    result = inverse(robot.geometry, poses)
    leg = _leg(patient, seat, placement, robot)
    lo, hi = patient.range_of_motion.min_rad, patient.range_of_motion.max_rad
    knees = []
    for pose, status in zip(poses.tolist(), np.asarray(result.status).tolist(), strict=True):
        if status != Status.OK:
            continue
        try:
            q = leg.angles(*pose)
        except LegUnreachableError:
            continue
        if within_rom and not all(lo[j] <= q[j] <= hi[j] for j in (0, 3)):
            continue
        knees.append(q[1])
    if not knees:
        raise ValueError("reachable_knee_range: no pose of the grid suits both robot and leg")
    return min(knees), max(knees)
