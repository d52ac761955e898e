"""Killing the controller's process: every emulated drive quick-stops and brakes in time.

The drives run in one process (``hardware.canopen.drives_process``), the controller
(``CanopenDrives``: drives enabled, brakes released, a torque commanded, SYNC every
10 ms) in another, on python-can's ``udp_multicast`` bus over the loopback. The
controller's process is killed with SIGKILL; each drive must be in quick stop with its
brake engaged and no torque within its consumer heartbeat time (0x1016) of the kill.
Times are ``CLOCK_MONOTONIC``, the same in every process.

Timed (why the module runs alone, ``WALL_CLOCK_MODULES``), as the drives' safety
promise: each brake within the consumer time (0.1 s) + 20 ms of the kill; measured here
0.083-0.096 s, idle or with every core busy at nice 19 (the last heartbeat leaves up to
20 ms before the kill). Everything else waits for what it looks at.
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time

import pytest

HEARTBEAT_S = 0.02
CONSUMER_S = 0.1
NODES = (1, 2, 3, 4)

CONTROLLER = """
import sys, time
from rehabpm.hardware.canopen.backend import CanopenDrives
drives = CanopenDrives({nodes}, interface="udp_multicast", channel="{channel}",
                       sync_period_s=0.01, heartbeat_s={heartbeat}, consumer_timeout_s={consumer})
drives.start()
drives.dio.write(amplifier_enable=True)
drives.dio.write(brake_release=True)
drives.dac.write([1.0, -1.0, 0.5, -0.5])
print("running", flush=True)
while True:
    drives.encoder.read()  # the cycle's SYNC
    time.sleep(0.01)
"""


def _lines(process, until, timeout_s: float) -> list[dict]:
    """JSON lines of ``process``'s stdout until ``until(lines)`` holds (or the timeout)."""
    fd = process.stdout.fileno()
    os.set_blocking(fd, False)
    lines: list[dict] = []
    buffer = b""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not until(lines):
        try:
            chunk = os.read(fd, 65536)
        except BlockingIOError:
            chunk = b""
        if chunk:
            buffer += chunk
            *complete, buffer = buffer.split(b"\n")
            lines.extend(json.loads(line) for line in complete if line.strip())
        else:
            time.sleep(0.002)
    return lines


@pytest.fixture
def channel() -> str:
    return f"239.74.{random.randint(1, 254)}.{random.randint(1, 254)}"


ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


def drives_process(channel: str) -> subprocess.Popen:
    """The emulated drives in a process of their own on the ``udp_multicast`` bus ``channel``."""
    return subprocess.Popen(
        [sys.executable, "-m", "rehabpm.hardware.canopen.drives_process",
         "--interface", "udp_multicast", "--channel", channel],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=ENV,
    )  # fmt: skip


def test_killing_the_controller_quick_stops_and_brakes_every_drive(channel) -> None:
    env = ENV
    drives = drives_process(channel)
    controller = None
    try:
        assert _lines(drives, lambda ls: any(x.get("ready") for x in ls), 30.0), "no drives"
        code = CONTROLLER.format(nodes=NODES, channel=channel, heartbeat=HEARTBEAT_S,
                                 consumer=CONSUMER_S)  # fmt: skip
        controller = subprocess.Popen([sys.executable, "-c", code], env=env)
        # Every drive applying its torque with its brake released: the robot is live.
        live = _lines(drives, lambda ls: {x["node"] for x in ls if "node" in x
                                          and not x["brake"] and x["torque_nm"] != 0} == set(NODES),
                      30.0)  # fmt: skip
        assert {x["node"] for x in live if not x["brake"]} == set(NODES), live
        assert controller.poll() is None
        time.sleep(0.2)  # running a while: heartbeats and SYNCs flowing
        killed_at = time.monotonic()
        controller.send_signal(signal.SIGKILL)
        controller.wait(5)
        stopped = _lines(drives, lambda ls: {x["node"] for x in ls if x["brake"]} == set(NODES),
                         5.0)  # fmt: skip
        braked = {}
        for line in stopped:
            if line["brake"] and line["node"] not in braked:
                braked[line["node"]] = line
        assert set(braked) == set(NODES), stopped
        delays = {node: line["t"] - killed_at for node, line in braked.items()}
        print(f"brake after the kill, s (consumer time {CONSUMER_S} s): {delays}")
        for node, line in braked.items():
            assert line["torque_nm"] == 0.0 and line["state"] == "QUICK_STOP_ACTIVE", line
            # The last heartbeat left before the kill: within the consumer time of it.
            assert 0.0 < delays[node] <= CONSUMER_S + 0.02, delays
    finally:
        for process in (controller, drives):
            if process is not None and process.poll() is None:
                process.kill()
                process.wait(5)
        drives.stdin.close()
        drives.stdout.close()


def test_the_runner_drives_canopen_drives_on_a_named_bus(channel, tmp_path) -> None:
    """``rehabpm run --real-hardware`` with ``[hardware] backend = "canopen"`` on a named
    bus: the drives of another process are started, enabled, commanded every cycle and
    stopped in the safe order. Their motors are still (a bench drive: no mechanics), so
    the tracking means nothing here; the bus traffic and the drives' states do."""
    from rehabpm.paths import PAPER_DEPLOYMENT
    from rehabpm.rt.deployment import DeploymentError
    from rehabpm.run import run_deployment

    path = tmp_path / "paper_on_a_bus.toml"
    # A 0.25 s heartbeat (0.75 s consumer time): a cold start on a loaded machine stalls
    # the process's threads longer than the default 0.1 s (0.3 s), and the drives would
    # quick-stop before the first cycle (fail-safe, but not what this test looks at).
    table = (f'[hardware]\nbackend = "canopen"\ninterface = "udp_multicast"\n'
             f'channel = "{channel}"\nheartbeat_s = 0.25')  # fmt: skip
    path.write_text(PAPER_DEPLOYMENT.read_text().replace(
        'robot = "paper"', f'robot = "paper"\n\n{table}', 1))  # fmt: skip
    with pytest.raises(DeploymentError, match="talks to real hardware: confirm with"):
        run_deployment(path, duration_s=0.1)
    with pytest.raises(DeploymentError, match="runs on the wall clock"):
        run_deployment(path, duration_s=0.1, realtime=False, real_hardware=True)
    drives = drives_process(channel)
    try:
        assert _lines(drives, lambda ls: any(x.get("ready") for x in ls), 30.0), "no drives"
        # At 20 Hz: the emulated drives answer a SYNC in a few ms from their process, and
        # a cycle waits one period for it (a SYNC unanswered is the watchdog open). At
        # 100 Hz a loaded machine's first SYNC went unanswered within its 10 ms
        # (DRIVE_POWER_LOST at 0.01 s, before any torque); 50 ms leave a cold start room.
        run = run_deployment(path, duration_s=2.0, realtime=True, real_hardware=True,
                             activity={"priority": None, "period_s": 0.05})  # fmt: skip
        lines = _lines(drives, lambda ls: False, 0.5)
    finally:
        if drives.poll() is None:
            drives.kill()
            drives.wait(5)
        drives.stdin.close()
        drives.stdout.close()
    assert run.summary.attachments["hardware"]["backend"] == f"canopen on udp_multicast {channel}"
    assert run.summary.twin_final is None  # no twin behind real hardware
    assert run.result.statistics["cycles"] > 0
    # A bench drive's motor never turns: under a growing command the safety layer sees a
    # frozen encoder and stops the run at once, as it must on a robot.
    codes = [e.code.name for e in run.summary.safety.events]
    assert codes and codes[0] == "ENCODER_FROZEN", run.summary.safety.events
    by_node = {n: [x for x in lines if x.get("node") == n] for n in NODES}
    for seen in by_node.values():
        # Enabled and its brake released by the run (the actuator card's start), driven
        # with the PID's torque every cycle ...
        assert any(x["state"] == "OPERATION_ENABLED" and not x["brake"] for x in seen), seen
        assert any(x["torque_nm"] != 0.0 for x in seen), seen
        # ... and left with no torque and its brake on (the safe stop).
        assert seen[-1]["brake"] and seen[-1]["torque_nm"] == 0.0, seen[-1]
