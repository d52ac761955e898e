"""The twin's simulated cards, behind the protocols of :mod:`rehabpm.hardware.cards`.

``twin.encoder`` (:class:`SimulatedEncoder`), ``twin.dac``
(:class:`SimulatedDac`), ``twin.dio`` (:class:`SimulatedDigitalIO`) and
``twin.current_sense`` (:class:`SimulatedCurrentSense`) and, with a footplate,
``twin.force_sensor`` (:class:`SimulatedForceSensor`) are all the controller
sees of the twin. What they and the amplifier share is one :class:`Board`; the
counters' arithmetic against the joint positions is the twin's
(:class:`rehabpm.twin.twin.Twin`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from rehabpm.hardware.cards import (
    CardError,
    DigitalInputs,
    DigitalOutputs,
    IndexLatch,
    brake_flags,
    dac_codes_list,
)
from rehabpm.hardware.force import ForceSample, ForceStatus
from rehabpm.twin.physics import N_AXES

if TYPE_CHECKING:
    from rehabpm.twin.twin import Twin

__all__ = [
    "Board",
    "SimulatedCurrentSense",
    "SimulatedDac",
    "SimulatedDigitalIO",
    "SimulatedEncoder",
    "SimulatedForceSensor",
]

FT_SILENT_AFTER_S = 0.025
"""No new force sample for this long: the card reports SILENT."""

FT_STREAM = 0x4654
"""Tag of the force sensor's random stream: ``default_rng([seed, FT_STREAM])``, apart
from the twin's own (encoder noise, friction variation), which stays as it was."""


class Board:
    """Every value the simulated cards and the amplifier share (one place, plain state)."""

    def __init__(self, n_delay: int) -> None:
        self.codes_list = [0] * N_AXES
        self.volts_list = [0.0] * N_AXES
        self.delay_line = [[0.0] * N_AXES for _ in range(max(n_delay, 1))]
        self.delay_head = 0
        self.n_delay = n_delay
        # Digital outputs as last written (all safe when False); one brake per axis.
        self.brake_release: tuple[bool, ...] = (False,) * N_AXES
        self.amplifier_enable = False
        self.watchdog = False
        self.emergency_stop = False
        self.patient_stop = False
        self.relay_ok = False
        self.last_watchdog_change_s = -math.inf
        self.count_offset = [0] * N_AXES
        self.index_seen = np.zeros(N_AXES, dtype=bool)
        self.index_counts = np.zeros(N_AXES, dtype=np.uint32)


class SimulatedEncoder:
    """PCI-1784-like: 32-bit up/down counters of each motor's encoder, with index latch."""

    def __init__(self, twin: Twin) -> None:
        self._twin = twin

    def read(self) -> np.ndarray:
        return self._twin._read_counts()

    def preset(self, counts: np.ndarray) -> None:
        self._twin._preset_counts(_channels(counts, "encoder.preset", integer=True))

    def read_index(self) -> IndexLatch:
        board = self._twin._board
        return IndexLatch(seen=board.index_seen.copy(), counts=board.index_counts.copy())

    def clear_index(self, axes: Sequence[int] | None = None) -> None:
        """Forget the latched pulses (of ``axes`` only, for an emulated drive's probe)."""
        board = self._twin._board
        chosen = slice(None) if axes is None else list(axes)
        board.index_seen[chosen] = False
        board.index_counts[chosen] = 0


class SimulatedDac:
    """PCI-1720-like: four 12-bit outputs over the configured range, held until written."""

    def __init__(self, twin: Twin) -> None:
        self._twin = twin

    def write(self, volts: np.ndarray) -> np.ndarray:
        cards = self._twin.robot.cards
        bits = cards.dac_bits
        lo, hi = cards.dac_range_v
        values = volts.tolist() if isinstance(volts, np.ndarray) else volts
        if len(values) != N_AXES:
            raise _channel_error(volts)
        try:
            floats = [float(v) for v in values]
        except TypeError:  # a nested sequence: not one value per channel
            raise _channel_error(volts) from None
        board = self._twin._board
        if not math.isfinite(sum(floats)):
            for channel, v in enumerate(floats):
                if not math.isfinite(v):
                    # Never output a value that was not meant: go to 0 V, then refuse.
                    board.codes_list, board.volts_list = dac_codes_list(
                        [0.0] * N_AXES, bits, lo, hi
                    )
                    raise CardError(f"analog output: channel {channel} value {v} is not finite")
        # Plain lists: written every control cycle; arrays are made on reading.
        board.codes_list, board.volts_list = dac_codes_list(floats, bits, lo, hi)
        return np.array(board.codes_list, dtype=np.int32)

    def read_back(self) -> np.ndarray:
        stuck = self._twin.faults.dac_stuck_volts
        if stuck is not None:
            return np.full(N_AXES, stuck)
        return np.array(self._twin._board.volts_list)

    def codes(self) -> np.ndarray:
        """The codes currently held, ``(4,)`` int."""
        return np.array(self._twin._board.codes_list, dtype=np.int32)


class SimulatedDigitalIO:
    """Brake release, amplifier enable and watchdog outputs; emergency-stop input."""

    def __init__(self, twin: Twin) -> None:
        self._twin = twin

    def write(
        self,
        *,
        brake_release: bool | Sequence[bool] | None = None,
        amplifier_enable: bool | None = None,
        watchdog: bool | None = None,
    ) -> None:
        board = self._twin._board
        if brake_release is not None:
            board.brake_release = brake_flags(brake_release, N_AXES)
        if amplifier_enable is not None:
            board.amplifier_enable = bool(amplifier_enable)
        if watchdog is not None and bool(watchdog) != board.watchdog:
            board.watchdog = bool(watchdog)
            board.last_watchdog_change_s = self._twin._physics.data.time
            if not board.relay_ok and not board.amplifier_enable:
                # The relay closes again only on a toggling watchdog with the
                # amplifier enable off: re-enabling is a deliberate act.
                board.relay_ok = True

    def read(self) -> DigitalInputs:
        board = self._twin._board
        # Read every cycle; the four possible answers are made once (they are immutable).
        return _INPUTS[board.emergency_stop, board.relay_ok, board.patient_stop]

    def outputs(self) -> DigitalOutputs:
        board = self._twin._board
        return DigitalOutputs(
            brakes_released=board.brake_release,
            amplifier_enable=board.amplifier_enable,
            watchdog=board.watchdog,
        )


_INPUTS = {
    (stop, relay, patient): DigitalInputs(
        emergency_stop=stop, watchdog_ok=relay, patient_stop=patient
    )
    for stop in (False, True)
    for relay in (False, True)
    for patient in (False, True)
}


class SimulatedCurrentSense:
    """The bridges' current-sense outputs (DRV8701 SO), as an analog input card reads them, A."""

    def __init__(self, twin: Twin) -> None:
        self._twin = twin

    def read(self) -> np.ndarray:
        return np.array(self._twin._current)


def _channel_error(volts: object) -> CardError:
    return CardError(f"dac.write: expected {N_AXES} channels, got shape {np.shape(volts)}")


def _channels(values: object, what: str, *, integer: bool = False) -> np.ndarray:
    arr = np.asarray(values, dtype=np.int64 if integer else float)
    if arr.shape != (N_AXES,):
        raise CardError(f"{what}: expected {N_AXES} channels, got shape {arr.shape}")
    return arr


class SimulatedForceSensor:
    """ATI Net F/T-like 6-axis sensor between the platform and the footplate (``ForceSensorCard``).

    Samples at ``robot.force_sensor.rate_hz`` on the twin's clock (sample ``k`` at
    ``k / rate``); a read returns the newest sample, ``STALE`` with the last value
    when none is new since the previous read. A sample is the wrench the
    footplate exerts on the sensor, in ``{s}`` (moment about its origin), plus a bias
    drawn at each reset, white noise, the quantisation step and the range's
    clipping (``SATURATED``), minus the software bias (:meth:`bias`).
    ``sequence`` counts the samples delivered since reset (1 for the first). Each
    sample is the mean of MuJoCo's reading over the physics steps since the previous
    one (the sensor's anti-aliasing: vibration of the platform at the loop's rate
    would otherwise alias into the 200 Hz samples as tens of newtons).
    """

    def __init__(self, twin: Twin) -> None:
        self._twin = twin
        spec = twin.robot.force_sensor
        self._rng = np.random.default_rng([twin._seed, FT_STREAM])
        self._period_s = 1.0 / spec.rate_hz
        self._rate_hz = spec.rate_hz
        self._noise = spec.wrench_noise.tolist()
        self._resolution = spec.wrench_resolution.tolist()
        self._range = spec.wrench_range.tolist()
        self._bias_std = np.concatenate([spec.bias_force_n, spec.bias_torque_nm])
        self.reset()

    def reset(self) -> None:
        """Power-up: a new bias (drawn from the sensor's own stream), no sample yet."""
        self.power_up_bias = (self._rng.standard_normal(6) * self._bias_std).tolist()
        self._tare = [0.0] * 6
        self._value = (0.0,) * 6
        self._raw = [0.0] * 6
        self._saturated = False
        self._sequence = 0
        self._last_due = -1
        self._last_sample_s = 0.0

    def _raw_now(self, t_s: float, *, mean: bool = True) -> tuple[list[float], bool]:
        """A new raw sample (before the software bias) and whether it saturated: the true
        wrench averaged over the sample's period (``mean``), or as it is now."""
        faults = self._twin.faults
        true = self._twin.sensor_mean_truth() if mean else self._twin.sensor_truth()
        noise = self._rng.standard_normal(6).tolist()
        raw = [true[i] + self.power_up_bias[i] + self._noise[i] * noise[i] for i in range(6)]
        if faults.ft_bias_drift_n_per_s:
            drift = faults.ft_bias_drift_n_per_s * (t_s - faults.ft_drift_start_s)
            for i in range(3):
                raw[i] += drift
        if faults.ft_saturation_offset is not None:
            for i in range(6):
                raw[i] += faults.ft_saturation_offset[i]
        saturated = False
        for i in range(6):
            limit, step = self._range[i], self._resolution[i]
            if raw[i] >= limit or raw[i] <= -limit:
                raw[i] = limit if raw[i] > 0.0 else -limit
                saturated = True
            else:
                raw[i] = round(raw[i] / step) * step
        return raw, saturated

    def read(self) -> ForceSample:
        twin = self._twin
        faults = twin.faults
        t_s = twin._physics.data.time
        due = math.floor(t_s * self._rate_hz + 1e-9)
        if due > self._last_due and not faults.ft_silent_now:
            self._last_due = due
            self._last_sample_s = due * self._period_s
            if not (faults.ft_frozen_now and self._sequence > 0):
                self._raw, self._saturated = self._raw_now(t_s)
            self._sequence += 1
            tare = self._tare
            self._value = tuple(self._raw[i] - tare[i] for i in range(6))
            status = ForceStatus.SATURATED if self._saturated else ForceStatus.OK
            return ForceSample(status, self._value, self._sequence, 0)
        if self._sequence == 0:
            status = ForceStatus.NOT_STARTED
        else:
            status = ForceStatus.STALE
            if self._saturated:
                status |= ForceStatus.SATURATED
        if t_s - self._last_sample_s > FT_SILENT_AFTER_S:
            status |= ForceStatus.SILENT
        return ForceSample(status, self._value, self._sequence, 0)

    def bias(self) -> None:
        """Zero the sensor at the present load (the Net F/T's software bias): later
        samples have the raw value of a sample taken now subtracted."""
        self._tare, _ = self._raw_now(self._twin._physics.data.time, mean=False)
