"""An emulated CiA 402 drive on a CANopen bus, backed by plain callables.

:class:`EmulatedDrive` is canopen's ``LocalNode`` built from the shipped EDS (SDO server,
NMT slave, producer heartbeat, PDOs) plus what the library leaves to the device: the CiA
402 state machine (:mod:`.statemachine`) driven from the object-write callbacks, the PDO
maps re-read from its object dictionary when NMT starts it (the master configures them
by SDO in pre-operational), the TPDOs published on each SYNC, and the consumer heartbeat.

The motor behind it is three callables, so a test can put the twin or a simple model
there: ``motor_angle_rad()`` and ``motor_speed_rad_s()`` read the axis's motor, and
``apply(torque_nm, brake_engaged)`` commands it. The drive applies its target torque
(0x6071, per mille of 0x6076) only in *Operation enabled* and with its brake output
released (0x60FE:01 bit 0 clear); in any other state it commands 0 N m and the brake.
When the consumer heartbeat (0x1016:01) of the controller is not received for its time,
it acts as 0x6007 says (quick stop by default) and so commands 0 N m and the brake.

Its touch probe 1 (0x60B8-0x60BA) latches the encoder's index pulse, when the motor
behind it has one (``index_latch``): armed by writing 0x60B8 with "enable", "trigger on
the encoder's zero impulse" and "sample on the positive edge", it reports in 0x60B9 bit 1
that a pulse was latched and in 0x60BA the position at that pulse, checked on each SYNC
(the last pulse in continuous mode, 0x60B8 bit 1; else the first after arming).

The statusword (0x6041) is the state machine's at every read, by SDO as in the TPDOs,
from boot on (*Switch on disabled*), whatever changed the state (a controlword by SDO or
RPDO, a lost heartbeat).

Callbacks run on the drive network's receive thread and the heartbeat monitor's thread;
one lock serialises them.
"""

from __future__ import annotations

import math
import struct
import threading
import time
from collections.abc import Callable

import canopen

from rehabpm.hardware.canopen import EDS_PATH
from rehabpm.hardware.canopen.statemachine import (
    TP_CONTINUOUS,
    TP_ENABLE,
    TP_POSITIVE_EDGE,
    TP_TRIGGER_INDEX,
    TP_TRIGGER_MASK,
    TS_ENABLED,
    TS_POSITIVE_STORED,
    AbortOption,
    Cia402StateMachine,
    State,
)

__all__ = ["EmulatedDrive"]


_NMT_START = 0x01
_SYNC_ID = 0x80
_BRAKE_BIT = 0x1
_PACK = {
    0x6041: struct.Struct("<H"),  # statusword
    0x6064: struct.Struct("<i"),  # position actual, counts
    0x606C: struct.Struct("<i"),  # velocity actual, counts/s
    0x6077: struct.Struct("<h"),  # torque actual, per mille
    0x6061: struct.Struct("<b"),  # modes of operation display
}


class EmulatedDrive:
    """One CiA 402 drive (node ``node_id``) on ``network``, its motor behind callables.

    Args:
        node_id: the drive's CANopen node id (1-127).
        network: a connected ``canopen.Network`` (the drives' side of the bus).
        motor_angle_rad: the motor's angle, rad (read on each SYNC).
        motor_speed_rad_s: the motor's speed, rad/s (read on each SYNC).
        apply: takes the torque to produce, N m, and whether the brake is engaged;
            called whenever either changes.
        counts_per_rad: encoder counts per motor radian (0x6064 = round(angle * this)).
        index_latch: the position (0x6064's counts) at the motor encoder's last index
            pulse since ``arm_index`` was called, or None; none given: no index pulse.
        arm_index: forgets the latched pulse (called when the touch probe is armed).
        monitor_period_s: the longest the heartbeat monitor sleeps (it wakes at the
            consumer time's deadline when that is sooner).
    """

    def __init__(
        self,
        node_id: int,
        network: canopen.Network,
        *,
        motor_angle_rad: Callable[[], float],
        motor_speed_rad_s: Callable[[], float],
        apply: Callable[[float, bool], None],
        counts_per_rad: float,
        index_latch: Callable[[], int | None] | None = None,
        arm_index: Callable[[], None] | None = None,
        monitor_period_s: float = 0.005,
    ) -> None:
        self.node = canopen.LocalNode(node_id, str(EDS_PATH))
        self.machine = Cia402StateMachine()
        self._angle = motor_angle_rad
        self._speed = motor_speed_rad_s
        self._apply = apply
        self._counts_per_rad = counts_per_rad
        self._index_latch = index_latch
        self._arm_index = arm_index
        self._probe_armed = False
        self._probe_continuous = False
        self._lock = threading.RLock()
        self._od_vars: dict[tuple[int, int], object] = {}
        self._tpdo_layouts: list[tuple[int, list[tuple[int, int, int]]]] = []
        self._command: tuple[float, bool] | None = None
        self._heartbeat_producer: int | None = None
        self._heartbeat_timeout_s = 0.0
        self._last_heartbeat_s = math.inf
        self.heartbeat_lost_at_s: float | None = None
        """``time.monotonic()`` when the controller's heartbeat was declared lost."""
        self.node.add_write_callback(self._on_write)
        self.node.add_read_callback(self._on_read)
        network.add_node(self.node)
        network.subscribe(0, self._on_nmt)
        network.subscribe(_SYNC_ID, self._on_sync)
        self._network = network
        self._rpdo_subscribed: set[int] = set()
        self._stop = threading.Event()
        self._monitor = threading.Thread(
            target=self._watch_heartbeat, args=(monitor_period_s,), daemon=True,
            name=f"drive{node_id}-heartbeat",
        )  # fmt: skip
        self._monitor.start()
        self._target_per_mille = 0
        self._command_motor()
        self.node.nmt.state = "INITIALISING"  # sends the boot-up message
        self.node.nmt.state = "PRE-OPERATIONAL"

    # ------------------------------------------------------------------ bus events

    def _on_write(self, index: int, subindex: int, od: object, data: bytes) -> None:
        with self._lock:
            if index == 0x6040:
                (word,) = struct.unpack("<H", data)
                self.machine.on_controlword(word)
            elif index == 0x1016 and subindex == 1:
                (entry,) = struct.unpack("<I", data)
                producer, time_ms = (entry >> 16) & 0x7F, entry & 0xFFFF
                self._set_consumer(producer, time_ms)
            elif index == 0x60B8:
                self._set_touch_probe(struct.unpack("<H", data)[0])
        if index in (0x6040, 0x6071, 0x60FE):
            # The LocalNode stores the value only after its callbacks: the command is
            # computed from the incoming bytes.
            self._command_motor(incoming=(index, subindex, data))

    def _on_read(self, index: int, subindex: int, od: object) -> int | None:
        # The statusword is the state machine's, read when asked: a copy stored on each
        # change read 0 (the EDS default) from boot until the first controlword.
        if index == 0x6041:
            with self._lock:
                return self.machine.statusword
        return None

    def _store(self, index: int, subindex: int, data: bytes) -> None:
        self.node.data_store.setdefault(index, {})[subindex] = bytes(data)

    def _value(self, index: int, subindex: int = 0) -> int:
        """The object's value as stored (or its default): the drive's own memory, read
        without the SDO layer (this runs on every SYNC and PDO)."""
        data = self.node.data_store.get(index, {}).get(subindex)
        od = self._od_vars.get((index, subindex))
        if od is None:
            obj = self.node.object_dictionary[index]
            od = obj if subindex == 0 and not hasattr(obj, "subindices") else obj[subindex]
            self._od_vars[(index, subindex)] = od
        if data is None:
            return od.default if od.default is not None else 0
        return od.decode_raw(data)

    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        command, target = data[0], data[1]
        if command == _NMT_START and target in (0, self.node.id):
            # The master configured the PDOs by SDO: take them from the dictionary.
            with self._lock:
                self.node.tpdo.read(from_od=False)
                self.node.rpdo.read(from_od=False)
                self._tpdo_layouts = [
                    (pdo_map.cob_id, [(v.index, v.subindex, v.length // 8) for v in pdo_map.map
                                      if v.length])
                    for pdo_map in self.node.tpdo.map.values() if pdo_map.enabled
                ]  # fmt: skip
                for pdo_map in self.node.rpdo.map.values():
                    if pdo_map.enabled and pdo_map.cob_id not in self._rpdo_subscribed:
                        pdo_map.add_callback(self._on_rpdo)
                        self._rpdo_subscribed.add(pdo_map.cob_id)

    def _on_rpdo(self, pdo_map: canopen.pdo.PdoMap) -> None:
        # What the write callbacks would do for each variable, done once for the whole
        # PDO: store the values, act on the controlword, then command the motor once.
        with self._lock:
            for var in pdo_map.map:
                if not var.length:
                    continue
                data = bytes(var.get_data())
                self._store(var.index, var.subindex, data)
                if var.index == 0x6040:
                    self.machine.on_controlword(struct.unpack("<H", data)[0])
                elif var.index == 0x60B8:
                    self._set_touch_probe(struct.unpack("<H", data)[0])
            self._command_motor()

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if self.node.nmt.state != "OPERATIONAL":
            return
        with self._lock:
            if self._probe_armed:
                self._check_touch_probe()
            position = round(self._angle() * self._counts_per_rad)
            velocity = round(self._speed() * self._counts_per_rad)
            values = {
                0x6041: self.machine.statusword,
                0x6064: position,
                0x606C: velocity,
                0x6077: self._torque_per_mille(),
                0x6061: self._value(0x6060),
            }
            for index, value in values.items():
                self._store(index, 0, _PACK[index].pack(value))
            # Each TPDO's bytes packed here, from the layout read at NMT start (the
            # library's per-variable setters cost more than the rest of the cycle).
            for cob_id, layout in self._tpdo_layouts:
                payload = b"".join(
                    _PACK[index].pack(values[index]) if index in values
                    else self.node.data_store.get(index, {}).get(subindex, bytes(size))
                    for index, subindex, size in layout
                )  # fmt: skip
                self._network.send_message(cob_id, payload)

    # ------------------------------------------------------------------ touch probe

    def _set_touch_probe(self, function: int) -> None:
        armed = (
            function & TP_ENABLE
            and function & TP_TRIGGER_MASK == TP_TRIGGER_INDEX
            and function & TP_POSITIVE_EDGE
        )
        self._probe_armed = bool(armed) and self._index_latch is not None
        self._probe_continuous = bool(function & TP_CONTINUOUS)
        self._store(0x60BA, 0, struct.pack("<i", 0))
        self._store(0x60B9, 0, struct.pack("<H", TS_ENABLED if self._probe_armed else 0))
        if self._probe_armed and self._arm_index is not None:
            self._arm_index()

    def _check_touch_probe(self) -> None:
        status = self._value(0x60B9)
        if status & TS_POSITIVE_STORED and not self._probe_continuous:
            return
        count = self._index_latch()
        if count is not None:
            self._store(0x60BA, 0, struct.pack("<i", count))
            self._store(0x60B9, 0, struct.pack("<H", TS_ENABLED | TS_POSITIVE_STORED))

    # ------------------------------------------------------------------ heartbeat

    def _set_consumer(self, producer: int, time_ms: int) -> None:
        self._heartbeat_producer = producer if time_ms else None
        self._heartbeat_timeout_s = time_ms / 1000.0
        self._last_heartbeat_s = time.monotonic()
        self.heartbeat_lost_at_s = None
        if producer and time_ms:
            self._network.subscribe(0x700 + producer, self._on_heartbeat)

    def _on_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if self._heartbeat_producer is not None and can_id == 0x700 + self._heartbeat_producer:
            self._last_heartbeat_s = time.monotonic()

    def _watch_heartbeat(self, period_s: float) -> None:
        # Sleep until the consumer time would run out (re-checked at least every
        # period_s, a new heartbeat moves it), so the loss is seen at its deadline.
        wait_s = period_s
        while not self._stop.wait(wait_s):
            wait_s = period_s
            if self._heartbeat_producer is None or self.heartbeat_lost_at_s is not None:
                continue
            now = time.monotonic()
            remaining_s = self._last_heartbeat_s + self._heartbeat_timeout_s - now
            if remaining_s > 0.0:
                wait_s = min(remaining_s, period_s)
                continue
            with self._lock:
                self.heartbeat_lost_at_s = now
                self.machine.heartbeat_lost(AbortOption(self._value(0x6007)))
                self._command_motor()

    # ------------------------------------------------------------------ the motor

    def _torque_per_mille(self) -> int:
        if self._command is None or self._command[1]:
            return 0
        return self._target_per_mille

    def _command_motor(self, incoming: tuple[int, int, bytes] | None = None) -> None:
        with self._lock:
            target = self._value(0x6071)
            outputs = self._value(0x60FE, 1)
            if incoming is not None:
                index, subindex, data = incoming
                if index == 0x6071:
                    (target,) = struct.unpack("<h", data)
                elif index == 0x60FE and subindex == 1:
                    (outputs,) = struct.unpack("<I", data)
            enabled = self.machine.torque_allowed
            brake = not enabled or bool(outputs & _BRAKE_BIT)
            self._target_per_mille = 0 if brake else target
            rated_nm = self._value(0x6076) / 1000.0
            command = (self._target_per_mille * rated_nm / 1000.0, brake)
            if command != self._command:
                self._command = command
                self._apply(*command)

    @property
    def state(self) -> State:
        """The drive's CiA 402 state."""
        with self._lock:
            return self.machine.state

    @property
    def brake_engaged(self) -> bool:
        """What the drive last commanded its brake."""
        with self._lock:
            return self._command is not None and self._command[1]

    def close(self) -> None:
        """Stop the heartbeat monitor and the drive's own heartbeat."""
        self._stop.set()
        self._monitor.join()
        self.node.nmt.stop_heartbeat()
