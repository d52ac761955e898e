"""The MuJoCo model (MJCF) of the robot, generated from a :class:`~rehabpm.robot.Robot`.

Nothing here is hand-written XML that could drift from the geometry: every
body frame is the paper's DH frame (tables 1 and 2, :mod:`rehabpm.kinematics.limbs`)
at a zero joint value, so a MuJoCo joint value *is* the DH joint coordinate.

- Each UPS limb is a tree ``base -> cross (q_i1) -> body (q_i2) -> rod (q_i3)``:
  the universal joint as two hinges about ``z_0`` and ``z_1``, then the slide.
  Its spherical joint is a ``connect`` equality between a site at the rod tip
  and a site at ``a_i`` on the platform (a ball joint closing the loop).
- The RPU limb is ``body (q41, hinge parallel to Y_f) -> rod (q42, slide) ->
  cross (q43) -> platform (q44)``; the platform's body frame is ``{m}``.
- Each slide carries the drive's reflected rotor inertia (``armature``), its
  viscous friction (``damping``) and Coulomb friction (``frictionloss``, which
  the twin also uses for a slipping brake), and a ``motor`` actuator whose
  control is the drive force in N.
- A brake is a ``joint`` equality per slide, off in the model; the twin turns
  it on (locks the joint where it is) while the brake holds.

Geoms are for pictures only: no contacts, no mass (``inertiafromgeom=false``).

Interaction (docs/patient.md, docs/twin.md):

- ``ModelOptions.footplate`` (or a patient) adds the ``footplate`` body, welded
  rigidly to the platform at the sensor frame ``{s}`` (a child body without a
  joint), with the boot's mass, a site ``ft_sensor`` at the origin of ``{s}``
  and MuJoCo ``force``/``torque`` sensors on it. Off by default: the paper's
  statics and every existing result stay those of the robot alone.
- A patient adds a fixed ``seat`` body at the hip joint centre, the ``thigh``
  (hip hinge), the ``shank`` (knee flexion and knee rotation hinges, site
  ``knee`` with force/torque sensors) and the ``foot`` (ankle hinge), with the
  patient's segment inertias and passive linear stiffness/damping as MuJoCo
  joint ``stiffness``/``springref``/``damping`` (joint value = leg angle); the
  foot is strapped to the footplate by a compliant ``weld`` (``strap``), listed
  after the brakes so the brakes' constraint rows keep their place.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np

from rehabpm.dynamics.bodies import GRAVITY_M_S2
from rehabpm.kinematics.limbs import R_F_0, R_M_4, RPU_DH, UPS_DH, dh_row_at_zero
from rehabpm.kinematics.rotations import ry
from rehabpm.patient import LEG_JOINT_NAMES
from rehabpm.patient.leg import FootPlacement, Seat
from rehabpm.patient.model import Patient
from rehabpm.robot import BodyInertia, Robot

__all__ = ["ModelOptions", "Names", "build_mjcf"]

N_UPS = 3

CROSS_MASS_KG = 1e-3
"""Mass given to the universal joints' cross pieces (not in the source data)."""
CROSS_INERTIA_KG_M2 = 1e-7


@dataclass(frozen=True)
class ModelOptions:
    """Numerical settings of the generated model.

    Attributes:
        timestep_s: physics step.
        constraint_timeconst_s: ``solref`` time constant of the loop closures and
            the brakes (MuJoCo keeps it at least twice the step).
        constraint_impedance: ``solimp`` impedance; near 1 makes the closures
            near-rigid (the steady error scales with ``1 - impedance``).
        solver_tolerance: Newton solver tolerance.
        solver_iterations: Newton solver iteration limit.
        passive_joint_damping_n_m_s: viscous friction of every passive hinge
            (0: ideal bearings). It changes nothing at rest; a statics check with
            near-massless legs uses it to settle faster.
        footplate: add the footplate and its force/torque sensor (needs the
            robot's ``[force_sensor]``); always there with a patient.
        strap_timeconst_s, strap_dampratio: ``solref`` of the weld that straps the
            foot to the footplate; the static stiffness is about 4.1e5 N/m x (0.01 s / timeconst)^2
            (measured: 1.0e5 N/m for the default, docs/twin.md).
        strap_torquescale: the weld's ``torquescale`` (m per rad): the weight of its
            rotation against its translation; 3 keeps the foot's angle on the plate
            within 0.01 deg at rest where 1 lets it turn 0.5 deg.
    """

    timestep_s: float = 1e-3
    constraint_timeconst_s: float = 2e-3
    constraint_impedance: float = 0.9999
    solver_tolerance: float = 1e-12
    solver_iterations: int = 50
    passive_joint_damping_n_m_s: float = 0.0
    footplate: bool = False
    strap_timeconst_s: float = 0.02
    strap_dampratio: float = 1.0
    strap_torquescale: float = 3.0


class Names:
    """The names the generated model uses; the twin's accessors look them up by these."""

    PLATFORM = "platform"
    SLIDES = ("ups1_q3", "ups2_q3", "ups3_q3", "rpu_q2")
    ACTUATORS = ("drive1", "drive2", "drive3", "drive4")
    BRAKES = ("brake1", "brake2", "brake3", "brake4")
    CLOSURES = ("spherical1", "spherical2", "spherical3")
    FOOTPLATE = "footplate"
    FT_SITE = "ft_sensor"
    FT_FORCE = "ft_force"
    FT_TORQUE = "ft_torque"
    SEAT = "seat"
    THIGH = "thigh"
    SHANK = "shank"
    FOOT = "foot"
    LEG_JOINTS = LEG_JOINT_NAMES
    KNEE_SITE = "knee"
    KNEE_FORCE = "knee_force"
    KNEE_TORQUE = "knee_torque"
    STRAP = "strap"
    STRAP_PLATE_SITE = "strap_plate"
    STRAP_FOOT_SITE = "strap_foot"

    @staticmethod
    def ups_joint(limb: int, j: int) -> str:
        """Joint ``q_{limb}{j}`` of a UPS limb (``limb`` 1..3, ``j`` 1..3)."""
        return f"ups{limb}_q{j}"

    @staticmethod
    def rpu_joint(j: int) -> str:
        """Joint ``q_4{j}`` of the RPU limb (``j`` 1..4)."""
        return f"rpu_q{j}"

    @staticmethod
    def ups_rod(limb: int) -> str:
        return f"ups{limb}_rod"

    @staticmethod
    def ups_tip_site(limb: int) -> str:
        return f"ups{limb}_tip"

    @staticmethod
    def platform_site(limb: int) -> str:
        return f"platform_a{limb}"


# --------------------------------------------------------------------------- #
# Small helpers
# --------------------------------------------------------------------------- #


def _fmt(values: np.ndarray | tuple | list) -> str:
    return " ".join(repr(float(v)) for v in np.ravel(values))


def _quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion ``(w, x, y, z)`` of a rotation matrix."""
    import mujoco

    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=float).ravel())
    return q


def _body(
    parent: ET.Element,
    name: str,
    R: np.ndarray,
    p: np.ndarray,
    *,
    row: tuple | None = None,
    joint: str | None = None,
    inertial: BodyInertia | None = None,
    inertial_R: np.ndarray | None = None,
) -> ET.Element:
    """A body at ``(R, p)`` in its parent, moved by the joint of DH ``row``.

    In DH, joint ``j`` moves about or along ``z_{j-1}`` of the parent frame; in
    the body frame that axis is ``R^T e_z`` through ``-R^T p``.
    """
    body = ET.SubElement(parent, "body", name=name, pos=_fmt(p), quat=_fmt(_quat(R)))
    if inertial is None:
        ET.SubElement(
            body, "inertial", pos="0 0 0", mass=repr(CROSS_MASS_KG),
            diaginertia=_fmt([CROSS_INERTIA_KG_M2] * 3),
        )  # fmt: skip
    else:
        attrs = {
            "pos": _fmt(inertial.com_m if inertial_R is None else inertial_R @ inertial.com_m),
            "mass": repr(inertial.mass_kg),
            "diaginertia": _fmt(inertial.inertia_kg_m2),
        }
        if inertial_R is not None:
            attrs["quat"] = _fmt(_quat(inertial_R))
        ET.SubElement(body, "inertial", **attrs)
    if row is not None and joint is not None:
        axis = R.T @ np.array([0.0, 0.0, 1.0])
        kind = "slide" if row[2] == "q" else "hinge"
        ET.SubElement(body, "joint", name=joint, type=kind, pos=_fmt(-R.T @ p), axis=_fmt(axis))
    return body


def _capsule(body: ET.Element, z0: float, z1: float, radius: float, rgba: str) -> None:
    ET.SubElement(
        body, "geom", type="capsule", fromto=f"0 0 {z0!r} 0 0 {z1!r}", size=repr(radius),
        rgba=rgba, contype="0", conaffinity="0", group="1",
    )  # fmt: skip


# --------------------------------------------------------------------------- #
# The model
# --------------------------------------------------------------------------- #


def build_mjcf(
    robot: Robot,
    options: ModelOptions | None = None,
    *,
    patient: Patient | None = None,
    seat: Seat | None = None,
    placement: FootPlacement | None = None,
) -> str:
    """The MJCF text of ``robot``; MuJoCo's own viewer opens it (``rehabpm twin export``).

    With ``patient``, the leg strapped to the footplate (``seat`` and ``placement``
    default to :meth:`Seat.default_for` and :meth:`FootPlacement.default_for`).

    Raises:
        ValueError: a footplate or a patient asked for a robot without ``[force_sensor]``.
    """
    options = options or ModelOptions()
    with_footplate = options.footplate or patient is not None
    if with_footplate and robot.force_sensor is None:
        raise ValueError(
            f"build_mjcf: robot {robot.name!r} has no [force_sensor]; no footplate or patient"
        )
    if patient is not None:
        placement = placement or FootPlacement.default_for(patient, robot)
        seat = seat or Seat.default_for(patient, robot, placement)
    g = robot.geometry
    inertia = robot.inertia
    drives = robot.drives

    root = ET.Element("mujoco", model=f"rehabpm_{robot.name}")
    ET.SubElement(root, "compiler", angle="radian", inertiafromgeom="false", autolimits="true")
    opt = ET.SubElement(
        root, "option", timestep=repr(options.timestep_s), gravity=f"0 0 {-GRAVITY_M_S2!r}",
        integrator="implicitfast", solver="Newton", tolerance=repr(options.solver_tolerance),
        iterations=str(options.solver_iterations),
    )  # fmt: skip
    ET.SubElement(opt, "flag", contact="disable")
    solref = f"{options.constraint_timeconst_s!r} 1"
    imp = options.constraint_impedance
    solimp = f"{imp!r} {imp!r} 0.001 0.5 2"
    asset = ET.SubElement(root, "asset")
    ET.SubElement(
        asset, "texture", type="skybox", builtin="gradient", rgb1="0.93 0.94 0.96",
        rgb2="0.62 0.66 0.72", width="64", height="64",
    )  # fmt: skip
    visual = ET.SubElement(root, "visual")
    ET.SubElement(visual, "global", offwidth="1280", offheight="960")
    ET.SubElement(visual, "quality", shadowsize="2048")

    world = ET.SubElement(root, "worldbody")
    ET.SubElement(world, "light", pos="0.6 -1.2 2.0", dir="-0.3 0.5 -1", directional="true")
    base_radius_m = 1.2 * float(np.max(np.linalg.norm(g.p_f_A0, axis=1)))
    ET.SubElement(
        world, "geom", name="base_plate", type="cylinder", size=f"{base_radius_m!r} 0.01",
        pos="0 0 -0.02", rgba="0.55 0.57 0.6 1", contype="0", conaffinity="0",
    )  # fmt: skip

    # UPS limbs: base frame {0} at A0_i with R_f_0; DH rows 1..3 in the tree.
    for i in range(N_UPS):
        limb = i + 1
        base = ET.SubElement(
            world, "body", name=f"ups{limb}_base", pos=_fmt(g.p_f_A0[i]), quat=_fmt(_quat(R_F_0))
        )
        R1, p1 = dh_row_at_zero(UPS_DH[0])
        cross = _body(
            base, f"ups{limb}_cross", R1, p1, row=UPS_DH[0], joint=Names.ups_joint(limb, 1)
        )
        R2, p2 = dh_row_at_zero(UPS_DH[1])
        housing = _body(
            cross, f"ups{limb}_body", R2, p2, row=UPS_DH[1], joint=Names.ups_joint(limb, 2),
            inertial=inertia.ups_body[i],
        )  # fmt: skip
        _capsule(housing, 0.0, 0.45, 0.035, "0.2 0.35 0.65 1")
        R3, p3 = dh_row_at_zero(UPS_DH[2])
        rod = _body(
            housing, Names.ups_rod(limb), R3, p3, row=UPS_DH[2], joint=Names.ups_joint(limb, 3),
            inertial=inertia.ups_rod,
        )  # fmt: skip
        _capsule(rod, -0.5, 0.0, 0.015, "0.8 0.8 0.82 1")
        ET.SubElement(rod, "site", name=Names.ups_tip_site(limb), pos="0 0 0", size="0.02")

    # RPU limb: base frame {0} at (x4, 0, 0); rows 1..4, the platform after row 4.
    rpu_base = ET.SubElement(
        world, "body", name="rpu_base", pos=_fmt(g.p_f_R), quat=_fmt(_quat(R_F_0))
    )
    R1, p1 = dh_row_at_zero(RPU_DH[0])
    rpu_body = _body(rpu_base, "rpu_body", R1, p1, row=RPU_DH[0], joint=Names.rpu_joint(1),
                     inertial=inertia.rpu_body)  # fmt: skip
    _capsule(rpu_body, 0.0, 0.40, 0.04, "0.2 0.35 0.65 1")
    R2, p2 = dh_row_at_zero(RPU_DH[1])
    # The rod's data are given with z along the leg, which is z_1 (the slide
    # axis): in the rod's DH frame {2} that frame has orientation R2^T.
    rod = _body(rpu_body, "rpu_rod", R2, p2, row=RPU_DH[1], joint=Names.rpu_joint(2),
                inertial=inertia.rpu_rod, inertial_R=R2.T)  # fmt: skip
    rod_axis = R2.T @ np.array([0.0, 0.0, 1.0])
    ET.SubElement(
        rod, "geom", type="capsule", fromto=f"{_fmt(-0.5 * rod_axis)} 0 0 0", size="0.02",
        rgba="0.8 0.8 0.82 1", contype="0", conaffinity="0", group="1",
    )  # fmt: skip
    R3, p3 = dh_row_at_zero(RPU_DH[2])
    cross = _body(rod, "rpu_cross", R3, p3, row=RPU_DH[2], joint=Names.rpu_joint(3))
    # The platform body frame is {m}: T_4_m = T_m_4^{-1} = Ry(pi) after row 4.
    R4, p4 = dh_row_at_zero(RPU_DH[3])
    platform = _body(
        cross, Names.PLATFORM, R4 @ R_M_4.T, p4, row=RPU_DH[3], joint=Names.rpu_joint(4),
        inertial=inertia.platform,
    )  # fmt: skip
    radius = float(np.max(np.linalg.norm(g.p_m_a, axis=1)))
    ET.SubElement(
        platform, "geom", type="cylinder", size=f"{1.1 * radius!r} 0.012", pos="0 0 0.02",
        rgba="0.85 0.55 0.25 1", contype="0", conaffinity="0", group="1",
    )  # fmt: skip
    ET.SubElement(platform, "site", name="platform_origin", pos="0 0 0", size="0.015")
    for i in range(N_UPS):
        ET.SubElement(
            platform, "site", name=Names.platform_site(i + 1), pos=_fmt(g.p_m_a[i]), size="0.02"
        )

    if with_footplate:
        _footplate(platform, robot)
    if options.passive_joint_damping_n_m_s > 0.0:
        for joint in root.iter("joint"):
            if joint.get("type") == "hinge":
                joint.set("damping", repr(options.passive_joint_damping_n_m_s))

    # Drives on the slides.
    armature = drives.reflected_inertia_kg
    for k, joint_name in enumerate(Names.SLIDES):
        j = root.find(f".//joint[@name='{joint_name}']")
        j.set("armature", repr(float(armature[k])))
        j.set("damping", repr(float(drives.viscous_friction_n_s_per_m[k])))
        j.set("frictionloss", repr(float(drives.total_coulomb_friction_n[k])))
        # Dry friction as stiff as the closures, so a brake slipping at its
        # holding force does not creep once the load is below it.
        j.set("solreffriction", solref)
        j.set("solimpfriction", solimp)
        # The ends of the stroke are mechanical stops (soft joint limits).
        j.set("range", f"{float(g.q_min_m[k])!r} {float(g.q_max_m[k])!r}")

    actuators = ET.SubElement(root, "actuator")
    for name, joint_name in zip(Names.ACTUATORS, Names.SLIDES, strict=True):
        ET.SubElement(actuators, "motor", name=name, joint=joint_name, gear="1")

    equality = ET.SubElement(root, "equality")
    for i, name in enumerate(Names.CLOSURES):
        ET.SubElement(
            equality, "connect", name=name, site1=Names.ups_tip_site(i + 1),
            site2=Names.platform_site(i + 1), solref=solref, solimp=solimp,
        )  # fmt: skip
    for name, joint_name in zip(Names.BRAKES, Names.SLIDES, strict=True):
        ET.SubElement(
            equality, "joint", name=name, joint1=joint_name, polycoef="0 0 0 0 0",
            active="false", solref=solref, solimp=solimp,
        )  # fmt: skip

    if patient is not None:
        _leg(world, patient, seat)
        _strap(platform, placement)
        strap_solref = f"{options.strap_timeconst_s!r} {options.strap_dampratio!r}"
        ET.SubElement(
            equality, "weld", name=Names.STRAP, site1=Names.STRAP_PLATE_SITE,
            site2=Names.STRAP_FOOT_SITE, solref=strap_solref,
            torquescale=repr(options.strap_torquescale),
        )  # fmt: skip
    if with_footplate:
        sensors = ET.SubElement(root, "sensor")
        ET.SubElement(sensors, "force", name=Names.FT_FORCE, site=Names.FT_SITE)
        ET.SubElement(sensors, "torque", name=Names.FT_TORQUE, site=Names.FT_SITE)
        if patient is not None:
            ET.SubElement(sensors, "force", name=Names.KNEE_FORCE, site=Names.KNEE_SITE)
            ET.SubElement(sensors, "torque", name=Names.KNEE_TORQUE, site=Names.KNEE_SITE)

    ET.indent(root)
    header = (
        f"<!-- Generated by rehabpm from the robot description {robot.name!r}; "
        "do not edit: regenerate with `rehabpm twin export`. -->\n"
    )
    return header + ET.tostring(root, encoding="unicode") + "\n"


# --------------------------------------------------------------------------- #
# Footplate and leg
# --------------------------------------------------------------------------- #


def _footplate(platform: ET.Element, robot: Robot) -> None:
    """The boot on the sensor: a body without a joint, its frame ``{s}``."""
    sensor = robot.force_sensor
    plate = ET.SubElement(
        platform, "body", name=Names.FOOTPLATE, pos=_fmt(sensor.mount_position_m),
        quat=_fmt(_quat(sensor.mount_rotation)),
    )  # fmt: skip
    ET.SubElement(
        plate, "inertial", pos=_fmt(sensor.footplate_com_m), mass=repr(sensor.footplate_mass_kg),
        diaginertia=_fmt(sensor.footplate_inertia_kg_m2),
    )  # fmt: skip
    ET.SubElement(
        plate, "geom", type="box", size="0.15 0.06 0.01", pos="0.12 0 0.01",
        rgba="0.3 0.3 0.32 1", contype="0", conaffinity="0", group="1",
    )  # fmt: skip
    ET.SubElement(plate, "site", name=Names.FT_SITE, pos="0 0 0", size="0.012")


def _strap(platform: ET.Element, placement: FootPlacement) -> None:
    plate = platform.find(f"body[@name='{Names.FOOTPLATE}']")
    ET.SubElement(
        plate, "site", name=Names.STRAP_PLATE_SITE, pos=_fmt(placement.p_s_ankle_m),
        quat=_fmt(_quat(ry(placement.foot_pitch_rad))), size="0.01",
    )  # fmt: skip


def _segment_inertial(body: ET.Element, segment) -> None:
    ET.SubElement(
        body, "inertial", pos=_fmt(segment.com_m), mass=repr(segment.mass_kg),
        diaginertia=_fmt(segment.inertia_kg_m2),
    )  # fmt: skip


def _leg(world: ET.Element, patient: Patient, seat: Seat) -> None:
    """Seat (fixed), thigh, shank, foot; at zero joint values the leg is straight along
    the trunk line with the sole at right angles to it, so a joint value is the
    leg angle of LEG_JOINT_NAMES (hip and ankle hinges about ``-y``)."""
    skin = "0.93 0.76 0.65 1"
    seat_body = ET.SubElement(
        world, "body", name=Names.SEAT, pos=_fmt(seat.p_f_hip_m),
        quat=_fmt(_quat(ry(-seat.trunk_recline_rad))),
    )  # fmt: skip
    _capsule(seat_body, 0.05, 0.5, 0.12, "0.5 0.55 0.7 0.5")
    joints = dict(zip(Names.LEG_JOINTS, patient.joints, strict=True))

    def hinge(body: ET.Element, name: str, axis: str) -> None:
        joint = joints[name]
        ET.SubElement(
            body, "joint", name=name, type="hinge", pos="0 0 0", axis=axis,
            stiffness=repr(joint.stiffness_nm_per_rad), springref=repr(joint.rest_angle_rad),
            damping=repr(joint.damping_nm_s_per_rad),
        )  # fmt: skip

    a, b = patient.thigh.length_m, patient.shank.length_m
    thigh = ET.SubElement(seat_body, "body", name=Names.THIGH, pos="0 0 0")
    hinge(thigh, "hip_flexion", "0 -1 0")
    _segment_inertial(thigh, patient.thigh)
    _capsule(thigh, -a, 0.0, 0.07, skin)
    shank = ET.SubElement(thigh, "body", name=Names.SHANK, pos=_fmt([0.0, 0.0, -a]))
    hinge(shank, "knee_flexion", "0 1 0")
    hinge(shank, "knee_rotation", "0 0 1")
    _segment_inertial(shank, patient.shank)
    _capsule(shank, -b, 0.0, 0.05, skin)
    ET.SubElement(shank, "site", name=Names.KNEE_SITE, pos="0 0 0", size="0.02")
    foot = ET.SubElement(shank, "body", name=Names.FOOT, pos=_fmt([0.0, 0.0, -b]))
    hinge(foot, "ankle_dorsiflexion", "0 -1 0")
    _segment_inertial(foot, patient.foot)
    length, heel = patient.foot.length_m, patient.heel_to_ankle_m
    sole = -patient.ankle_height_m
    ET.SubElement(
        foot, "geom", type="capsule", size="0.035",
        fromto=_fmt([-heel, 0.0, 0.5 * sole, length - heel, 0.0, 0.7 * sole]), rgba=skin,
        contype="0", conaffinity="0", group="1",
    )  # fmt: skip
    ET.SubElement(foot, "site", name=Names.STRAP_FOOT_SITE, pos="0 0 0", size="0.01")
