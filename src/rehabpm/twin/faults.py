"""Fault injection into the twin: broken hardware and the outside world (``twin.faults``)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from rehabpm.twin.physics import N_AXES

if TYPE_CHECKING:
    from rehabpm.twin.twin import Twin

__all__ = ["TwinFaults"]


class TwinFaults:
    """Fault injection (the outside world and broken hardware, not the controller).

    Every fault stays until cleared; ``Twin.reset`` clears them all.
    """

    def __init__(self, twin: Twin) -> None:
        self._twin = twin
        self.clear()

    def clear(self) -> None:
        self.frozen_counts: list[int | None] = [None] * N_AXES
        self.encoder_dead = False
        self.runaway_volts: list[float | None] | None = None
        self.powered = True
        self.dac_stuck_volts: float | None = None
        self.ft_silent_now = False
        self.ft_frozen_now = False
        self.ft_saturation_offset: list[float] | None = None
        self.ft_bias_drift_n_per_s = 0.0
        self.ft_drift_start_s = 0.0
        self.relay_welded = False
        self.stuck_brakes: frozenset[int] = frozenset()

    def freeze_encoder(self, axis: int) -> None:
        """Channel ``axis`` keeps reporting its present count (a cut encoder cable)."""
        self.frozen_counts[axis] = int(self._twin._read_counts()[axis])

    def encoder_jump(self, axis: int, counts: int) -> None:
        """Channel ``axis`` jumps by ``counts`` (electrical noise on A/B)."""
        self._twin._board.count_offset[axis] += int(counts)

    def kill_encoder_card(self) -> None:
        """Every read of the counter card fails."""
        self.encoder_dead = True

    def motor_runaway(self, axis: int, volts: float) -> None:
        """While enabled, axis ``axis``'s bridge applies ``volts`` whatever the command.

        (A failed input stage of the amplifier; removing the enable still stops it.)
        """
        runaway = [None] * N_AXES if self.runaway_volts is None else list(self.runaway_volts)
        runaway[axis] = float(volts)
        self.runaway_volts = runaway

    def weaken_brake(self, axis: int, fraction: float) -> None:
        """Axis ``axis``'s brake holds only ``fraction`` of its rated force (a worn lining)."""
        if not 0.0 <= fraction <= 1.0:
            raise ValueError(f"weaken_brake: fraction {fraction} is not within [0, 1]")
        twin = self._twin
        twin._holding_n[axis] = fraction * twin.robot.drives.brake_holding_force_n[axis]

    def stick_brake(self, axis: int) -> None:
        """Axis ``axis``'s brake stays engaged whatever its output (a brake that will not
        release: the axis is held fast)."""
        self.stuck_brakes = self.stuck_brakes | {int(axis)}

    def weld_watchdog_relay(self) -> None:
        """The watchdog relay's contacts are welded: it no longer opens on a timeout."""
        self.relay_welded = True

    def stick_dac(self, volts: float) -> None:
        """The analog card reads back ``volts`` on every channel (a failed output stage)."""
        self.dac_stuck_volts = float(volts)

    def power_loss(self) -> None:
        """Mains off: drives and brake coils unpowered (brakes engage), counters lost."""
        self.powered = False
        board = self._twin._board
        board.relay_ok = False

    def power_restore(self) -> None:
        """Mains back: the cards restart with counters at 0 where the robot now is."""
        self.powered = True
        twin = self._twin
        q = twin._q_list()
        twin._q0_list = list(q)
        twin._board.count_offset = [0] * N_AXES
        self.frozen_counts = [None] * N_AXES

    # -- force sensor ------------------------------------------------------ #

    def ft_silent(self) -> None:
        """The force sensor sends nothing more: reads are STALE, SILENT after 25 ms."""
        self.ft_silent_now = True

    def ft_saturate(self, offset_n: float = 5000.0, offset_nm: float = 0.0) -> None:
        """A large offset on every force axis (and ``offset_nm`` on every moment axis):
        the sensor saturates (a damaged gauge, an overload)."""
        self.ft_saturation_offset = [float(offset_n)] * 3 + [float(offset_nm)] * 3

    def ft_frozen(self) -> None:
        """New sequence numbers keep coming, all with the last value (a hung converter)."""
        self.ft_frozen_now = True

    def ft_bias_drift(self, n_per_s: float) -> None:
        """An offset growing by ``n_per_s`` N per second on every force axis, from now
        (thermal drift of the gauges)."""
        self.ft_bias_drift_n_per_s = float(n_per_s)
        self.ft_drift_start_s = float(self._twin._physics.data.time)
