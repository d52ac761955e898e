"""The CANopen backend's timing on python-can's virtual bus, as ratios to the bus itself.

Four emulated CiA 402 drives (still motors) and ``CanopenDrives`` on one in-process
virtual bus. Reference, measured in the same run: one frame's round trip between two
virtual bus objects (send on one, receive on the other). Cases:

1. ``sync``: one cycle's SYNC with the 8 TPDOs of the 4 drives back (``backend.sync()``),
   ``--cycles`` times;
2. ``enable``: the enable sequence of the 4 drives (shutdown, switch on, enable
   operation, each confirmed by SDO), ``--repeats`` times.

Prints median, p99 and worst in µs, and each median as a ratio to the reference's
median, with the machine. It asserts nothing (``benchmarks/README.md``).

Run: ``python benchmarks/bench_canopen.py [--cycles 500]``.
"""

from __future__ import annotations

import argparse
import platform
import time
import uuid

import can
import canopen
import numpy as np

from bench_kinematics import machine_info
from rehabpm.hardware.canopen.backend import CanopenDrives
from rehabpm.hardware.canopen.emulator import EmulatedDrive

NODE_IDS = (1, 2, 3, 4)


def percentiles_us(samples_s: list[float]) -> tuple[float, float, float]:
    a = np.asarray(samples_s) * 1e6
    return float(np.median(a)), float(np.percentile(a, 99)), float(a.max())


def frame_round_trip_s(channel: str, n: int) -> list[float]:
    a = can.Bus(interface="virtual", channel=channel)
    b = can.Bus(interface="virtual", channel=channel)
    try:
        times = []
        message = can.Message(arbitration_id=0x80, data=b"", is_extended_id=False)
        for _ in range(n):
            t0 = time.perf_counter()
            a.send(message)
            if b.recv(1.0) is None:
                raise RuntimeError("the virtual bus lost a frame")
            times.append(time.perf_counter() - t0)
        return times
    finally:
        a.shutdown()
        b.shutdown()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=500)
    parser.add_argument("--repeats", type=int, default=10)
    args = parser.parse_args()
    channel = f"bench-{uuid.uuid4().hex}"
    reference = frame_round_trip_s(channel + "-ref", args.cycles)
    drive_net, controller_net = canopen.Network(), canopen.Network()
    for net in (drive_net, controller_net):
        net.NOTIFIER_CYCLE = 0.02
        net.connect(interface="virtual", channel=channel)
    drives = [
        EmulatedDrive(n, drive_net, motor_angle_rad=lambda: 0.0, motor_speed_rad_s=lambda: 0.0,
                      apply=lambda torque, brake: None, counts_per_rad=100.0)
        for n in NODE_IDS
    ]  # fmt: skip
    backend = CanopenDrives(NODE_IDS, network=controller_net, sync_period_s=0.05,
                            heartbeat_s=0.01, consumer_timeout_s=0.5)  # fmt: skip
    try:
        backend.start()
        enable = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            backend.enable()
            enable.append(time.perf_counter() - t0)
            backend.disable()
        sync, missed = [], 0
        for _ in range(args.cycles):
            t0 = time.perf_counter()
            missed += not backend.sync()
            sync.append(time.perf_counter() - t0)
        backend.close()
    finally:
        backend.stop_heartbeat()
        for drive in drives:
            drive.close()
        controller_net.disconnect()
        drive_net.disconnect()
    ref = percentiles_us(reference)
    print(f"machine: {platform.machine()}, {machine_info()['cpu_model']}; virtual bus, "
          f"{len(NODE_IDS)} emulated drives")  # fmt: skip
    print(f"{'case':<34}{'median µs':>11}{'p99 µs':>10}{'worst µs':>10}{'ratio':>8}")
    rows = [
        ("reference: one frame's round trip", ref),
        ("sync (8 TPDOs back)", percentiles_us(sync)),
        ("enable (4 drives)", percentiles_us(enable)),
    ]
    for name, (median, p99, worst) in rows:
        print(f"{name:<34}{median:>11.1f}{p99:>10.1f}{worst:>10.1f}{median / ref[0]:>8.1f}")
    print(f"SYNC cycles whose answers did not all arrive within 50 ms: {missed} of {args.cycles}")


if __name__ == "__main__":
    main()
