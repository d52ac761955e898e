"""A patient's leg as numbers: segments, passive joints, range of motion, spasticity, effort.

One TOML file per patient (``patients/*.toml``, docs/patient.md), validated like
the robot's files. Angles in the file are degrees (what a clinician writes);
every value in memory is SI (rad, N m, N m s/rad). Joint vectors are ordered as
:data:`rehabpm.patient.LEG_JOINT_NAMES` ``(hip_flexion, knee_flexion,
knee_rotation, ankle_dorsiflexion)``.

Segment frames (all with ``y`` along ``Y_f``, the flexion axis; the leg lies in
the ``x_f``-``z_f`` plane):

- thigh: origin at the hip joint centre, ``z`` from the knee towards the hip,
  ``x`` anterior; the knee at ``(0, 0, -length)``.
- shank: origin at the knee joint centre, ``z`` from the ankle towards the knee,
  ``x`` anterior (:data:`~rehabpm.patient.KNEE_LOAD_FRAME`); the ankle at
  ``(0, 0, -length)``.
- foot: origin at the ankle joint centre, ``x`` along the sole towards the toes,
  ``z`` normal to the sole, upwards; the sole at ``z = -ankle_height_m``.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from rehabpm.paths import patient_file
from rehabpm.patient.anthropometry import (
    ANKLE_FORWARD_OF_HEEL_FRACTION,
    ANKLE_HEIGHT_FRACTION,
    DE_LEVA_1996,
)
from rehabpm.schema import Finite, NonNegative, Positive, Positive3, validation_error_text

__all__ = [
    "CODE_PATTERN",
    "JointModel",
    "Patient",
    "PatientFileError",
    "RangeOfMotion",
    "Segment",
    "Spasticity",
    "VoluntaryTorque",
]

N_JOINTS = 4
HIP, KNEE, KNEE_ROTATION, ANKLE = range(N_JOINTS)
JOINT_KEYS = ("hip", "knee", "knee_rotation", "ankle")
"""The ``[joints.*]`` tables, in :data:`~rehabpm.patient.LEG_JOINT_NAMES` order."""

CODE_PATTERN = r"^[A-Z0-9][A-Z0-9-]{2,31}$"
"""A pseudonymised code (``P-0001``): capitals, digits and hyphens, no names."""

DEFAULT_END_STOP_STIFFNESS_NM_PER_RAD = 150.0
DEFAULT_END_STOP_DAMPING_NM_S_PER_RAD = 5.0


class PatientFileError(ValueError):
    """A patient file is invalid; the message names the file, the key and what was expected."""


# --------------------------------------------------------------------------- #
# Values
# --------------------------------------------------------------------------- #


@dataclass(frozen=True, eq=False)
class Segment:
    """One rigid segment of the leg.

    Attributes:
        name: ``thigh``, ``shank`` or ``foot``.
        length_m: between its end points (module docstring), m.
        mass_kg: kg.
        com_from_proximal_m: centre of mass from the proximal end point along the
            segment (for the foot: from the heel, along heel -> toe), m.
        com_m: ``(3,)`` the centre of mass in the segment's frame, m.
        inertia_kg_m2: ``(3,)`` principal moments about the centre of mass along
            the segment frame's ``x``, ``y``, ``z``, kg m^2.
    """

    name: str
    length_m: float
    mass_kg: float
    com_from_proximal_m: float
    com_m: tuple[float, float, float]
    inertia_kg_m2: tuple[float, float, float]


@dataclass(frozen=True)
class JointModel:
    """A joint's passive behaviour: ``tau = -k (q - q_rest) - d q_dot`` inside its range.

    Beyond the range of motion a soft end stop adds ``-k_stop (q - q_limit) -
    d_stop q_dot``, never pulling the joint outwards (it only pushes back).
    """

    stiffness_nm_per_rad: float
    damping_nm_s_per_rad: float
    rest_angle_rad: float
    end_stop_stiffness_nm_per_rad: float
    end_stop_damping_nm_s_per_rad: float


@dataclass(frozen=True, eq=False)
class RangeOfMotion:
    """``min_rad`` and ``max_rad``, ``(4,)`` each, in LEG_JOINT_NAMES order."""

    min_rad: np.ndarray
    max_rad: np.ndarray

    def contains(self, angles: object) -> bool:
        q = np.asarray(angles, dtype=float)
        return bool(np.all(q >= self.min_rad) and np.all(q <= self.max_rad))


@dataclass(frozen=True)
class Spasticity:
    """Velocity-dependent resistance of the knee to the stretch of the quadriceps.

    Above ``velocity_threshold_rad_s`` of knee *flexion* velocity (the
    quadriceps lengthening; the Tardieu scale's velocity-dependent catch), the
    knee gets ``-gain (q_dot - threshold)`` N m: it opposes the flexion, grows
    with the speed above the threshold, and is zero in extension or below the
    threshold (Lance's definition of spasticity). The abrupt catch/release of
    the Tardieu scale is not modelled.
    """

    velocity_threshold_rad_s: float
    gain_nm_s_per_rad: float

    def torque_nm(self, knee_rate_rad_s: float) -> float:
        """The knee flexion torque (negative: resisting flexion) at this flexion rate."""
        excess = knee_rate_rad_s - self.velocity_threshold_rad_s
        return -self.gain_nm_s_per_rad * excess if excess > 0.0 else 0.0


@dataclass(frozen=True, eq=False)
class VoluntaryTorque:
    """The patient's own knee extension effort, piecewise linear in time.

    ``times_s`` strictly increasing, ``torques_nm`` the knee *extension* torque at
    each (positive extends the knee). Before the first time and after the last
    the torque is held at the end value (as ``numpy.interp``).
    """

    times_s: tuple[float, ...]
    torques_nm: tuple[float, ...]

    @property
    def extension_peak_nm(self) -> float:
        """The largest knee extension torque of the profile, N m (0 if it never extends)."""
        return max(0.0, *self.torques_nm)

    @property
    def flexion_peak_nm(self) -> float:
        """The largest knee flexion torque of the profile, N m, positive (0 if it never
        flexes)."""
        return max(0.0, *(-t for t in self.torques_nm))

    def torque_nm(self, t_s: float) -> float:
        """The knee extension torque at ``t_s``, N m (plain float, no numpy: per physics step)."""
        times, torques = self.times_s, self.torques_nm
        if t_s <= times[0]:
            return torques[0]
        if t_s >= times[-1]:
            return torques[-1]
        lo, hi = 0, len(times) - 1
        while hi - lo > 1:  # bisection: profiles may be long
            mid = (lo + hi) // 2
            if times[mid] <= t_s:
                lo = mid
            else:
                hi = mid
        w = (t_s - times[lo]) / (times[hi] - times[lo])
        return torques[lo] + w * (torques[hi] - torques[lo])


@dataclass(frozen=True, eq=False)
class Patient:
    """A patient's leg (docs/patient.md). Load one with :meth:`Patient.load`.

    Attributes:
        code: the pseudonymised code (never a name).
        description: free text (no identifying data).
        body_mass_kg, height_m: the person's.
        sex: ``"female"`` or ``"male"`` (selects the anthropometric table).
        thigh, shank, foot: :class:`Segment`.
        ankle_height_m: ankle joint centre above the sole, m.
        heel_to_ankle_m: heel to the ankle joint centre along the sole, m.
        joints: :class:`JointModel` per joint, in LEG_JOINT_NAMES order.
        range_of_motion: :class:`RangeOfMotion`.
        spasticity: :class:`Spasticity` of the knee, or ``None``.
        voluntary: :class:`VoluntaryTorque` of the knee, or ``None``.
        source: the file it was loaded from.
    """

    code: str
    description: str
    body_mass_kg: float
    height_m: float
    sex: str
    thigh: Segment
    shank: Segment
    foot: Segment
    ankle_height_m: float
    heel_to_ankle_m: float
    joints: tuple[JointModel, JointModel, JointModel, JointModel]
    range_of_motion: RangeOfMotion
    spasticity: Spasticity | None = None
    voluntary: VoluntaryTorque | None = None
    source: Path | None = None

    @property
    def hip(self) -> JointModel:
        return self.joints[HIP]

    @property
    def knee(self) -> JointModel:
        return self.joints[KNEE]

    @property
    def knee_rotation(self) -> JointModel:
        return self.joints[KNEE_ROTATION]

    @property
    def ankle(self) -> JointModel:
        return self.joints[ANKLE]

    @classmethod
    def load(cls, path: str | Path) -> Patient:
        """Load and validate a patient file (``patients/*.toml``, or a bundled name).

        Raises:
            PatientFileError: missing file, invalid TOML, or an invalid value; the
                message names the file, the dotted key and what was expected.
        """
        candidate = Path(path)
        if candidate.suffix != ".toml" and not candidate.exists():
            try:
                candidate = patient_file(str(path))
            except FileNotFoundError as exc:
                raise PatientFileError(str(exc)) from None
        try:
            raw = tomllib.loads(candidate.read_text(encoding="utf-8"))
        except OSError as exc:
            raise PatientFileError(f"{candidate}: cannot read patient file ({exc})") from None
        except tomllib.TOMLDecodeError as exc:
            raise PatientFileError(f"{candidate}: not valid TOML ({exc})") from None
        return cls.from_mapping(raw, candidate)

    @classmethod
    def from_mapping(cls, raw: dict[str, Any], source: str | Path = "<patient>") -> Patient:
        """A patient from the contents of a patient file (see :meth:`load`)."""
        try:
            spec = _PatientSpec.model_validate(raw)
        except ValidationError as exc:
            raise PatientFileError(validation_error_text(source, exc, "patient file")) from None
        return spec.to_value(Path(source))

    # -- passive torques ----------------------------------------------------- #

    def passive_torques(self, angles: object, rates: object, t_s: float = 0.0) -> np.ndarray:
        """Joint torques the leg produces itself, ``(4,)`` (or ``(n, 4)``), N m.

        Sum of the linear passive stiffness and damping about the rest angles,
        the soft end stops beyond the range of motion, the knee's spasticity and
        the voluntary knee extension effort at ``t_s`` (a knee extension torque
        is a negative flexion torque). Signs: positive along each joint's
        positive angle (LEG_JOINT_NAMES).
        """
        q = np.asarray(angles, dtype=float)
        v = np.asarray(rates, dtype=float)
        if q.shape[-1:] != (N_JOINTS,) or v.shape != q.shape:
            raise ValueError(
                f"passive_torques: expected angles and rates of shape (..., 4), got {q.shape}"
                f" and {v.shape}"
            )
        flat_q, flat_v = q.reshape(-1, N_JOINTS), v.reshape(-1, N_JOINTS)
        out = np.empty_like(flat_q)
        row = [0.0] * N_JOINTS
        for i in range(flat_q.shape[0]):
            qi, vi = flat_q[i].tolist(), flat_v[i].tolist()
            self.nonlinear_torques_one(qi, vi, t_s, row)
            for j, joint in enumerate(self.joints):
                out[i, j] = (
                    row[j]
                    - joint.stiffness_nm_per_rad * (qi[j] - joint.rest_angle_rad)
                    - (joint.damping_nm_s_per_rad * vi[j])
                )
        return out.reshape(q.shape)

    def nonlinear_torques_one(
        self, angles: list[float], rates: list[float], t_s: float, out: list[float]
    ) -> list[float]:
        """The parts of :meth:`passive_torques` that are not linear: end stops, spasticity,
        voluntary effort; into ``out`` (4 floats, returned).

        Plain floats (the twin calls it every physics step; its MuJoCo joints carry
        the linear stiffness and damping themselves).
        """
        lo, hi = self._rom_lists
        for j in range(N_JOINTS):
            q, v = angles[j], rates[j]
            joint = self.joints[j]
            tau = 0.0
            if q > hi[j]:
                tau = -joint.end_stop_stiffness_nm_per_rad * (q - hi[j]) - (
                    joint.end_stop_damping_nm_s_per_rad * v
                )
                if tau > 0.0:
                    tau = 0.0  # a stop pushes back, never pulls outwards
            elif q < lo[j]:
                tau = -joint.end_stop_stiffness_nm_per_rad * (q - lo[j]) - (
                    joint.end_stop_damping_nm_s_per_rad * v
                )
                if tau < 0.0:
                    tau = 0.0
            out[j] = tau
        if self.spasticity is not None:
            out[KNEE] += self.spasticity.torque_nm(rates[KNEE])
        if self.voluntary is not None:
            out[KNEE] -= self.voluntary.torque_nm(t_s)
        return out

    @property
    def _rom_lists(self) -> tuple[list[float], list[float]]:
        cached = self.__dict__.get("_rom_cache")
        if cached is None:
            cached = (self.range_of_motion.min_rad.tolist(), self.range_of_motion.max_rad.tolist())
            object.__setattr__(self, "_rom_cache", cached)
        return cached

    def __repr__(self) -> str:
        return f"Patient(code={self.code!r}, source={str(self.source)!r})"


# --------------------------------------------------------------------------- #
# The TOML schema
# --------------------------------------------------------------------------- #


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class _SegmentOverride(_Strict):
    length_m: Positive | None = None
    mass_kg: Positive | None = None
    com_m: Positive | None = None
    inertia_kg_m2: Positive3 | None = None


class _FootOverride(_SegmentOverride):
    ankle_height_m: Positive | None = None
    heel_to_ankle_m: Positive | None = None


class _SegmentsSpec(_Strict):
    thigh: _SegmentOverride = _SegmentOverride()
    shank: _SegmentOverride = _SegmentOverride()
    foot: _FootOverride = _FootOverride()


class _JointSpec(_Strict):
    stiffness_nm_per_rad: NonNegative
    damping_nm_s_per_rad: NonNegative
    rest_angle_deg: Finite
    end_stop_stiffness_nm_per_rad: Positive = DEFAULT_END_STOP_STIFFNESS_NM_PER_RAD
    end_stop_damping_nm_s_per_rad: NonNegative = DEFAULT_END_STOP_DAMPING_NM_S_PER_RAD

    def to_value(self) -> JointModel:
        return JointModel(
            stiffness_nm_per_rad=self.stiffness_nm_per_rad,
            damping_nm_s_per_rad=self.damping_nm_s_per_rad,
            rest_angle_rad=math.radians(self.rest_angle_deg),
            end_stop_stiffness_nm_per_rad=self.end_stop_stiffness_nm_per_rad,
            end_stop_damping_nm_s_per_rad=self.end_stop_damping_nm_s_per_rad,
        )


class _JointsSpec(_Strict):
    hip: _JointSpec
    knee: _JointSpec
    knee_rotation: _JointSpec
    ankle: _JointSpec


_ROM_KEYS = (
    ("hip_flexion_min_deg", "hip_flexion_max_deg"),
    ("knee_flexion_min_deg", "knee_flexion_max_deg"),
    ("knee_rotation_min_deg", "knee_rotation_max_deg"),
    ("ankle_dorsiflexion_min_deg", "ankle_dorsiflexion_max_deg"),
)

Angle = Annotated[float, Field(ge=-180.0, le=180.0, allow_inf_nan=False)]


class _RomSpec(_Strict):
    hip_flexion_min_deg: Angle
    hip_flexion_max_deg: Angle
    knee_flexion_min_deg: Angle
    knee_flexion_max_deg: Angle
    knee_rotation_min_deg: Angle
    knee_rotation_max_deg: Angle
    ankle_dorsiflexion_min_deg: Angle
    ankle_dorsiflexion_max_deg: Angle

    @model_validator(mode="after")
    def _ordered(self) -> _RomSpec:
        for lo, hi in _ROM_KEYS:
            if not getattr(self, lo) < getattr(self, hi):
                raise ValueError(
                    f"{lo} ({getattr(self, lo)}) must be below {hi} ({getattr(self, hi)})"
                )
        return self

    def to_value(self) -> RangeOfMotion:
        lo = np.radians([getattr(self, k) for k, _ in _ROM_KEYS])
        hi = np.radians([getattr(self, k) for _, k in _ROM_KEYS])
        lo.setflags(write=False)
        hi.setflags(write=False)
        return RangeOfMotion(min_rad=lo, max_rad=hi)


class _SpasticitySpec(_Strict):
    velocity_threshold_deg_s: NonNegative
    gain_nm_s_per_rad: Positive


class _VoluntarySpec(_Strict):
    knee_extension_torque_nm: Annotated[
        list[Annotated[list[Finite], Field(min_length=2, max_length=2)]], Field(min_length=1)
    ]

    @field_validator("knee_extension_torque_nm")
    @classmethod
    def _increasing(cls, value: list[list[float]]) -> list[list[float]]:
        times = [t for t, _ in value]
        for k in range(1, len(times)):
            if not times[k] > times[k - 1]:
                raise ValueError(
                    f"times must increase strictly: row {k} has t = {times[k]} s after "
                    f"{times[k - 1]} s"
                )
        return value


class _PatientSpec(_Strict):
    code: str
    description: str = ""
    body_mass_kg: Annotated[float, Field(gt=10.0, le=300.0, allow_inf_nan=False)]
    height_m: Annotated[float, Field(gt=0.5, le=2.5, allow_inf_nan=False)]
    sex: Literal["female", "male"]
    segments: _SegmentsSpec = _SegmentsSpec()
    joints: _JointsSpec
    range_of_motion: _RomSpec
    spasticity: _SpasticitySpec | None = None
    voluntary: _VoluntarySpec | None = None

    @field_validator("code")
    @classmethod
    def _pseudonym(cls, value: str) -> str:
        if not re.fullmatch(CODE_PATTERN, value):
            raise ValueError(
                f"expected a pseudonymised code matching {CODE_PATTERN} (e.g. 'P-0001'), "
                "never a name"
            )
        return value

    def to_value(self, source: Path) -> Patient:
        table = DE_LEVA_1996[self.sex]
        H, M = self.height_m, self.body_mass_kg
        foot_over = self.segments.foot
        foot_length = foot_over.length_m or table["foot"].length * H
        ankle_height = foot_over.ankle_height_m or ANKLE_HEIGHT_FRACTION * H
        heel_to_ankle = foot_over.heel_to_ankle_m or ANKLE_FORWARD_OF_HEEL_FRACTION * foot_length

        def segment(name: str, over: _SegmentOverride) -> Segment:
            row = table[name]
            length = over.length_m or row.length * H
            mass = over.mass_kg or row.mass * M
            com = over.com_m or row.com * length
            sag, trans, lon = (mass * (r * length) ** 2 for r in
                               (row.r_sagittal, row.r_transverse, row.r_longitudinal))  # fmt: skip
            if name == "foot":
                # x along the foot (its long axis), z normal to the sole; the CoM
                # half-way up the ankle height (assumed, docs/patient.md).
                inertia = (lon, sag, trans)
                com_m = (com - heel_to_ankle, 0.0, -0.5 * ankle_height)
            else:
                inertia = (trans, sag, lon)
                com_m = (0.0, 0.0, -com)
            if over.inertia_kg_m2 is not None:
                inertia = tuple(over.inertia_kg_m2)
            return Segment(name, length, mass, com, com_m, inertia)

        voluntary = None
        if self.voluntary is not None:
            rows = self.voluntary.knee_extension_torque_nm
            voluntary = VoluntaryTorque(tuple(r[0] for r in rows), tuple(r[1] for r in rows))
        spasticity = None
        if self.spasticity is not None:
            spasticity = Spasticity(
                math.radians(self.spasticity.velocity_threshold_deg_s),
                self.spasticity.gain_nm_s_per_rad,
            )
        j = self.joints
        return Patient(
            code=self.code,
            description=self.description,
            body_mass_kg=M,
            height_m=H,
            sex=self.sex,
            thigh=segment("thigh", self.segments.thigh),
            shank=segment("shank", self.segments.shank),
            foot=segment("foot", foot_over),
            ankle_height_m=ankle_height,
            heel_to_ankle_m=heel_to_ankle,
            joints=tuple(getattr(j, key).to_value() for key in JOINT_KEYS),
            range_of_motion=self.range_of_motion.to_value(),
            spasticity=spasticity,
            voluntary=voluntary,
            source=source,
        )
