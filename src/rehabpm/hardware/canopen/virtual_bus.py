"""python-can's ``virtual`` bus, handing each receiver a new frame instead of a deep copy.

:class:`FrameSharingVirtualBus` is python-can's ``VirtualBus`` (the same channels: any
virtual bus on the channel sees its frames, it sees theirs) whose ``send`` gives each
receiving queue a new ``can.Message`` built from the frame's fields. python-can's own
``send`` deep-copies the message for every receiver (about 45 us a frame here, more than
half of an emulated CANopen cycle: 17 frames per 1 kHz cycle with four drives). The data
are copied to an immutable ``bytes``, so a receiver still cannot change what another got.

Used by the drives the twin emulates (``twin.canopen_bench``) and the backend talking to
them; a bus between processes (``udp_multicast``, ``socketcan``) is python-can's own.
"""

from __future__ import annotations

import queue
import time

import can
from can.interfaces.virtual import VirtualBus

__all__ = ["FrameSharingVirtualBus"]


class FrameSharingVirtualBus(VirtualBus):
    """``VirtualBus`` whose ``send`` builds one new message per receiver (see the module)."""

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._check_if_open()
        timestamp = msg.timestamp if self.preserve_timestamps else time.time()
        data = bytes(msg.data)
        full = []
        for bus_queue in self.channel:
            if bus_queue is self.queue and not self.receive_own_messages:
                continue
            frame = can.Message(
                timestamp=timestamp, arbitration_id=msg.arbitration_id,
                is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                is_error_frame=msg.is_error_frame, channel=self.channel_id, dlc=msg.dlc,
                data=data, is_fd=msg.is_fd, is_rx=bus_queue is not self.queue,
                bitrate_switch=msg.bitrate_switch,
                error_state_indicator=msg.error_state_indicator, check=False,
            )  # fmt: skip
            try:
                bus_queue.put(frame, block=True, timeout=timeout)
            except queue.Full:
                full.append(bus_queue)
        if full:
            raise can.CanOperationError("Could not send message to one or more recipients")
