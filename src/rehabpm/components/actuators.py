"""``ActuatorCard``: control action (V) -> the analog output card, and the drives' digital I/O.

Safe whenever it is not running: 0 V out, brakes engaged, amplifiers
disabled. ``start`` makes the drives ready in this order (the same for every
backend, docs/hardware.md): outputs to 0 V, toggle the watchdog (its relay
closes while the enable is still off), enable the amplifiers, and release
the brakes once ``brake_release_delay_s`` has passed (the outputs stay at
0 V until then; the lab waits 6 s; 0, the default, releases them at start).
``stop`` (and any fault) reverses it: 0 V first, then brakes engaged, then
amplifiers disabled. Every cycle toggles the watchdog, so a loop that stops
running lets the watchdog relay drop the drives.

A non-finite control action is never written: the card gets 0 V and the
component goes to RunTimeError.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict

from rehabpm.components._common import NO_DATA, joints_port
from rehabpm.rt import Component, PortSpec
from rehabpm.schema import NonNegative, Positive4


class ActuatorCardProperties(BaseModel):
    model_config = ConfigDict(extra="forbid")
    u_max_v: Positive4 = [5.0, 5.0, 5.0, 5.0]
    brake_release_delay_s: NonNegative = 0.0
    """Settle time between enabling the amplifiers and releasing the brakes (needs the
    executor's clock); the command stays at 0 V until the brakes are released."""


class ActuatorCard(Component):
    inputs = (
        joints_port("u", "V"),
        PortSpec(
            "enable",
            (1,),
            "bool",
            "",
            required=False,
            doc="from the safety monitor; False once: safe outputs for the rest of the run",
        ),
    )
    outputs = (joints_port("volts", "V", "volts held by the DAC (after 12-bit quantisation)"),)
    Properties = ActuatorCardProperties
    requires = ("dac", "dio")

    def configure_hook(self) -> bool:
        self._dac = self.resources["dac"]
        self._dio = self.resources["dio"]
        self._u_max = list(self.properties.u_max_v)
        self._cmd = [0.0] * 4  # scratch: the DAC copies it
        self._in = self.input("u")
        self._enable = self.input("enable")
        self._read_u, self._read_enable = self._in.reader(), self._enable.reader()
        self._latched_off = False
        self._out = self.output("volts")
        self._delay_s = self.properties.brake_release_delay_s
        self._clock = self.resources.get("clock")
        if self._delay_s > 0.0 and self._clock is None:
            self.error_reason = "brake_release_delay_s needs the executor's clock"
            return False
        self._safe()
        return True

    def start_hook(self) -> bool:
        self._safe()
        self._latched_off = False
        self._watchdog = not self._dio.outputs().watchdog
        self._dio.write(watchdog=self._watchdog)
        if not self._dio.read().watchdog_ok:
            self.error_reason = "watchdog relay did not close"
            return False
        self._dio.write(amplifier_enable=True)
        self._released = self._delay_s == 0.0
        if self._released:
            self._dio.write(brake_release=True)
        else:
            self._release_at_s = self._clock.now_s + self._delay_s
        return True

    def update_hook(self) -> None:
        self._watchdog = watchdog = not self._watchdog
        self._dio.write(watchdog=watchdog)
        if not self._latched_off:
            fresh, enable = self._read_enable()
            if fresh is not NO_DATA and not enable[0]:
                self._latched_off = True  # a safety stop: never re-enabled in this run
                self._safe()
        if self._latched_off:
            return
        if not self._released:
            if self._clock.now_s + 1e-12 < self._release_at_s:
                return  # settling: 0 V, brakes engaged
            self._released = True
            self._dio.write(brake_release=True)
        fresh, u = self._read_u()
        if fresh is NO_DATA:
            return
        u = u.tolist()
        if not math.isfinite(sum(u)):  # a NaN or inf anywhere (or an absurd value)
            self._dac.write(np.zeros(4))
            self.error("non-finite control action; 0 V written")
            return
        m = self._u_max
        cmd = self._cmd
        for k in range(4):
            x, limit = u[k], m[k]
            cmd[k] = limit if x > limit else -limit if x < -limit else x
        self._dac.write(cmd)
        self._out.write(self._dac.read_back())

    def error_hook(self) -> None:
        self._watchdog = not self._watchdog
        self._dio.write(watchdog=self._watchdog)
        self._dac.write(np.zeros(4))

    def stop_hook(self) -> None:
        self._safe()

    def cleanup_hook(self) -> None:
        self._safe()

    def _safe(self) -> None:
        """0 V first, then the brakes, then the amplifiers off."""
        self._dac.write(np.zeros(4))
        self._dio.write(brake_release=False)
        self._dio.write(amplifier_enable=False)
