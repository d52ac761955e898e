"""The operator's console in the loop: its stop, pause and heartbeat, and the live data out.

Every run is the real closed loop of the exercises (the twin with the healthy adult's
leg strapped on, the interaction deployment, passive knee flexion-extension on the
lab's configuration 1) with :class:`~rehabpm.console.link.OperatorChannel`'s attachment.
In the lockstep runs the console's actions come from ``RunHooks.before_period`` on the
executor's clock (``time_base = "simulated"``); the second-process and the real-time
runs use the wall clock (``time.monotonic()``) as the console does.

Timed (why the module runs alone, ``WALL_CLOCK_MODULES``), as the link's promises: the
console's stop reaches the safety layer within 50 ms (measured 0.4-0.7 ms in real time,
idle or with every core busy at nice 19), and a killed console is OPERATOR_LOST 0.40-
0.55 s after the kill (the 0.5 s heartbeat timeout, the last heartbeat up to 20 ms
before; measured 485-493 ms). What a test looks at in a run (the console's rows, its
states, the stop at t >= 3 s) is held by the run, not caught in time.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from rehabpm.components.operator import (
    COMMAND_BYTES,
    LIVE_COLUMNS,
    OperatorCommands,
    OperatorLink,
    events_payload,
)
from rehabpm.components.safety_events import (
    REACTIONS,
    FaultCode,
    Reaction,
    SafetyEvent,
    SafetyMode,
)
from rehabpm.console.link import OperatorChannel
from rehabpm.exercises import run_exercise
from rehabpm.paths import patient_file
from rehabpm.recording.reader import read_arrays
from rehabpm.rt import ComponentError, RunError
from rehabpm.rt.shm import SharedBlock, new_name
from rehabpm.run import RunHooks

ROBOT = "upv_lab_config1"
T = 0.001  # the interaction deployment's period, s
C = {name: i for i, name in enumerate(LIVE_COLUMNS)}
SIMULATED = {"time_base": "simulated"}


@pytest.fixture
def channel():
    channel = OperatorChannel.create()
    yield channel
    channel.close()


def run(channel, out_dir, *, duration_s, hook=None, properties=None, realtime=False):
    """The passive knee exercise with the link attached; ``hook(t)`` runs before each period."""
    hooks = None if hook is None else RunHooks(before_period=lambda twin, t: hook(t))
    return run_exercise(
        "knee_flexion_extension", patient_file("healthy_adult"), robot=ROBOT, mode="passive",
        duration_s=duration_s, out_dir=out_dir, report=False, hooks=hooks, realtime=realtime,
        attachments=[channel.attachment(properties=properties)],
    )  # fmt: skip


class SimulatedConsole:
    """A console on the executor's clock: a heartbeat every period, actions at given times,
    every live row drained."""

    def __init__(self, channel, *, heartbeat_until_s=math.inf, actions=None):
        self.channel = channel
        self.heartbeat_until_s = heartbeat_until_s
        self.actions = {round(t / T): action for t, action in (actions or {}).items()}
        self.rows = []
        self.requested = {}
        channel.heartbeat(at_s=0.0)

    def __call__(self, t):
        if t < self.heartbeat_until_s - 1e-9:
            self.channel.heartbeat(at_s=t)
        action = self.actions.get(round(t / T))
        if action is not None:
            self.requested[action] = t
            if action == "stop":
                self.channel.stop(at_s=t)
            elif action == "pause":
                self.channel.pause(True)
            elif action == "resume":
                self.channel.pause(False)
        rows = self.channel.read_live()
        if len(rows):
            self.rows.append(rows)

    @property
    def live(self) -> np.ndarray:
        return np.concatenate(self.rows)


def column(rows, name):
    return rows[:, C[name]]


# -- the stop button ------------------------------------------------------------------- #


def test_the_consoles_stop_is_a_latched_category_1_stop_and_ends_the_run(channel, tmp_path):
    console = SimulatedConsole(channel, actions={3.0: "stop"})
    result = run(channel, tmp_path, duration_s=8.0, hook=console,
                 properties={**SIMULATED, "publish_every": 1})  # fmt: skip
    summary = result.run.summary
    events = summary.safety.events
    assert [(e.code, e.reaction) for e in events] == [
        (FaultCode.OPERATOR_STOP, Reaction.CONTROLLED)
    ]
    requested = console.requested["stop"]
    assert events[0].reaction.category == 1
    assert 0.0 < events[0].time_s - requested <= 2 * T + 1e-9
    assert "seen 1.0 ms later" in events[0].message
    # STOPPED, brakes engaged, drives off; the run ended linger_s (0.3 s) after STOPPED.
    assert summary.safety.final_mode is SafetyMode.STOPPED
    assert summary.twin_final.brakes_engaged == (True, True, True, True)
    assert not summary.twin_final.amplifier_enabled
    assert summary.status.value == "stopped"
    live = console.live
    stopped_at = column(live, "time_s")[np.argmax(column(live, "mode") == SafetyMode.STOPPED)]
    assert requested < stopped_at <= requested + 0.3 + 2 * T  # the monitor's stop_time_s
    assert summary.duration_s == pytest.approx(stopped_at + 0.3, abs=1.5 * T)
    # The recording is whole up to the end; the events went to the console too.
    stamps = read_arrays(tmp_path / "recording", topics=["/joint_states"])["/joint_states"]
    assert stamps.stamp_ns.size == round(summary.duration_s / T)
    assert stamps.stamp_ns[-1] == round(summary.duration_s * 1e9)
    (event,) = channel.read_events()
    assert (event["code"], event["stop_category"]) == ("OPERATOR_STOP", 1)
    assert abs(event["wall_time_s"] - time.time()) < 120.0
    saved = json.loads((tmp_path / "safety_events.json").read_text())
    assert [e["code"] for e in saved] == ["OPERATOR_STOP"]


# -- the heartbeat ------------------------------------------------------------------------- #


def test_a_lost_heartbeat_holds_with_power_then_ends_the_run_with_brakes_on(channel, tmp_path):
    console = SimulatedConsole(channel, heartbeat_until_s=3.0)
    result = run(channel, tmp_path, duration_s=8.0, hook=console, properties=SIMULATED)
    summary = result.run.summary
    (event,) = summary.safety.events
    assert (event.code, event.reaction.category) == (FaultCode.OPERATOR_LOST, 2)
    last_heartbeat = 3.0 - T
    assert event.time_s - last_heartbeat == pytest.approx(0.5, abs=2 * T)
    # Held: the measured pose moved less than 1 mm after the stop (the live rows, 50 Hz).
    live = console.live
    after = live[column(live, "time_s") >= event.time_s]
    xz = after[:, [C["x"], C["z"]]]
    assert np.linalg.norm(xz - xz[0], axis=1).max() < 1e-3
    assert set(column(after, "mode")) <= {SafetyMode.RUN, SafetyMode.PROTECTIVE_STOP}
    assert summary.safety.final_mode is SafetyMode.PROTECTIVE_STOP  # never escalated
    assert summary.duration_s == pytest.approx(event.time_s + 1.0, abs=1.5 * T)
    assert summary.twin_final.brakes_engaged == (True, True, True, True)


def test_the_run_refuses_to_start_without_an_operator(channel, tmp_path):
    with pytest.raises(RunError, match="no operator, no motion"):
        run(channel, None, duration_s=1.0)
    channel.heartbeat(at_s=time.monotonic() - 2.0)  # a console that stopped 2 s ago
    with pytest.raises(RunError, match=r"heartbeat is \d+\.\d+ s old .* no operator, no motion"):
        run(channel, None, duration_s=1.0)


# -- pause -------------------------------------------------------------------------------- #


def test_pause_brakes_the_reference_to_rest_and_resume_goes_on_without_an_event(channel, tmp_path):
    console = SimulatedConsole(channel, actions={3.0: "pause", 5.0: "resume"})
    result = run(channel, tmp_path, duration_s=7.0, hook=console,
                 properties={**SIMULATED, "publish_every": 1})  # fmt: skip
    assert result.run.summary.safety.events == ()
    assert result.run.summary.status.value == "completed"
    live = console.live
    t, phase, paused = column(live, "time_s"), column(live, "phase"), column(live, "paused")
    program = result.plan.program
    braking_s = program["speed_per_s"] / program["acceleration_per_s2"]  # from full speed
    held = (t >= 3.0 + braking_s + 0.01) & (t <= 5.0)
    assert np.ptp(phase[held]) == 0.0
    assert np.ptp(phase[(t > 2.9) & (t < 3.0)]) > 0.01  # it was moving before
    assert np.all(paused[(t > 3.0) & (t <= 5.0)] == 1.0) and np.all(paused[t > 5.0] == 0.0)
    after = phase[(t > 5.0) & (t < 6.0)]
    assert after[-1] - after[0] > 0.05  # moving again
    # The reference the admittance follows was held as well.
    trace = result.run.result.trace["reference.pose_ref"]
    times = result.run.result.trace_time_s
    window = (times >= 3.0 + braking_s + 0.01) & (times <= 5.0)
    assert np.ptp(trace[window], axis=0).max() == 0.0


# -- the live rows ------------------------------------------------------------------------- #


def test_live_rows_come_every_publish_every_cycles_and_match_the_recording(channel, tmp_path):
    console = SimulatedConsole(channel)
    result = run(channel, tmp_path, duration_s=4.0, hook=console, properties=SIMULATED)
    live = console.live
    assert channel.spec["columns"] == list(LIVE_COLUMNS)
    assert live.shape == (4000 // 20, len(LIVE_COLUMNS))
    np.testing.assert_allclose(np.diff(column(live, "time_s")), 20 * T, atol=1e-9)
    assert result.run.summary.attachments["operator"]["rows_published"] == 200
    assert result.run.summary.attachments["operator"]["rows_dropped"] == 0
    arrays = read_arrays(tmp_path / "recording")
    rows = {}
    for topic in ("/patient/joint_states", "/wrench", "/joint_states", "/pose_measured"):
        stamps = arrays[topic].stamp_ns
        index = np.searchsorted(stamps, np.round(column(live, "time_s") * 1e9).astype(np.int64))
        assert np.array_equal(stamps[index], np.round(column(live, "time_s") * 1e9))
        rows[topic] = index
    leg = arrays["/patient/joint_states"].fields["position"][rows["/patient/joint_states"]]
    for k, name in enumerate(("hip", "knee", "knee_rotation", "ankle")):
        np.testing.assert_allclose(column(live, name), leg[:, k], rtol=0, atol=1e-12)
    wrench = arrays["/wrench"]
    force = wrench.fields["force"][rows["/wrench"]]
    torque = wrench.fields["torque"][rows["/wrench"]]
    for k, name in enumerate(("fx", "fy", "fz")):
        np.testing.assert_allclose(column(live, name), force[:, k], rtol=0, atol=1e-12)
    for k, name in enumerate(("mx", "my", "mz")):
        np.testing.assert_allclose(column(live, name), torque[:, k], rtol=0, atol=1e-12)
    q = arrays["/joint_states"].fields["position"][rows["/joint_states"]]
    np.testing.assert_allclose(live[:, C["q0"] : C["q0"] + 4], q, rtol=0, atol=1e-12)
    # The recorder solves the forward kinematics of q itself (its own iterations): 1e-9 m.
    position = arrays["/pose_measured"].fields["position"][rows["/pose_measured"]]
    np.testing.assert_allclose(column(live, "x"), position[:, 0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(column(live, "z"), position[:, 2], rtol=0, atol=1e-9)
    assert np.ptp(column(live, "knee")) > math.radians(5.0)  # the knee moved: not zeros
    assert np.isfinite(live).all()


# -- another process --------------------------------------------------------------------- #

CONSOLE = r"""
import json, sys, time
from rehabpm.console.link import OperatorChannel
spec, mode = json.loads(sys.argv[1]), sys.argv[2]
channel = OperatorChannel.attach(spec)
rows, events, stopped, states = 0, None, None, []
columns = None
last = 0.0
while True:
    channel.heartbeat()
    live = channel.read_live()
    if len(live):
        rows += len(live)
        columns = live.shape[1]
        last = float(live[-1, 0])
    if mode == "stop" and stopped is None and last >= 3.0:
        stopped = channel.stop()
    got = channel.read_events()
    if got:
        events = got
    status = channel.read_status()
    if status is not None:
        states.append(status["state"])
        if status["state"] == "finished":
            break
    time.sleep(0.02)
rows += len(channel.read_live())  # what came before "finished"
channel.close()
print(json.dumps({"rows": rows, "columns": columns, "last_time_s": last, "events": events,
                  "stop_requested": stopped, "states": states}))
"""


def start_console(channel, mode):
    proc = subprocess.Popen(
        [sys.executable, "-c", CONSOLE, json.dumps(channel.spec), mode],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    if not channel.wait_for_operator(60.0):
        proc.kill()
        raise AssertionError(f"the console process sent no heartbeat: {proc.communicate()}")
    return proc


def segments_exist(channel) -> list[bool]:
    return [(Path("/dev/shm") / name).exists() for name in channel.segment_names]


def test_a_console_in_another_process_reads_the_run_and_stops_it(tmp_path):
    channel = OperatorChannel.create()
    try:
        channel.write_status({"state": "starting", "session_id": 1})
        proc = start_console(channel, "stop")
        channel.write_status({"state": "running", "exercise_index": 0})
        result = run(channel, tmp_path, duration_s=8.0)
        channel.write_status({"state": "finished"})
        out, err = proc.communicate(timeout=30)
        assert proc.returncode == 0, err
        seen = json.loads(out)
        assert seen["columns"] == len(LIVE_COLUMNS)
        published = result.run.summary.attachments["operator"]["rows_published"]
        assert seen["rows"] == published > 100
        assert seen["last_time_s"] >= 3.0
        (event,) = seen["events"]
        assert (event["code"], event["stop_category"]) == ("OPERATOR_STOP", 1)
        assert seen["states"][-1] == "finished" and "running" in seen["states"]
        (stop,) = result.run.summary.safety.events
        assert stop.code is FaultCode.OPERATOR_STOP
        assert stop.monotonic_ns / 1e9 - seen["stop_requested"] < 0.050
        # The console has gone; the segments are the runner's until it closes them.
        assert segments_exist(channel) == [True] * 4
    finally:
        channel.close()
    assert segments_exist(channel) == [False] * 4


def test_killing_the_consoles_process_mid_run_is_a_protective_stop(tmp_path):
    channel = OperatorChannel.create()
    killed = {}
    proc = None
    try:
        proc = start_console(channel, "watch")

        def kill_at_3_s(t):
            if "at" not in killed and t >= 3.0:
                proc.kill()
                killed["at"] = time.monotonic()

        result = run(channel, tmp_path, duration_s=10.0, hook=kill_at_3_s)
        summary = result.run.summary
        (event,) = summary.safety.events
        assert (event.code, event.reaction.category) == (FaultCode.OPERATOR_LOST, 2)
        # The last heartbeat came within the console's 20 ms period before the kill.
        lost_after_s = event.monotonic_ns / 1e9 - killed["at"]
        print(f"console killed: OPERATOR_LOST {lost_after_s * 1e3:.1f} ms later")
        assert 0.40 < lost_after_s < 0.55
        assert summary.duration_s == pytest.approx(event.time_s + 1.0, abs=1.5 * T)
        assert summary.twin_final.brakes_engaged == (True, True, True, True)
        stamps = read_arrays(tmp_path / "recording", topics=["/joint_states"])["/joint_states"]
        assert stamps.stamp_ns.size == round(summary.duration_s / T)  # nothing lost
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
        if proc is not None:
            proc.communicate()
        channel.close()


# -- real time ---------------------------------------------------------------------------- #


def test_on_the_wall_clock_the_stop_reaches_the_safety_layer_within_50_ms(channel):
    requested = {}
    done = threading.Event()

    def console():
        # The console's run process: a heartbeat every 20 ms, the stop in motion.
        while not done.is_set():
            channel.heartbeat()
            live = channel.read_live()
            if len(live) and live[-1, C["time_s"]] >= 2.5 and "at" not in requested:
                requested["at"] = channel.stop()
            time.sleep(0.02)

    channel.heartbeat()
    thread = threading.Thread(target=console, daemon=True)
    thread.start()
    try:
        result = run(channel, None, duration_s=4.0, realtime=True)
    finally:
        done.set()
        thread.join()
    (event,) = result.run.summary.safety.events
    assert (event.code, event.reaction.category) == (FaultCode.OPERATOR_STOP, 1)
    latency_s = event.monotonic_ns / 1e9 - requested["at"]
    print(f"operator stop: request to event {latency_s * 1e3:.2f} ms")
    assert 0.0 < latency_s < 0.050
    assert result.run.summary.twin_final.brakes_engaged == (True, True, True, True)


# -- the parts ----------------------------------------------------------------------------- #


def test_the_codes_are_appended_with_their_reactions():
    assert (FaultCode.OPERATOR_STOP, FaultCode.OPERATOR_LOST) == (26, 27)
    assert REACTIONS[FaultCode.OPERATOR_STOP] is Reaction.CONTROLLED
    assert REACTIONS[FaultCode.OPERATOR_LOST] is Reaction.PROTECTIVE


@pytest.mark.parametrize(
    ("properties", "key"),
    [
        ({"publish_every": 0}, "publish_every"),
        ({"heartbeat_timeout_s": 0.0}, "heartbeat_timeout_s"),
        ({"linger_s": -0.1}, "linger_s"),
        ({"heartbeat_lost_end_s": float("nan")}, "heartbeat_lost_end_s"),
        ({"time_base": "wall"}, "time_base"),
    ],
)
def test_bad_properties_are_refused_by_name(properties, key):
    with pytest.raises(ComponentError, match=key):
        OperatorLink("operator", properties)


def test_a_half_written_command_is_never_taken():
    block = SharedBlock(new_name("test_cmd"), COMMAND_BYTES, create=True)
    try:
        commands = OperatorCommands(block)
        assert not commands.poll() and not commands.received
        assert commands.as_dict()["heartbeat_monotonic_s"] is None
        block.write(np.array([12.5, 1.0, 0.0, math.nan, 0.0]))
        assert commands.poll() and commands.values[0] == 12.5
        assert not commands.poll()  # nothing new
        # A writer in the middle of its write: odd sequence; nothing is taken.
        block._seq[0] += 1
        block._data[:8] = np.frombuffer(np.float64(99.0).tobytes(), np.uint8)
        assert not commands.poll() and commands.values[0] == 12.5
    finally:
        block.close()


def test_attaching_checks_the_spec(channel):
    spec = channel.spec
    with pytest.raises(ValueError, match="missing"):
        OperatorChannel.attach({k: v for k, v in spec.items() if k != "live"})
    with pytest.raises(ValueError, match="columns"):
        OperatorChannel.attach({**spec, "columns": spec["columns"][:-1]})
    with pytest.raises(ValueError, match="version"):
        OperatorChannel.attach({**spec, "version": 99})
    with pytest.raises(ValueError, match="status_bytes"):
        OperatorChannel.create(status_bytes=0)
    with pytest.raises(ValueError, match="bytes > the block"):
        channel.write_status({"notes": "x" * (1 << 17)})
    assert channel.runner_alive()


def test_the_events_block_fits_its_capacity():
    events = [
        SafetyEvent(10**9 * k, 0.001 * k, code, REACTIONS[code], "m" * 5000, np.zeros((0, 17)))
        for k, code in enumerate(FaultCode, start=1)
    ]
    data = events_payload(events, 0, 4096)
    items = json.loads(data)
    assert len(data) <= 4096 and 0 < len(items) < len(events)
    assert items[0]["code"] == "EMERGENCY_STOP" and len(items[0]["message"]) == 200
    assert items[1]["wall_time_s"] == pytest.approx(2.0)


def test_a_console_attaching_again_keeps_what_was_commanded(channel):
    # In another process (the console's): one attached here would unregister the
    # runner's own segments from this process's resource tracker.
    restart = (
        "import json, sys\n"
        "from rehabpm.console.link import OperatorChannel\n"
        "first = OperatorChannel.attach(json.loads(sys.argv[1]))\n"
        "first.heartbeat(); first.pause(True); first.close()\n"
        "again = OperatorChannel.attach(json.loads(sys.argv[1]))\n"
        "again.heartbeat(); again.close()\n"
    )
    subprocess.run([sys.executable, "-c", restart, json.dumps(channel.spec)], check=True)
    command = channel.command()
    assert command["paused"] == 1.0 and command["stop"] == 0.0  # still paused
    assert 0.0 <= channel.heartbeat_age_s() < 30.0


def test_the_segments_of_a_dead_runner_can_be_removed(channel):
    with pytest.raises(RuntimeError, match="alive"):
        OperatorChannel.remove_segments(channel.spec)
    dead = {**channel.spec, "runner_pid": _finished_pid()}
    assert sorted(OperatorChannel.remove_segments(dead)) == sorted(channel.segment_names)
    assert segments_exist(channel) == [False] * 4


def _finished_pid() -> int:
    proc = subprocess.Popen(["true"])
    proc.wait()
    return proc.pid
