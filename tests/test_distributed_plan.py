"""Distributed deployments: the plan of groups, each group's deployment, the remote playout."""

from __future__ import annotations

import copy
import math
import tomllib

import numpy as np
import pytest

from rehabpm.components import REGISTRY
from rehabpm.distributed.plan import group_deployment, plan_groups, topic_of
from rehabpm.distributed.remote import HISTORY, RemoteInput
from rehabpm.experiments.distributed import launch_order
from rehabpm.paths import DEPLOYMENTS
from rehabpm.rt import Clock, Deployment, DeploymentError, Freshness
from rehabpm.rt.ports import LatestConnection
from rehabpm.rt.shm import SharedRing, new_name
from rehabpm.run import load_deployment

EXAMPLE = DEPLOYMENTS / "paper_pid_distributed.toml"
PERIOD_S = 1e-3


@pytest.fixture(scope="module")
def raw() -> dict:
    return tomllib.loads(EXAMPLE.read_text(encoding="utf-8"))


@pytest.fixture(scope="module")
def plan():
    return plan_groups(load_deployment(EXAMPLE))


def deployment_of(raw: dict, change) -> Deployment:
    """The example with ``change(copy)`` applied, validated as a deployment."""
    modified = copy.deepcopy(raw)
    change(modified)
    return Deployment.from_mapping(modified, REGISTRY, source=EXAMPLE)


# --------------------------------------------------------------------------- #
# plan_groups
# --------------------------------------------------------------------------- #


def test_the_example_has_two_groups_and_two_crossing_ports(plan):
    assert list(plan.spec.groups) == ["reference", "loop"]
    assert plan.group_of == {
        "reference": "reference", "ik": "reference", "encoders": "loop", "velocity": "loop",
        "safety": "loop", "pid": "loop", "actuators": "loop",
    }  # fmt: skip
    assert sorted(r.key for r in plan.remote) == ["ik.q_ref", "reference.pose_ref"]
    for r in plan.remote:
        assert (r.sender, r.receivers) == ("reference", ("loop",))
        assert r.spec.shape == (4,) and r.spec.dtype == "float64"
    assert {r.key: r.spec.unit for r in plan.remote} == {
        "ik.q_ref": "m", "reference.pose_ref": "m,m,rad,rad",
    }  # fmt: skip
    assert [r.key for r in plan.inputs_of("loop")] == [r.key for r in plan.outputs_of("reference")]
    assert plan.inputs_of("reference") == [] and plan.outputs_of("loop") == []
    assert (plan.spec.max_input_age_s, plan.spec.input_delay_s) == (0.1, 0.03)
    ik = next(r for r in plan.remote if r.key == "ik.q_ref")
    assert topic_of(plan.deployment.name, ik) == "rt/rehabpm/paper_pid_distributed/ik/q_ref"


def _move(component: str, to: str):
    def change(d):
        for members in d["distributed"]["groups"].values():
            if component in members:
                members.remove(component)
        d["distributed"]["groups"][to].append(component)

    return change


def _set(path: tuple[str, ...], value):
    def change(d):
        node = d
        for key in path[:-1]:
            node = node.setdefault(key, {})
        node[path[-1]] = value

    return change


def _buffer_crossing(d):
    c = next(c for c in d["connection"] if c["from"] == "ik.q_ref")
    c.update(kind="buffer", size=4)


@pytest.mark.parametrize(
    ("change", "match"),
    [
        (lambda d: d.pop("distributed"), r"no \[distributed\] section"),
        (
            lambda d: d["distributed"]["groups"]["loop"].append("nope"),
            r"group 'loop': no component named 'nope'",
        ),
        (
            lambda d: d["distributed"]["groups"]["reference"].append("pid"),
            r"'pid' is in groups 'reference' and 'loop'",
        ),
        (
            lambda d: d["distributed"]["groups"]["loop"].remove("actuators"),
            r"components in no group: \['actuators'\]",
        ),
        (_move("velocity", "reference"), r"must flow one way; they form a cycle"),
        (_buffer_crossing, r"ik\.q_ref -> safety\.q_ref: only latest-value connections can cross"),
        (
            _set(("distributed", "activity", "ghost"), {"cpu": 2}),
            r"distributed\.activity names groups that do not exist: \['ghost'\]",
        ),
        (_set(("distributed", "groups"), {"all": ["reference"]}), r"distributed\.groups"),
        (_set(("distributed", "max_input_age_s"), -1.0), r"distributed\.max_input_age_s"),
    ],
    ids=[
        "none",
        "unknown",
        "twice",
        "ungrouped",
        "cycle",
        "buffer",
        "activity",
        "one-group",
        "age",
    ],
)
def test_bad_distributed_sections_are_refused_clearly(raw, change, match):
    deployment = deployment_of(raw, change)  # a valid deployment: only the plan refuses it
    with pytest.raises(DeploymentError, match=match) as info:
        plan_groups(deployment)
    assert str(EXAMPLE) in str(info.value), "the message names the file"


def test_the_cycle_refusal_is_only_about_groups(raw):
    # velocity alone in the reference group: encoders.q goes there and velocity.v comes back.
    deployment = deployment_of(raw, _move("velocity", "reference"))
    assert deployment.build() is not None, "the graph itself has no cycle"
    # ... and with velocity in the loop again it plans.
    assert len(plan_groups(deployment_of(raw, lambda d: None)).remote) == 2


def test_problems_are_reported_together(raw):
    def change(d):
        d["distributed"]["groups"]["loop"].append("nope")
        d["distributed"]["groups"]["loop"].remove("actuators")

    with pytest.raises(DeploymentError) as info:
        plan_groups(deployment_of(raw, change))
    assert "'nope'" in str(info.value) and "['actuators']" in str(info.value)


# --------------------------------------------------------------------------- #
# group_deployment
# --------------------------------------------------------------------------- #


def test_the_loop_group_gets_proxies_and_a_reference_timeout(plan):
    loop = group_deployment(plan, "loop")
    assert loop.name == "paper_pid_distributed.loop"
    types = {c.name: c.type for c in loop.spec.component}
    assert types == {
        "encoders": "EncoderCard", "velocity": "VelocityEstimation", "safety": "SafetyMonitor",
        "pid": "PassivityPID", "actuators": "ActuatorCard", "ik": "RemoteInput_ik",
        "reference": "RemoteInput_reference",
    }  # fmt: skip
    props = {c.name: c.properties for c in loop.spec.component}
    assert props["ik"] == {"ports": ["q_ref"], "delay_s": 0.03}
    assert props["reference"] == {"ports": ["pose_ref"], "delay_s": 0.03}
    assert props["safety"]["reference_timeout_s"] == plan.spec.max_input_age_s == 0.1
    connections = {(c.source, c.target, c.kind, c.delayed) for c in loop.connections}
    original = {(c.source, c.target, c.kind, c.delayed) for c in plan.deployment.connections}
    assert connections == {c for c in original if c[1].split(".")[0] != "ik"}
    assert ("ik.q_ref", "safety.q_ref", "latest", False) in connections
    assert ("reference.pose_ref", "safety.pose_ref", "latest", False) in connections
    assert loop.extra["tracking"] == {"measured": "encoders.q", "reference": "ik.q_ref"}
    assert set(loop.extra["recording"]) == {"q", "v", "q_ref", "u", "pose_ref"}
    assert "distributed" not in loop.extra and loop.extra["robot"] == "paper"
    assert loop.trace_ports == plan.deployment.trace_ports
    a = loop.activity
    assert (a.executor, a.cpu, a.priority) == ("realtime", 1, 80)
    graph = loop.build()
    assert isinstance(graph.by_name["ik"], RemoteInput)
    assert graph.by_name["ik"].output_ports["q_ref"].spec == plan.remote[0].spec


def test_the_reference_group_gets_senders_and_drops_what_it_cannot_see(plan):
    ref = group_deployment(plan, "reference")
    types = {c.name: c.type for c in ref.spec.component}
    assert types == {
        "reference": "CartesianReference", "ik": "InverseKinematics",
        "ik__send": "RemoteOutput_ik", "reference__send": "RemoteOutput_reference",
    }  # fmt: skip
    assert {(c.source, c.target) for c in ref.connections} == {
        ("reference.pose_ref", "ik.pose_ref"),
        ("ik.q_ref", "ik__send.q_ref"),
        ("reference.pose_ref", "reference__send.pose_ref"),
    }
    assert "tracking" not in ref.extra and "recording" not in ref.extra
    assert ref.trace_ports == ["reference.pose_ref", "ik.q_ref"]
    assert (ref.activity.executor, ref.activity.cpu, ref.activity.priority) == ("realtime", 0, 70)
    assert ref.activity.period_s == plan.deployment.activity.period_s == 0.001
    assert ref.build().by_name["ik__send"].input_ports["q_ref"].spec.required


def test_overrides_and_an_explicit_timeout_win(raw):
    def change(d):
        d["activity"]["executor"] = "lockstep"
        d["distributed"]["activity"]["loop"] = {"cpu": 3, "priority": 85, "spin_s": 0.0001}
        d["distributed"]["input_delay_s"] = 0.02
        safety = next(c for c in d["component"] if c["name"] == "safety")
        safety["properties"] = {"reference_timeout_s": 0.05}

    plan = plan_groups(deployment_of(raw, change))
    loop = group_deployment(plan, "loop")
    a = loop.activity
    assert (a.executor, a.cpu, a.priority, a.spin_s) == ("realtime", 3, 85, 0.0001)
    props = {c.name: c.properties for c in loop.spec.component}
    assert props["safety"]["reference_timeout_s"] == 0.05  # the file's, not max_input_age_s
    assert props["ik"]["delay_s"] == 0.02
    ref = group_deployment(plan, "reference")
    assert (ref.activity.executor, ref.activity.cpu, ref.activity.priority) == ("realtime", 0, 70)
    with pytest.raises(DeploymentError, match=r"no group 'ghost' \(groups: \['loop', 'ref"):
        group_deployment(plan, "ghost")


def test_receivers_launch_before_senders():
    assert launch_order(EXAMPLE) == ["loop", "reference"]


# --------------------------------------------------------------------------- #
# The remote input's playout
# --------------------------------------------------------------------------- #

EPOCH_NS = 7_000_123_456_789
"""The receiver's ``CLOCK_MONOTONIC`` at its ``now_s = 0``, ns."""
SENDER_EPOCH_S = EPOCH_NS / 1e9 - 0.05
"""The sender's: it started 50 ms before the receiver (as the node start-up arranges)."""


def signal(t_s):
    """The sender's q_ref at its executor time ``t_s``: smooth, different on each joint, m."""
    t = np.asarray(t_s, dtype=float)[..., None]
    return np.array([0.70, 0.69, 0.71, 0.60]) + 0.01 * np.sin(
        2 * np.pi * np.array([0.7, 1.1, 0.3, 1.9]) * t + np.array([0.0, 1.0, 2.0, 3.0])
    )


def transport(n: int, *, latency_s: float, seed: int, stall_s=None) -> np.ndarray:
    """Rows as the sidecar offers them: ``[sent, received, sender time, value]``.

    Sample ``k`` is sent at ``SENDER_EPOCH_S + k P`` and received ``latency_s`` plus
    0-3 ms later, in order, so late ones come in bursts; the first 60 on time. A
    stall (monotonic ``[a, b)``) delivers what it held at ``b``, all at once.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(n) * PERIOD_S
    sent = SENDER_EPOCH_S + t
    late = rng.uniform(0.0, 0.003, n)
    late[:60] = 0.0
    received = np.maximum.accumulate(sent + latency_s + late)
    if stall_s is not None:
        a, b = stall_s
        received[(received >= a) & (received < b)] = b
    return np.column_stack([sent, received, t, signal(t)])


def proxy(plan, delay_s: float):
    """The loop group's ``ik`` proxy (its class from group_deployment), its ring and a reader."""
    cls = type(group_deployment(plan, "loop").build().by_name["ik"])
    c = cls("ik", {"ports": ["q_ref"], "delay_s": delay_s})
    ring = SharedRing(new_name("port"), 4096, 7, create=True)
    clock = Clock(PERIOD_S)
    clock.monotonic_epoch_ns = EPOCH_NS
    assert c.configure({"clock": clock, "remote_rings": {"ik.q_ref": ring}}) and c.start()
    return c, ring, clock, LatestConnection(c.output("q_ref"))


def play(c, ring, clock, reader, rows, n_cycles):
    """Each cycle: offer what the sidecar has received by then, update, read the output."""
    fresh, outputs, newest = [], [], []
    k = 0
    for j in range(n_cycles):
        clock.now_s = j * PERIOD_S
        now = EPOCH_NS / 1e9 + clock.now_s
        while k < rows.shape[0] and rows[k, 1] <= now:
            assert ring.offer(rows[k])
            k += 1
        c.update()
        f, value = reader.read()
        fresh.append(f)
        outputs.append(value.copy())
        newest.append(k - 1)
    return fresh, np.array(outputs), np.array(newest)


def interpolated(rows, tau_s: float) -> np.ndarray:
    """The samples' value at ``tau_s`` (sent time), linear between the two around it."""
    u = (tau_s - SENDER_EPOCH_S) / PERIOD_S
    k = min(max(math.floor(u), 0), rows.shape[0] - 2)
    w = u - k
    return rows[k, 3:] + w * (rows[k + 1, 3:] - rows[k, 3:])


def test_playout_replays_the_sender_delay_behind_through_jitter(plan):
    """The file's delay, a latency of 2 periods: the playout lands on the sender's samples."""
    delay = plan.spec.input_delay_s
    rows = transport(1600, latency_s=2 * PERIOD_S, seed=7)
    lags = rows[:, 1] - rows[:, 0]
    assert lags.max() > 2.5 * PERIOD_S and np.any(np.diff(rows[:, 1]) == 0)  # late, in bursts
    c, ring, clock, reader = proxy(plan, delay)
    try:
        fresh, out, newest = play(c, ring, clock, reader, rows, 1500)
    finally:
        ring.close()
    first_batch = rows[: newest[0] + 1]
    offset = first_batch[-1, 1] - first_batch[-1, 0]  # the first batch's newest sample's lag
    assert offset == pytest.approx(2 * PERIOD_S, abs=1e-9) and lags.min() >= offset - 1e-9
    assert all(f is Freshness.NEW for f in fresh), "written every cycle while samples are due"
    assert c.held_cycles == 0 and c.longest_hold() == 0.0
    # The output is the sender's signal at now - offset - delay_s (its own clock).
    now = EPOCH_NS / 1e9 + np.arange(1500) * PERIOD_S
    error = np.abs(out - signal(now - offset - delay - SENDER_EPOCH_S)).max()
    assert error <= 1e-9, error  # measured 5e-14
    assert np.ptp(out, axis=0).min() > 0.005, "the signal really moves"


def test_playout_interpolates_holds_when_starved_and_resumes(plan):
    """A latency off the period grid, and a transport that stalls for 30 ms."""
    delay = 0.01  # shorter than the stall (the example's 30 ms would ride it out)
    start = EPOCH_NS / 1e9
    stall = (start + 0.400, start + 0.430)
    rows = transport(1000, latency_s=0.37 * PERIOD_S, seed=3, stall_s=stall)
    c, ring, clock, reader = proxy(plan, delay)
    try:
        fresh, out, newest = play(c, ring, clock, reader, rows, 900)
        assert ring.dropped == 0
    finally:
        ring.close()
    offset = rows[newest[0], 1] - rows[newest[0], 0]
    assert offset == pytest.approx(0.37 * PERIOD_S, abs=1e-9)
    now = start + np.arange(900) * PERIOD_S
    tau = now - offset - delay
    due = tau <= rows[newest, 0]
    held = np.flatnonzero(~due)
    assert held.size >= 15, held  # 30 ms of stall against a 10 ms playout delay
    assert np.array_equal(held, np.arange(held[0], held[-1] + 1)), "one hold, in the stall"
    assert stall[0] < now[held[0]] and now[held[-1]] < stall[1]
    worst = 0.0
    for j in range(900):
        if due[j]:
            assert fresh[j] is Freshness.NEW, j
            worst = max(worst, float(np.abs(out[j] - interpolated(rows, tau[j])).max()))
        else:
            assert fresh[j] is Freshness.OLD, j  # not written: the input holds its value
            np.testing.assert_array_equal(out[j], out[held[0] - 1])
    assert worst <= 1e-9, worst  # measured 4e-14
    assert c.held_cycles == held.size
    assert c.longest_hold_s == pytest.approx(held.size * PERIOD_S, abs=1e-9)
    # Interpolated, not the nearest sample: the sender's signal between its samples.
    j = held[-1] + 5
    u = (tau[j] - SENDER_EPOCH_S) / PERIOD_S
    assert 0.2 < u - math.floor(u) < 0.8
    nearest = signal(round(u) * PERIOD_S)
    assert np.abs(out[j] - nearest).max() > 1e-6
    assert np.abs(out[j] - signal(u * PERIOD_S)).max() <= 2e-7  # linear between 1 ms samples
    assert HISTORY * PERIOD_S > stall[1] - stall[0] + 0.02, "the stall fits in the history"


def test_a_hold_still_going_on_counts_in_the_hold_statistics(plan):
    """``DistributedTransport.stop`` asks ``longest_hold()`` at the end of the run."""
    rows = transport(300, latency_s=PERIOD_S, seed=1)
    c, ring, clock, reader = proxy(plan, plan.spec.input_delay_s)
    try:
        play(c, ring, clock, reader, rows[:100], 150)  # the sender stops after 100 samples
    finally:
        ring.close()
    assert c.held_cycles > 40
    assert c.longest_hold() == pytest.approx((c.held_cycles - 1) * PERIOD_S, abs=1e-9)
