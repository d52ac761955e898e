"""The whole robot description: geometry, bodies, drives, amplifier and I/O cards.

One TOML file per robot (``robots/*.toml``) holds every value; the paper's
robot is ``robots/paper.toml``. A file may say ``based_on = "paper"`` to take
every section it does not give from that bundled file (the UPV lab's
configuration 1 is the same robot with its limbs attached elsewhere).

Units are SI; names carry the unit. Per-actuator values are ordered as the
actuated coordinates ``(q13, q23, q33, q42)``.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, replace
from enum import IntEnum
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from rehabpm.geometry import Geometry, GeometryFileError, robot_file
from rehabpm.kinematics.rotations import rx, ry, rz
from rehabpm.schema import (
    Finite,
    Finite4,
    NonNegative,
    NonNegative3,
    NonNegative4,
    Positive,
    Positive3,
    Positive4,
    Vector3,
    validation_error_text,
)

__all__ = [
    "Amplifier",
    "BodyInertia",
    "Cards",
    "Decoding",
    "Drives",
    "ForceSensor",
    "Inertia",
    "Motor",
    "Robot",
    "RobotFileError",
]

N_ACTUATORS = 4

DAC_RANGES_V = ((0.0, 5.0), (0.0, 10.0), (-5.0, 5.0), (-10.0, 10.0))
"""The output ranges a PCI-1720 channel can be set to."""


class RobotFileError(GeometryFileError):
    """A robot description is invalid; the message names the file, the key and what was expected."""


class Decoding(IntEnum):
    """Quadrature decoding mode of the counter card: counts per encoder line."""

    X1 = 1
    X2 = 2
    X4 = 4


# --------------------------------------------------------------------------- #
# Values
# --------------------------------------------------------------------------- #


@dataclass(frozen=True)
class BodyInertia:
    """Mass ``kg``, centre of mass ``com_m`` (3,) in the body frame, inertia diagonal ``kg m^2``."""

    mass_kg: float
    com_m: tuple[float, float, float]
    inertia_kg_m2: tuple[float, float, float]


@dataclass(frozen=True)
class Inertia:
    """Every body; body frames are described in ``robots/paper.toml``.

    ``ups_body`` has one entry per UPS limb (their CoM differ in sign).
    """

    ups_body: tuple[BodyInertia, BodyInertia, BodyInertia]
    ups_rod: BodyInertia
    rpu_body: BodyInertia
    rpu_rod: BodyInertia
    platform: BodyInertia

    def with_leg_mass_scale(self, scale: float) -> Inertia:
        """The same bodies with every leg body's mass and inertia times ``scale``."""

        def scaled(body: BodyInertia) -> BodyInertia:
            return replace(
                body,
                mass_kg=body.mass_kg * scale,
                inertia_kg_m2=tuple(v * scale for v in body.inertia_kg_m2),
            )

        return replace(
            self,
            ups_body=tuple(scaled(b) for b in self.ups_body),
            ups_rod=scaled(self.ups_rod),
            rpu_body=scaled(self.rpu_body),
            rpu_rod=scaled(self.rpu_rod),
        )


@dataclass(frozen=True)
class Motor:
    """A brushed DC motor's datasheet constants (the same motor on every axis)."""

    terminal_resistance_ohm: float
    terminal_inductance_h: float
    torque_constant_nm_per_a: float
    speed_constant_rpm_per_v: float
    rotor_inertia_kg_m2: float
    no_load_current_a: float
    nominal_voltage_v: float
    max_continuous_current_a: float

    @property
    def back_emf_v_s_per_rad(self) -> float:
        """Back-EMF constant from the speed constant, V s/rad."""
        return 1.0 / (self.speed_constant_rpm_per_v * 2.0 * math.pi / 60.0)

    @property
    def friction_torque_nm(self) -> float:
        """The motor's own Coulomb friction, from its no-load current, N m."""
        return self.torque_constant_nm_per_a * self.no_load_current_a


@dataclass(frozen=True)
class Drives:
    """Motor, transmission, friction and brake of the four actuators.

    Per-actuator arrays are ``(4,)`` ordered ``(q13, q23, q33, q42)``.
    """

    motor: Motor
    screw_lead_m: np.ndarray
    gear_ratio: np.ndarray
    screw_efficiency: np.ndarray
    coulomb_friction_n: np.ndarray
    viscous_friction_n_s_per_m: np.ndarray
    brake_holding_torque_nm: float

    @property
    def motor_rad_per_m(self) -> np.ndarray:
        """Motor shaft angle per metre of actuator travel, rad/m, ``(4,)``."""
        return 2.0 * math.pi * self.gear_ratio / self.screw_lead_m

    @property
    def force_per_amp_n(self) -> np.ndarray:
        """``eta G k_t``: force at each joint per ampere of motor current, N/A, ``(4,)``."""
        return self.screw_efficiency * self.motor_rad_per_m * self.motor.torque_constant_nm_per_a

    @property
    def reflected_inertia_kg(self) -> np.ndarray:
        """Rotor inertia seen at the prismatic joint, kg, ``(4,)``."""
        return self.motor.rotor_inertia_kg_m2 * self.motor_rad_per_m**2

    @property
    def brake_holding_force_n(self) -> np.ndarray:
        """The brake's holding force at the joint, N, ``(4,)``."""
        return self.brake_holding_torque_nm * self.motor_rad_per_m

    @property
    def total_coulomb_friction_n(self) -> np.ndarray:
        """Screw/guide friction plus the motor's own, reflected to the joint, N, ``(4,)``."""
        return self.coulomb_friction_n + self.motor.friction_torque_nm * self.motor_rad_per_m


@dataclass(frozen=True)
class Amplifier:
    """DAC voltage -> PWM duty -> H-bridge on the supply, with current regulation."""

    supply_voltage_v: float
    full_duty_input_v: float
    current_limit_a: float


@dataclass(frozen=True)
class Cards:
    """Counter, analog output and watchdog settings as the controller sees them."""

    counts_per_turn: int
    counter_bits: int
    decoding: Decoding
    index_angle_rad: np.ndarray
    dac_bits: int
    dac_range_v: tuple[float, float]
    watchdog_timeout_s: float

    @property
    def counts_per_motor_rad(self) -> float:
        """Counter counts per radian of motor shaft in the configured decoding mode."""
        return self.counts_per_turn * int(self.decoding) / (2.0 * math.pi)


@dataclass(frozen=True)
class ForceSensor:
    """The 6-axis force/torque sensor between the platform and the footplate.

    Frames: the sensor frame ``{s}`` is fixed to the platform: its origin at
    ``mount_position_m`` in ``{m}``, its axes ``R_m_s`` (``mount_rotation``).
    Wrenches are ``(Fx, Fy, Fz, Tx, Ty, Tz)``: the force and the moment about
    the origin of ``{s}`` that the footplate (and whatever is strapped to it)
    exerts on the sensor, in ``{s}``, N and N m.

    Attributes:
        model: the sensor's name (documentation).
        force_range_n, torque_range_nm: ``(3,)`` the calibrated range per axis;
            beyond it the sensor saturates.
        counts_per_force, counts_per_torque: RDT counts per N and per N m.
        force_resolution_n, torque_resolution_nm: ``(3,)`` the smallest step the
            sensor resolves (its quantisation).
        force_noise_n, torque_noise_nm: ``(3,)`` standard deviation of the noise.
        bias_force_n, bias_torque_nm: ``(3,)`` typical offset at power-up (the
            twin draws each axis's from a normal distribution of this deviation).
        rate_hz: samples per second the sensor produces.
        mount_position_m: ``(3,)`` origin of ``{s}`` in ``{m}``.
        mount_rotation: ``(3, 3)`` ``R_m_s``.
        footplate_mass_kg, footplate_com_m (``(3,)``, in ``{s}``),
        footplate_inertia_kg_m2 (``(3,)`` diagonal about its CoM, axes of ``{s}``):
            the footplate (boot) that the sensor carries.
    """

    model: str
    force_range_n: np.ndarray
    torque_range_nm: np.ndarray
    counts_per_force: float
    counts_per_torque: float
    force_resolution_n: np.ndarray
    torque_resolution_nm: np.ndarray
    force_noise_n: np.ndarray
    torque_noise_nm: np.ndarray
    bias_force_n: np.ndarray
    bias_torque_nm: np.ndarray
    rate_hz: float
    mount_position_m: np.ndarray
    mount_rotation: np.ndarray
    footplate_mass_kg: float
    footplate_com_m: np.ndarray
    footplate_inertia_kg_m2: np.ndarray

    @property
    def wrench_range(self) -> np.ndarray:
        """``(6,)`` the range of ``(Fx, Fy, Fz, Tx, Ty, Tz)``."""
        return np.concatenate([self.force_range_n, self.torque_range_nm])

    @property
    def wrench_noise(self) -> np.ndarray:
        """``(6,)`` the noise's standard deviation per component."""
        return np.concatenate([self.force_noise_n, self.torque_noise_nm])

    @property
    def wrench_resolution(self) -> np.ndarray:
        """``(6,)`` the quantisation step per component."""
        return np.concatenate([self.force_resolution_n, self.torque_resolution_nm])


@dataclass(frozen=True, eq=False)
class Robot:
    """Everything the twin and the controller need to know about one robot."""

    name: str
    geometry: Geometry
    inertia: Inertia
    drives: Drives
    amplifier: Amplifier
    cards: Cards
    force_sensor: ForceSensor | None = None
    """``None``: the robot file has no ``[force_sensor]`` (no interaction possible)."""
    source: Path | None = None

    @classmethod
    def load(cls, path: str | Path) -> Robot:
        """Load and validate a robot description (``robots/*.toml``, or a bundled name).

        Raises:
            RobotFileError: missing file, invalid TOML, or an invalid value; the
                message names the file, the dotted key and what was expected.
        """
        try:
            path = _resolve(path)
        except GeometryFileError as exc:
            raise RobotFileError(str(exc)) from None
        raw = _read_toml(path)
        base = raw.get("based_on")
        if base is not None:
            if not isinstance(base, str):
                raise RobotFileError(f"{path}: based_on: expected a bundled robot name")
            try:
                base_path = robot_file(base)
            except GeometryFileError as exc:
                raise RobotFileError(f"{path}: based_on: {exc}") from None
            merged = _read_toml(base_path)
            if merged.get("based_on") is not None:
                raise RobotFileError(f"{path}: based_on = {base!r} is itself based on another file")
            merged.update({k: v for k, v in raw.items() if k != "based_on"})
            raw = merged
        try:
            geometry = Geometry.from_mapping(raw, path)
        except GeometryFileError as exc:
            raise RobotFileError(str(exc)) from None
        try:
            spec = _RobotSpec.model_validate(raw)
        except ValidationError as exc:
            raise RobotFileError(validation_error_text(path, exc, "robot description")) from None
        return cls(
            name=geometry.name,
            geometry=geometry,
            inertia=spec.inertia.to_value(),
            drives=spec.drives.to_value(),
            amplifier=Amplifier(**spec.amplifier.model_dump()),
            cards=spec.cards.to_value(),
            force_sensor=None if spec.force_sensor is None else spec.force_sensor.to_value(),
            source=path,
        )

    @classmethod
    def paper(cls) -> Robot:
        """The paper's robot (``robots/paper.toml``)."""
        return cls.load(robot_file("paper"))

    def with_inertia(self, inertia: Inertia) -> Robot:
        """The same robot with other body data (e.g. massless legs for a statics check)."""
        return replace(self, inertia=inertia)

    def __repr__(self) -> str:
        return f"Robot(name={self.name!r}, source={str(self.source)!r})"


def _resolve(path: str | Path) -> Path:
    candidate = Path(path)
    if candidate.suffix != ".toml" and not candidate.exists():
        return robot_file(str(path))
    return candidate


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise RobotFileError(f"{path}: cannot read robot description ({exc})") from exc
    except tomllib.TOMLDecodeError as exc:
        raise RobotFileError(f"{path}: not valid TOML ({exc})") from exc


# --------------------------------------------------------------------------- #
# The TOML schema
# --------------------------------------------------------------------------- #


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


def _frozen_array(values: list[float]) -> np.ndarray:
    """A read-only float array of a file's list (a robot's values do not change)."""
    out = np.array(values, dtype=float)
    out.setflags(write=False)
    return out


class _BodySpec(_Strict):
    mass_kg: Positive
    com_m: Vector3
    inertia_kg_m2: Positive3

    def to_value(self, com: list[float] | None = None) -> BodyInertia:
        c = self.com_m if com is None else com
        return BodyInertia(self.mass_kg, (c[0], c[1], c[2]), tuple(self.inertia_kg_m2))


class _UpsBodySpec(_Strict):
    mass_kg: Positive
    com_m: Annotated[list[Vector3], Field(min_length=3, max_length=3)]
    inertia_kg_m2: Positive3


class _InertiaSpec(_Strict):
    ups_body: _UpsBodySpec
    ups_rod: _BodySpec
    rpu_body: _BodySpec
    rpu_rod: _BodySpec
    platform: _BodySpec

    def to_value(self) -> Inertia:
        u = self.ups_body
        ups = tuple(
            BodyInertia(u.mass_kg, (c[0], c[1], c[2]), tuple(u.inertia_kg_m2)) for c in u.com_m
        )
        return Inertia(
            ups_body=ups,
            ups_rod=self.ups_rod.to_value(),
            rpu_body=self.rpu_body.to_value(),
            rpu_rod=self.rpu_rod.to_value(),
            platform=self.platform.to_value(),
        )


class _MotorSpec(_Strict):
    terminal_resistance_ohm: Positive
    terminal_inductance_h: Positive
    torque_constant_nm_per_a: Positive
    speed_constant_rpm_per_v: Positive
    rotor_inertia_kg_m2: Positive
    no_load_current_a: NonNegative
    nominal_voltage_v: Positive
    max_continuous_current_a: Positive


class _DrivesSpec(_Strict):
    motor: _MotorSpec
    screw_lead_m: Positive4
    gear_ratio: Positive4
    screw_efficiency: Annotated[
        list[Annotated[float, Field(gt=0.0, le=1.0)]], Field(min_length=4, max_length=4)
    ]
    coulomb_friction_n: NonNegative4
    viscous_friction_n_s_per_m: NonNegative4
    brake_holding_torque_nm: Positive

    def to_value(self) -> Drives:
        return Drives(
            motor=Motor(**self.motor.model_dump()),
            screw_lead_m=_frozen_array(self.screw_lead_m),
            gear_ratio=_frozen_array(self.gear_ratio),
            screw_efficiency=_frozen_array(self.screw_efficiency),
            coulomb_friction_n=_frozen_array(self.coulomb_friction_n),
            viscous_friction_n_s_per_m=_frozen_array(self.viscous_friction_n_s_per_m),
            brake_holding_torque_nm=self.brake_holding_torque_nm,
        )


class _AmplifierSpec(_Strict):
    supply_voltage_v: Positive
    full_duty_input_v: Positive
    current_limit_a: Positive


class _EncoderSpec(_Strict):
    counts_per_turn: Annotated[int, Field(gt=0)]
    counter_bits: Annotated[int, Field(ge=8, le=32)]  # the PCI-1784's counters are 32-bit
    decoding: str
    index_angle_rad: Finite4

    @field_validator("decoding")
    @classmethod
    def _mode(cls, value: str) -> str:
        if value not in ("x1", "x2", "x4"):
            raise ValueError(f"expected one of 'x1', 'x2', 'x4', got {value!r}")
        return value


class _DacSpec(_Strict):
    bits: Annotated[int, Field(ge=1, le=24)]
    range_v: Annotated[list[Finite], Field(min_length=2, max_length=2)]

    @field_validator("range_v")
    @classmethod
    def _range(cls, value: list[float]) -> list[float]:
        if tuple(value) not in DAC_RANGES_V:
            raise ValueError(f"expected one of the card's ranges {list(DAC_RANGES_V)} V")
        return value


class _WatchdogSpec(_Strict):
    timeout_s: Positive


class _CardsSpec(_Strict):
    encoder: _EncoderSpec
    dac: _DacSpec
    watchdog: _WatchdogSpec

    def to_value(self) -> Cards:
        index = np.array(self.encoder.index_angle_rad, dtype=float)
        index.setflags(write=False)
        return Cards(
            counts_per_turn=self.encoder.counts_per_turn,
            counter_bits=self.encoder.counter_bits,
            decoding=Decoding(int(self.encoder.decoding[1])),
            index_angle_rad=index,
            dac_bits=self.dac.bits,
            dac_range_v=(self.dac.range_v[0], self.dac.range_v[1]),
            watchdog_timeout_s=self.watchdog.timeout_s,
        )


def _rotation_xyz_deg(angles_deg: list[float]) -> np.ndarray:
    """``Rz(c) Ry(b) Rx(a)`` of fixed-axis angles ``(a, b, c)`` in degrees."""
    a, b, c = (math.radians(v) for v in angles_deg)
    return rz(c) @ ry(b) @ rx(a)


class _ForceSensorSpec(_Strict):
    model: str = ""
    force_range_n: Positive3
    torque_range_nm: Positive3
    counts_per_force: Positive
    counts_per_torque: Positive
    force_resolution_n: Positive3
    torque_resolution_nm: Positive3
    force_noise_n: NonNegative3
    torque_noise_nm: NonNegative3
    bias_force_n: NonNegative3 = [0.0, 0.0, 0.0]
    bias_torque_nm: NonNegative3 = [0.0, 0.0, 0.0]
    rate_hz: Positive
    mount_position_m: Vector3
    mount_rotation_deg: Vector3 = [0.0, 0.0, 0.0]
    """Fixed-axis angles (about X, then Y, then Z of {m}) of ``R_m_s``, degrees."""
    footplate_mass_kg: Positive
    footplate_com_m: Vector3
    footplate_inertia_kg_m2: Positive3

    def to_value(self) -> ForceSensor:
        rotation = _rotation_xyz_deg(self.mount_rotation_deg)
        rotation.setflags(write=False)
        return ForceSensor(
            model=self.model,
            force_range_n=_frozen_array(self.force_range_n),
            torque_range_nm=_frozen_array(self.torque_range_nm),
            counts_per_force=self.counts_per_force,
            counts_per_torque=self.counts_per_torque,
            force_resolution_n=_frozen_array(self.force_resolution_n),
            torque_resolution_nm=_frozen_array(self.torque_resolution_nm),
            force_noise_n=_frozen_array(self.force_noise_n),
            torque_noise_nm=_frozen_array(self.torque_noise_nm),
            bias_force_n=_frozen_array(self.bias_force_n),
            bias_torque_nm=_frozen_array(self.bias_torque_nm),
            rate_hz=self.rate_hz,
            mount_position_m=_frozen_array(self.mount_position_m),
            mount_rotation=rotation,
            footplate_mass_kg=self.footplate_mass_kg,
            footplate_com_m=_frozen_array(self.footplate_com_m),
            footplate_inertia_kg_m2=_frozen_array(self.footplate_inertia_kg_m2),
        )


class _RobotSpec(BaseModel):
    # name, description and geometry are validated by Geometry.load.
    model_config = ConfigDict(extra="forbid")
    name: str
    description: str = ""
    geometry: dict[str, Any]
    inertia: _InertiaSpec
    drives: _DrivesSpec
    amplifier: _AmplifierSpec
    cards: _CardsSpec
    force_sensor: _ForceSensorSpec | None = None
