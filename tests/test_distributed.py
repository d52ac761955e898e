"""The paper's scheme over two processes on this host (loopback DDS), against one process.

``deployments/paper_pid_distributed.toml`` runs the reference and the IK in
one ``rehabpm node`` process and the loop in another. It must track the
paper's movement 1 as well as ``paper_pid.toml`` in one process, and when the
reference process dies the loop must hold its last reference and
protective-stop within the configured age.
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
    assert playout["held_cycles"] <= 0.01 * got["time_s"].size
    # (The offset moves by microseconds while it settles: 10 µs at 30 mm/s is 0.3 µm,
    # against 20 µm per encoder count.)
    assert np.median(error) < 1e-6


FREEZE_S = 0.07


def test_killing_the_reference_process_holds_then_protective_stops(tmp_path):
    killed_at = {}

    def kill_reference(processes):
        # Once the loop runs (its recording exists), let it track 2 s, then stall the
        # reference process for FREEZE_S (SIGSTOP: a sender late by less than the age
        # limit), let it go on for 2 s, then kill -9.
        deadline = time.monotonic() + 120
        while not (tmp_path / "loop").exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(2.0)
        processes["reference"].send_signal(signal.SIGSTOP)
        time.sleep(FREEZE_S)
        processes["reference"].send_signal(signal.SIGCONT)
        time.sleep(2.0)
        processes["reference"].send_signal(signal.SIGKILL)
        killed_at["t"] = time.monotonic()

    result = launch(DISTRIBUTED, duration_s=8.0, out_dir=tmp_path, on_started=kill_reference)
    assert result["exit_codes"]["reference"] == -signal.SIGKILL
    assert result["exit_codes"]["loop"] == 0, result["logs"]["loop"][-3000:]
    loop = result["summaries"]["loop"]
    events = json.loads((tmp_path / "loop" / "safety_events.json").read_text())
    codes = [e["code"] for e in events]
    # The stall made the loop hold (about FREEZE_S less the 30 ms playout delay) and
    # then go on: neither stale nor, when the reference resumed, an acceleration fault.
    # Only the kill stopped it.
    assert loop["distributed"]["playout"]["ik"]["longest_hold_s"] >= FREEZE_S - 0.04
    assert codes == ["REFERENCE_STALE"], events
    assert events[0]["reaction"] == "PROTECTIVE"
    assert loop["safety"]["final_mode"] == "PROTECTIVE_STOP"
    trace = np.load(tmp_path / "loop" / "trace.npz")
    t = trace["time_s"]
    q_ref = trace["ik__q_ref"]
    changes = np.flatnonzero(np.any(np.diff(q_ref, axis=0) != 0.0, axis=1))
    last_new = t[changes[-1] + 1]
    max_age = SPEC["max_input_age_s"]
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
