"""Geometry of the 3UPS+RPU manipulator: limb attachment points, joint limits, home pose.

Frames (MECHANISM.md): ``{f}`` is fixed to the base, ``{m}`` to the platform.
Points carry their frame in their name: ``p_f_A0`` is a base point in ``{f}``,
``p_m_a`` a platform point in ``{m}``. Units are SI (m, rad).

A geometry is described per limb (any base point, any platform point, the
central joint offset ``x4``), so that both the paper's symmetric-looking
layout and the UPV lab's configurations fit. The values themselves live in
``robots/*.toml``; :meth:`Geometry.paper`, :meth:`Geometry.upv_lab_config1` and
:meth:`Geometry.upv_5p_config1` load those files.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Annotated, Any, NamedTuple

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from rehabpm.paths import BundledFileError, robot_file_path
from rehabpm.schema import Finite, validation_error_text

__all__ = [
    "Geometry",
    "GeometryFileError",
    "robot_file",
]

N_UPS = 3
"""Number of UPS limbs; the fourth limb is the central RPU limb."""


class GeometryFileError(ValueError):
    """A robot description file is missing, unreadable or holds an invalid value.

    The message names the file, the key (dotted path) and what was expected.
    """


# --------------------------------------------------------------------------- #
# The TOML schema (validated with pydantic, converted to SI once)
# --------------------------------------------------------------------------- #

PositiveLength = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
Vector3 = Annotated[list[Finite], Field(min_length=3, max_length=3)]
Pose4 = Annotated[list[Finite], Field(min_length=4, max_length=4)]
Lengths4 = Annotated[list[PositiveLength], Field(min_length=4, max_length=4)]


class _PointSpec(BaseModel):
    """A limb point, either as Cartesian coordinates or as radius and angle in the X-Y plane."""

    model_config = ConfigDict(extra="forbid")
    point_m: Vector3 | None = None
    radius_m: PositiveLength | None = None
    angle_deg: Finite | None = None

    @model_validator(mode="after")
    def _one_form(self) -> _PointSpec:
        polar = self.radius_m is not None or self.angle_deg is not None
        if self.point_m is not None and polar:
            raise ValueError("give either point_m = [x, y, z] or radius_m and angle_deg, not both")
        if self.point_m is None and (self.radius_m is None or self.angle_deg is None):
            raise ValueError("expected point_m = [x, y, z] (m) or both radius_m (m) and angle_deg")
        return self

    def to_point(self) -> tuple[float, float, float]:
        if self.point_m is not None:
            return (self.point_m[0], self.point_m[1], self.point_m[2])
        angle = math.radians(self.angle_deg)
        return (self.radius_m * math.cos(angle), self.radius_m * math.sin(angle), 0.0)


class _LimbSpec(BaseModel):
    model_config = ConfigDict(extra="forbid")
    base: _PointSpec
    platform: _PointSpec


class _LimitsSpec(BaseModel):
    model_config = ConfigDict(extra="forbid")
    prismatic_min_m: Lengths4
    prismatic_max_m: Lengths4
    universal_max_deg: Annotated[float, Field(gt=0.0, le=180.0)]
    spherical_max_deg: Annotated[float, Field(gt=0.0, le=180.0)]

    @model_validator(mode="after")
    def _ordered(self) -> _LimitsSpec:
        for i, (lo, hi) in enumerate(zip(self.prismatic_min_m, self.prismatic_max_m, strict=True)):
            if not lo < hi:
                raise ValueError(
                    f"prismatic_min_m[{i}] = {lo} m must be below prismatic_max_m[{i}] = {hi} m"
                )
        return self


class _GeometrySpec(BaseModel):
    model_config = ConfigDict(extra="forbid")
    central_joint_x_m: Finite = 0.0
    home_pose: Pose4
    ups: Annotated[list[_LimbSpec], Field(min_length=N_UPS, max_length=N_UPS)]
    limits: _LimitsSpec


class _RobotFileSpec(BaseModel):
    # Other sections (masses, drives, cards) belong to later layers; the
    # geometry only validates its own table and the name.
    model_config = ConfigDict(extra="allow")
    name: str
    description: str = ""
    geometry: _GeometrySpec


def robot_file(name: str) -> Path:
    """Path of a bundled robot description, e.g. ``robot_file("paper")``.

    A name, never a path: the bundled files are package data (:mod:`rehabpm.paths`).
    """
    try:
        return robot_file_path(name)
    except BundledFileError as exc:
        raise GeometryFileError(str(exc)) from None


# --------------------------------------------------------------------------- #
# The value
# --------------------------------------------------------------------------- #


class _Scalars(NamedTuple):
    """Plain-float copy of a geometry for the scalar fast paths (no numpy overhead)."""

    limbs: tuple[tuple[float, ...], ...]
    """Per UPS limb ``(ax, ay, az, bx, by, bz)``: platform point, then base point."""
    x4: float
    q_min: tuple[float, float, float, float]
    q_max: tuple[float, float, float, float]
    cos_universal_max: float
    cos_spherical_max: float


def _array(values: Any, shape: tuple[int, ...], name: str) -> np.ndarray:
    out = np.array(values, dtype=float)
    if out.shape != shape:
        raise ValueError(f"Geometry.{name}: expected shape {shape}, got {out.shape}")
    if not np.all(np.isfinite(out)):
        raise ValueError(f"Geometry.{name}: values must be finite, got {out.tolist()}")
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class Geometry:
    """Kinematic description of one 3UPS+RPU manipulator.

    Attributes:
        p_f_A0: ``(3, 3)`` base points ``A0_i`` of the UPS limbs (universal joint
            centres) in ``{f}``, m; row ``i`` is limb ``i + 1``.
        p_m_a: ``(3, 3)`` platform points ``a_i`` (spherical joint centres) in
            ``{m}``, m.
        x4_m: offset of the central leg's R joint along ``X_f``, m; the R joint
            sits at ``(x4, 0, 0)`` in ``{f}``.
        q_min_m, q_max_m: ``(4,)`` limits of ``(q13, q23, q33, q42)``, m.
        universal_max_rad: cone half-angle limit of the universal joints.
        spherical_max_rad: cone half-angle limit of the spherical joints.
        home_pose: ``(4,)`` home pose ``(x, z, pitch, yaw)``, m and rad.
        name: a label, e.g. the robot file's ``name``.
    """

    p_f_A0: np.ndarray
    p_m_a: np.ndarray
    x4_m: float
    q_min_m: np.ndarray
    q_max_m: np.ndarray
    universal_max_rad: float
    spherical_max_rad: float
    home_pose: np.ndarray
    name: str = field(default="custom")

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "p_f_A0", _array(self.p_f_A0, (N_UPS, 3), "p_f_A0"))
        set_(self, "p_m_a", _array(self.p_m_a, (N_UPS, 3), "p_m_a"))
        set_(self, "q_min_m", _array(self.q_min_m, (4,), "q_min_m"))
        set_(self, "q_max_m", _array(self.q_max_m, (4,), "q_max_m"))
        set_(self, "home_pose", _array(self.home_pose, (4,), "home_pose"))
        set_(self, "x4_m", float(self.x4_m))
        set_(self, "universal_max_rad", float(self.universal_max_rad))
        set_(self, "spherical_max_rad", float(self.spherical_max_rad))
        if not np.all(self.q_min_m < self.q_max_m):
            raise ValueError(
                f"Geometry: q_min_m {self.q_min_m.tolist()} must be below q_max_m "
                f"{self.q_max_m.tolist()} element by element"
            )
        for name in ("universal_max_rad", "spherical_max_rad"):
            value = getattr(self, name)
            if not 0.0 < value <= math.pi:
                raise ValueError(f"Geometry.{name}: expected a value in (0, pi], got {value}")

    # -- construction ------------------------------------------------------ #

    @classmethod
    def load(cls, path: str | Path) -> Geometry:
        """Load the ``[geometry]`` table of a robot description (TOML).

        Raises:
            GeometryFileError: the file is missing, is not TOML, or a value is
                invalid; the message names the file, the key and what was expected.
        """
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise GeometryFileError(f"{path}: cannot read robot description ({exc})") from exc
        try:
            raw = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise GeometryFileError(f"{path}: not valid TOML ({exc})") from exc
        return cls.from_mapping(raw, path)

    @classmethod
    def from_mapping(cls, raw: dict[str, Any], path: str | Path) -> Geometry:
        """The geometry of an already parsed robot description; ``path`` names it in errors."""
        path = Path(path)
        try:
            spec = _RobotFileSpec.model_validate(raw)
        except ValidationError as exc:
            raise GeometryFileError(validation_error_text(path, exc, "robot description")) from None
        g = spec.geometry
        try:
            return cls(
                p_f_A0=[limb.base.to_point() for limb in g.ups],
                p_m_a=[limb.platform.to_point() for limb in g.ups],
                x4_m=g.central_joint_x_m,
                q_min_m=g.limits.prismatic_min_m,
                q_max_m=g.limits.prismatic_max_m,
                universal_max_rad=math.radians(g.limits.universal_max_deg),
                spherical_max_rad=math.radians(g.limits.spherical_max_deg),
                home_pose=g.home_pose,
                name=spec.name,
            )
        except ValueError as exc:
            raise GeometryFileError(f"{path}: geometry: {exc}") from None

    @classmethod
    def paper(cls) -> Geometry:
        """The paper's geometry (``robots/paper.toml``)."""
        return cls.load(robot_file("paper"))

    @classmethod
    def upv_lab_config1(cls) -> Geometry:
        """The UPV lab's configuration 1 (``robots/upv_lab_config1.toml``)."""
        return cls.load(robot_file("upv_lab_config1"))

    @classmethod
    def upv_5p_config1(cls) -> Geometry:
        """The UPV lab's "5P" robot in its configuration 1 (``robots/upv_5p_config1.toml``)."""
        return cls.load(robot_file("upv_5p_config1"))

    # -- derived ----------------------------------------------------------- #

    @property
    def p_f_R(self) -> np.ndarray:
        """Centre of the central leg's R joint in ``{f}``, m, ``(3,)``."""
        return np.array([self.x4_m, 0.0, 0.0])

    @cached_property
    def scalars(self) -> _Scalars:
        """Plain-float copy used by the scalar fast paths."""
        base = tuple(tuple(float(v) for v in row) for row in self.p_f_A0)
        platform = tuple(tuple(float(v) for v in row) for row in self.p_m_a)
        return _Scalars(
            limbs=tuple((*a, *b) for a, b in zip(platform, base, strict=True)),
            x4=self.x4_m,
            q_min=tuple(float(v) for v in self.q_min_m),
            q_max=tuple(float(v) for v in self.q_max_m),
            cos_universal_max=math.cos(self.universal_max_rad),
            cos_spherical_max=math.cos(self.spherical_max_rad),
        )

    def __repr__(self) -> str:
        return f"Geometry(name={self.name!r}, x4_m={self.x4_m})"
