"""Emulated CiA 402 drives in a process of their own, on a bus other processes share.

``python -m rehabpm.hardware.canopen.drives_process --interface udp_multicast
--channel 239.74.1.1 --nodes 1,2,3,4`` (or ``--interface socketcan --channel vcan0``
where the kernel has vcan) starts one :class:`~.emulator.EmulatedDrive` per node id,
each with a still motor (angle and speed 0: a bench drive, no mechanics), and prints
one JSON line on stdout whenever a drive's motor command changes::

    {"node": 3, "t": 123.456789, "torque_nm": 0.0, "brake": true, "state": "QUICK_STOP_ACTIVE"}

``t`` is ``time.monotonic()`` (CLOCK_MONOTONIC, shared by the processes of one
machine), so a test that kills the controller's process measures how long each drive
took to quick-stop and brake. A first line ``{"ready": true}`` says the drives are up.
It runs until its stdin closes or it is terminated.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time

import canopen

from rehabpm.hardware.canopen.emulator import EmulatedDrive

__all__ = ["main"]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--interface", default="udp_multicast")
    parser.add_argument("--channel", required=True)
    parser.add_argument("--nodes", default="1,2,3,4")
    parser.add_argument("--counts-per-rad", type=float, default=500 / 6.283185307179586)
    args = parser.parse_args(argv)
    nodes = [int(n) for n in args.nodes.split(",")]
    lock = threading.Lock()
    drives: dict[int, EmulatedDrive] = {}

    def report(node: int, torque_nm: float, brake: bool) -> None:
        drive = drives.get(node)
        line = {"node": node, "t": time.monotonic(), "torque_nm": torque_nm, "brake": brake,
                "state": drive.state.name if drive is not None else None}  # fmt: skip
        with lock:
            sys.stdout.write(json.dumps(line) + "\n")
            sys.stdout.flush()

    network = canopen.Network()
    network.connect(interface=args.interface, channel=args.channel)
    try:
        for node in nodes:
            drives[node] = EmulatedDrive(
                node, network,
                motor_angle_rad=lambda: 0.0, motor_speed_rad_s=lambda: 0.0,
                apply=lambda torque, brake, node=node: report(node, torque, brake),
                counts_per_rad=args.counts_per_rad,
            )  # fmt: skip
        with lock:
            sys.stdout.write(json.dumps({"ready": True}) + "\n")
            sys.stdout.flush()
        sys.stdin.read()  # until the parent closes it (or kills us)
    finally:
        for drive in drives.values():
            drive.close()
        network.disconnect()


if __name__ == "__main__":
    main()
