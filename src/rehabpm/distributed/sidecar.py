"""The DDS side of one group: ``python -m rehabpm.distributed.sidecar CONFIG.json``.

:class:`~rehabpm.distributed.transport.DistributedTransport` starts it for a
group's run. It publishes what the group's remote outputs offer as
:class:`~rehabpm.ros2.msgs.PortSample` (the sender's executor time, a
sequence number, the value) on each port's topic, offers what it receives to
the remote inputs' rings (counting lost samples by their sequence numbers),
and carries the groups' announcements (start instant, end, finished) on the
deployment's ``nodes`` topic.
"""

from __future__ import annotations

import json
import os
import sys
import time

import numpy as np
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

from rehabpm.distributed.plan import topic_of
from rehabpm.distributed.transport import CLOSED, MATCHED, READY, UPSTREAM_FINISHED
from rehabpm.ros2 import msgs as msg
from rehabpm.ros2.dds import NetworkOptions, participant, ros2_qos
from rehabpm.rt.shm import SharedBlock, SharedRing
from rehabpm.rt.sidecar import SidecarProcess, sidecar_main

__all__ = ["TransportSidecar", "main"]


class TransportSidecar(SidecarProcess):
    """Carries one group's remote ports and announcements over DDS."""

    def __init__(self, config: dict) -> None:
        super().__init__(config)
        self.network = NetworkOptions.from_dict(config["network"])
        self.control = self.attach(SharedRing, config["control"])
        self.report_block = self.attach(SharedBlock, config["report"])
        self.upstream = self.attach(SharedBlock, config["upstream_ends"])
        self.announce = self.attach(SharedBlock, config["announce"])
        self.inputs = [(i, self.attach(SharedRing, i["ring"])) for i in config["inputs"]]
        self.outputs = [(o, self.attach(SharedRing, o["ring"])) for o in config["outputs"]]
        self.received = [0] * len(self.inputs)
        self.lost = [0] * len(self.inputs)
        self.sent = [0] * len(self.outputs)

        self.realtime = "not asked"
        """Whether the process got its ``SCHED_FIFO`` priority (``config["priority"]``)."""

    def _take_priority(self) -> None:
        priority = self.config.get("priority")
        if priority is not None:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
                self.realtime = f"SCHED_FIFO {priority}"
            except (OSError, AttributeError) as exc:
                self.realtime = f"not taken: {exc}"

    def serve(self) -> None:
        self._take_priority()
        dp = participant(self.network)
        # Room for 2 s of samples at 1 kHz on both sides: a sidecar the machine stalls
        # catches up instead of losing samples (reliable delivery).
        qos = ros2_qos(2000)
        writers = [
            DataWriter(dp, Topic(dp, o["topic"], msg.PortSample, qos=qos), qos=qos)
            for o, _ in self.outputs
        ]
        readers = [
            DataReader(dp, Topic(dp, i["topic"], msg.PortSample, qos=qos), qos=qos)
            for i, _ in self.inputs
        ]
        state_qos = ros2_qos(8, transient_local=True)
        node_topic = Topic(
            dp,
            topic_of(self.config["deployment"], None, self.config.get("session", "")),
            msg.String,
            qos=state_qos,
        )
        node_writer = DataWriter(dp, node_topic, qos=state_qos)
        node_reader = DataReader(dp, node_topic, qos=state_qos)
        upstream_ends: dict[str, dict] = {}
        self.control.set_flag(READY)
        last_seq = [0] * len(self.inputs)
        next_seq = [1] * len(self.outputs)
        upstream = set(self.config["upstream"])
        matched = not writers
        while not self.control.flag(CLOSED):
            if not self.parent_alive():
                return  # the node died (e.g. killed): nothing to send for, say nothing
            busy = False
            if not matched:
                matched = all(w.get_publication_matched_status().current_count > 0 for w in writers)
                if matched:
                    self.control.set_flag(MATCHED)
            for k, (_, ring) in enumerate(self.outputs):
                for row in ring.drain():
                    sample = _sample(row, next_seq[k])
                    next_seq[k] += 1
                    writers[k].write(sample)
                    self.sent[k] += 1
                    busy = True
            for k, reader in enumerate(readers):
                for sample in reader.take(N=64):
                    if not isinstance(sample, msg.PortSample):
                        continue
                    if last_seq[k] and sample.sequence > last_seq[k] + 1:
                        self.lost[k] += sample.sequence - last_seq[k] - 1
                    last_seq[k] = sample.sequence
                    t = sample.stamp.sec + sample.stamp.nanosec * 1e-9
                    received = time.monotonic()
                    row = np.concatenate([[t, received, sample.time_s], sample.data])
                    self.inputs[k][1].offer(row)
                    self.received[k] += 1
                    busy = True
            for sample in node_reader.take(N=8):
                if isinstance(sample, msg.String):
                    state = json.loads(sample.data)
                    if state.get("group") not in upstream:
                        continue
                    if state.get("state") == "finished":
                        self.control.set_flag(UPSTREAM_FINISHED)
                    elif (
                        state.get("state") == "starting"
                        and state["start_at_wall_ns"] > time.time_ns() - 1_000_000_000
                    ):
                        # (An announcement of a start long past is another run's.)
                        upstream_ends[state["group"]] = {
                            "start_at_wall_ns": state["start_at_wall_ns"],
                            "ends_at_s": state.get("ends_at_s"),
                        }
                        self.upstream.write(json.dumps(upstream_ends).encode())
            raw = self.announce.read_new()
            if raw is not None:
                # This group's start instant (CLOCK_MONOTONIC) and end (its executor
                # time): receivers start after it and end after its last sample.
                node_writer.write(msg.String(data=json.dumps({
                    "group": self.config["group"], "state": "starting", **json.loads(raw),
                })))  # fmt: skip
            if not busy:
                time.sleep(0.0003)
        # Drain what the loop wrote last, then say this group ended normally.
        for k, (_, ring) in enumerate(self.outputs):
            for row in ring.drain():
                writers[k].write(_sample(row, next_seq[k]))
                next_seq[k] += 1
                self.sent[k] += 1
        node_writer.write(
            msg.String(data=json.dumps({"group": self.config["group"], "state": "finished"}))
        )
        time.sleep(0.2)  # let reliable delivery finish before the participant goes

    def report(self) -> dict:
        return {
            "sidecar_scheduling": self.realtime,
            "received": {
                i["topic"]: n for (i, _), n in zip(self.inputs, self.received, strict=True)
            },
            "lost": {i["topic"]: n for (i, _), n in zip(self.inputs, self.lost, strict=True)},
            "sent": {o["topic"]: n for (o, _), n in zip(self.outputs, self.sent, strict=True)},
        }

    def write_report(self, report: dict) -> None:
        self.report_block.write(json.dumps(report).encode())


def _sample(row: np.ndarray, seq: int) -> msg.PortSample:
    return msg.PortSample(
        stamp=msg.time_from_ns(round(row[0] * 1e9)), sequence=seq, time_s=float(row[1]),
        data=row[2:].tolist(),
    )  # fmt: skip


def main(argv: list[str]) -> None:
    """The sidecar of one group (:class:`~rehabpm.distributed.transport.DistributedTransport`
    runs it)."""
    sidecar_main(argv, TransportSidecar)


if __name__ == "__main__":
    main(sys.argv[1:])
