"""The paper's PID loop through CANopen: emulated CiA 402 drives backed by the twin.

The controller's components get the backend's adapters (``encoder``, ``dac``, ``dio``)
instead of the twin's cards; the four emulated drives read the twin's counters and give
it their torque as DAC volts. The tracking must stay within 10 % of the direct twin's at
the same loop rate (the issue's target).
"""

from __future__ import annotations

import time
import uuid

import canopen
import numpy as np

from rehabpm.hardware.canopen.backend import CanopenDrives
from rehabpm.hardware.canopen.emulator import EmulatedDrive
from rehabpm.hardware.canopen.statemachine import State
from rehabpm.paths import REPO
from rehabpm.run import RunHooks, load_deployment, robot_of, run_deployment
from rehabpm.twin import Twin

PAPER_PID = REPO / "deployments" / "paper_pid.toml"
DURATION_S = 3.0
PER_MILLE_PER_VOLT = 100.0
RATED_NM = 1.0  # 0x6076 of the shipped EDS


class TwinAxes:
    """The twin behind the emulated drives: its counters as the motors' angles, the drives'
    torque back to DAC volts (the backend's scale), their brakes and enables as its I/O.

    The drives call :meth:`angle` and :meth:`apply` on the bus thread while the loop waits
    for their TPDOs; only :meth:`before_period` (the loop's thread) touches the twin's cards.
    """

    def __init__(self, twin: Twin) -> None:
        self.twin = twin
        self.counts_per_rad = twin.robot.cards.counts_per_motor_rad
        self.rad_per_m = twin.robot.drives.motor_rad_per_m.tolist()
        self.volts = [0.0] * 4
        self.brakes = [True] * 4
        self.drives: list[EmulatedDrive] = []
        self.backend: CanopenDrives | None = None
        self.late_periods = 0
        self._counts = np.zeros(4, dtype=np.int64)
        self._truth = np.zeros(12)
        # The watchdog relay closes on a toggle with the amplifiers off: the drives' side
        # of the cabinet is live before the controller enables them.
        twin.dio.write(amplifier_enable=False, watchdog=True)

    def angle(self, axis: int) -> float:
        counts = int(self.twin.encoder.read()[axis])
        signed = counts - (1 << 32) if counts >= 1 << 31 else counts
        return signed / self.counts_per_rad

    def speed(self, axis: int) -> float:
        self.twin.actuated_truth(self._truth)
        return float(self._truth[4 + axis]) * self.rad_per_m[axis]

    def apply(self, axis: int, torque_nm: float, brake_engaged: bool) -> None:
        self.volts[axis] = torque_nm / RATED_NM * 1000.0 / PER_MILLE_PER_VOLT
        self.brakes[axis] = brake_engaged

    def before_period(self, twin: Twin, time_s: float) -> None:
        # The RPDOs of this cycle reach the drives within the period (a drive applies an
        # RPDO on receipt): wait for them rather than race the bus thread.
        assert self.backend is not None
        sent = self.backend.dac.read_back().tolist()
        deadline = time.monotonic() + 0.05
        while time.monotonic() < deadline:
            applied = [0.0 if b else v for v, b in zip(self.volts, self.brakes, strict=True)]
            if all(b or abs(a - s) < 1e-9 for a, s, b in zip(applied, sent, self.brakes,
                                                               strict=True)):  # fmt: skip
                break
            time.sleep(0.0001)
        else:
            self.late_periods += 1
        enabled = all(d.state is State.OPERATION_ENABLED for d in self.drives)
        twin.dio.write(
            watchdog=not twin.dio.outputs().watchdog,
            amplifier_enable=enabled,
            brake_release=not any(self.brakes),
        )
        twin.dac.write(np.array([0.0 if b else v for v, b in zip(self.volts, self.brakes,
                                                                   strict=True)]))  # fmt: skip


def test_paper_pid_through_canopen_tracks_within_ten_percent_of_the_direct_twin() -> None:
    direct = run_deployment(PAPER_PID, duration_s=DURATION_S, realtime=False)
    deployment = load_deployment(PAPER_PID)
    period_s = deployment.activity.period_s
    twin = Twin(robot_of(deployment), seed=0)
    axes = TwinAxes(twin)
    channel = f"rehabpm-loop-{uuid.uuid4().hex}"
    drive_net = canopen.Network()
    drive_net.NOTIFIER_CYCLE = 0.02
    drive_net.connect(interface="virtual", channel=channel)
    controller_net = canopen.Network()
    controller_net.NOTIFIER_CYCLE = 0.02
    controller_net.connect(interface="virtual", channel=channel)
    axes.drives = [
        EmulatedDrive(
            node_id,
            drive_net,
            motor_angle_rad=lambda k=k: axes.angle(k),
            motor_speed_rad_s=lambda k=k: axes.speed(k),
            apply=lambda torque, brake, k=k: axes.apply(k, torque, brake),
            counts_per_rad=axes.counts_per_rad,
        )
        for k, node_id in enumerate((1, 2, 3, 4))
    ]
    backend = CanopenDrives(
        (1, 2, 3, 4),
        network=controller_net,
        # How long a cycle waits for the TPDOs: a lockstep run is not held to the wall
        # clock, and a busy machine must not turn a late TPDO into a safety stop here.
        sync_period_s=max(period_s, 0.05),
        heartbeat_s=0.01,
        consumer_timeout_s=0.5,  # a lockstep run's periods are not the wall clock's
        per_mille_per_volt=PER_MILLE_PER_VOLT,
    )
    axes.backend = backend
    try:
        backend.start()
        run = run_deployment(
            PAPER_PID,
            duration_s=DURATION_S,
            realtime=False,
            resources={"encoder": backend.encoder, "dac": backend.dac, "dio": backend.dio},
            hooks=RunHooks(twin=twin, before_period=axes.before_period),
        )
        backend.close()
    finally:
        backend.stop_heartbeat()
        for drive in axes.drives:
            drive.close()
        controller_net.disconnect()
        drive_net.disconnect()
    assert run.summary.status == direct.summary.status
    assert run.summary.safety.events == direct.summary.safety.events == ()
    rms_can = run.summary.tracking.rms_error_m
    rms_direct = direct.summary.tracking.rms_error_m
    print(f"RMS error, direct twin: {rms_direct * 1e3} mm; through CANopen: {rms_can * 1e3} mm;"
          f" late periods: {axes.late_periods}")  # fmt: skip
    assert axes.late_periods == 0
    np.testing.assert_array_less(rms_can, 1.1 * rms_direct)
    np.testing.assert_array_less(0.9 * rms_direct, rms_can)
