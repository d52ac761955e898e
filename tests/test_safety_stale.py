"""``SafetyMonitor``'s ``reference_timeout_s``: a reference that is not renewed (docs/safety.md)."""

from __future__ import annotations

import numpy as np
import pytest

from rehabpm.components.safety import SafetyMonitor
from rehabpm.components.safety_events import FaultCode, Homing, Reaction, SafetyLog, SafetyMode
from rehabpm.kinematics import inverse
from rehabpm.robot import Robot
from rehabpm.rt import Clock, OutputPort, PortSpec
from rehabpm.rt.ports import LatestConnection
from rehabpm.twin import Twin

PERIOD_S = 1e-3


@pytest.fixture(scope="module")
def robot() -> Robot:
    return Robot.paper()


class Bench:
    """A ``SafetyMonitor`` on the twin's cards, its inputs written by the test, cycle by cycle."""

    def __init__(self, robot: Robot, **properties) -> None:
        self.twin = Twin(robot)
        self.twin.dio.write(watchdog=True)  # the relay closes (the twin is not advanced)
        self.clock = Clock(PERIOD_S)
        self.log = SafetyLog()
        homing = Homing()
        homing.confirm_park_pose()
        self.monitor = SafetyMonitor("safety", properties)
        self.inputs = {}
        for name, port in self.monitor.input_ports.items():
            spec = port.spec
            source = OutputPort(PortSpec(name, spec.shape, spec.dtype, spec.unit), "test")
            port.connection = LatestConnection(source)
            self.inputs[name] = source
        resources = {
            "clock": self.clock, "robot": robot, "dio": self.twin.dio,
            "encoder": self.twin.encoder, "dac": self.twin.dac, "homing": homing,
            "safety_log": self.log,
        }  # fmt: skip
        assert self.monitor.configure(resources), self.monitor.error_reason
        assert self.monitor.start(), self.monitor.error_reason
        self.home_q = inverse(robot.geometry, robot.geometry.home_pose)
        self.home_pose = robot.geometry.home_pose
        self.cycle = 0

    def step(self, q, q_ref=None, v=(0.0, 0.0, 0.0, 0.0)) -> None:
        """One cycle: the measurement every cycle, the reference only if given (renewed)."""
        self.cycle += 1
        self.clock.now_s = self.cycle * PERIOD_S
        self.inputs["q"].write(q)
        self.inputs["v"].write(v)
        self.inputs["u"].write(np.zeros(4))
        if q_ref is not None:
            self.inputs["q_ref"].write(q_ref)
            self.inputs["pose_ref"].write(self.home_pose)
        self.monitor.update()

    @property
    def q_ref_safe(self) -> np.ndarray:
        return self.monitor.output("q_ref_safe").value.copy()

    @property
    def mode(self) -> SafetyMode:
        return SafetyMode(int(self.monitor.output("mode").value[0]))


SPEED = np.array([0.02, 0.015, 0.01, 0.02])  # m/s: a slow ramp (up: home is near q_min)


def test_a_reference_not_renewed_stops_once_and_holds_it(robot):
    timeout = 0.05
    bench = Bench(robot, reference_timeout_s=timeout)
    for _ in range(300):  # renewed every cycle
        q_ref = bench.home_q + SPEED * bench.clock.now_s
        bench.step(q_ref, q_ref, v=SPEED)
    t_last, last = bench.clock.now_s, q_ref.copy()
    np.testing.assert_array_equal(bench.q_ref_safe, last)
    modes, refs = [], []
    for _ in range(400):  # the sender stopped: the measurement goes on, the reference does not
        bench.step(last)
        modes.append(bench.mode)
        refs.append(bench.q_ref_safe)
    events = bench.log.events
    assert [(e.code, e.reaction) for e in events] == [
        (FaultCode.REFERENCE_STALE, Reaction.PROTECTIVE)
    ]
    late = events[0].time_s - (t_last + timeout)
    assert 0.0 <= late <= PERIOD_S + 1e-12, late  # within one period of the timeout
    assert "no new reference for" in events[0].message and "limit 0.05 s" in events[0].message
    stop_cycle = round((events[0].time_s - t_last) / PERIOD_S) - 1
    assert all(m is SafetyMode.RUN for m in modes[:stop_cycle])
    assert all(m is SafetyMode.PROTECTIVE_STOP for m in modes[stop_cycle:])
    np.testing.assert_array_equal(np.array(refs), np.broadcast_to(last, (400, 4)))  # held
    assert bool(bench.monitor.output("enable").value[0]), "a protective stop keeps power on"
    # Latched: a reference renewed again does not restart motion, nor raise another event.
    for _ in range(100):
        q_ref = bench.home_q + SPEED * bench.clock.now_s
        bench.step(last, q_ref)
    assert bench.mode is SafetyMode.PROTECTIVE_STOP
    np.testing.assert_array_equal(bench.q_ref_safe, last)
    assert len(bench.log.events) == 1


def test_the_stale_check_starts_from_the_start_of_the_run(robot):
    """A reference that never comes is stale after the timeout, counted from start."""
    bench = Bench(robot, reference_timeout_s=0.02)
    for _ in range(40):
        bench.step(bench.home_q)
    assert [e.code for e in bench.log.events] == [FaultCode.REFERENCE_STALE]
    assert 0.02 <= bench.log.events[0].time_s <= 0.02 + PERIOD_S + 1e-12
    assert bench.mode is SafetyMode.PROTECTIVE_STOP
    np.testing.assert_array_equal(bench.q_ref_safe, bench.home_q)  # where the joints were


@pytest.mark.parametrize(
    ("speed", "faults"),
    [
        (np.array([0.08, 0.08, 0.06, 0.07]), []),
        (np.array([0.13, 0.0, 0.0, 0.0]), [FaultCode.REFERENCE_VELOCITY_LIMIT]),
    ],
    ids=["correct-ramp", "too-fast-ramp"],
)
def test_a_reference_renewed_every_other_cycle_is_judged_over_its_own_interval(
    robot, speed, faults
):
    # Judged over one period, the correct ramp would be 0.16 m/s (> 0.12) on each new
    # sample and its acceleration 80 m/s^2 (> 1) on each held one.
    bench = Bench(robot, reference_timeout_s=0.1)
    refs = []
    for _ in range(600):
        t = bench.clock.now_s + PERIOD_S
        q_ref = bench.home_q + speed * t
        renewed = bench.cycle % 2 == 1
        if bench.mode is SafetyMode.RUN:  # the joints follow the ramp, or the hold
            bench.step(q_ref, q_ref if renewed else None, v=speed)
        else:
            bench.step(bench.q_ref_safe, q_ref if renewed else None)
        refs.append(bench.q_ref_safe)
    assert [e.code for e in bench.log.events] == faults
    if not faults:
        assert bench.mode is SafetyMode.RUN
        # The output follows each new sample and keeps it on the cycle in between.
        refs = np.array(refs)
        np.testing.assert_array_equal(refs[1:-1:2], refs[2::2])  # cycles 2, 4, ... and 3, 5, ...
        step = np.abs(refs[3::2] - refs[1:-2:2]).max(axis=0)
        np.testing.assert_allclose(step, np.abs(speed) * 2 * PERIOD_S, rtol=1e-9)
    else:
        assert bench.log.events[0].reaction is Reaction.PROTECTIVE
        assert "0.1300 m/s > 0.12 m/s" in bench.log.events[0].message


def test_without_a_timeout_a_held_reference_is_not_a_fault(robot):
    bench = Bench(robot)
    assert bench.monitor.properties.reference_timeout_s is None
    bench.step(bench.home_q, bench.home_q)
    for _ in range(2000):  # 2 s without a new reference sample
        bench.step(bench.home_q)
    assert bench.log.events == []
    assert bench.mode is SafetyMode.RUN
    np.testing.assert_array_equal(bench.q_ref_safe, bench.home_q)


def _sinusoid(t: float, home_q: np.ndarray) -> np.ndarray:
    """A smooth joint reference: 0.04 m/s peak, 0.4 m/s^2 peak (within the limits)."""
    return home_q + 0.004 * (1.0 - np.cos(10.0 * t)) * np.array([1.0, 0.8, 0.6, 1.0])


@pytest.mark.parametrize("gap_cycles", [2, 30, 78, 95])
def test_a_smooth_reference_after_a_gap_is_not_an_acceleration_fault(robot, gap_cycles):
    """A late sender: the input holds, then goes on at the sender's present (latest value).

    The first speed after the gap is the mean over the gap; its difference to the
    next one is an acceleration over half the two intervals (the finite difference
    on uneven steps), not over one period: that would read 2-6 m/s^2 here.
    """
    bench = Bench(robot, reference_timeout_s=0.1)
    q = bench.home_q.copy()
    for cycle in range(1500):
        t = bench.clock.now_s + PERIOD_S
        q_ref = _sinusoid(t, bench.home_q)
        renewed = not 700 <= cycle < 700 + gap_cycles  # the sender stalls at 0.7 s
        bench.step(q, q_ref if renewed else None)
        q = q + 0.2 * (bench.q_ref_safe - q)  # the joints follow, with a 5 ms lag
    assert bench.log.events == []
    assert bench.mode is SafetyMode.RUN


def test_an_acceleration_across_a_gap_is_still_judged(robot):
    """Out at 0.05 m/s, back at 0.05 m/s, a 50 ms gap at the turn: about 2 m/s^2 (> 1)."""
    bench = Bench(robot, reference_timeout_s=0.1)
    speed = np.array([0.05, 0.0, 0.0, 0.0])
    q_ref = bench.home_q.copy()
    for cycle in range(400):
        if cycle < 200:
            q_ref = bench.home_q + speed * (cycle * PERIOD_S)
        elif cycle == 250:
            q_ref = q_ref - speed * PERIOD_S  # the turn, hidden in the gap
        elif cycle > 250:
            q_ref = q_ref - speed * PERIOD_S
        renewed = not 200 <= cycle < 250
        bench.step(bench.q_ref_safe if cycle else bench.home_q, q_ref.copy() if renewed else None)
    assert [e.code for e in bench.log.events] == [FaultCode.REFERENCE_ACCELERATION_LIMIT]
    assert "m/s^2 > 1.0 m/s^2" in bench.log.events[0].message
