"""``ForceSensing``: the patient's wrench on the footplate, in the fixed frame ``{f}``.

Each cycle the component reads the force sensor card
(:class:`rehabpm.hardware.force.ForceSensorCard`) and turns a new sample
``raw_s`` (the wrench the footplate, and the foot strapped to it, exerts on
the sensor, in ``{s}``) into what the admittance integrates:

1. **Boot weight.** ``W_s(pose)`` is the footplate's gravity wrench in ``{s}``:
   ``F = m R_f_s^T (0, 0, -g)``, ``M = c_s x F`` (mass ``m`` and centre of mass
   ``c_s`` of the robot file's ``[force_sensor]``, ``g = 9.81 m/s^2`` along
   ``-Z_f``), with ``R_f_s = R_f_m(pitch, yaw) R_m_s``. Static only: the
   footplate's inertial force ``m a`` is not removed (at 0.1 m/s^2 it is
   0.2 N, under the dead band).
2. **Tare at rest.** The first ``tare_samples`` new samples after each start
   give ``bias_s = mean(raw_s - W_s(pose))``. While taring every wrench output
   is zero and ``tared`` is 0. The patient's resting load at the tare pose is
   part of the bias: the admittance sees the *change* from the rest, not the
   absolute load (the limb's weight at the tare pose is "zero").
3. ``wrench_s = raw_s - bias_s - W_s(pose)``: what the patient adds.
4. **Fixed frame.** ``F_f = R_f_s F_s``, ``M_f = R_f_s M_s``: the axes turn, the
   moment stays about the origin of ``{s}`` (not the platform's centre; the
   admittance's pitch and yaw moments are taken about that point). This is
   ``wrench_raw_f``.
5. **Dead band**, per component of ``{f}``: ``0`` while ``|w| <= d``, else
   ``w - sign(w) d`` (a continuous shrink, not a hard zero: a hard zero would
   step the force by ``d`` when the threshold is crossed and chatter with
   the noise there, which the admittance turns into jerks; the shrink costs a
   constant ``d`` the patient must overcome). Default ``d``: 4 sigma of the
   robot file's noise (the lab's 4 x [0.5, 0.0675, 0.9] N, 4 x 0.03 N m).
   This is ``wrench_f``, the force and moment the patient applies to the
   footplate.

Statuses (:class:`~rehabpm.hardware.force.ForceStatus`, passed on every cycle
as ``status``):

- ``STALE`` (the 200 Hz sensor under a 1 kHz loop): no wrench is written, so
  the wrench ports hold the last processed value (their freshness says
  ``OLD``) and ``status`` carries ``STALE``; nothing is recomputed.
- ``PACKETS_LOST``: the sample is used; the flag is passed on.
- Any of :data:`~rehabpm.hardware.force.FAULTY` (saturated, sensor error,
  silent, never started), or a non-finite wrench or pose: every wrench output
  is zero, ``status`` is passed on, and the component goes to RunTimeError
  with the reason (the safety layer reads ``status``). It stays there, still
  reading the card and passing ``status`` on each cycle, until someone calls
  ``recover()``. One grace: ``NOT_STARTED`` is tolerated for
  ``startup_timeout_s`` after start (a sensor's first sample can follow the
  loop's first cycle), with zero outputs.

The sensor's own bias command (``card.bias()``) is not used: the software tare
removes every offset and has no race with samples already in flight.

Per cycle: plain floats (on 6 components numpy's per-call cost exceeds the
arithmetic); ``R_m_s``, ``m g`` and ``c_s`` are unpacked once at configure.
"""

from __future__ import annotations

import math
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

from rehabpm.components._common import NO_DATA, pose_port
from rehabpm.dynamics.bodies import GRAVITY_M_S2
from rehabpm.hardware.force import FAULTY, ForceStatus
from rehabpm.rt import Component, ComponentError, PortSpec
from rehabpm.schema import NonNegative, Positive

__all__ = ["WRENCH_UNIT", "ForceSensing", "ForceSensingProperties"]

WRENCH_UNIT = "N,N,N,N m,N m,N m"
"""Unit of a wrench port ``(Fx, Fy, Fz, Mx, My, Mz)``."""

_FAULTY = int(FAULTY)
_STALE = int(ForceStatus.STALE)
_FROZEN = int(ForceStatus.FROZEN)
_NOT_STARTED = int(ForceStatus.NOT_STARTED)
_ZEROS6 = [0.0] * 6

NonNegative6 = Annotated[list[NonNegative], Field(min_length=6, max_length=6)]


class ForceSensingProperties(BaseModel):
    model_config = ConfigDict(extra="forbid")
    tare_samples: int = Field(200, ge=1)
    """New samples averaged into the bias after each start. The lab takes 1000
    (5 s at its 200 Hz); 200 (1 s at 200 Hz) is the default: the standard error
    of the mean is then sigma/sqrt(200) = 0.064 N on Fz (sigma 0.9 N), under 2 %
    of the 3.6 N dead band, and a patient holds still 1 s more easily than 5 s."""
    dead_band: NonNegative6 | None = None
    """``(6,)`` per component of ``{f}`` (N, N m); default ``dead_band_sigmas``
    times the robot file's noise sigma."""
    dead_band_sigmas: NonNegative = 4.0
    gravity_m_s2: Positive = GRAVITY_M_S2
    startup_timeout_s: NonNegative = 1.0
    """How long after start ``NOT_STARTED`` is tolerated (zero outputs, no error)."""
    frozen_samples: int = Field(20, ge=1)
    """More new samples than this in a row with the same six values, bit for bit, and the
    sensor is frozen (``ForceStatus.FROZEN``, a fault): the noise of a live sensor (0.07 to
    0.9 N, quantised at 0.125-0.25 N) makes that improbable beyond doubt (0.1 s at 200 Hz)."""


class ForceSensing(Component):
    """The force sensor card -> the patient's wrench on the footplate in ``{f}``."""

    inputs = (
        pose_port(
            "pose",
            "platform pose that rotates the wrench (the last IK pose, or a measured one)",
        ),
    )
    outputs = (
        PortSpec(
            "wrench_f",
            (6,),
            unit=WRENCH_UNIT,
            doc="patient's wrench on the footplate in {f}, moment about {s}'s origin: "
            "boot removed, tared, dead-banded",
        ),
        PortSpec("wrench_raw_f", (6,), unit=WRENCH_UNIT, doc="wrench_f before the dead band"),
        PortSpec("status", (1,), doc="ForceStatus flags of the last read, as a float"),
        PortSpec("tared", (1,), doc="1 once the tare is done, else 0"),
    )
    Properties = ForceSensingProperties
    requires = ("force_sensor", "robot", "clock")

    def configure_hook(self) -> bool:
        p = self.properties
        sensor = self.resources["robot"].force_sensor
        if sensor is None:
            raise ComponentError(
                f"{self.name} (ForceSensing): the robot file has no [force_sensor]",
                component=self.name,
            )
        self._card = self.resources["force_sensor"]
        period_s = self.resources["clock"].period_s
        # Row-major R_m_s, the boot's weight and centre of mass, unpacked once.
        self._R_m_s = [float(v) for v in sensor.mount_rotation.ravel()]
        self._mg = float(sensor.footplate_mass_kg) * p.gravity_m_s2
        self._com_s = [float(v) for v in sensor.footplate_com_m]
        if p.dead_band is not None:
            self._dead = [float(v) for v in p.dead_band]
        else:
            self._dead = [p.dead_band_sigmas * float(v) for v in sensor.wrench_noise]
        self._startup_cycles = math.ceil(p.startup_timeout_s / period_s - 1e-9)
        self._read_pose = self.input("pose").reader()
        out = self.output_ports
        self._out_wrench = out["wrench_f"]
        self._out_raw = out["wrench_raw_f"]
        self._out_status = out["status"]
        self._out_tared = out["tared"]
        self._bias = [0.0] * 6
        return True

    def start_hook(self) -> bool:
        self._acc = [0.0] * 6
        self._n_tare = 0
        self._tared = False
        self._cycles = 0
        self._bias = [0.0] * 6
        self._last_raw = None
        self._same = 0
        self._sticky = 0
        self._zero_outputs()
        self._out_tared.write([0.0])
        return True

    def stop_hook(self) -> None:
        self._zero_outputs()

    # -- the cycle -------------------------------------------------------- #

    def update_hook(self) -> None:
        sample = self._card.read()
        status = int(sample.status)
        self._cycles += 1
        if status & _FAULTY:
            # Before its first sample a sensor is silent too: that is still its start-up.
            if status & _NOT_STARTED and self._cycles <= self._startup_cycles:
                self._out_status.write([float(status)])
                return
            self._fault(status, f"force sensor status {ForceStatus(status).name} ({status})")
            return
        if status & _STALE:
            # The wrench ports keep the last processed value (their freshness: OLD).
            self._out_status.write([float(status)])
            return
        raw = sample.wrench
        if raw == self._last_raw:
            self._same += 1
            if self._same > self.properties.frozen_samples:
                self._fault(
                    status | _FROZEN,
                    f"force sensor frozen: {self._same} new samples in a row equal to {raw}",
                )
                return
        else:
            self._same = 0
            self._last_raw = raw
        fresh, pose = self._read_pose()
        if fresh is NO_DATA:
            self._out_status.write([float(status)])
            return
        _, _, pitch, yaw = pose.tolist()
        rx, ry, rz, tx, ty, tz = raw
        if not math.isfinite(rx + ry + rz + tx + ty + tz + pitch + yaw):
            self._fault(status, "non-finite force sample or pose")
            return
        # R_f_m = Ry(pitch) Rz(yaw) (kinematics.rotations), then R_f_s = R_f_m R_m_s.
        ct, st = math.cos(pitch), math.sin(pitch)
        cp, sp = math.cos(yaw), math.sin(yaw)
        a00, a01, a02 = ct * cp, -ct * sp, st
        a10, a11 = sp, cp
        a20, a21, a22 = -st * cp, st * sp, ct
        m00, m01, m02, m10, m11, m12, m20, m21, m22 = self._R_m_s
        r00 = a00 * m00 + a01 * m10 + a02 * m20
        r01 = a00 * m01 + a01 * m11 + a02 * m21
        r02 = a00 * m02 + a01 * m12 + a02 * m22
        r10 = a10 * m00 + a11 * m10
        r11 = a10 * m01 + a11 * m11
        r12 = a10 * m02 + a11 * m12
        r20 = a20 * m00 + a21 * m10 + a22 * m20
        r21 = a20 * m01 + a21 * m11 + a22 * m21
        r22 = a20 * m02 + a21 * m12 + a22 * m22
        # The boot's weight in {s}: m R_f_s^T (0, 0, -g), and its moment c_s x F.
        mg = self._mg
        wx, wy, wz = -mg * r20, -mg * r21, -mg * r22
        cx, cy, cz = self._com_s
        # raw - W_s(pose)
        fx, fy, fz = rx - wx, ry - wy, rz - wz
        mx = tx - (cy * wz - cz * wy)
        my = ty - (cz * wx - cx * wz)
        mz = tz - (cx * wy - cy * wx)
        if not self._tared:
            acc = self._acc
            acc[0] += fx
            acc[1] += fy
            acc[2] += fz
            acc[3] += mx
            acc[4] += my
            acc[5] += mz
            self._n_tare += 1
            if self._n_tare >= self.properties.tare_samples:
                n = float(self._n_tare)
                self._bias = [a / n for a in acc]
                self._tared = True
                self._out_tared.write([1.0])
            self._out_status.write([float(status)])
            return
        b = self._bias
        fx -= b[0]
        fy -= b[1]
        fz -= b[2]
        mx -= b[3]
        my -= b[4]
        mz -= b[5]
        raw_f = [
            r00 * fx + r01 * fy + r02 * fz,
            r10 * fx + r11 * fy + r12 * fz,
            r20 * fx + r21 * fy + r22 * fz,
            r00 * mx + r01 * my + r02 * mz,
            r10 * mx + r11 * my + r12 * mz,
            r20 * mx + r21 * my + r22 * mz,
        ]
        self._out_raw.write(raw_f)
        dead = self._dead
        for k in range(6):
            v = raw_f[k]
            d = dead[k]
            if v > d:
                raw_f[k] = v - d
            elif v < -d:
                raw_f[k] = v + d
            else:
                raw_f[k] = 0.0
        self._out_wrench.write(raw_f)
        self._out_status.write([float(status)])

    def error_hook(self) -> None:
        # Keep passing the sensor's present status on (and FROZEN, which only this
        # reader can tell); the wrench stays zero.
        self._out_status.write([float(int(self._card.read().status) | self._sticky)])

    # -- helpers ---------------------------------------------------------- #

    def _fault(self, status: int, reason: str) -> None:
        self._sticky = status & _FROZEN
        self._zero_outputs()
        self._out_status.write([float(status)])
        self.error(f"{reason}: the wrench is zero and must not drive motion")

    def _zero_outputs(self) -> None:
        self._out_wrench.write(_ZEROS6)
        self._out_raw.write(_ZEROS6)

    # -- inspection ------------------------------------------------------- #

    @property
    def bias_s(self) -> list[float]:
        """The tare's bias ``(6,)`` in ``{s}`` (N, N m), a copy; zeros before the tare."""
        return list(self._bias)

    @property
    def dead_band(self) -> list[float]:
        """The dead band in use ``(6,)`` (N, N m), a copy."""
        return list(self._dead)
