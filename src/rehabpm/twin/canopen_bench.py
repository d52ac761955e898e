"""Emulated CiA 402 drives on a virtual CAN bus, backed by the twin.

What ``[hardware] backend = "canopen"`` without a ``channel`` runs on: four
:class:`~rehabpm.hardware.canopen.emulator.EmulatedDrive` on python-can's
``virtual`` bus (in this process), whose motors are the twin's. Each drive reads
its axis's counter as the motor's angle and its true speed, and gives its torque
back to the twin's analog output at the backend's scale (per mille of the EDS's
rated torque per volt), with the twin's brakes and enable following the drives'
states. The controller sees only the backend's adapters.

:meth:`DriveBench.before_period` (the plant's hook, on the loop's thread) waits
until this cycle's torque commands have reached the drives, then writes them to
the twin: a lockstep run stays deterministic whatever the bus thread's timing. The
wait ends when the drives apply the command (they notify it). In lockstep its bound,
``LOCKSTEP_WAIT_S``, only ends a hang, and so does the backend's wait for the drives'
TPDOs after each SYNC: bounds of 50 ms made periods "late", and the SYNC unanswered (the
watchdog open, a DRIVE_POWER_LOST stop), whenever the machine stalled this process for
that long, though the bus thread had had no turn to run. On the real-time executor both
waits are the period's (at least 50 ms), as with drives on a real bus.
"""

from __future__ import annotations

import threading
import time
import uuid

import canopen
import numpy as np

from rehabpm.hardware.canopen.backend import CanopenDrives
from rehabpm.hardware.canopen.emulator import EmulatedDrive
from rehabpm.hardware.canopen.statemachine import State
from rehabpm.hardware.canopen.virtual_bus import FrameSharingVirtualBus
from rehabpm.twin.twin import Twin

__all__ = ["RATED_TORQUE_NM", "CanopenOnTwin", "DriveBench", "virtual_network"]

RATED_TORQUE_NM = 1.0
"""0x6076 of the shipped EDS (1000 mN m): per mille of target torque are of this."""

LOCKSTEP_WAIT_S = 2.0
"""In a lockstep run, the longest a cycle waits for the emulated drives (their TPDOs
after the SYNC, their taking the torque command): a hang's bound, not a deadline."""


def virtual_network(channel: str) -> canopen.Network:
    """A ``canopen.Network`` on the in-process virtual bus ``channel``
    (:class:`~rehabpm.hardware.canopen.virtual_bus.FrameSharingVirtualBus`)."""
    network = canopen.Network()
    network.NOTIFIER_CYCLE = 0.02
    network.bus = FrameSharingVirtualBus(channel=channel)
    return network.connect()


class DriveBench:
    """Four emulated drives on a new virtual bus ``channel``, their motors the twin's."""

    def __init__(
        self,
        twin: Twin,
        node_ids: tuple[int, ...] = (1, 2, 3, 4),
        *,
        per_mille_per_volt: float = 100.0,
        wait_s: float = LOCKSTEP_WAIT_S,
    ) -> None:
        self.twin = twin
        self.channel = f"rehabpm-drives-{uuid.uuid4().hex}"
        self.per_mille_per_volt = per_mille_per_volt
        self.wait_s = wait_s
        self.counts_per_rad = twin.robot.cards.counts_per_motor_rad
        self.rad_per_m = twin.robot.drives.motor_rad_per_m.tolist()
        self.volts = [0.0] * 4
        self.brakes = [True] * 4
        self._changed = threading.Condition()  # the drives applied a command
        self.late_periods = 0
        self.sent: object = None
        """The backend's DAC adapter (its ``read_back``: the commands sent); set by the runner."""
        self._truth = np.zeros(12)
        self._sampled_at = float("nan")
        self._counts = [0] * 4
        # The watchdog relay closes on a toggle with the amplifiers off: the drives' side
        # of the cabinet is live before the controller enables them.
        twin.dio.write(amplifier_enable=False, watchdog=True)
        self.network = virtual_network(self.channel)
        self.drives = [
            EmulatedDrive(
                node_id, self.network,
                motor_angle_rad=lambda k=k: self._angle(k),
                motor_speed_rad_s=lambda k=k: self._speed(k),
                apply=lambda torque, brake, k=k: self._apply(k, torque, brake),
                counts_per_rad=self.counts_per_rad,
                index_latch=lambda k=k: self._index(k),
                arm_index=lambda k=k: self.twin.encoder.clear_index(axes=(k,)),
            )
            for k, node_id in enumerate(node_ids)
        ]  # fmt: skip

    def _sample(self) -> None:
        # Every drive answers each SYNC from the same instant of the twin: read it once.
        now = self.twin.time_s
        if now != self._sampled_at:
            self._sampled_at = now
            self._counts = self.twin.encoder.read().tolist()
            self.twin.actuated_truth(self._truth)

    def _angle(self, axis: int) -> float:
        self._sample()
        counts = self._counts[axis]
        signed = counts - (1 << 32) if counts >= 1 << 31 else counts
        return signed / self.counts_per_rad

    def _index(self, axis: int) -> int | None:
        board = self.twin._board  # the twin's own latch, looked at on every SYNC
        if not board.index_seen[axis]:
            return None
        counts = int(board.index_counts[axis])
        return counts - (1 << 32) if counts >= 1 << 31 else counts

    def _speed(self, axis: int) -> float:
        self._sample()
        return float(self._truth[4 + axis]) * self.rad_per_m[axis]

    def _apply(self, axis: int, torque_nm: float, brake_engaged: bool) -> None:
        with self._changed:
            self.volts[axis] = torque_nm / RATED_TORQUE_NM * 1000.0 / self.per_mille_per_volt
            self.brakes[axis] = brake_engaged
            self._changed.notify_all()

    def _applied(self) -> list[float]:
        return [0.0 if b else v for v, b in zip(self.volts, self.brakes, strict=True)]

    def before_period(self, twin: Twin, time_s: float) -> None:
        """This cycle's torque commands, once they reached the drives, onto the twin."""
        if self.sent is not None:
            sent = self.sent.read_back().tolist()
            with self._changed:
                deadline = None
                while not self._arrived(sent):
                    if deadline is None:
                        deadline = time.monotonic() + self.wait_s
                    remaining_s = deadline - time.monotonic()
                    if remaining_s <= 0.0:
                        self.late_periods += 1
                        break
                    self._changed.wait(remaining_s)  # until a drive applies a command
        self.apply_to_twin()

    def _arrived(self, sent: list[float]) -> bool:
        """Whether every drive applies ``sent`` (volts), or holds its brake."""
        applied = self._applied()
        return all(b or abs(a - s) < 1e-9 for a, s, b in zip(applied, sent, self.brakes,
                                                               strict=True))  # fmt: skip

    def apply_to_twin(self) -> None:
        """The drives' states onto the twin: enable, brakes, and the torque as DAC volts."""
        twin = self.twin
        enabled = all(d.state is State.OPERATION_ENABLED for d in self.drives)
        twin.dio.write(
            watchdog=not twin.dio.outputs().watchdog,
            amplifier_enable=enabled,
            brake_release=tuple(not b for b in self.brakes),
        )
        twin.dac.write(np.array(self._applied()))

    def close(self) -> None:
        for drive in self.drives:
            drive.close()
        self.network.disconnect()


class CanopenOnTwin:
    """``[hardware] backend = "canopen"`` without a bus: emulated CiA 402 drives on a
    virtual bus backed by the twin (``twin.canopen_bench``), and the backend
    (``hardware.canopen.CanopenDrives``) whose adapters the components get as their
    encoder, DAC and digital I/O. Started (NMT, SDO, PDO maps) here; enabled by the
    actuator card's start; closed in the safe order after the run."""

    name = "canopen_emulation"
    """Where ``summary.json``'s attachments hold :meth:`report`."""

    def __init__(self, twin: Twin, settings, period_s: float, *, lockstep: bool = True) -> None:
        # How long a cycle waits for the drives: a lockstep period is not held to the wall
        # clock, and a busy machine must not make it a fault (the module's docstring).
        wait_s = LOCKSTEP_WAIT_S if lockstep else max(period_s, 0.05)
        self.bench = DriveBench(twin, tuple(settings.node_ids), wait_s=wait_s)
        try:
            self.network = virtual_network(self.bench.channel)
            self.backend = CanopenDrives(
                tuple(settings.node_ids), network=self.network,
                sync_period_s=wait_s, heartbeat_s=settings.heartbeat_s,
                # The drives judge the heartbeat on the wall clock, the loop may run slower.
                consumer_timeout_s=max(3.0 * settings.heartbeat_s, 0.5),
                per_mille_per_volt=self.bench.per_mille_per_volt,
            )  # fmt: skip
            self.bench.sent = self.backend.dac
            self.backend.start()
        except BaseException:
            if hasattr(self, "network"):
                self.network.disconnect()
            self.bench.close()
            raise

    def resources(self) -> dict:
        b = self.backend
        return {"encoder": b.encoder, "dac": b.dac, "dio": b.dio}

    def before_period(self, twin: Twin, time_s: float) -> None:
        self.bench.before_period(twin, time_s)

    def report(self) -> dict:
        """For ``summary.json``: the periods whose torque commands reached the emulated
        drives only after the bench stopped waiting (0 in a sound lockstep run)."""
        return {"late_periods": self.bench.late_periods, "channel": self.bench.channel}

    def close(self) -> None:
        """The backend's safe stop on the bus, then what the drives did onto the twin."""
        try:
            self.backend.close()
        finally:
            self.backend.stop_heartbeat()
            self.network.disconnect()
            self.bench.apply_to_twin()
            self.bench.close()
