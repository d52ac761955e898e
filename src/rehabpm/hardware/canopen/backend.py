"""The controller's side of CiA 402 drives over CANopen, behind the card protocols.

:class:`CanopenDrives` brings the drives up in the order the canopen maintainers advise
(PDOs configured before the 402 state machine is touched) and hands the controller the
three cards it already knows, so its components are unchanged:

* :attr:`CanopenDrives.encoder` (``EncoderCounter``): each drive's position actual
  (0x6064, counts), as a 32-bit up/down counter with a preset offset. Reading it sends
  the cycle's SYNC and waits for the drives' TPDOs, so the positions are sampled when
  the controller asks, as the counter card's are. Its index latch is each drive's touch
  probe 1 armed on the encoder's index pulse (0x60B8-0x60BA), read by SDO: for homing
  and the bring-up, not for the cycle.
* :attr:`CanopenDrives.dac` (``AnalogOutput``): volts become the target torque (0x6071,
  per mille of the motor's rated torque) at ``per_mille_per_volt`` (default 100: +-10 V
  is +-rated torque, as an analog torque-mode amplifier takes it), rounded to a per mille
  and saturated at +-1000; sent at once in the RPDO.
* :attr:`CanopenDrives.dio` (``DigitalIO``): amplifier enable runs the enable sequence
  (shutdown, switch on, enable operation; off: shutdown), brake release clears the "set
  brake" bit of 0x60FE:01; the watchdog output has no wire (the controller's heartbeat
  is the watchdog: drives quick-stop on their own when it stops). ``emergency_stop``
  reads True while any drive is quick-stopped (its own stop, e.g. its STO input or a
  lost heartbeat); ``watchdog_ok`` while every drive answered the last SYNC and none is
  in *Fault*.

:meth:`CanopenDrives.close` stops in the safe order of docs/hardware.md: zero torque,
then brakes, then disable (shutdown, disable voltage), then NMT stop.
"""

from __future__ import annotations

import math
import struct
import threading
import time
from collections.abc import Sequence

import canopen
import numpy as np

from rehabpm.hardware.canopen import EDS_PATH
from rehabpm.hardware.canopen.statemachine import (
    CW_DISABLE_VOLTAGE,
    CW_ENABLE_OPERATION,
    CW_SHUTDOWN,
    CW_SWITCH_ON,
    TOUCH_PROBE_INDEX,
    TS_POSITIVE_STORED,
    State,
    state_from_statusword,
)
from rehabpm.hardware.cards import (
    CardError,
    DigitalInputs,
    DigitalOutputs,
    IndexLatch,
    brake_flags,
)

__all__ = ["CanopenDrives", "DriveError"]

CYCLIC_SYNCHRONOUS_TORQUE = 10
"""0x6060 modes of operation: cyclic synchronous torque (CiA 402)."""

BRAKE_SET = 0x1
"""0x60FE:01 bit 0, "set brake": 1 engages the holding brake."""

RATED_PER_MILLE = 1000

_TPDO1 = struct.Struct("<Hih")  # statusword, position actual, torque actual
_TPDO2 = struct.Struct("<i")  # velocity actual
_RPDO1 = struct.Struct("<HhI")  # controlword, target torque, digital outputs (0x60FE:01)


class DriveError(RuntimeError):
    """A drive did not do what it was told (names the drive and its statusword)."""


class _Drive:
    """The backend's view of one drive: its RemoteNode, PDO variables and last TPDOs."""

    def __init__(self, node: canopen.RemoteNode) -> None:
        self.node = node
        self.statusword = 0
        self.position = 0
        self.velocity = 0
        self.torque = 0
        self.synced = 0  # the SYNC number of the last TPDO set received
        self.rpdo_cob_id = 0
        self.cw_var: canopen.pdo.PdoVariable | None = None
        self.torque_var: canopen.pdo.PdoVariable | None = None
        self.outputs_var: canopen.pdo.PdoVariable | None = None

    @property
    def state(self) -> State | None:
        return state_from_statusword(self.statusword)


class CanopenDrives:
    """CiA 402 drives on one CAN bus, as the controller's encoder, DAC and digital I/O.

    Args:
        node_ids: the drives' node ids, one per axis in the axes' order.
        network: a connected ``canopen.Network`` to use (not disconnected by close);
            else one is connected to ``channel`` on ``interface``.
        sync_period_s: the loop's period: the SYNC rate, and how long a cycle waits for
            the drives' TPDOs after its SYNC.
        heartbeat_s: the controller's heartbeat period (producer, node
            ``controller_node_id``) and the drives' (0x1017).
        consumer_timeout_s: how long a drive waits for the controller's heartbeat
            before it acts (0x1016; default three heartbeat periods).
        per_mille_per_volt: the DAC adapter's scale, per mille of rated torque per volt.
        enable_timeout_s: how long each step of the enable sequence may take.
    """

    def __init__(
        self,
        node_ids: Sequence[int],
        *,
        network: canopen.Network | None = None,
        channel: str | None = None,
        interface: str = "socketcan",
        bitrate: int | None = None,
        sync_period_s: float,
        heartbeat_s: float,
        consumer_timeout_s: float | None = None,
        controller_node_id: int = 0x7F,
        per_mille_per_volt: float = 100.0,
        enable_timeout_s: float = 0.5,
        eds: str = str(EDS_PATH),
    ) -> None:
        if network is None:
            if channel is None:
                raise ValueError("CanopenDrives: give a connected network or a channel")
            kwargs = {} if bitrate is None else {"bitrate": bitrate}
            network = canopen.Network().connect(channel=channel, interface=interface, **kwargs)
            self._owns_network = True
        else:
            self._owns_network = False
        self.network = network
        self.sync_period_s = sync_period_s
        self.heartbeat_s = heartbeat_s
        self.consumer_timeout_s = (
            3 * heartbeat_s if consumer_timeout_s is None else consumer_timeout_s
        )
        self.controller_node_id = controller_node_id
        self.per_mille_per_volt = per_mille_per_volt
        self.enable_timeout_s = enable_timeout_s
        self.drives = [_Drive(network.add_node(node_id, eds)) for node_id in node_ids]
        self._received = threading.Condition()
        self._sync_count = 0
        self._missed = False
        self._heartbeat: canopen.network.PeriodicMessageTask | None = None
        self._controlword = CW_DISABLE_VOLTAGE
        self._target = [0] * len(self.drives)
        self._brake_released = [False] * len(self.drives)
        self._amplifier_enabled = False
        self._watchdog = False
        self._offset = [0] * len(self.drives)
        self.encoder = _Encoder(self)
        self.dac = _TorqueOutput(self)
        self.dio = _DigitalIO(self)

    # ------------------------------------------------------------------ start and stop

    def start(self) -> None:
        """NMT pre-operational, SDO configuration (heartbeats, mode, safe outputs, PDO
        maps), the controller's heartbeat, NMT operational. The drives stay disabled."""
        self.network.nmt.send_command(0x80)  # all nodes to pre-operational
        # The heartbeat runs before the drives start consuming it.
        self._heartbeat = self.network.send_periodic(
            0x700 + self.controller_node_id, bytes([0x05]), self.heartbeat_s
        )
        heartbeat_ms = max(1, round(self.heartbeat_s * 1000))
        consumer_ms = max(1, round(self.consumer_timeout_s * 1000))
        for drive in self.drives:
            sdo = drive.node.sdo
            sdo[0x6071].raw = 0
            sdo[0x60FE][1].raw = BRAKE_SET
            sdo[0x6060].raw = CYCLIC_SYNCHRONOUS_TORQUE
            sdo[0x1017].raw = heartbeat_ms
            sdo[0x1016][1].raw = (self.controller_node_id << 16) | consumer_ms
            sdo[0x60B8].raw = TOUCH_PROBE_INDEX
            self._configure_pdos(drive)
        self.network.nmt.send_command(0x01)  # all nodes to operational
        for drive in self.drives:  # NMT has no answer: the drives' heartbeats tell
            deadline = time.monotonic() + self.enable_timeout_s
            while drive.node.nmt.state != "OPERATIONAL":
                if time.monotonic() > deadline:
                    raise DriveError(
                        f"drive {drive.node.id}: not operational within "
                        f"{self.enable_timeout_s} s of NMT start "
                        f"(heartbeat: {drive.node.nmt.state})"
                    )
                time.sleep(0.001)

    def _configure_pdos(self, drive: _Drive) -> None:
        node = drive.node
        node.tpdo.read()
        node.rpdo.read()
        tpdo1, tpdo2 = node.tpdo[1], node.tpdo[2]
        tpdo1.clear()
        for index in (0x6041, 0x6064, 0x6077):
            tpdo1.add_variable(index)
        tpdo2.clear()
        tpdo2.add_variable(0x606C)
        for tpdo in (tpdo1, tpdo2):
            tpdo.trans_type = 1  # on every SYNC
            tpdo.enabled = True
        rpdo = node.rpdo[1]
        rpdo.clear()
        drive.cw_var = rpdo.add_variable(0x6040)
        drive.torque_var = rpdo.add_variable(0x6071)
        drive.outputs_var = rpdo.add_variable(0x60FE, 1)
        rpdo.trans_type = 255  # applied on receipt: it is sent right after the SYNC
        rpdo.enabled = True
        drive.rpdo_cob_id = rpdo.cob_id
        node.tpdo.save()
        node.rpdo.save()
        tpdo2.add_callback(lambda pdo_map, drive=drive: self._on_tpdo(drive))

    def _on_tpdo(self, drive: _Drive) -> None:
        # TPDO2 follows TPDO1 on the bus: both are in when it arrives. The maps are the
        # ones _configure_pdos wrote, so their bytes are unpacked at once (the library's
        # per-variable decoding costs more than the rest of the cycle's work).
        tpdo1, tpdo2 = drive.node.tpdo[1], drive.node.tpdo[2]
        status, position, torque = _TPDO1.unpack_from(tpdo1.data)
        (velocity,) = _TPDO2.unpack_from(tpdo2.data)
        with self._received:
            drive.statusword = status
            drive.position = position
            drive.torque = torque
            drive.velocity = velocity
            drive.synced = self._sync_count
            self._received.notify_all()

    def enable(self) -> None:
        """Shutdown, switch on, enable operation, every drive at each step, each step
        confirmed by the statusword within ``enable_timeout_s``.

        Raises:
            DriveError: a drive did not reach a step's state (names it and its statusword).
        """
        for word, state in (
            (CW_SHUTDOWN, State.READY_TO_SWITCH_ON),
            (CW_SWITCH_ON, State.SWITCHED_ON),
            (CW_ENABLE_OPERATION, State.OPERATION_ENABLED),
        ):
            self._command_all(word, state)
        self._amplifier_enabled = True

    def disable(self) -> None:
        """Torque off and the brakes on, then shutdown (the power stages off)."""
        self._amplifier_enabled = False
        self._target = [0] * len(self.drives)
        self._brake_released = [False] * len(self.drives)
        self._send_rpdos()
        self._command_all(CW_SHUTDOWN, None)

    def _command_all(self, word: int, state: State | None) -> None:
        self._controlword = word
        for drive in self.drives:
            drive.node.sdo[0x6040].raw = word
        if state is None:
            return
        for drive in self.drives:
            deadline = time.monotonic() + self.enable_timeout_s
            while True:
                statusword = drive.node.sdo[0x6041].raw
                reached = state_from_statusword(statusword)
                if reached is state:
                    drive.statusword = statusword
                    break
                if time.monotonic() > deadline:
                    name = reached.name if reached is not None else "no state"
                    raise DriveError(
                        f"drive {drive.node.id}: controlword 0x{word:04X} did not reach "
                        f"{state.name} within {self.enable_timeout_s} s: statusword "
                        f"0x{statusword:04X} ({name})"
                    )
                time.sleep(0.001)

    def close(self) -> None:
        """The safe order: zero torque, then the brakes, then disable (shutdown, disable
        voltage), then NMT stop; the heartbeat last. Each step is an SDO write to every
        drive, confirmed, so the order holds on the bus."""
        try:
            for drive in self.drives:
                drive.node.sdo[0x6071].raw = 0
            self._target = [0] * len(self.drives)
            for drive in self.drives:
                drive.node.sdo[0x60FE][1].raw = BRAKE_SET
            self._brake_released = [False] * len(self.drives)
            self._command_all(CW_SHUTDOWN, None)
            self._command_all(CW_DISABLE_VOLTAGE, None)
            self._amplifier_enabled = False
            self.network.nmt.send_command(0x02)  # all nodes stopped
        finally:
            if self._heartbeat is not None:
                self._heartbeat.stop()
                self._heartbeat = None
            if self._owns_network:
                self.network.disconnect()

    # ------------------------------------------------------------------ the cycle

    def sync(self) -> bool:
        """Send the cycle's SYNC and wait (up to one ``sync_period_s``) for every drive's
        TPDOs; False when one did not answer (``watchdog_ok`` then reads False)."""
        with self._received:
            self._sync_count += 1
            count = self._sync_count
        self.network.sync.transmit()
        with self._received:
            ok = self._received.wait_for(
                lambda: all(d.synced == count for d in self.drives), self.sync_period_s
            )
        self._missed = not ok
        return ok

    def _send_rpdos(self) -> None:
        send = self.network.send_message
        for drive, target, released in zip(
            self.drives, self._target, self._brake_released, strict=True
        ):
            # RPDO1 as _configure_pdos mapped it: controlword, target torque, 0x60FE:01.
            outputs = 0 if released else BRAKE_SET
            send(drive.rpdo_cob_id, _RPDO1.pack(self._controlword, target, outputs))

    def states(self) -> list[State | None]:
        """Each drive's state as its last statusword reported it."""
        return [drive.state for drive in self.drives]

    def stop_heartbeat(self) -> None:
        """Stop the controller's heartbeat (what a dead controller does; for tests)."""
        if self._heartbeat is not None:
            self._heartbeat.stop()
            self._heartbeat = None


class _Encoder:
    """``EncoderCounter``: the drives' position actual as 32-bit counters."""

    def __init__(self, drives: CanopenDrives) -> None:
        self._drives = drives

    def read(self) -> np.ndarray:
        self._drives.sync()
        d = self._drives
        return np.array(
            [(x.position + o) % (1 << 32) for x, o in zip(d.drives, d._offset, strict=True)],
            dtype=np.uint32,
        )

    def preset(self, counts: np.ndarray) -> None:
        d = self._drives
        values = np.asarray(counts, dtype=np.int64)
        if values.shape != (len(d.drives),):
            raise CardError(
                f"encoder.preset: expected {len(d.drives)} channels, got {values.shape}"
            )
        d._offset = [int(c) - x.position for c, x in zip(values.tolist(), d.drives, strict=True)]

    def read_index(self) -> IndexLatch:
        """Each drive's touch probe 1 (0x60B9 bit 1, 0x60BA), by SDO, as counter values."""
        d = self._drives
        seen, counts = [], []
        for drive, offset in zip(d.drives, d._offset, strict=True):
            latched = bool(drive.node.sdo[0x60B9].raw & TS_POSITIVE_STORED)
            seen.append(latched)
            counts.append((drive.node.sdo[0x60BA].raw + offset) % (1 << 32) if latched else 0)
        return IndexLatch(seen=np.array(seen), counts=np.array(counts, dtype=np.uint32))

    def clear_index(self) -> None:
        """Re-arm every drive's touch probe (disable, then enable it: the latch is cleared)."""
        for drive in self._drives.drives:
            drive.node.sdo[0x60B8].raw = 0
            drive.node.sdo[0x60B8].raw = TOUCH_PROBE_INDEX


class _TorqueOutput:
    """``AnalogOutput``: volts as target torque, per mille of rated (see the module)."""

    def __init__(self, drives: CanopenDrives) -> None:
        self._drives = drives

    def write(self, volts: np.ndarray) -> np.ndarray:
        d = self._drives
        values = volts.tolist() if isinstance(volts, np.ndarray) else list(volts)
        if len(values) != len(d.drives):
            raise CardError(f"dac.write: expected {len(d.drives)} channels, got {len(values)}")
        scale = d.per_mille_per_volt
        targets = []
        for channel, v in enumerate(values):
            if not math.isfinite(v):
                d._target = [0] * len(d.drives)
                d._send_rpdos()
                raise CardError(f"analog output: channel {channel} value {v} is not finite")
            code = round(v * scale)
            targets.append(max(-RATED_PER_MILLE, min(RATED_PER_MILLE, code)))
        d._target = targets
        d._send_rpdos()
        return np.array(targets, dtype=np.int32)

    def read_back(self) -> np.ndarray:
        d = self._drives
        return np.array(d._target, dtype=float) / d.per_mille_per_volt


class _DigitalIO:
    """``DigitalIO``: amplifier enable and brake release as the drives' state and 0x60FE."""

    def __init__(self, drives: CanopenDrives) -> None:
        self._drives = drives

    def write(
        self,
        *,
        brake_release: bool | Sequence[bool] | None = None,
        amplifier_enable: bool | None = None,
        watchdog: bool | None = None,
    ) -> None:
        d = self._drives
        if watchdog is not None:
            d._watchdog = bool(watchdog)  # no wire: the heartbeat is the watchdog
        if amplifier_enable is not None and bool(amplifier_enable) != d._amplifier_enabled:
            if amplifier_enable:
                d.enable()
            else:
                d.disable()
        if brake_release is not None:
            d._brake_released = list(brake_flags(brake_release, len(d.drives)))
            d._send_rpdos()

    def read(self) -> DigitalInputs:
        states = self._drives.states()
        return DigitalInputs(
            emergency_stop=State.QUICK_STOP_ACTIVE in states,
            watchdog_ok=not self._drives._missed and State.FAULT not in states,
        )

    def outputs(self) -> DigitalOutputs:
        d = self._drives
        return DigitalOutputs(
            brakes_released=tuple(d._brake_released),
            amplifier_enable=d._amplifier_enabled,
            watchdog=d._watchdog,
        )
