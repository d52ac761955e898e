"""The paper's deployment with one line added, ``[hardware] backend = "canopen"``.

The run starts four emulated CiA 402 drives on a virtual bus, backed by the twin
(``twin.canopen_bench``), and the components talk to the ``CanopenDrives`` backend's
adapters instead of the twin's cards. Movement 1 must be tracked within 10 % of the
direct twin's RMS error at the same loop rate (the issue's target).

These runs are lockstep: each cycle waits for the emulated drives (their TPDOs after
the SYNC, their taking the cycle's torque) however long the bus thread takes, so nothing
here depends on the machine's speed (a bound of 50 ms on those waits made "late periods"
and watchdog stops on a loaded machine: issue 25). The module runs with the wall-clock
ones only because the drives judge the controller's heartbeat on the wall clock (0.5 s
allowed, a stall of this process that long would quick-stop them).
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from rehabpm.hardware.canopen.emulator import EmulatedDrive
from rehabpm.paths import PAPER_DEPLOYMENT
from rehabpm.rt import DeploymentError
from rehabpm.run import RunHooks, run_deployment
from rehabpm.trajectories import PaperMovement1

MOVEMENT_1_S = PaperMovement1().duration_s


def with_hardware(tmp_path, table: str):
    path = tmp_path / "paper_canopen.toml"
    text = PAPER_DEPLOYMENT.read_text()
    path.write_text(text.replace('robot = "paper"', f'robot = "paper"\n\n{table}', 1))
    return path


def test_movement_1_through_canopen_tracks_within_ten_percent_of_the_direct_twin(tmp_path):
    direct = run_deployment(PAPER_DEPLOYMENT, duration_s=MOVEMENT_1_S, realtime=False)
    states = []

    def watch(twin, time_s: float) -> None:  # what the twin's drives were told, per cycle
        states.append(twin.drive_status()[1:3])

    run = run_deployment(
        with_hardware(tmp_path, '[hardware]\nbackend = "canopen"'), duration_s=MOVEMENT_1_S,
        realtime=False, hooks=RunHooks(before_period=watch),
    )  # fmt: skip
    assert run.summary.status == direct.summary.status
    assert run.summary.safety.events == direct.summary.safety.events == ()
    # Every cycle's torque command reached the drives before the twin advanced.
    assert run.summary.attachments["canopen_emulation"]["late_periods"] == 0
    rms_can = np.asarray(run.summary.tracking.rms_error_m)
    rms_direct = np.asarray(direct.summary.tracking.rms_error_m)
    print(f"RMS error (mm), direct twin: {rms_direct * 1e3}; through CANopen: {rms_can * 1e3}")
    np.testing.assert_array_less(rms_can, 1.1 * rms_direct)
    np.testing.assert_array_less(0.9 * rms_direct, rms_can)
    # The drives were enabled and their brakes released by the run, through the bus:
    # after the first periods the twin's drives were powered with their brakes off.
    assert states[-1] == (True, False)
    # And the run's end left the twin's drives unpowered, braked, at 0 V.
    final = run.summary.twin_final
    assert not final.amplifier_enabled and all(final.brakes_engaged)
    np.testing.assert_array_equal(final.dac_volts, np.zeros(4))


def test_a_canopen_bus_named_is_refused_by_the_runner(tmp_path) -> None:
    path = with_hardware(tmp_path, '[hardware]\nbackend = "canopen"\nchannel = "can0"')
    with pytest.raises(DeploymentError, match=r"canopen' on virtual can0 talks to real hardware"):
        run_deployment(path, duration_s=0.1)


def test_a_bus_thread_late_by_a_fifth_of_a_second_changes_nothing_in_lockstep(
    tmp_path, monkeypatch
) -> None:
    """What a loaded machine does to the drives' bus thread, done on purpose: one torque
    command (RPDO) of drive 2 taken 0.2 s late, and with it that thread's answers to the
    next SYNC. The lockstep cycle waits for both: no late period, no stop, and the run is
    the one without the delay, to the bit."""
    path = with_hardware(tmp_path, '[hardware]\nbackend = "canopen"')
    on_time = run_deployment(path, duration_s=0.5, realtime=False)
    taken = {"n": 0, "delayed_s": 0.0}
    original = EmulatedDrive._on_rpdo

    def late(self, pdo_map) -> None:
        if self.node.id == 2:
            taken["n"] += 1
            if taken["n"] == 200:  # mid-run: the drives enabled, the brakes released
                started = time.monotonic()
                time.sleep(0.2)
                taken["delayed_s"] = time.monotonic() - started
        original(self, pdo_map)

    monkeypatch.setattr(EmulatedDrive, "_on_rpdo", late)
    delayed = run_deployment(path, duration_s=0.5, realtime=False)
    assert delayed.summary.safety.events == on_time.summary.safety.events == ()
    assert delayed.summary.attachments["canopen_emulation"]["late_periods"] == 0
    assert taken["n"] >= 400 and taken["delayed_s"] >= 0.2
    assert delayed.summary.status == on_time.summary.status
    np.testing.assert_array_equal(
        delayed.summary.tracking.rms_error_m, on_time.summary.tracking.rms_error_m
    )
