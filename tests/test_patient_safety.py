"""``PatientSafety`` and the ``SafetyMonitor``'s hook for it (docs/safety.md)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from cycle_cost import median_cost_ratio
from rehabpm.components.patient_safety import PatientSafety
from rehabpm.components.safety import SafetyMonitor
from rehabpm.components.safety_events import (
    REACTIONS,
    FaultCode,
    Homing,
    Reaction,
    SafetyLog,
    SafetyMode,
)
from rehabpm.hardware.cards import DigitalInputs
from rehabpm.hardware.force import ForceStatus
from rehabpm.kinematics import inverse
from rehabpm.robot import Robot
from rehabpm.rt import Clock, ComponentError, OutputPort, PortSpec
from rehabpm.rt.ports import LatestConnection
from rehabpm.twin import Twin

PERIOD_S = 1e-3
DEG = math.pi / 180.0
POSE0 = [0.0, 0.70, 0.0, 0.0]


class LinearLeg:
    """A fake leg model: ``angles = A (pose - POSE0) + b``; outside ``fits`` it raises."""

    def __init__(self) -> None:
        # knee flexion rises with z (10 rad/m) and falls with x; the ankle follows pitch.
        self.A = np.array(
            [
                [2.0, 0.0, 0.0, 0.0],
                [-3.0, 10.0, 0.0, 0.0],
                [0.0, 0.0, 0.0, 1.0],
                [0.0, 0.0, -1.0, 0.0],
            ]
        )
        self.b = np.array([0.3, 0.8, 0.0, 0.0])
        self.min_rad = [-0.5, 0.5, -0.3, -0.3]
        self.max_rad = [1.0, 1.2, 0.3, 0.3]

    def angles(self, pose: list[float]) -> list[float]:
        if pose[1] > 0.9:
            raise ValueError("the leg is not that long")
        return (self.A @ (np.asarray(pose) - POSE0) + self.b).tolist()

    def pose_at_knee(self, knee_rad: float) -> list[float]:
        return [POSE0[0], POSE0[1] + (knee_rad - self.b[1]) / 10.0, 0.0, 0.0]


@pytest.fixture(scope="module")
def robot() -> Robot:
    return Robot.paper()


class Bench:
    """``PatientSafety`` with its inputs written by the test, cycle by cycle."""

    def __init__(self, robot: Robot, *, leg: LinearLeg | None = None, **properties) -> None:
        self.clock = Clock(PERIOD_S)
        self.leg = LinearLeg() if leg is None else leg
        self.safety = PatientSafety("patient", properties)
        self.inputs = {}
        for name, port in self.safety.input_ports.items():
            if name in ("velocity", "wrench_raw_f"):
                continue  # optional: unconnected unless a test connects them
            self.inputs[name] = self._connect(port)
        resources = {"clock": self.clock, "robot": robot, "leg_model": self.leg}
        assert self.safety.configure(resources), self.safety.error_reason
        assert self.safety.start()
        self.cycle = 0
        self.rng = np.random.default_rng(7)

    @staticmethod
    def _connect(port):
        spec = port.spec
        source = OutputPort(PortSpec(spec.name, spec.shape, spec.dtype, spec.unit), "test")
        port.connection = LatestConnection(source)
        return source

    def step(self, wrench=None, status=ForceStatus.OK, pose=POSE0, *, exact=False) -> None:
        """One cycle; ``wrench`` None: a new noisy sample near zero (0.5 N).

        A given wrench gets 1 mN of noise (a real sensor is never bit-identical twice)
        unless ``exact``."""
        self.cycle += 1
        self.clock.now_s = self.cycle * PERIOD_S
        if wrench is None:
            wrench = self.rng.normal(0.0, 0.5, 6)
        elif not exact:
            wrench = np.asarray(wrench, dtype=float) + self.rng.normal(0.0, 1e-3, 6)
        if not status & ForceStatus.STALE:
            self.inputs["wrench_f"].write(wrench)
        self.inputs["force_status"].write([float(status)])
        self.inputs["pose"].write(pose)
        self.safety.update()

    def out(self, name: str) -> np.ndarray:
        return self.safety.output(name).value.copy()

    @property
    def fault(self) -> int:
        return int(self.out("fault")[0])


def test_nothing_trips_on_a_quiet_patient_at_rest_or_a_stale_sensor(robot):
    bench = Bench(robot)
    for k in range(3000):
        # The 200 Hz sensor under the 1 kHz loop: four stale cycles in five.
        bench.step(status=ForceStatus.OK if k % 5 == 0 else ForceStatus.STALE)
    assert bench.fault == 0 and bench.safety.fault_messages == {}
    assert bench.out("compliant")[0] == 0.0 and bench.out("hold")[0] == 0.0
    np.testing.assert_array_equal(bench.out("blocked"), np.zeros(4))
    np.testing.assert_allclose(bench.out("leg_angles"), [0.3, 0.8, 0.0, 0.0], atol=1e-15)


def test_force_over_the_limit_is_compliant_at_once_and_a_protective_fault_after_the_time(robot):
    bench = Bench(robot, force_limit_n=100.0, compliant_time_s=0.5)
    for _ in range(100):
        bench.step()
    push = [60.0, 0.0, 81.0, 0.0, 0.0, 0.0]  # |F| = 100.8 N
    bench.step(push)
    t0 = bench.clock.now_s
    assert bench.out("compliant")[0] == 1.0 and bench.out("hold")[0] == 1.0  # the same cycle
    assert bench.fault == 0
    while bench.fault == 0:
        bench.step(push)
        assert bench.clock.now_s - t0 <= 0.5 + 1e-9, "not raised after compliant_time_s"
    assert bench.clock.now_s - t0 == pytest.approx(0.5, abs=1e-9)  # not before either
    assert bench.fault == FaultCode.PATIENT_FORCE_LIMIT
    message = bench.safety.fault_messages[FaultCode.PATIENT_FORCE_LIMIT]
    assert "100.8 N" in message and "100.0 N" in message
    assert REACTIONS[FaultCode.PATIENT_FORCE_LIMIT] is Reaction.PROTECTIVE
    for _ in range(50):
        bench.step([0.0] * 6)
    assert bench.out("compliant")[0] == 1.0  # latched: never stiffens again in this run


def test_a_force_released_at_rest_holds_before_the_time(robot):
    bench = Bench(robot, force_limit_n=100.0, compliant_time_s=0.5, release_fraction=0.5)
    bench.step([0.0, 0.0, 120.0, 0.0, 0.0, 0.0])
    t0 = bench.clock.now_s
    for _ in range(20):
        bench.step([0.0, 0.0, 60.0, 0.0, 0.0, 0.0])  # below the limit, above half of it
    assert bench.fault == 0
    bench.step([0.0, 0.0, 49.0, 0.0, 0.0, 0.0])
    assert bench.fault == FaultCode.PATIENT_FORCE_LIMIT
    assert bench.clock.now_s - t0 == pytest.approx(0.021, abs=1e-9)


def test_a_moment_over_its_limit_trips_the_same_way(robot):
    bench = Bench(robot, torque_limit_nm=15.0, compliant_time_s=0.1)
    bench.step([0.0, 0.0, 0.0, 0.0, 12.0, 9.5])  # |M| = 15.3 N m
    assert bench.out("compliant")[0] == 1.0
    for _ in range(100):
        bench.step([0.0, 0.0, 0.0, 0.0, 12.0, 9.5])
    assert bench.fault == FaultCode.PATIENT_FORCE_LIMIT


def moving_up(k: int) -> list[float]:
    """The platform moving +z at 0.05 m/s (knee flexing), from POSE0."""
    return [POSE0[0], POSE0[1] + 0.05 * k * PERIOD_S, 0.0, 0.0]


def test_a_spasm_against_the_motion_is_compliant_at_once_then_holds(robot):
    # The rate of the raw opposing force (spasm_filter_s = 0; the filter has its own test).
    bench = Bench(robot, spasm_rate_n_per_s=300.0, spasm_force_n=40.0, compliant_time_s=0.3,
                  spasm_filter_s=0.0)  # fmt: skip
    for k in range(200):
        bench.step([0.0, 0.0, -5.0, 0.0, 0.0, 0.0], pose=moving_up(k))  # a mild resistance
    assert bench.out("compliant")[0] == 0.0
    # The resistance rises at 1000 N/s: over 40 N after 45 ms, and 50 N/ 0.05 s > 300 N/s.
    trip = raised = None
    for k in range(200, 700):
        fz = max(-5.0 - 1000.0 * (k - 199) * PERIOD_S, -80.0)
        bench.step([0.0, 0.0, fz, 0.0, 0.0, 0.0], pose=moving_up(k))
        if trip is None and bench.out("compliant")[0] == 1.0:
            trip = (k, fz)
            assert bench.out("hold")[0] == 1.0 and bench.fault == 0
        if raised is None and bench.fault:
            raised = k
    assert trip is not None and trip[1] == pytest.approx(-41.0, abs=1.01)  # the first over 40 N
    assert bench.fault == FaultCode.SPASM
    assert raised - trip[0] == 300  # compliant for compliant_time_s, then the hold
    assert "N/s" in bench.safety.fault_messages[FaultCode.SPASM]


def test_a_force_rising_as_fast_along_the_motion_is_no_spasm(robot):
    bench = Bench(robot, spasm_rate_n_per_s=300.0, spasm_force_n=40.0)
    for k in range(200):
        bench.step([0.0, 0.0, 5.0, 0.0, 0.0, 0.0], pose=moving_up(k))
    for k in range(200, 260):
        fz = 5.0 + 1000.0 * (k - 199) * PERIOD_S  # pushing with the motion: assisting
        bench.step([0.0, 0.0, fz, 0.0, 0.0, 0.0], pose=moving_up(k))
    assert bench.out("compliant")[0] == 0.0 and bench.fault == 0


def test_near_a_range_limit_the_directions_towards_it_are_blocked_and_the_reference_held(robot):
    bench = Bench(robot, rom_margin_deg=5.0, rom_tolerance_deg=2.0)
    leg = bench.leg
    # The knee 2 degrees inside its maximum (within the 5-degree margin), still.
    pose = leg.pose_at_knee(leg.max_rad[1] - 2.0 * DEG)
    for _ in range(100):
        bench.step(pose=pose)
    # knee = -3 x + 10 z: +x moves it away from its maximum, +z towards it.
    np.testing.assert_array_equal(bench.out("blocked"), [-1.0, 1.0, 0.0, 0.0])
    assert bench.out("hold")[0] == 0.0  # not moving towards it: nothing to hold
    np.testing.assert_allclose(bench.out("leg_angles")[1], leg.max_rad[1] - 2.0 * DEG, atol=1e-12)
    # Near the ankle's minimum instead: ankle = -pitch, so +pitch moves towards its minimum.
    bench2 = Bench(robot)
    for _ in range(10):
        bench2.step(pose=[POSE0[0], POSE0[1], -(leg.min_rad[3] + 1.0 * DEG), 0.0])
    np.testing.assert_array_equal(bench2.out("blocked"), [0.0, 0.0, 1.0, 0.0])
    # Moving towards the knee's maximum: hold asked; the blocking stays.
    bench3 = Bench(robot)
    start = leg.pose_at_knee(leg.max_rad[1] - 4.0 * DEG)
    for k in range(50):
        bench3.step(pose=[start[0], start[1] + 1e-3 * k * PERIOD_S, 0.0, 0.0])  # 1 mm/s up
    assert bench3.out("hold")[0] == 1.0
    np.testing.assert_array_equal(bench3.out("blocked"), [-1.0, 1.0, 0.0, 0.0])
    assert bench3.fault == 0
    # Back out of the margin: free again.
    for _ in range(5):
        bench3.step(pose=POSE0)
    np.testing.assert_array_equal(bench3.out("blocked"), np.zeros(4))
    assert bench3.out("hold")[0] == 0.0


def test_beyond_a_range_limit_by_more_than_the_tolerance_is_a_protective_fault(robot):
    bench = Bench(robot, rom_tolerance_deg=2.0)
    leg = bench.leg
    bench.step(pose=leg.pose_at_knee(leg.max_rad[1] + 1.9 * DEG))
    assert bench.fault == 0  # within the tolerance
    bench.step(pose=leg.pose_at_knee(leg.max_rad[1] + 2.1 * DEG))
    assert bench.fault == FaultCode.RANGE_OF_MOTION
    assert "2.0 deg" in bench.safety.fault_messages[FaultCode.RANGE_OF_MOTION]
    assert REACTIONS[FaultCode.RANGE_OF_MOTION] is Reaction.PROTECTIVE


def test_a_pose_the_leg_does_not_fit_is_a_controlled_leg_unreachable_fault(robot):
    # Issue 25: a leg pushed out of reach is a named fault (it was RANGE_OF_MOTION), never
    # an exception out of the cycle, also where its finite differences leave the leg.
    bench = Bench(robot)
    bench.step(pose=[0.0, 0.95, 0.0, 0.0])
    assert bench.fault == FaultCode.LEG_UNREACHABLE
    assert "does not fit" in bench.safety.fault_messages[FaultCode.LEG_UNREACHABLE]
    assert REACTIONS[FaultCode.LEG_UNREACHABLE] is Reaction.CONTROLLED
    assert bench.out("hold")[0] == 1.0


class ShortLeg(LinearLeg):
    """The fake leg reaching only to z = 0.735: inside the knee's 5 deg margin (the knee
    is 1.15 rad there, its limit 1.2 rad)."""

    def angles(self, pose: list[float]) -> list[float]:
        if pose[1] > 0.735:
            raise ValueError("the leg is not that long")
        return super().angles(pose)


class KnifeEdgeLeg(LinearLeg):
    """A fake leg that fits one z only: both finite-difference steps in z leave it."""

    def angles(self, pose: list[float]) -> list[float]:
        if pose[1] != 0.735:
            raise ValueError("the leg fits only at z = 0.735")
        return super().angles(pose)


def test_at_the_edge_of_the_legs_reach_the_range_check_blocks_and_does_not_raise(robot):
    # The gradient's forward step in z leaves the leg; the backward one is used.
    bench = Bench(robot, leg=ShortLeg())
    bench.step(pose=[0.0, 0.735 - 0.5e-5, 0.0, 0.0])
    assert bench.fault == 0
    np.testing.assert_array_equal(bench.out("blocked"), [-1.0, 1.0, 0.0, 0.0])
    # Both steps leave it (before issue 25 the second step raised out of the cycle): that
    # axis blocks nothing, and the cycle goes on.
    edge = Bench(robot, leg=KnifeEdgeLeg())
    edge.step(pose=[0.0, 0.735, 0.0, 0.0])
    assert edge.fault == 0
    assert edge.safety.state.value == "Running"


@pytest.mark.parametrize(
    "status", [ForceStatus.SILENT, ForceStatus.SATURATED, ForceStatus.SENSOR_ERROR]
)
def test_a_faulty_sensor_status_is_a_controlled_force_sensor_fault(robot, status):
    bench = Bench(robot)
    for _ in range(10):
        bench.step()
    bench.step(status=status | ForceStatus.STALE)
    assert bench.fault == FaultCode.FORCE_SENSOR
    assert status.name in bench.safety.fault_messages[FaultCode.FORCE_SENSOR]
    assert REACTIONS[FaultCode.FORCE_SENSOR] is Reaction.CONTROLLED


def test_not_started_is_tolerated_for_the_start_up_time(robot):
    bench = Bench(robot, sensor_startup_s=0.1)
    for _ in range(100):
        bench.step([0.0] * 6, status=ForceStatus.NOT_STARTED, exact=True)
    assert bench.fault == 0
    bench.step([0.0] * 6, status=ForceStatus.NOT_STARTED, exact=True)
    assert bench.fault == FaultCode.FORCE_SENSOR


def test_a_frozen_wrench_is_a_sensor_fault_but_a_dead_banded_zero_is_not(robot):
    bench = Bench(robot, frozen_samples=20)
    for _ in range(200):
        bench.step([0.0] * 6, exact=True)  # the dead band's zero at rest: no noise expected
    assert bench.fault == 0
    frozen = [0.61, -0.2, 4.3, 0.01, 0.02, -0.03]
    for _ in range(21):  # the first sample and 20 equal ones after it: not more than 20
        bench.step(frozen, exact=True)
    assert bench.fault == 0
    bench.step(frozen, exact=True)
    assert bench.fault == FaultCode.FORCE_SENSOR
    assert "frozen" in bench.safety.fault_messages[FaultCode.FORCE_SENSOR]


def test_stale_cycles_do_not_count_as_frozen_samples(robot):
    bench = Bench(robot, frozen_samples=20)
    for k in range(1000):  # a new sample every 5th cycle, held in between
        bench.step(status=ForceStatus.OK if k % 5 == 0 else ForceStatus.STALE)
    assert bench.fault == 0


def test_a_drifting_bias_at_rest_is_a_sensor_fault(robot):
    bench = Bench(robot, rest_time_s=1.0, drift_filter_s=2.0, drift_band_n=5.0)
    noise = np.random.default_rng(3)
    cycle_fault = None
    for k in range(20000):
        drift = 0.0 if k < 1500 else 1.0 * (k - 1500) * PERIOD_S  # 1 N/s on Fz from t = 1.5 s
        w = noise.normal(0.0, 0.5, 6)
        w[2] += drift
        bench.step(w)
        if bench.fault:
            cycle_fault = k
            break
    assert bench.fault == FaultCode.FORCE_SENSOR
    assert "drifting" in bench.safety.fault_messages[FaultCode.FORCE_SENSOR]
    # 5 N of drift after 5 s, and the 2 s low-pass lags a ramp by 2 s: about 7 s after it began.
    assert 6.0 <= (cycle_fault - 1500) * PERIOD_S <= 8.0


def test_the_same_drift_while_moving_is_no_fault(robot):
    bench = Bench(robot, rest_time_s=1.0, drift_band_n=5.0)
    for k in range(10000):
        w = [0.0, 0.0, 1.0 * k * PERIOD_S + 0.1, 0.0, 0.0, 0.0]
        bench.step(w, pose=[POSE0[0], POSE0[1] + 0.01 * math.sin(k * PERIOD_S), 0.0, 0.0])
    assert bench.fault == 0


def test_a_non_finite_wrench_is_a_sensor_fault(robot):
    bench = Bench(robot)
    bench.step([0.0, math.nan, 0.0, 0.0, 0.0, 0.0])
    assert bench.fault == FaultCode.FORCE_SENSOR


def test_faults_are_raised_once_and_several_reach_the_output_one_per_cycle(robot):
    bench = Bench(robot, force_limit_n=100.0, compliant_time_s=0.0)
    leg = bench.leg
    bad = leg.pose_at_knee(leg.max_rad[1] + 5.0 * DEG)
    bench.step([0.0, 0.0, 150.0, 0.0, 0.0, 0.0], status=ForceStatus.SILENT, pose=bad)
    seen = [bench.fault]
    for _ in range(4):
        bench.step([0.0, 0.0, 150.0, 0.0, 0.0, 0.0], status=ForceStatus.SILENT, pose=bad)
        seen.append(bench.fault)
    assert seen[:3] == [FaultCode.FORCE_SENSOR, FaultCode.PATIENT_FORCE_LIMIT,
                        FaultCode.RANGE_OF_MOTION]  # fmt: skip
    assert seen[3:] == [FaultCode.RANGE_OF_MOTION] * 2  # the last one stays
    assert sorted(bench.safety.fault_messages) == sorted(seen[:3])


@pytest.mark.parametrize(
    ("change", "key"),
    [
        ({"force_limit_n": 0.0}, "force_limit_n"),
        ({"torque_limit_nm": -1.0}, "torque_limit_nm"),
        ({"release_fraction": 1.0}, "release_fraction"),
        ({"spasm_rate_n_per_s": math.inf}, "spasm_rate_n_per_s"),
        ({"rom_margin_deg": -1.0}, "rom_margin_deg"),
        ({"frozen_samples": 0}, "frozen_samples"),
        ({"drift_band_n": math.nan}, "drift_band_n"),
        ({"unknown": 1}, "unknown"),
    ],
)
def test_bad_properties_are_refused_with_the_key(change, key):
    with pytest.raises(ComponentError) as info:
        PatientSafety("patient", change)
    assert [".".join(map(str, e["loc"])) for e in info.value.validation.errors()] == [key]
    assert key in str(info.value)


def test_the_cycle_is_cheap(robot):
    bench = Bench(robot)
    for _ in range(100):
        bench.step()
    ratio = median_cost_ratio(bench.safety.update, robot)
    # Measured 3.35 times inverse on one pose (about 15 us) with the fake leg; the
    # bound keeps the old 6.7x margin (100 us over a measured 15 us).
    assert ratio < 22.0, ratio


# -- the SafetyMonitor's hook ------------------------------------------------------ #


class PatientDio:
    """The twin's digital inputs with a patient's stop button the test presses."""

    def __init__(self, dio) -> None:
        self._dio = dio
        self.patient_stop = False

    def read(self) -> DigitalInputs:
        inputs = self._dio.read()
        return DigitalInputs(inputs.emergency_stop, inputs.watchdog_ok, self.patient_stop)

    def __getattr__(self, name):
        return getattr(self._dio, name)


class MonitorBench:
    def __init__(
        self, robot: Robot, *, connect_patient: bool = True, patient=None, patient_source=None
    ) -> None:
        self.twin = Twin(robot)
        self.twin.dio.write(watchdog=True)
        self.dio = PatientDio(self.twin.dio)
        self.clock = Clock(PERIOD_S)
        self.log = SafetyLog()
        homing = Homing()
        homing.confirm_park_pose()
        self.monitor = SafetyMonitor("safety", {})
        self.inputs = {}
        for name, port in self.monitor.input_ports.items():
            if name == "patient_fault" and patient_source is not None:
                port.connection = LatestConnection(patient_source)
                continue
            if name == "patient_fault" and not connect_patient:
                continue
            self.inputs[name] = Bench._connect(port)
        resources = {
            "clock": self.clock, "robot": robot, "dio": self.dio, "encoder": self.twin.encoder,
            "dac": self.twin.dac, "homing": homing, "safety_log": self.log,
        }  # fmt: skip
        if patient is not None:
            resources["patient_safety"] = patient
        assert self.monitor.configure(resources), self.monitor.error_reason
        assert self.monitor.start(), self.monitor.error_reason
        self.q = inverse(robot.geometry, robot.geometry.home_pose)
        self.pose = robot.geometry.home_pose
        self.cycle = 0

    def step(self, patient_fault: float | None = None) -> None:
        self.cycle += 1
        self.clock.now_s = self.cycle * PERIOD_S
        for name, value in (("q", self.q), ("v", np.zeros(4)), ("q_ref", self.q),
                            ("pose_ref", self.pose), ("u", np.zeros(4))):  # fmt: skip
            self.inputs[name].write(value)
        if patient_fault is not None:
            self.inputs["patient_fault"].write([patient_fault])
        self.monitor.update()

    @property
    def mode(self) -> SafetyMode:
        return SafetyMode(int(self.monitor.output("mode").value[0]))


@pytest.mark.parametrize(
    ("code", "reaction", "mode"),
    [
        (FaultCode.PATIENT_FORCE_LIMIT, Reaction.PROTECTIVE, SafetyMode.PROTECTIVE_STOP),
        (FaultCode.SPASM, Reaction.PROTECTIVE, SafetyMode.PROTECTIVE_STOP),
        (FaultCode.RANGE_OF_MOTION, Reaction.PROTECTIVE, SafetyMode.PROTECTIVE_STOP),
        (FaultCode.FORCE_SENSOR, Reaction.CONTROLLED, SafetyMode.STOPPING),
    ],
)
def test_the_monitor_turns_a_patient_fault_into_its_event_and_reaction(robot, code, reaction, mode):
    bench = MonitorBench(robot)
    for _ in range(20):
        bench.step(0.0)
    assert bench.log.events == [] and bench.mode is SafetyMode.RUN
    for _ in range(3):
        bench.step(float(code))
    assert [(e.code, e.reaction) for e in bench.log.events] == [(code, reaction)]
    assert bench.log.events[0].message == f"patient safety: {code.name}"
    assert bench.log.events[0].time_s == pytest.approx(21 * PERIOD_S)
    assert bench.mode is mode


def test_the_monitor_takes_the_message_with_the_numbers_from_the_patient_safety(robot):
    patient = SimpleNamespace(
        fault_messages={FaultCode.SPASM: "opposing force 41.0 N rising at 900 N/s"}
    )
    bench = MonitorBench(robot, patient=patient)
    bench.step(float(FaultCode.SPASM))
    assert bench.log.events[0].message == (
        "patient safety: SPASM: opposing force 41.0 N rising at 900 N/s"
    )


def test_an_unknown_patient_code_is_a_component_fault(robot):
    bench = MonitorBench(robot)
    bench.step(99.0)
    assert [e.code for e in bench.log.events] == [FaultCode.COMPONENT_FAULT]
    assert "99.0" in bench.log.events[0].message


def test_the_patient_stop_button_is_a_controlled_stop(robot):
    bench = MonitorBench(robot, connect_patient=False)
    for _ in range(10):
        bench.step()
    bench.dio.patient_stop = True
    bench.step()
    assert [(e.code, e.reaction) for e in bench.log.events] == [
        (FaultCode.PATIENT_STOP, Reaction.CONTROLLED)
    ]
    assert bench.log.events[0].reaction.category == 1
    assert bench.mode is SafetyMode.STOPPING
    for _ in range(400):
        bench.step()
    assert bench.mode is SafetyMode.STOPPED
    assert not bool(bench.monitor.output("enable").value[0])  # drives off, brakes on


def test_the_self_test_refuses_a_pressed_patient_stop(robot):
    twin = Twin(robot)
    dio = PatientDio(twin.dio)
    dio.patient_stop = True
    homing = Homing()
    homing.confirm_park_pose()
    monitor = SafetyMonitor("safety", {})
    resources = {
        "clock": Clock(PERIOD_S), "robot": robot, "dio": dio, "encoder": twin.encoder,
        "dac": twin.dac, "homing": homing, "safety_log": SafetyLog(),
    }  # fmt: skip
    assert not monitor.configure(resources)
    assert "patient's stop button is pressed" in monitor.error_reason


def test_new_codes_are_appended_and_digital_inputs_default_to_no_patient_stop():
    assert [int(c) for c in FaultCode][20:25] == [21, 22, 23, 24, 25]
    assert FaultCode.REFERENCE_STALE == 20  # nothing renumbered
    assert DigitalInputs(emergency_stop=False, watchdog_ok=True).patient_stop is False


def test_patient_safety_wired_to_the_monitor_holds_with_its_message(robot):
    patient = Bench(robot, force_limit_n=100.0, compliant_time_s=0.05, spasm_filter_s=0.0)
    monitor = MonitorBench(
        robot, patient=patient.safety, patient_source=patient.safety.output("fault")
    )
    for k in range(200):
        patient.step([0.0, 0.0, 150.0 if k >= 100 else 1.0, 0.0, 0.0, 0.0])
        monitor.step()
    # A 149 N step at rest is also a spasm's rise (2980 N/s over 50 ms): both, one per cycle.
    event, spasm = monitor.log.events
    assert (event.code, event.reaction) == (FaultCode.PATIENT_FORCE_LIMIT, Reaction.PROTECTIVE)
    assert (spasm.code, spasm.time_s) == (FaultCode.SPASM, pytest.approx(152 * PERIOD_S))
    assert event.message.startswith(
        "patient safety: PATIENT_FORCE_LIMIT: interaction force 150.0 N"
    )
    assert event.time_s == pytest.approx(151 * PERIOD_S)  # pushed at 101 ms, 50 ms compliant
    assert monitor.mode is SafetyMode.PROTECTIVE_STOP
    assert bool(monitor.monitor.output("enable").value[0])  # a hold with power on


def test_the_spasm_check_is_not_tripped_by_a_shaking_force_but_catches_a_rise(robot):
    # +/-15 N from sample to sample at 200 Hz about a 45 N resistance (the twin's strapped
    # foot shaken by the loop) is no spasm once filtered (spasm_filter_s 15 ms); a rise of
    # 1000 N/s still is, within 30 ms of crossing 40 N.
    rng = np.random.default_rng(3)
    bench = Bench(robot, spasm_rate_n_per_s=300.0, spasm_force_n=40.0)
    fz = -45.0
    for k in range(1000):
        if k % 5 == 0:
            fz = -45.0 + rng.uniform(-15.0, 15.0)
        bench.step([0.0, 0.0, fz, 0.0, 0.0, 0.0], pose=moving_up(k))
    assert bench.out("compliant")[0] == 0.0
    raw = Bench(robot, spasm_rate_n_per_s=300.0, spasm_force_n=40.0, spasm_filter_s=0.0)
    rng = np.random.default_rng(3)
    tripped = False
    for k in range(1000):
        if k % 5 == 0:
            fz = -45.0 + rng.uniform(-15.0, 15.0)
        raw.step([0.0, 0.0, fz, 0.0, 0.0, 0.0], pose=moving_up(k))
        tripped = tripped or raw.out("compliant")[0] == 1.0
    assert tripped  # the same force, unfiltered, reads as a spasm
    bench = Bench(robot, spasm_rate_n_per_s=300.0, spasm_force_n=40.0)
    crossed = None
    for k in range(400):
        fz = max(-5.0 - 1000.0 * max(k - 199, 0) * PERIOD_S, -120.0)
        bench.step([0.0, 0.0, fz, 0.0, 0.0, 0.0], pose=moving_up(k))
        if crossed is None and fz <= -40.0:
            crossed = k
        if bench.out("compliant")[0] == 1.0:
            break
    assert crossed is not None and (k - crossed) * PERIOD_S <= 0.030
