"""The interaction loop through the real Net F/T protocol: the driver polls a fake server
on the loopback, which serves the twin's force-sensor readings (docs/interaction.md).

The loop runs on the real-time executor; the fake server is a process of its own, as
the sensor is a device of its own (off the loop's CPU, as the run's helper processes):
each period the loop's hook writes the twin's wrench into shared memory, which the fake
serves. As a thread of the loop's process it also waited for the interpreter behind the
loop. A lockstep loop, faster than real time, would find the sensor silent: the fake
answers on the wall clock.

Timed (why the module runs alone, ``WALL_CLOCK_MODULES``): the fake must answer within
the driver's 25 ms silence timeout (else a FORCE_SENSOR stop), and a poll is answered
before the next one (5 ms later) only when the fake gets the CPU in time (two requests
taken together get one answer). The test asks >= 80 % of the 2000 polls answered, and
every record the fake sent received (the loopback loses none; the reply to the run's
last poll is read after the run). Measured: as a process, 1771-1791 answered (89 %)
while other engineers loaded this 2-core machine (load average 1-5), with or without
every core busy at nice 19; as a thread, 1732 and 1775 at load average 7-8. At load average 9-10
of their normal-priority work the fake, thread or process, missed the 25 ms in every run
(5 of 5): no margin survives that, on 2 cores.
"""

from __future__ import annotations

import json
import struct
import subprocess
import sys
import time

import pytest

from rehabpm.exercises import prepare_exercise, run_exercise
from rehabpm.hardware.netft import NetFT
from rehabpm.paths import DEPLOYMENTS
from rehabpm.rt.shm import SharedBlock, new_name
from rehabpm.run import RunHooks, load_deployment
from rehabpm.twin import Twin

ROBOT = "upv_lab_config1"
WRENCH = struct.Struct("<6d")

FAKE = r"""
import json, struct, sys
from rehabpm.hardware.netft_fake import FakeNetFT
from rehabpm.robot import Robot
from rehabpm.rt.shm import SharedBlock, keep_off_cpu

keep_off_cpu(json.loads(sys.argv[3]))  # as the run's own helper processes: not the loop's CPU
block = SharedBlock.attach(json.loads(sys.argv[1]))
wrench = [0.0] * 6

def source():  # the wrench the loop wrote last (the server thread, once per record)
    raw = block.read_new()
    if raw is not None:
        wrench[:] = struct.unpack("<6d", raw)
    return tuple(wrench)

with FakeNetFT.for_sensor(Robot.load(sys.argv[2]).force_sensor, source=source) as fake:
    print(fake.port, flush=True)
    sys.stdin.read()  # until the test closes it
    sent = fake.records_sent
block.close()
print(json.dumps({"records_sent": sent}), flush=True)
"""


def test_an_active_exercise_runs_on_the_net_ft_driver(tmp_path):
    leg, plan, _ = prepare_exercise(
        "knee_flexion_extension", "healthy_active", robot=ROBOT, mode="active"
    )
    twin = Twin(leg.robot, seed=0, patient=leg.patient, seat=leg.seat, placement=leg.placement)
    twin.reset(plan.reference_path[0])
    sensor = leg.robot.force_sensor
    block = SharedBlock(new_name("netft"), WRENCH.size, create=True)
    fake = subprocess.Popen(
        [sys.executable, "-c", FAKE, json.dumps(block.spec()), ROBOT,
         json.dumps(load_deployment(DEPLOYMENTS / "interaction.toml").activity.cpu)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        port = int(fake.stdout.readline())
        with NetFT.for_sensor(sensor, "127.0.0.1", port, mode="polled") as driver:

            def serve(tw: Twin, t_s: float) -> None:
                block.write(WRENCH.pack(*tw.force_sensor.read().wrench))

            result = run_exercise(
                "knee_flexion_extension", "healthy_active", robot=ROBOT,
                mode="active", duration_s=10.0, out_dir=tmp_path, report=False,
                hooks=RunHooks(twin=twin, before_period=serve), force_sensor=driver,
                realtime=True,
            )  # fmt: skip
            out, _ = fake.communicate(input="", timeout=30)  # it stops: nothing more is sent
            sent = json.loads(out.strip().splitlines()[-1])["records_sent"]
            # The reply to the run's last poll may still be on its way: read it.
            deadline = time.monotonic() + 5.0
            while driver.received < sent and time.monotonic() < deadline:
                driver.read()
                time.sleep(0.001)
            received, malformed = driver.received, driver.malformed
    finally:
        if fake.poll() is None:
            fake.kill()
            fake.communicate()
        block.close()
    assert fake.returncode == 0
    assert result.run.summary.status.value == "completed"
    assert result.run.summary.safety.events == ()
    # One sample per 5 ms poll (the run's 10 s and its start-up), few lost to timing.
    print(f"netft loop: {received} samples of {10.0 / 0.005:.0f} polls, {sent} sent")
    assert received >= 0.8 * 10.0 / 0.005
    assert received == sent and malformed == 0
    fit = result.metrics["admittance_fit"]
    for axis in ("x", "z"):
        assert fit[axis]["damping"] == pytest.approx(894.0, rel=0.10)
