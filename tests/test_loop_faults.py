"""The loop's estimates never raise out of their cycle (issue 25): a pose the inverse
kinematics refuses, a measured pose the leg cannot reach, an estimate that is not a number
are named faults (``FaultCode``) the safety monitor turns into stops, with the numbers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rehabpm.components.inverse_kinematics import InverseKinematics
from rehabpm.components.knee_load import KneeLoad
from rehabpm.components.pose_estimation import PoseEstimation
from rehabpm.components.safety import SafetyMonitor
from rehabpm.components.safety_events import (
    REACTIONS,
    FaultCode,
    Homing,
    Reaction,
    SafetyLog,
    SafetyMode,
)
from rehabpm.kinematics import inverse
from rehabpm.patient.loop import LegModel
from rehabpm.patient.model import Patient
from rehabpm.robot import Robot
from rehabpm.rt import Clock, ComponentState, OutputPort, PortSpec
from rehabpm.rt.ports import LatestConnection
from rehabpm.twin import Twin

PERIOD_S = 1e-3


@pytest.fixture(scope="module")
def robot() -> Robot:
    return Robot.load("upv_lab_config1")


@pytest.fixture(scope="module")
def leg(robot) -> LegModel:
    return LegModel.default(Patient.load("healthy_adult"), robot)


def feed(component, name: str) -> OutputPort:
    port = component.input(name)
    source = OutputPort(PortSpec(name, port.spec.shape, port.spec.dtype, port.spec.unit), "test")
    port.connection = LatestConnection(source)
    return source


def running(component, **resources):
    assert component.configure({"clock": Clock(PERIOD_S), **resources}), component.error_reason
    assert component.start()
    return component


def fault_of(component) -> float:
    return float(component.output("fault").value[0])


def test_the_new_codes_and_their_reactions():
    assert (FaultCode.LEG_UNREACHABLE, FaultCode.REFERENCE_UNREACHABLE,
            FaultCode.ESTIMATE_NOT_FINITE) == (28, 29, 30)  # fmt: skip
    assert FaultCode.OPERATOR_LOST == 27  # appended: nothing renumbered
    assert REACTIONS[FaultCode.LEG_UNREACHABLE] is Reaction.CONTROLLED
    assert REACTIONS[FaultCode.REFERENCE_UNREACHABLE] is Reaction.PROTECTIVE
    assert REACTIONS[FaultCode.ESTIMATE_NOT_FINITE] is Reaction.CONTROLLED


def test_a_pose_the_inverse_kinematics_refuses_is_reported_with_its_reason(robot):
    log = SafetyLog()
    ik = InverseKinematics("ik")
    pose = feed(ik, "pose_ref")
    running(ik, robot=robot, safety_log=log)
    assert fault_of(ik) == 0.0
    pose.write(robot.geometry.home_pose)
    ik.update()
    pose.write([0.0, 1.5, 0.0, 0.0])
    ik.update()  # held and reported, no exception
    assert fault_of(ik) == FaultCode.REFERENCE_UNREACHABLE
    assert "stroke" in log.reports[FaultCode.REFERENCE_UNREACHABLE]
    pose.write([0.0, math.nan, 0.0, 0.0])
    ik.recover()
    ik.update()
    assert fault_of(ik) == FaultCode.REFERENCE_NOT_FINITE
    assert ik.state is ComponentState.RUNTIME_ERROR  # holds the last reference, as before


def test_a_pose_estimate_that_does_not_converge_is_reported(robot):
    log = SafetyLog()
    pose = PoseEstimation("pose")
    q = feed(pose, "q")
    running(pose, robot=robot, safety_log=log)
    home_q = inverse(robot.geometry, robot.geometry.home_pose)
    q.write(home_q)
    pose.update()
    held = pose.output("pose").value.copy()
    q.write([0.3, 0.3, 0.3, 0.3])  # no assembly of the mechanism has these joints
    pose.update()
    assert fault_of(pose) == FaultCode.ESTIMATE_NOT_FINITE
    assert "did not converge" in log.reports[FaultCode.ESTIMATE_NOT_FINITE]
    np.testing.assert_array_equal(pose.output("pose").value, held)
    q.write([math.nan, 0.3, 0.3, 0.3])
    pose.recover()
    pose.update()  # the monitor judges non-finite joints itself: no second report
    assert list(log.reports) == [FaultCode.ESTIMATE_NOT_FINITE]


class KneeBench:
    def __init__(self, robot: Robot, leg: LegModel, *, angles_in: bool) -> None:
        self.log = SafetyLog()
        self.knee = KneeLoad("knee")
        self.wrench = feed(self.knee, "wrench_raw_f")
        self.pose = feed(self.knee, "pose")
        self.angles = feed(self.knee, "leg_angles_in") if angles_in else None
        running(self.knee, robot=robot, leg_model=leg, safety_log=self.log)
        self.leg = leg

    def step(self, pose, wrench=(0.0, 0.0, 0.0, 0.0, 0.0, 0.0), angles=None) -> None:
        self.pose.write(pose)
        self.wrench.write(wrench)
        if self.angles is not None:
            self.angles.write(self.leg.angles(pose) if angles is None else angles)
        self.knee.update()


@pytest.mark.parametrize("angles_in", [False, True])
def test_a_measured_pose_out_of_the_legs_reach_is_reported_not_raised(robot, leg, angles_in):
    # The run: "knee: LegUnreachableError" raised out of the knee-load estimate's
    # cycle once the platform was pushed beyond the leg's reach. With the patient's
    # safety's angles given (the interaction deployment) it raised in knee_load itself.
    bench = KneeBench(robot, leg, angles_in=angles_in)
    start = list(leg.start_pose)
    bench.step(start)
    good = bench.knee.output("knee_load").value.copy()
    assert np.all(np.isfinite(good)) and fault_of(bench.knee) == 0.0
    beyond = [start[0] + 0.25, start[1] - 0.25, 0.0, 0.0]  # ankle ~0.35 m farther away
    with pytest.raises(ValueError):
        leg.angles(beyond)
    bench.step(beyond, angles=leg.angles(start))
    assert bench.knee.state is ComponentState.RUNNING
    assert fault_of(bench.knee) == FaultCode.LEG_UNREACHABLE
    assert "from the hip" in bench.log.reports[FaultCode.LEG_UNREACHABLE]
    np.testing.assert_array_equal(bench.knee.output("knee_load").value, good)  # kept
    bench.step(start)  # back in reach: the estimate resumes
    assert bench.knee.output("knee_load").sequence == 2


def test_a_knee_load_that_is_not_a_number_is_reported(robot, leg):
    bench = KneeBench(robot, leg, angles_in=False)
    bench.step(list(leg.start_pose), wrench=(math.nan, 0.0, 0.0, 0.0, 0.0, 0.0))
    assert fault_of(bench.knee) == FaultCode.ESTIMATE_NOT_FINITE
    assert bench.knee.output("knee_load").sequence == 0  # nothing written


class Monitor:
    """The safety monitor with the three estimate fault inputs wired to test sources."""

    def __init__(self, robot: Robot) -> None:
        twin = Twin(robot)
        twin.dio.write(watchdog=True)
        self.clock = Clock(PERIOD_S)
        self.log = SafetyLog()
        homing = Homing()
        homing.confirm_park_pose()
        self.monitor = SafetyMonitor("safety", {})
        self.sources = {
            name: feed(self.monitor, name)
            for name in ("q", "v", "q_ref", "pose_ref", "u", "ik_fault", "pose_fault",
                         "knee_fault")
        }  # fmt: skip
        resources = {
            "clock": self.clock, "robot": robot, "dio": twin.dio, "encoder": twin.encoder,
            "dac": twin.dac, "homing": homing, "safety_log": self.log,
        }  # fmt: skip
        assert self.monitor.configure(resources), self.monitor.error_reason
        assert self.monitor.start()
        self.q = inverse(robot.geometry, robot.geometry.home_pose)
        self.pose = robot.geometry.home_pose
        self.cycle = 0

    def step(self, **faults: float) -> None:
        self.cycle += 1
        self.clock.now_s = self.cycle * PERIOD_S
        values = {
            "q": self.q,
            "v": np.zeros(4),
            "q_ref": self.q,
            "pose_ref": self.pose,
            "u": np.zeros(4),
            "ik_fault": 0.0,
            "pose_fault": 0.0,
            "knee_fault": 0.0,
        }
        for name, value in {**values, **faults}.items():  # fmt: skip
            self.sources[name].write(np.atleast_1d(value))
        self.monitor.update()

    @property
    def mode(self) -> SafetyMode:
        return SafetyMode(int(self.monitor.output("mode").value[0]))


@pytest.mark.parametrize(
    ("port", "code", "source", "mode"),
    [
        ("ik_fault", FaultCode.REFERENCE_UNREACHABLE, "inverse kinematics",
         SafetyMode.PROTECTIVE_STOP),
        ("pose_fault", FaultCode.ESTIMATE_NOT_FINITE, "pose estimate", SafetyMode.STOPPING),
        ("knee_fault", FaultCode.LEG_UNREACHABLE, "knee load", SafetyMode.STOPPING),
    ],
)  # fmt: skip
def test_the_monitor_stops_on_an_estimates_fault_with_its_message(robot, port, code, source,
                                                                  mode):  # fmt: skip
    bench = Monitor(robot)
    for _ in range(10):
        bench.step()
    assert bench.log.events == []
    bench.log.report(code, "the numbers")
    bench.step(**{port: float(code)})
    bench.step(**{port: float(code)})
    assert [(e.code, e.reaction) for e in bench.log.events] == [(code, REACTIONS[code])]
    assert bench.log.events[0].message == f"{source}: {code.name}: the numbers"
    assert bench.mode is mode
