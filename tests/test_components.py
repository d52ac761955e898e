"""The paper's components (Fig. 7), each against its equation or its card."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rehabpm.components import (
    ActuatorCard,
    CartesianReference,
    EncoderCard,
    InverseKinematics,
    PassivityPID,
    VelocityEstimation,
)
from rehabpm.kinematics import inverse
from rehabpm.robot import Robot
from rehabpm.rt import Clock, ComponentError, ComponentState, Freshness, OutputPort, PortSpec
from rehabpm.rt.ports import LatestConnection
from rehabpm.twin import Twin

PERIOD_S = 1e-3


@pytest.fixture(scope="module")
def robot() -> Robot:
    return Robot.paper()


def feed(component, name: str) -> OutputPort:
    """An output port wired to ``component``'s input ``name`` (a test source)."""
    port = component.input(name)
    source = OutputPort(PortSpec(name, port.spec.shape, port.spec.dtype, port.spec.unit), "test")
    port.connection = LatestConnection(source)
    return source


def running(component, **resources):
    clock = resources.pop("clock", Clock(PERIOD_S))
    assert component.configure({"clock": clock, **resources})
    assert component.start()
    return component


# --------------------------------------------------------------------------- #
# VelocityEstimation: eq. (15), ramp-invariant
# --------------------------------------------------------------------------- #


def test_velocity_is_exact_on_a_ramp_after_the_transient():
    a = [50.0, 100.0, 200.0, 400.0]
    c = VelocityEstimation("v", {"a_rad_s": a, "b_rad_s": a})
    q = feed(c, "q")
    running(c)
    speed = np.array([0.01, -0.02, 0.03, 0.004])
    for k in range(800):  # exp(-50 * 0.8) = 4e-18: the transient is gone
        q.write(0.6 + speed * k * PERIOD_S)
        c.update()
    np.testing.assert_allclose(c.output("v").value, speed, rtol=1e-9)


def test_velocity_matches_the_continuous_filter_on_a_ramp_at_every_sample():
    """Ramp-invariance: samples equal (b/a) c (1 - exp(-a t)) of b s/(s+a) driven by q = c t."""
    a, b, c_speed = 80.0, 120.0, 0.05
    comp = VelocityEstimation("v", {"a_rad_s": [a] * 4, "b_rad_s": [b] * 4})
    q = feed(comp, "q")
    running(comp)
    for k in range(60):
        q.write(np.full(4, c_speed * k * PERIOD_S))
        comp.update()
        t = k * PERIOD_S
        expected = (b / a) * c_speed * (1.0 - math.exp(-a * t))
        assert comp.output("v").value[0] == pytest.approx(expected, rel=1e-9, abs=1e-15)


def test_velocity_starts_at_zero_whatever_the_first_sample():
    comp = VelocityEstimation("v", {"a_rad_s": [100.0] * 4, "b_rad_s": [100.0] * 4})
    q = feed(comp, "q")
    running(comp)
    q.write([0.7, 0.8, 0.9, 0.6])
    comp.update()
    np.testing.assert_array_equal(comp.output("v").value, np.zeros(4))


def test_velocity_refuses_a_non_positive_pole():
    with pytest.raises(ComponentError, match="a_rad_s"):
        VelocityEstimation("v", {"a_rad_s": [0.0, 1.0, 1.0, 1.0], "b_rad_s": [1.0] * 4})


# --------------------------------------------------------------------------- #
# PassivityPID: eq. (14)
# --------------------------------------------------------------------------- #


def pid(**overrides):
    props = {"kp_v_per_m": [100.0] * 4, "kd_v_s_per_m": [2.0] * 4, "ki_v_per_m_s": [50.0] * 4}
    props.update(overrides)
    c = PassivityPID("pid", props)
    ports = {name: feed(c, name) for name in ("q", "v", "q_ref")}
    return running(c), ports


def test_pid_is_eq_14_with_its_signs():
    c, p = pid(u_max_v=[100.0] * 4)
    p["q"].write([0.70, 0.70, 0.70, 0.70])
    p["q_ref"].write([0.70, 0.70, 0.70, 0.70])
    p["v"].write(np.zeros(4))
    c.update()  # first cycle: bumpless, e = 0, v = 0 -> integral 0, u = 0
    np.testing.assert_array_equal(c.output("u").value, np.zeros(4))
    e = np.array([0.001, -0.002, 0.0, 0.003])
    v = np.array([0.01, 0.0, -0.02, 0.0])
    p["q"].write(0.70 + e)
    p["v"].write(v)
    c.update()
    # The integral was 0 when u was computed: u = -Kp e - Kd v.
    np.testing.assert_allclose(c.output("u").value, -100.0 * e - 2.0 * v, rtol=1e-12)
    np.testing.assert_allclose(c.integral, (e + v) * PERIOD_S, rtol=1e-12)
    c.update()
    np.testing.assert_allclose(
        c.output("u").value, -100.0 * e - 2.0 * v - 50.0 * (e + v) * PERIOD_S, rtol=1e-12
    )


def test_pid_bumpless_start_outputs_the_initial_output():
    c, p = pid(initial_output_v=[0.0, 0.5, -0.5, 0.0])
    p["q"].write([0.71, 0.70, 0.70, 0.69])  # e = (+10, 0, 0, -10) mm at the first cycle
    p["q_ref"].write([0.70] * 4)
    p["v"].write([0.0, 0.01, 0.0, 0.0])
    c.update()
    np.testing.assert_allclose(c.output("u").value, [0.0, 0.5, -0.5, 0.0], atol=1e-12)


def test_pid_saturates_and_does_not_wind_up():
    c, p = pid(u_max_v=[1.0] * 4)
    p["q_ref"].write([0.70] * 4)
    p["v"].write(np.zeros(4))
    p["q"].write([0.70] * 4)
    c.update()
    p["q"].write([0.60, 0.70, 0.70, 0.80])  # -100 mm: u = +10 V wanted, +1 V out
    for _ in range(1000):
        c.update()
    np.testing.assert_allclose(c.output("u").value, [1.0, 0.0, 0.0, -1.0])
    # Saturated for 1 s: the integral did not grow (it would be -0.1 m s without anti-windup).
    assert c.integral[0] == 0.0 and c.integral[3] == 0.0
    # Error gone: the output leaves saturation at once, with no wound-up integral to unwind.
    p["q"].write([0.70] * 4)
    c.update()
    np.testing.assert_allclose(c.output("u").value, np.zeros(4), atol=1e-12)


def test_pid_refuses_a_non_finite_input_with_zero_volts():
    c, p = pid()
    p["q"].write([0.70] * 4)
    p["q_ref"].write([0.70] * 4)
    p["v"].write([0.0, np.nan, 0.0, 0.0])
    c.update()
    np.testing.assert_array_equal(c.output("u").value, np.zeros(4))
    assert c.state is ComponentState.RUNTIME_ERROR
    assert "non-finite" in c.error_reason


# --------------------------------------------------------------------------- #
# EncoderCard, ActuatorCard, InverseKinematics, CartesianReference on the twin
# --------------------------------------------------------------------------- #


def test_encoder_card_is_the_joint_length_and_unwraps_the_counter(robot):
    twin = Twin(robot)
    twin.encoder.preset(np.array([2**32 - 5, 2**32 - 1, 3, 0]))  # near the wrap
    c = running(EncoderCard("enc"), encoder=twin.encoder, robot=robot)
    c.update()
    home_q = inverse(robot.geometry, robot.geometry.home_pose)
    np.testing.assert_allclose(c.output("q").value, home_q, atol=1e-12)
    twin.dio.write(watchdog=True)
    twin.dio.write(brake_release=True)  # sink on the platform's weight, through the wrap
    for k in range(30):
        twin.dio.write(watchdog=k % 2 == 1)
        twin.advance(PERIOD_S * 5)
        c.update()
        step = 1.0 / (robot.drives.motor_rad_per_m * robot.cards.counts_per_motor_rad)
        assert np.all(np.abs(c.output("q").value - twin.state().q) <= step * 0.5 + 1e-12)
    assert c.output("q").value[3] < home_q[3] - 100 * step[3]


def test_actuator_card_is_safe_unless_running(robot):
    twin = Twin(robot)
    c = ActuatorCard("act")
    u = feed(c, "u")
    assert c.configure({"dac": twin.dac, "dio": twin.dio})
    assert not twin.dio.outputs().amplifier_enable and not twin.dio.outputs().brake_release
    assert c.start()
    out = twin.dio.outputs()
    assert out.amplifier_enable and out.brake_release and twin.dio.read().watchdog_ok
    u.write([1.0, -1.0, 7.0, 0.0])
    c.update()
    np.testing.assert_allclose(
        twin.dac.read_back(), [1.0, -1.0, 5.0 - 10 / 4096, 0.0], atol=10 / 4096
    )
    watchdog = twin.dio.outputs().watchdog
    c.update()
    assert twin.dio.outputs().watchdog != watchdog, "the watchdog toggles every cycle"
    c.stop()
    out = twin.dio.outputs()
    assert not out.amplifier_enable and not out.brake_release
    np.testing.assert_array_equal(twin.dac.read_back(), np.zeros(4))


def test_actuator_card_never_writes_nan(robot):
    twin = Twin(robot)
    c = ActuatorCard("act")
    u = feed(c, "u")
    assert c.configure({"dac": twin.dac, "dio": twin.dio}) and c.start()
    u.write([1.0, 1.0, 1.0, 1.0])
    c.update()
    u.write([1.0, np.inf, 1.0, 1.0])
    c.update()
    np.testing.assert_array_equal(twin.dac.read_back(), np.zeros(4))
    assert c.state is ComponentState.RUNTIME_ERROR


def test_inverse_kinematics_holds_the_last_reference_when_unreachable(robot):
    c = InverseKinematics("ik")
    pose = feed(c, "pose_ref")
    running(c, robot=robot)
    pose.write(robot.geometry.home_pose)
    c.update()
    good = c.output("q_ref").value.copy()
    sequence = c.output("q_ref").sequence
    pose.write([0.0, 1.5, 0.0, 0.0])
    c.update()
    assert c.state is ComponentState.RUNTIME_ERROR and "stroke" in c.error_reason
    np.testing.assert_array_equal(c.output("q_ref").value, good)
    assert c.output("q_ref").sequence == sequence, "no new sample while unreachable"
    pose.write(robot.geometry.home_pose)
    c.update()
    assert c.state is ComponentState.RUNNING


def test_cartesian_reference_starts_at_home_without_a_step(robot):
    clock = Clock(PERIOD_S)
    c = CartesianReference("ref", {"trajectory": {
        "kind": "sinusoid", "center": [0.0, 0.655, 0.0, 0.0], "amplitude": [0.0, 0.015, 0.0, 0.02],
        "frequency_hz": [0.0, 0.25, 0.0, 0.25], "ramp_s": 2.0}})  # fmt: skip
    running(c, clock=clock, robot=robot)
    poses = []
    for k in range(3000):
        clock.now_s = k * PERIOD_S
        c.update()
        poses.append(c.output("pose_ref").value.copy())
    poses = np.array(poses)
    np.testing.assert_allclose(poses[0], robot.geometry.home_pose, atol=1e-15)
    steps = np.abs(np.diff(poses, axis=0)).max(axis=0)
    assert steps[1] < 1e-4 and steps[3] < 2e-4  # m and rad per ms: no jump
    accel = np.diff(poses[:3, 1], 2)[0] / PERIOD_S**2
    assert abs(accel) < 1e-3  # m/s^2, against 0.04 m/s^2 at the peak: C2 blend, no kick


def test_ports_report_freshness_through_a_component(robot):
    c = InverseKinematics("ik")
    port = c.input("pose_ref")
    assert port.read()[0] is Freshness.NO_DATA
    source = feed(c, "pose_ref")
    assert port.read()[0] is Freshness.NO_DATA
    source.write(robot.geometry.home_pose)
    assert port.read()[0] is Freshness.NEW
    assert port.read()[0] is Freshness.OLD


class _LoggingCards:
    """A DAC and digital I/O that log every call in order (the safe order is asserted)."""

    def __init__(self) -> None:
        self.log: list[str] = []
        self._watchdog = False

    # the AnalogOutput protocol
    def write(self, volts=None, **outputs):  # the DAC's write(volts) and the DIO's write(...)
        if volts is not None:
            self.log.append("0 V" if not np.any(volts) else "volts")
            return np.asarray(volts, dtype=float)
        for name, value in outputs.items():
            if name == "watchdog":
                if value != self._watchdog:
                    self.log.append("watchdog toggled")
                self._watchdog = value
            else:
                self.log.append(f"{name}={value}")
        return None

    def read_back(self) -> np.ndarray:
        return np.zeros(4)

    def read(self):
        from rehabpm.hardware.cards import DigitalInputs

        return DigitalInputs(
            emergency_stop=False, watchdog_ok=self.log.count("watchdog toggled") > 0
        )

    def outputs(self):
        from rehabpm.hardware.cards import DigitalOutputs

        return DigitalOutputs(watchdog=self._watchdog)


def test_actuator_card_starts_and_stops_in_the_safe_order() -> None:
    """Start: 0 V, watchdog, enable, then brakes released after the settle delay (0 V held
    until then); stop: 0 V first, then brakes, then disable."""
    cards = _LoggingCards()
    clock = Clock(PERIOD_S)
    c = ActuatorCard("act", {"brake_release_delay_s": 0.003})
    u = feed(c, "u")
    assert c.configure({"dac": cards, "dio": cards, "clock": clock})
    cards.log.clear()
    assert c.start()
    assert cards.log == [
        "0 V", "brake_release=False", "amplifier_enable=False", "watchdog toggled",
        "amplifier_enable=True",
    ]  # fmt: skip
    cards.log.clear()
    u.write([1.0, 1.0, 1.0, 1.0])
    for k in range(4):
        clock.now_s = k * PERIOD_S
        c.update()
    assert cards.log == [
        "watchdog toggled", "watchdog toggled", "watchdog toggled",  # 0, 1, 2 ms: settling
        "watchdog toggled", "brake_release=True", "volts",  # 3 ms: released, then the command
    ]  # fmt: skip
    cards.log.clear()
    c.stop()
    assert cards.log == ["0 V", "brake_release=False", "amplifier_enable=False"]


def test_actuator_card_delay_needs_a_clock() -> None:
    cards = _LoggingCards()
    c = ActuatorCard("act", {"brake_release_delay_s": 6.0})
    feed(c, "u")
    assert not c.configure({"dac": cards, "dio": cards})
    assert "needs the executor's clock" in c.error_reason
