"""The paper's scheme over two processes on this host (loopback DDS), against one process.

``deployments/paper_pid_distributed.toml`` runs the reference and the IK in
one ``rehabpm node`` process and the loop in another. It must track the
paper's movement 1 as well as ``paper_pid.toml`` in one process, and when the
reference process dies the loop must hold its last reference and
protective-stop within the configured age.

The kill test acts on the running loop only: it waits until the loop's recording has a
second segment (the loop has cycled for a second of its own time), not for a guessed
wall-clock time after the dir appeared (the loop started cycling some 2 s after that
here: the old 2 s wait stalled the reference about when the loop started). Its stall of
the reference (0.05 s) is short of the age limit by 0.25 s (a copy of the deployment
with a 0.3 s age), so the stall is a hold and only the kill is a stop; the hold is
measured in the loop's trace (held 0.025-0.032 s here, idle or with every core busy).

Still sensitive to load (why the module runs alone, ``WALL_CLOCK_MODULES``): the
replay is exact only where each sample arrived within the 30 ms playout delay; a late
one is held, and the test allows 1 % of the cycles held. Measured here: 1-5 held of
17 981-17 985 (other engineers' load and with every core busy at nice 19 alike; the
limit is 180).
"""

from __future__ import annotations

import json
import signal
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest

from rehabpm.experiments.distributed import launch
from rehabpm.paths import DEPLOYMENTS, PAPER_DEPLOYMENT
from rehabpm.run import run_deployment

REPO = Path(__file__).resolve().parents[1]
DISTRIBUTED = DEPLOYMENTS / "paper_pid_distributed.toml"
SINGLE = PAPER_DEPLOYMENT
DURATION_S = 18.0  # movement 1 lasts 16 s
SPEC = tomllib.loads(DISTRIBUTED.read_text())["distributed"]


@pytest.fixture(scope="module")
def movement_1(tmp_path_factory):
    out = tmp_path_factory.mktemp("distributed")
    return launch(DISTRIBUTED, duration_s=DURATION_S, out_dir=out), out


def test_both_groups_ran_and_the_loop_ended_when_the_reference_did(movement_1):
    result, _ = movement_1
    assert result["exit_codes"] == {"loop": 0, "reference": 0}, result["logs"]
    loop, reference = result["summaries"]["loop"], result["summaries"]["reference"]
    assert reference["status"] == "completed"
    # The reference ended normally: the loop ended normally too (brakes on), at its own
    # end or once it replayed the reference's last sample, not by a stale-input stop.
    assert loop["status"] in ("completed", "stopped")
    if loop["status"] == "stopped":
        assert loop["distributed"]["upstream_finished_at_s"] is not None
    # Both started together: the loop's first cycle came after the reference's first sample.
    assert loop["distributed"]["late_start_s"] == 0.0
    assert reference["distributed"]["late_start_s"] == 0.0
    assert loop["safety"]["events"] == [] and loop["safety"]["final_mode"] == "RUN"
    assert loop["twin_final"]["brakes_engaged"] == [True] * 4
    assert reference["twin_final"] is None  # no cards in the reference process: no twin
    d = loop["distributed"]
    assert d["error"] is None
    # rt/rehabpm/<deployment>/<this run's session>/<component>/<port>
    topics = sorted(d["received"])
    assert [t.split("/")[:3] for t in topics] == [["rt", "rehabpm", "paper_pid_distributed"]] * 2
    assert [t.split("/")[4:] for t in topics] == [["ik", "q_ref"], ["reference", "pose_ref"]]
    assert topics[0].split("/")[3] == topics[1].split("/")[3] != ""
    sent = reference["distributed"]["sent"]
    for topic, n in d["received"].items():
        assert d["lost"][topic] == 0
        assert n == sent[topic] and n >= 0.99 * DURATION_S * 1000
    assert all(p["dropped"] == 0 for p in d["ports"].values())


def test_distributed_tracks_movement_1_like_one_process(movement_1):
    _, out = movement_1
    loop = json.loads((out / "loop" / "summary.json").read_text())
    distributed = np.array(loop["tracking"]["mean_error_m"])
    duration = loop["duration_s"]
    single = run_deployment(SINGLE, duration_s=round(duration, 3)).summary.to_dict()
    reference = np.array(single["tracking"]["mean_error_m"])
    # Mean errors (Table 3's measure) within 20 % of the single-process deployment.
    assert np.all(np.abs(distributed - reference) <= 0.2 * np.abs(reference)), (
        distributed, reference,
    )  # fmt: skip
    rms_d = np.array(loop["tracking"]["rms_error_m"])
    rms_s = np.array(single["tracking"]["rms_error_m"])
    assert np.all(rms_d <= 1.2 * rms_s), (rms_d, rms_s)


def test_the_loop_replays_the_reference_at_a_constant_delay(movement_1):
    result, out = movement_1
    loop, reference = result["summaries"]["loop"], result["summaries"]["reference"]
    sent = np.load(out / "reference" / "trace.npz")
    got = np.load(out / "loop" / "trace.npz")
    playout = loop["distributed"]["playout"]["ik"]
    # On one host the clocks agree: the offset is the least transport latency seen.
    assert 0.0 < playout["offset_s"] < 0.005
    # The loop's time t replays the sender's time t + (epoch difference) - offset - delay.
    shift = (
        (loop["distributed"]["monotonic_epoch_ns"] - reference["distributed"]["monotonic_epoch_ns"])
        / 1e9 - playout["offset_s"] - playout["delay_s"]
    )  # fmt: skip
    t_sender = got["time_s"] + shift
    expected = np.stack(
        [np.interp(t_sender, sent["time_s"], sent["ik__q_ref"][:, j]) for j in range(4)], axis=1
    )
    inside = (t_sender > sent["time_s"][0]) & (t_sender < sent["time_s"][-1])
    error = np.abs(got["ik__q_ref"] - expected).max(axis=1)[inside]
    # Exact while samples arrive in time (the offset only moves by microseconds); where the
    # transport was late the loop held (counted) instead of inventing values.
    exact = error < 2e-6
    assert np.count_nonzero(~exact) <= playout["held_cycles"] + 50, (
        np.count_nonzero(~exact), playout,
    )  # fmt: skip
    print(f"distributed: {playout['held_cycles']} of {got['time_s'].size} cycles held, "
          f"offset {1e3 * playout['offset_s']:.2f} ms")  # fmt: skip
    assert playout["held_cycles"] <= 0.01 * got["time_s"].size
    # (The offset moves by microseconds while it settles: 10 µs at 30 mm/s is 0.3 µm,
    # against 20 µm per encoder count.)
    assert np.median(error) < 1e-6


MAX_AGE_S = 0.3
FREEZE_S = 0.05
"""The kill test's age limit and stall. The stall must exceed the 30 ms playout delay to
make a hold, stay short of the age (0.25 s to spare; the shipped 0.1 s age left a 0.07 s
stall 30 ms), and short of the jump the reference makes when it resumes on its clock:
here a 0.10 s stall resumed cleanly and a 0.12 s one tripped MOTOR_RUNAWAY, so 0.05 s
leaves 0.05 s for the scheduler to resume the reference."""


def with_age(tmp_path: Path, max_age_s: float) -> Path:
    """A copy of the distributed deployment with ``max_input_age_s`` changed."""
    text = DISTRIBUTED.read_text()
    line = f"max_input_age_s = {SPEC['max_input_age_s']}"
    assert line in text
    path = tmp_path / "paper_pid_distributed_age.toml"
    path.write_text(text.replace(line, f"max_input_age_s = {max_age_s}", 1))
    return path


def test_killing_the_reference_process_holds_then_protective_stops(tmp_path):
    killed_at = {}
    out = tmp_path / "run"
    second_segment = out / "loop" / "recording" / "recording_1.mcap"

    def kill_reference(processes):
        # Once the loop has cycled for a second (its recording's second segment opened),
        # stall the reference process for FREEZE_S (SIGSTOP: a sender late by less than
        # the age limit), let it go on for 2 s, then kill -9.
        deadline = time.monotonic() + 120
        while not second_segment.exists():
            assert time.monotonic() < deadline, "the loop did not run"
            assert all(p.poll() is None for p in processes.values()), "a group ended"
            time.sleep(0.02)
        processes["reference"].send_signal(signal.SIGSTOP)
        time.sleep(FREEZE_S)
        processes["reference"].send_signal(signal.SIGCONT)
        time.sleep(2.0)
        processes["reference"].send_signal(signal.SIGKILL)
        killed_at["t"] = time.monotonic()

    path = with_age(tmp_path, MAX_AGE_S)
    result = launch(path, duration_s=8.0, out_dir=out, on_started=kill_reference)
    assert result["exit_codes"]["reference"] == -signal.SIGKILL
    assert result["exit_codes"]["loop"] == 0, result["logs"]["loop"][-3000:]
    loop = result["summaries"]["loop"]
    events = json.loads((out / "loop" / "safety_events.json").read_text())
    codes = [e["code"] for e in events]
    # Only the kill stopped the loop: the stall was neither stale nor, when the reference
    # resumed, a fault.
    assert codes == ["REFERENCE_STALE"], events
    assert events[0]["reaction"] == "PROTECTIVE"
    assert loop["safety"]["final_mode"] == "PROTECTIVE_STOP"
    trace = np.load(out / "loop" / "trace.npz")
    t = trace["time_s"]
    q_ref = trace["ik__q_ref"]
    changes = np.flatnonzero(np.any(np.diff(q_ref, axis=0) != 0.0, axis=1))
    last_new = t[changes[-1] + 1]
    max_age = MAX_AGE_S
    # The stall made the loop hold its reference (about FREEZE_S less the 30 ms playout
    # delay), then go on: the longest run of an unchanged reference before the kill's.
    # (The playout's own longest_hold_s counts the kill's hold too.)
    gaps_s = np.diff(t[changes + 1])
    stall_hold_s = float(gaps_s.max()) - float(np.median(gaps_s))
    print(f"distributed: the stall of {FREEZE_S} s held the loop's reference {stall_hold_s:.3f} s")
    assert FREEZE_S - 0.04 <= stall_hold_s < max_age
    # Held from the last sample on, stopped once it was older than the configured age.
    assert last_new < events[0]["time_s"] <= last_new + max_age + 0.002
    assert events[0]["time_s"] - last_new >= max_age
    held = t > last_new
    assert np.all(q_ref[held] == q_ref[changes[-1] + 1])
    # The PID kept holding that reference: the robot stood still near it (protective
    # stop keeps power on), and never went through a controlled stop.
    q = trace["encoders__q"]
    after = t > events[0]["time_s"] + 0.5
    assert np.max(np.abs(q[after] - q_ref[held][0])) < 2e-3
    # Power stayed on: the PID held the robot against gravity (category 2, not 1 or 0).
    u = trace["pid__u"]
    assert np.all(np.max(np.abs(u[after]), axis=1) > 0.05)
