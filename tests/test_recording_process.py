"""A real-time run's recorder writes its bag from a process of its own (docs/experiments.md).

A writer thread in the loop's process makes the loop wait for the GIL; in a
real-time run the ``Recorder`` offers its rows to shared memory and a sidecar
process writes the bag. These tests show it records everything, carries the
safety events with their flight recorder, stops the run when it dies, and
leaves nothing behind.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from rehabpm.components.safety_events import (
    FLIGHT_COLUMNS,
    FaultCode,
    Reaction,
    SafetyEvent,
    SafetyLog,
)
from rehabpm.recording.reader import bag_topics, read_bag
from rehabpm.recording.writer import EventMailbox
from rehabpm.rt import DeploymentError
from rehabpm.run import RunHooks, run_deployment
from tests_paths import PAPER_PID

SIDECAR = "rehabpm.recording.sidecar"


def _ours(pid: int) -> bool:
    """``pid`` descends from this process (other test processes may run beside it)."""
    while pid > 1:
        if pid == os.getpid():
            return True
        try:
            stat = Path(f"/proc/{pid}/stat").read_text()
        except OSError:
            return False
        pid = int(stat.rpartition(")")[2].split()[1])  # the parent's pid
    return False


def _sidecars() -> list[int]:
    """This process's recorder sidecars (their command line names the module)."""
    found = subprocess.run(["pgrep", "-f", SIDECAR], capture_output=True, text=True)
    return [int(p) for p in found.stdout.split() if _ours(int(p))]


def _shm() -> set[str]:
    """The shared-memory segments this process made (their names carry its pid)."""
    mine = f"_{os.getpid()}_"
    return {n for n in os.listdir("/dev/shm") if n.startswith("rehabpm") and mine in n}


def _event(code: FaultCode, t: float, rows: int) -> SafetyEvent:
    data = np.arange(rows * len(FLIGHT_COLUMNS), dtype=float).reshape(rows, -1) + t
    return SafetyEvent(123 + rows, t, code, Reaction.PROTECTIVE, f"{code.name} at {t}", data)


def test_the_mailbox_carries_events_in_order_with_their_flight_recorder():
    sender = EventMailbox(3, 1000)
    receiver = EventMailbox.attach(sender.spec())
    try:
        log = SafetyLog()
        sender.log = log
        sender.forward()
        assert receiver.events == []
        log.events.append(_event(FaultCode.EMERGENCY_STOP, 1.5, 1000))
        log.events.append(_event(FaultCode.REFERENCE_STALE, 1.6, 400))  # shorter: early fault
        sender.forward()
        sender.forward()  # nothing new: nothing sent twice
        received = receiver.events
        assert [e.to_dict() for e in received] == [e.to_dict() for e in log.events]
        for got, sent in zip(received, log.events, strict=True):
            assert got.to_dict(with_data=True) == sent.to_dict(with_data=True)
            np.testing.assert_array_equal(got.flight_recorder, sent.flight_recorder)
        # More events than slots (one per fault code, so not in a run): counted, not lost
        # silently, and the slots already sent stay as they were.
        log.events.append(_event(FaultCode.ENCODER_JUMP, 1.7, 10))
        log.events.append(_event(FaultCode.OVERLOAD, 1.8, 10))
        sender.forward()
        assert (sender.sent, sender.not_sent) == (3, 1)
        assert [e.time_s for e in receiver.events] == [1.5, 1.6, 1.7]
    finally:
        receiver.close()
        sender.close()


def test_a_longer_flight_recorder_keeps_its_last_rows():
    sender = EventMailbox(1, 100)
    receiver = EventMailbox.attach(sender.spec())
    try:
        log = SafetyLog()
        sender.log = log
        log.events.append(_event(FaultCode.EMERGENCY_STOP, 2.0, 250))
        sender.forward()
        (got,) = receiver.events
        np.testing.assert_array_equal(got.flight_recorder, log.events[0].flight_recorder[-100:])
    finally:
        receiver.close()
        sender.close()


@pytest.fixture(scope="module")
def estop_run(tmp_path_factory):
    """1.5 s on the wall clock, the emergency stop pressed at 1.0 s."""
    out = tmp_path_factory.mktemp("realtime_recording")

    def push(twin, t):
        if t >= 1.0:
            twin.press_emergency_stop()

    before = _shm()
    run = run_deployment(
        PAPER_PID, duration_s=1.5, realtime=True, out_dir=out, hooks=RunHooks(before_period=push)
    )
    return run, out, before


def test_a_realtime_run_records_every_cycle_from_a_sidecar(estop_run):
    run, out, _ = estop_run
    recording = run.summary.recording
    assert recording["process"] == "sidecar" and recording["error"] is None
    cycles = run.summary.cycle.cycles
    assert recording["rows_offered"] == cycles == recording["rows_written"] >= 1000
    assert recording["rows_dropped"] == 0 and recording["forward_failures"] == 0
    assert "the loop has CPU 1" in recording["sidecar_affinity"]
    topics = bag_topics(out / "recording")
    assert topics["/joint_states"] == ("sensor_msgs/msg/JointState", cycles)
    assert topics["/pose_measured"][1] == cycles
    stamps = [s for t, s, _ in read_bag(out / "recording") if t == "/joint_states"]
    assert np.all(np.diff(stamps) == 1_000_000)
    # The bag holds what the loop measured: the run's own trace of encoders.q.
    positions = np.array(
        [m.position for t, _, m in read_bag(out / "recording") if t == "/joint_states"]
    )
    np.testing.assert_array_equal(positions, run.result.trace["encoders.q"])


def test_the_sidecar_gets_the_safety_event_and_its_flight_recorder(estop_run):
    run, out, _ = estop_run
    events = json.loads((out / "safety_events.json").read_text())
    assert [e["code"] for e in events] == ["EMERGENCY_STOP"]
    assert run.summary.recording["safety_events_written"] == 1
    recorded = [(s, m) for t, s, m in read_bag(out / "recording") if t == "/safety/events"]
    assert len(recorded) == 1
    stamp, message = recorded[0]
    assert stamp == round(events[0]["time_s"] * 1e9)
    assert json.loads(message.data) == events[0]  # the same event, flight recorder included
    assert len(events[0]["flight_recorder"]) == 1000


def test_nothing_is_left_behind(estop_run):
    run, _, before = estop_run
    assert run.summary.twin_final.brakes_engaged == (True,) * 4
    assert _sidecars() == []
    assert _shm() <= before


def test_a_recorder_that_dies_stops_the_run(tmp_path):
    killed = []

    def kill_it() -> None:
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and not killed:
            for pid in _sidecars():
                if len(list(tmp_path.glob("recording/*.mcap"))) >= 3:  # two segments closed
                    os.kill(pid, signal.SIGKILL)
                    killed.append(pid)
            time.sleep(0.05)

    threading.Thread(target=kill_it, daemon=True).start()
    run = run_deployment(PAPER_PID, duration_s=10.0, realtime=True, out_dir=tmp_path)
    assert killed, "the recorder's process was not found"
    s = run.summary.to_dict()
    assert s["status"] == "fault"
    assert "recording failed: the recorder process ended (exit code -9)" in s["fault"]
    assert s["duration_s"] < 9.0  # stopped early, within 256 cycles of the death
    assert s["twin_final"]["brakes_engaged"] == [True] * 4
    assert s["twin_final"]["dac_volts"] == [0.0] * 4
    assert s["recording"]["error"] is not None
    # What was written before the kill is readable (closed one-second segments).
    stamps = [t for topic, t, _ in read_bag(tmp_path / "recording") if topic == "/joint_states"]
    assert len(stamps) >= 2000 and np.all(np.diff(stamps) == 1_000_000)


def test_a_recorder_that_cannot_write_refuses_the_run(tmp_path):
    (tmp_path / "recording").write_text("a file where the bag's folder would go")
    before = _shm()
    with pytest.raises(RuntimeError, match=r"recording: .*recording"):
        run_deployment(PAPER_PID, duration_s=1.0, realtime=True, out_dir=tmp_path)
    assert _sidecars() == []
    assert _shm() <= before
    assert not Path(tmp_path / "summary.json").exists()


def test_a_deployment_without_recording_wiring_is_refused_with_nothing_left(tmp_path):
    text = PAPER_PID.read_text()
    start = text.index("[recording]")
    end = text.index("\n[", start + 1)
    broken = tmp_path / "no_recording.toml"
    broken.write_text(text[:start] + '[recording]\nq = "encoders.q"\n' + text[end:])
    before = _shm()
    with pytest.raises(DeploymentError, match=r"\[recording\] must map each of"):
        run_deployment(broken, duration_s=1.0, realtime=True, out_dir=tmp_path / "run")
    assert _shm() <= before
    assert _sidecars() == []


FORK_OR_SPAWN = """
import json, sys, threading, time
from rehabpm.run import run_deployment
if sys.argv[2] == "thread":
    threading.Thread(target=time.sleep, args=(60,), daemon=True).start()
run = run_deployment(sys.argv[3], duration_s=6.0, realtime=False, out_dir=sys.argv[1])
print(json.dumps(run.summary.recording))
"""


@pytest.mark.parametrize(("other_thread", "started"), [(False, "fork"), (True, "spawn")])
def test_the_writer_is_forked_unless_another_thread_runs(tmp_path, other_thread, started):
    """Forked (no imports to wait for) when the run's process is alone; else spawned.

    In a process of its own: a test session may hold threads of its own."""
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1] / "src")}
    out = subprocess.run(
        [sys.executable, "-c", FORK_OR_SPAWN, str(tmp_path / "run"),
         "thread" if other_thread else "alone", str(PAPER_PID)],
        capture_output=True, text=True, env=env, timeout=120, check=True,
    )  # fmt: skip
    recording = json.loads(out.stdout.strip().splitlines()[-1])
    assert recording["started"] == started
    assert recording["error"] is None
    assert recording["rows_written"] == recording["rows_offered"] == 6000
    assert recording["rows_dropped"] == 0
    stamps = [t for topic, t, _ in read_bag(tmp_path / "run" / "recording")
              if topic == "/joint_states"]  # fmt: skip
    assert len(stamps) == 6000 and np.all(np.diff(stamps) == 1_000_000)
    assert "Traceback" not in out.stderr  # e.g. the resource tracker's, at exit
