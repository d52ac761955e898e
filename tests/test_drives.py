"""The twin's drive equations: amplifier, exact electrical step, transmission, datasheet check."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rehabpm.robot import Amplifier, Robot
from rehabpm.twin.drives import (
    ElectricalModel,
    EnabledDrives,
    bridge_voltage,
    bridge_voltage_one,
    joint_force_per_amp,
    simulate_free_motor,
)
from strategies import assert_within

# maxon RE 40, 150 W, 24 V winding (148867) datasheet.
NO_LOAD_SPEED_RPM = 7580.0
NO_LOAD_CURRENT_A = 0.137
STALL_TORQUE_NM = 2.42


@pytest.fixture(scope="module")
def paper() -> Robot:
    return Robot.paper()


# --------------------------------------------------------------------------- #
# The motor alone against its datasheet
# --------------------------------------------------------------------------- #


def test_free_motor_no_load_point(paper) -> None:
    result = simulate_free_motor(paper.drives.motor, 24.0, duration_s=2.0)
    assert result.speed_rpm == pytest.approx(NO_LOAD_SPEED_RPM, rel=0.02)
    assert result.current_a == pytest.approx(NO_LOAD_CURRENT_A, rel=0.05)
    # At rest the torque balances the motor's own friction k_t * i_0.
    assert result.torque_nm == pytest.approx(0.0302 * 0.137, rel=1e-6)
    # Steady state of u = R i0 + k_e w: (24 - 0.299 * 0.137) * 317 rpm/V.
    assert result.speed_rpm == pytest.approx((24.0 - 0.299 * 0.137) * 317.0, rel=1e-6)


def test_free_motor_stall_torque(paper) -> None:
    result = simulate_free_motor(paper.drives.motor, 24.0, duration_s=2.0, stalled=True)
    assert result.speed_rpm == 0.0
    assert result.torque_nm == pytest.approx(STALL_TORQUE_NM, rel=0.02)
    assert result.current_a == pytest.approx(24.0 / 0.299, rel=1e-9)


def test_free_motor_speed_is_proportional_to_voltage(paper) -> None:
    motor = paper.drives.motor
    full = simulate_free_motor(motor, 24.0, duration_s=2.0)
    half = simulate_free_motor(motor, 12.0, duration_s=2.0)
    assert half.speed_rpm / full.speed_rpm == pytest.approx(0.5, rel=0.01)
    assert half.speed_rpm == pytest.approx(NO_LOAD_SPEED_RPM / 2, rel=0.02)
    assert half.current_a == pytest.approx(NO_LOAD_CURRENT_A, rel=0.05)


def test_free_motor_runs_backwards_symmetrically(paper) -> None:
    motor = paper.drives.motor
    forward = simulate_free_motor(motor, 24.0, duration_s=2.0)
    backward = simulate_free_motor(motor, -24.0, duration_s=2.0)
    assert backward.speed_rpm == pytest.approx(-forward.speed_rpm, rel=1e-12)
    assert backward.current_a == pytest.approx(-forward.current_a, rel=1e-9)


# --------------------------------------------------------------------------- #
# Amplifier
# --------------------------------------------------------------------------- #


@pytest.mark.parametrize(
    ("dac_v", "enabled", "expected_v"),
    [
        (2.5, True, 12.0),
        (-2.5, True, -12.0),
        (5.0, True, 24.0),
        (-5.0, True, -24.0),
        (7.0, True, 24.0),  # 100 % duty
        (-7.0, True, -24.0),
        (0.0, True, 0.0),
        (1.0, True, 4.8),
        (2.5, False, 0.0),
        (-5.0, False, 0.0),
    ],
)
def test_bridge_voltage_paper_amplifier(paper, dac_v, enabled, expected_v) -> None:
    out = np.full(1, np.nan)
    result = bridge_voltage(np.array([dac_v]), enabled, paper.amplifier, out)
    assert result is out
    assert out[0] == pytest.approx(expected_v, abs=1e-12)


def test_bridge_voltage_per_axis_enable() -> None:
    amplifier = Amplifier(supply_voltage_v=48.0, full_duty_input_v=10.0, current_limit_a=3.0)
    out = np.empty(4)
    bridge_voltage(
        np.array([2.0, -2.0, 12.0, 5.0]), np.array([True, True, True, False]), amplifier, out
    )
    assert_within(out, [9.6, -9.6, 48.0, 0.0], 1e-12)


# --------------------------------------------------------------------------- #
# The electrical step
# --------------------------------------------------------------------------- #


def analytic_current(motor, i0, u, w, t):
    i_ss = (u - motor.back_emf_v_s_per_rad * w) / motor.terminal_resistance_ohm
    return i_ss + (i0 - i_ss) * np.exp(
        -t * motor.terminal_resistance_ohm / motor.terminal_inductance_h
    )


def test_for_step_constants(paper) -> None:
    motor = paper.drives.motor
    model = ElectricalModel.for_step(motor, 1e-4)
    assert model.resistance_ohm == 0.299
    assert model.back_emf_v_s_per_rad == pytest.approx(60 / (2 * math.pi * 317), rel=1e-15)
    assert model.decay == pytest.approx(math.exp(-1e-4 * 0.299 / 0.082e-3), rel=1e-15)
    assert model.decay == pytest.approx(0.69443, rel=1e-4)


@pytest.mark.parametrize("step_s", [1e-3, 1e-5])
@pytest.mark.parametrize("n_steps", [1, 3, 10])
def test_electrical_step_is_exact(paper, step_s, n_steps) -> None:
    motor = paper.drives.motor
    model = ElectricalModel.for_step(motor, step_s)
    i0 = np.array([-2.0, 0.5, 3.0, 10.0])
    u = np.array([12.0, -6.0, 24.0, 1.0])
    w = np.array([100.0, -50.0, 0.0, 400.0])
    current = i0.copy()
    for _ in range(n_steps):
        model.step(current, u, w, math.inf)
    expected = analytic_current(motor, i0, u, w, n_steps * step_s)
    np.testing.assert_allclose(current, expected, rtol=1e-12, atol=0.0)
    # The voltage and speed are held, not modified.
    assert_within(u, [12.0, -6.0, 24.0, 1.0], 0.0)
    assert_within(w, [100.0, -50.0, 0.0, 400.0], 0.0)


def test_electrical_step_reference_value(paper) -> None:
    # One step of 1e-5 s from rest at 12 V, shaft held: i = 12/R (1 - exp(-h R / L)).
    motor = paper.drives.motor
    model = ElectricalModel.for_step(motor, 1e-5)
    current = np.zeros(1)
    model.step(current, np.array([12.0]), np.zeros(1), math.inf)
    assert current[0] == pytest.approx(12.0 / 0.299 * -math.expm1(-1e-5 * 0.299 / 0.082e-3))
    assert current[0] == pytest.approx(1.437055, rel=1e-6)


@pytest.mark.parametrize(("voltage_v", "limit_a"), [(24.0, 6.0), (-24.0, 6.0), (24.0, 2.5)])
def test_current_limit_clamps(paper, voltage_v, limit_a) -> None:
    model = ElectricalModel.for_step(paper.drives.motor, 1e-3)
    current = np.zeros(4)
    for _ in range(5):
        model.step(current, np.full(4, voltage_v), np.zeros(4), limit_a)
        assert_within(current, math.copysign(limit_a, voltage_v), 0.0)


@pytest.mark.parametrize(
    ("current_a", "voltage_v", "limit_a", "expected_a"),
    [
        (0.0, 24.0, 1.0, 1.0),
        (0.0, -24.0, 2.0, -2.0),
        (1000.0, 0.0, 6.0, 6.0),
        (-1000.0, 0.0, 6.0, -6.0),
        (0.0, 1.0, 1000.0, None),  # below the limit: the unclamped exact step
    ],
)
def test_step_one_clamps_at_the_limit(paper, current_a, voltage_v, limit_a, expected_a) -> None:
    motor = paper.drives.motor
    model = ElectricalModel.for_step(motor, 1e-3)
    result = model.step_one(current_a, voltage_v, 0.0, limit_a)
    if expected_a is None:
        expected_a = float(analytic_current(motor, current_a, voltage_v, 0.0, 1e-3))
        assert expected_a == pytest.approx(-math.expm1(-1e-3 * 0.299 / 0.082e-3) / 0.299, rel=1e-12)
    assert result == pytest.approx(expected_a, rel=1e-12)
    assert abs(result) <= limit_a


def test_step_matches_step_one_per_axis(paper) -> None:
    model = ElectricalModel.for_step(paper.drives.motor, 1e-4)
    i0 = [-2.0, 0.5, 3.0, 10.0]
    u = [12.0, -6.0, 24.0, 1.0]
    w = [100.0, -50.0, 0.0, 400.0]
    current = np.array(i0)
    model.step(current, np.array(u), np.array(w), 6.0)
    expected = [model.step_one(*args, 6.0) for args in zip(i0, u, w, strict=True)]
    assert current.tolist() == expected
    assert current[2] == 6.0


def test_stable_for_a_step_much_longer_than_the_time_constant(paper) -> None:
    motor = paper.drives.motor
    tau = motor.terminal_inductance_h / motor.terminal_resistance_ohm
    assert tau == pytest.approx(2.7425e-4, rel=1e-4)
    model = ElectricalModel.for_step(motor, 100 * tau)
    assert model.decay == pytest.approx(math.exp(-100), rel=1e-12)
    u, w = np.array([24.0, -12.0]), np.array([300.0, 0.0])
    i_ss = (u - motor.back_emf_v_s_per_rad * w) / motor.terminal_resistance_ohm
    current = np.array([-50.0, 80.0])
    error = np.abs(current - i_ss)
    for _ in range(20):
        model.step(current, u, w, math.inf)
        new_error = np.abs(current - i_ss)
        assert np.all(new_error <= error)
        error = new_error
        np.testing.assert_allclose(current, i_ss, rtol=1e-12, atol=0.0)
    assert current[1] == pytest.approx(-12.0 / 0.299, rel=1e-12)


# --------------------------------------------------------------------------- #
# Transmission
# --------------------------------------------------------------------------- #


def test_joint_force_per_amp(paper) -> None:
    d = paper.drives
    force = joint_force_per_amp(d)
    assert force.shape == (4,)
    expected = d.screw_efficiency * d.motor_rad_per_m * d.motor.torque_constant_nm_per_a
    assert_within(force, expected, 1e-12)
    G = np.array([2 * math.pi / 0.01] * 3 + [2 * math.pi * (13 / 3) / 0.005])
    np.testing.assert_allclose(force, 0.9 * G * 0.0302, rtol=1e-12)
    assert force[0] == pytest.approx(17.0777, rel=1e-5)
    assert force[3] == pytest.approx(148.0067, rel=1e-5)


@settings(max_examples=200, deadline=None)
@given(
    current=st.lists(st.floats(-10.0, 10.0), min_size=4, max_size=4),
    dac=st.lists(st.floats(-12.0, 12.0), min_size=4, max_size=4),
    speed=st.lists(st.floats(-0.5, 0.5), min_size=4, max_size=4),
)
def test_enabled_drives_step_is_the_one_axis_equations_bit_for_bit(current, dac, speed) -> None:
    robot = Robot.paper()
    drives = EnabledDrives.of(robot.drives, robot.amplifier, 1e-3)
    model = ElectricalModel.for_step(robot.drives.motor, 1e-3)
    per_amp = joint_force_per_amp(robot.drives)
    expected_i, expected_f = [], []
    for k in range(4):
        u = bridge_voltage_one(dac[k], robot.amplifier)
        w = speed[k] * float(robot.drives.motor_rad_per_m[k])
        i = model.step_one(current[k], u, w, robot.amplifier.current_limit_a)
        expected_i.append(i)
        expected_f.append(i * float(per_amp[k]))
    got_i, got_f = list(current), [0.0] * 4
    drives.step(got_i, dac, speed, got_f)
    assert got_i == expected_i and got_f == expected_f
