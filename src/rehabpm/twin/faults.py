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
