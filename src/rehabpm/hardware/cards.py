"""The I/O cards as the controller sees them: protocols and their pure arithmetic.

The real robot has a PCI-1784-like quadrature counter card, a PCI-1720-like
analog output card and digital I/O. The controller only ever talks to these
protocols; the twin's simulated cards (:mod:`rehabpm.twin.cards`) and, later,
drivers for the real cards implement them. The arithmetic that both must get
exactly right (counts, wrap-around, DAC codes) lives here once.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

__all__ = [
    "AnalogOutput",
    "CardError",
    "DigitalIO",
    "DigitalInputs",
    "DigitalOutputs",
    "EncoderCounter",
    "IndexLatch",
    "brake_flags",
    "dac_code_one",
    "dac_codes",
    "dac_codes_list",
    "dac_volts",
    "dac_volts_one",
    "wrap_count_one",
    "wrap_counts",
]


class CardError(ValueError):
    """A card was asked for something it cannot do (wrong channel count, NaN, ...)."""


@dataclass(frozen=True)
class IndexLatch:
    """What the counter card latched at each channel's last index pulse.

    Attributes:
        seen: ``(n,)`` bool: an index pulse arrived since the last :meth:`clear`.
        counts: ``(n,)`` uint32 counter value at that pulse (0 where not seen).
    """

    seen: np.ndarray
    counts: np.ndarray


@dataclass(frozen=True)
class DigitalOutputs:
    """The digital outputs the controller drives (every one safe when False).

    Attributes:
        brakes_released: one flag per axis: that axis's brake is released.
    """

    brakes_released: tuple[bool, ...] = (False, False, False, False)
    amplifier_enable: bool = False
    watchdog: bool = False

    @property
    def brake_release(self) -> bool:
        """Any brake is released (so not every axis is held)."""
        return any(self.brakes_released)

    def updated(
        self,
        *,
        brake_release: bool | Sequence[bool] | None = None,
        amplifier_enable: bool | None = None,
        watchdog: bool | None = None,
    ) -> DigitalOutputs:
        """These outputs after ``DigitalIO.write`` with these arguments (None: kept)."""
        brakes = self.brakes_released
        if brake_release is not None:
            brakes = brake_flags(brake_release, len(brakes))
        return DigitalOutputs(
            brakes_released=brakes,
            amplifier_enable=(
                self.amplifier_enable if amplifier_enable is None else bool(amplifier_enable)
            ),
            watchdog=self.watchdog if watchdog is None else bool(watchdog),
        )


@dataclass(frozen=True)
class DigitalInputs:
    """The digital inputs the controller reads.

    Attributes:
        emergency_stop: the emergency-stop button is pressed (or its circuit open).
        watchdog_ok: the watchdog relay is closed (amplifier enable and brake
            release can reach the drives).
        patient_stop: the patient's stop button (in the patient's hand) is pressed.
    """

    emergency_stop: bool
    watchdog_ok: bool
    patient_stop: bool = False


class EncoderCounter(Protocol):
    """A quadrature counter card (PCI-1784-like): one up/down counter per axis."""

    def read(self) -> np.ndarray:
        """The counters as the card reports them, ``(n,)`` uint32 (wrapping at ``2**bits``)."""
        ...

    def preset(self, counts: np.ndarray) -> None:
        """Load the counters with values ``(n,)`` (as the card's preset register does)."""
        ...

    def read_index(self) -> IndexLatch:
        """The counter values latched at the last index pulse of each channel."""
        ...

    def clear_index(self) -> None:
        """Forget the latched index pulses."""
        ...


class AnalogOutput(Protocol):
    """An analog output card (PCI-1720-like): one held output per channel."""

    def write(self, volts: np.ndarray) -> np.ndarray:
        """Quantise ``(n,)`` volts to codes, output and hold them; returns the codes."""
        ...

    def read_back(self) -> np.ndarray:
        """The voltages currently output, ``(n,)`` V (after quantisation)."""
        ...


class DigitalIO(Protocol):
    """Digital outputs (brakes, amplifier enable, watchdog) and inputs (emergency stop)."""

    def write(
        self,
        *,
        brake_release: bool | Sequence[bool] | None = None,
        amplifier_enable: bool | None = None,
        watchdog: bool | None = None,
    ) -> None:
        """Set the given outputs; outputs not given keep their value.

        ``brake_release`` is one flag for every axis, or one per axis (homing and the
        bring-up steps release one brake and hold the others); see :func:`brake_flags`.
        """
        ...

    def read(self) -> DigitalInputs:
        """The inputs."""
        ...

    def outputs(self) -> DigitalOutputs:
        """The outputs as last written."""
        ...


# --------------------------------------------------------------------------- #
# Arithmetic shared by simulated and real cards
# --------------------------------------------------------------------------- #


def brake_flags(brake_release: bool | Sequence[bool], n_axes: int) -> tuple[bool, ...]:
    """``DigitalIO.write``'s ``brake_release`` as one released flag per axis.

    Raises:
        CardError: a sequence whose length is not ``n_axes``.
    """
    if isinstance(brake_release, bool | np.bool_):
        return (bool(brake_release),) * n_axes
    flags = tuple(bool(b) for b in brake_release)
    if len(flags) != n_axes:
        raise CardError(
            f"digital outputs: brake_release has {len(flags)} flags, the card has {n_axes} axes"
        )
    return flags


def wrap_counts(counts: np.ndarray, bits: int) -> np.ndarray:
    """Integer counts (any sign, int64) as an up/down counter of ``bits`` (<= 32) reports them."""
    if not 1 <= bits <= 32:
        raise CardError(f"counter width {bits}: the counters are 1 to 32 bits wide")
    return np.mod(np.asarray(counts, dtype=np.int64), 1 << bits).astype(np.uint32)


def wrap_count_one(count: int, bits: int) -> int:
    """One count as :func:`wrap_counts` reports it; plain Python, for the cycle (on 4 axes
    numpy's per-call cost exceeds the arithmetic)."""
    return count % (1 << bits)


def dac_code_one(volts: float, bits: int, lo: float, hi: float) -> int:
    """The code of one finite voltage (see :func:`dac_codes`); plain Python, for the cycle."""
    code = round((volts - lo) * ((1 << bits) / (hi - lo)))  # half to even, as numpy's rint
    top = (1 << bits) - 1
    return 0 if code < 0 else top if code > top else code


def dac_volts_one(code: int, bits: int, lo: float, hi: float) -> float:
    """The voltage of one code (see :func:`dac_volts`)."""
    return lo + code * ((hi - lo) / (1 << bits))


def dac_codes_list(
    volts: list[float], bits: int, lo: float, hi: float
) -> tuple[list[int], list[float]]:
    """Codes and output voltages of finite ``volts``: :func:`dac_code_one` and
    :func:`dac_volts_one` per channel in one loop (the same arithmetic; tests check it
    bit for bit), for a card written every cycle."""
    scale = (1 << bits) / (hi - lo)
    step = (hi - lo) / (1 << bits)
    top = (1 << bits) - 1
    codes, out = [], []
    for v in volts:
        code = round((v - lo) * scale)
        code = 0 if code < 0 else top if code > top else code
        codes.append(code)
        out.append(lo + code * step)
    return codes, out


def dac_codes(volts: np.ndarray, *, bits: int, range_v: tuple[float, float]) -> np.ndarray:
    """Codes for ``volts`` on a DAC of ``bits`` bits over ``range_v`` (offset binary).

    One code step is ``(hi - lo) / 2**bits``, so ``lo`` is code 0, a bipolar
    range's 0 V is exactly code ``2**(bits - 1)``, and ``hi`` itself saturates
    at the top code ``2**bits - 1`` (as on the card). Values are rounded to
    the nearest code and saturate at 0 and the top code.

    Raises:
        CardError: a value is NaN or infinite (naming the channel); a card must
            never be given one.
    """
    v = np.asarray(volts, dtype=float)
    flat = v.ravel()
    bad = ~np.isfinite(flat)
    if np.any(bad):
        channel = int(np.flatnonzero(bad)[0])
        raise CardError(f"analog output: channel {channel} value {flat[channel]} is not finite")
    lo, hi = range_v
    codes = [dac_code_one(x, bits, lo, hi) for x in flat.tolist()]
    return np.array(codes, dtype=np.int32).reshape(v.shape)


def dac_volts(codes: np.ndarray, *, bits: int, range_v: tuple[float, float]) -> np.ndarray:
    """The voltage a DAC outputs for ``codes`` (inverse of :func:`dac_codes` on the grid)."""
    lo, hi = range_v
    c = np.asarray(codes)
    return np.array([dac_volts_one(x, bits, lo, hi) for x in c.ravel().tolist()]).reshape(c.shape)
