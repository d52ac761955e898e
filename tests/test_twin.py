"""The digital twin: rest, statics, brakes, motion, cards through the twin, determinism."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rehabpm.hardware.cards import CardError
from rehabpm.kinematics import UnreachableError, forward
from rehabpm.robot import Robot
from rehabpm.twin import Twin, TwinOptions
from strategies import HOME_REGIONS
from twin_helpers import JointPid, predicted_static_forces_n, reference


@pytest.fixture(scope="module")
def paper() -> Robot:
    return Robot.load("robots/paper.toml")


@pytest.fixture(scope="module")
def config1() -> Robot:
    return Robot.load("upv_lab_config1")


def random_poses(name: str, n: int, seed: int) -> np.ndarray:
    low, high = (np.array(b) for b in HOME_REGIONS[name])
    return low + (high - low) * np.random.default_rng(seed).random((n, 4))


def unwrap(counts: np.ndarray) -> np.ndarray:
    c = counts.astype(np.int64)
    return (c + 2**31) % 2**32 - 2**31


# --------------------------------------------------------------------------- #
# Power-up state
# --------------------------------------------------------------------------- #


def test_reset_is_the_safe_power_up_state(paper):
    twin = Twin(paper, seed=0)
    twin.reset([0.02, 0.70, 0.03, -0.02])
    s = twin.state()
    assert s.time_s == 0.0
    assert s.brakes_engaged.all() and s.brakes_locked.all()
    assert not s.amplifier_enabled
    np.testing.assert_array_equal(twin.encoder.read(), np.zeros(4, dtype=np.uint32))
    np.testing.assert_array_equal(twin.dac.read_back(), np.zeros(4))
    assert twin.dio.read().watchdog_ok is False
    assert twin.dio.read().emergency_stop is False
    assert not twin.encoder.read_index().seen.any()
    np.testing.assert_array_equal(s.motor_current_a, np.zeros(4))


def test_reset_refuses_an_unreachable_pose(paper):
    twin = Twin(paper)
    with pytest.raises(UnreachableError, match="stroke"):
        twin.reset([0.0, 1.2, 0.0, 0.0])


# --------------------------------------------------------------------------- #
# At rest, held by the brakes
# --------------------------------------------------------------------------- #


@pytest.mark.parametrize("name", ["paper", "upv_lab_config1", "upv_5p_config1"])
def test_at_rest_the_platform_is_where_forward_kinematics_puts_it(name):
    robot = Robot.load(name)
    twin = Twin(robot)
    worst_pose = worst_closure = 0.0
    for pose in random_poses(name, 20, seed=3):
        twin.reset(pose)
        twin.advance(0.2)
        s = twin.state()
        assert s.brakes_locked.all()
        worst_pose = max(
            worst_pose, float(np.max(np.abs(s.pose - forward(robot.geometry, s.q).pose)))
        )
        worst_closure = max(worst_closure, s.closure_error_m)
        assert abs(s.platform_off_plane[0]) <= 1e-9 and abs(s.platform_off_plane[1]) <= 1e-9
    assert worst_pose <= 1e-6, f"pose vs forward(q): {worst_pose:.2e}"
    assert worst_closure <= 1e-6, f"closure error: {worst_closure:.2e} m"


@pytest.mark.parametrize("name", ["paper", "upv_lab_config1", "upv_5p_config1"])
def test_statics_match_virtual_work_through_the_jacobian(name):
    """Holding forces equal J^-T dU/dp, U the potential of every body (from the DH frames)."""
    robot = Robot.load(name)
    twin = Twin(robot)
    for pose in random_poses(name, 5, seed=7):
        twin.reset(pose)
        twin.advance(0.3)
        s = twin.state()
        predicted = predicted_static_forces_n(robot, s.pose)
        # The issue asks for 2 %; the twin agrees to ~2e-8 (docs/twin.md), so hold it to 1e-5.
        np.testing.assert_allclose(s.actuator_force_n, predicted, rtol=1e-5, atol=0.0)


def test_brakes_hold_without_power_for_a_minute(paper):
    twin = Twin(paper)
    twin.reset([0.03, 0.72, 0.05, -0.03])
    before = unwrap(twin.encoder.read())
    twin.advance(60.0)
    drift = unwrap(twin.encoder.read()) - before
    assert np.max(np.abs(drift)) <= 1, f"drift {drift} counts"
    assert twin.state().brakes_locked.all()


def test_released_brakes_without_power_let_the_platform_sink(paper):
    twin = Twin(paper)
    twin.dio.write(watchdog=True)  # closes the watchdog relay
    twin.dio.write(brake_release=True)
    q0 = twin.state().q
    for k in range(20):
        twin.dio.write(watchdog=k % 2 == 1)
        twin.advance(0.01)
    s = twin.state()
    assert not s.brakes_engaged.any()
    assert s.q[3] < q0[3] - 1e-4, "the central leg must sink under the platform's weight"


def test_a_brake_slips_above_its_holding_force_and_locks_again(config1):
    twin = Twin(config1)
    drives = config1.drives
    holding = drives.brake_holding_force_n
    twin.advance(0.1)
    rest = twin.state()
    assert np.all(np.abs(rest.actuator_force_n) < holding)
    # Press the platform down: limbs 2 and 3 then need more than their brakes hold.
    twin.set_external_load(force_f_n=(0.0, 0.0, -1000.0))
    twin.advance(0.025)
    s = twin.state()
    np.testing.assert_array_equal(s.brakes_locked, [True, False, False, True])
    assert abs(s.q[1] - rest.q[1]) > 1e-4 and abs(s.q[2] - rest.q[2]) > 1e-4
    # A slipping drive transmits the brake's holding force (kinetic = static
    # here) plus its screw friction, Coulomb and viscous.
    bound = (
        holding
        + drives.total_coulomb_friction_n
        + drives.viscous_friction_n_s_per_m * np.abs(s.q_dot)
    )
    np.testing.assert_allclose(np.abs(s.actuator_force_n[1:3]), bound[1:3], rtol=1e-3)
    assert np.all(np.abs(s.actuator_force_n[[0, 3]]) < holding[[0, 3]])
    # Load removed: the brakes stop their joints and lock again, and hold.
    twin.set_external_load()
    twin.advance(0.05)
    s = twin.state()
    assert s.brakes_locked.all()
    twin.advance(1.0)
    assert np.max(np.abs(twin.state().q - s.q)) < 1e-8


def test_external_load_refuses_nan(paper):
    with pytest.raises(ValueError, match="3 finite numbers"):
        Twin(paper).set_external_load(force_f_n=(0.0, np.nan, 0.0))


# --------------------------------------------------------------------------- #
# Motion
# --------------------------------------------------------------------------- #


def test_closure_stays_below_a_micrometre_while_tracking(config1):
    twin = Twin(config1)
    pid = JointPid(config1, twin, kp=1500.0, kd=3.0)
    pid.enable()
    worst_closure = worst_error = 0.0
    for k in range(6000):
        q_ref = reference(
            config1, k * 1e-3, z_amp_m=0.03, yaw_amp_rad=0.1, freq_hz=0.25, ramp_s=2.0
        )
        pid.step(q_ref, 1e-3)
        if k % 5 == 0:
            s = twin.state()
            worst_closure = max(worst_closure, s.closure_error_m)
            worst_error = max(worst_error, float(np.max(np.abs(s.q - q_ref))))
    assert worst_closure <= 1e-6, f"closure error in motion {worst_closure:.2e} m"
    assert worst_error <= 2e-3, f"test PID lost the reference: {worst_error:.2e} m"
    assert twin.state().time_s == pytest.approx(6.0, abs=1e-9)


def test_the_watchdog_relay_drops_the_drives_when_toggling_stops(config1):
    twin = Twin(config1)
    timeout = config1.cards.watchdog_timeout_s
    twin.dio.write(watchdog=True)
    twin.dio.write(brake_release=True, amplifier_enable=True)
    twin.dac.write(np.full(4, 0.5))
    twin.advance(0.001)
    assert twin.state().amplifier_enabled and not twin.state().brakes_engaged.any()
    twin.advance(timeout + 0.002)  # the loop has stopped toggling
    s = twin.state()
    assert twin.dio.read().watchdog_ok is False
    assert not s.amplifier_enabled and s.brakes_engaged.all()
    np.testing.assert_array_equal(s.motor_current_a, np.zeros(4))
    # Toggling again does not re-enable by itself while enable is still written True.
    twin.dio.write(watchdog=False)
    twin.advance(0.001)
    assert twin.dio.read().watchdog_ok is False
    # Enable written False, then toggling: the relay closes; enabling is a new act.
    twin.dio.write(amplifier_enable=False)
    twin.dio.write(watchdog=True)
    assert twin.dio.read().watchdog_ok is True
    assert not twin.state().amplifier_enabled


def test_emergency_stop_is_an_input(paper):
    twin = Twin(paper)
    twin.press_emergency_stop()
    assert twin.dio.read().emergency_stop is True
    twin.release_emergency_stop()
    assert twin.dio.read().emergency_stop is False


# --------------------------------------------------------------------------- #
# Counters through the twin
# --------------------------------------------------------------------------- #


@pytest.mark.parametrize("decoding", ["x1", "x4"])
def test_counts_follow_the_shaft(tmp_path, decoding):
    text = (
        Path("robots/paper.toml").read_text().replace('decoding = "x1"', f'decoding = "{decoding}"')
    )
    path = tmp_path / "robot.toml"
    path.write_text(text)
    robot = Robot.load(path)
    twin = Twin(robot)
    twin.dio.write(watchdog=True)
    twin.dio.write(brake_release=True)  # let the platform sink on its own weight
    q0 = twin.state().q
    for k in range(30):
        twin.dio.write(watchdog=k % 2 == 1)
        twin.advance(0.005)
        q = twin.state().q
        motor_turns = (q - q0) * robot.drives.motor_rad_per_m / (2 * np.pi)
        expected = np.floor(motor_turns * 500 * int(decoding[1]) + 0.5)
        np.testing.assert_array_equal(unwrap(twin.encoder.read()), expected)
    assert np.max(np.abs(expected)) > 50


def test_counter_wraps_at_2_pow_32_exactly(paper):
    twin = Twin(paper)
    twin.encoder.preset(np.array([2**32 - 3, 5, 2**32 - 1, 0]))
    np.testing.assert_array_equal(twin.encoder.read(), [2**32 - 3, 5, 2**32 - 1, 0])
    twin.dio.write(watchdog=True)
    twin.dio.write(brake_release=True)
    before = twin.state().q
    for k in range(20):
        twin.dio.write(watchdog=k % 2 == 1)
        twin.advance(0.005)
    moved = np.floor(
        (twin.state().q - before) * paper.drives.motor_rad_per_m * 500 / (2 * np.pi) + 0.5
    )
    expected = (
        np.array([2**32 - 3, 5, 2**32 - 1, 0], dtype=np.int64) + moved.astype(np.int64)
    ) % 2**32
    np.testing.assert_array_equal(twin.encoder.read().astype(np.int64), expected)
    assert moved[3] < -3, "the central leg must have moved through the wrap"


def test_index_pulse_latches_the_count_once_per_turn(paper):
    twin = Twin(paper)
    twin.dio.write(watchdog=True)
    twin.dio.write(brake_release=True)
    latched = []
    for k in range(40):
        twin.dio.write(watchdog=k % 2 == 1)
        twin.advance(0.005)
        idx = twin.encoder.read_index()
        if idx.seen[3]:
            latched.append(int(unwrap(idx.counts)[3]))
            twin.encoder.clear_index()
    # Limb 4 turns its motor many times; consecutive pulses are one turn apart.
    assert len(latched) >= 2
    steps = np.abs(np.diff(latched))
    assert np.all((steps == 500) | (steps == 0) | (steps % 500 == 0))
    assert np.any(steps == 500)


# --------------------------------------------------------------------------- #
# DAC through the twin
# --------------------------------------------------------------------------- #


def test_dac_write_quantises_saturates_and_holds(paper):
    twin = Twin(paper)
    codes = twin.dac.write(np.array([0.0, 2.5, 7.0, -9.0]))
    np.testing.assert_array_equal(codes, [2048, 3072, 4095, 0])
    np.testing.assert_allclose(twin.dac.read_back(), [0.0, 2.5, 5.0 - 10 / 4096, -5.0], atol=1e-12)
    twin.advance(0.01)
    np.testing.assert_array_equal(twin.dac.codes(), [2048, 3072, 4095, 0])


def test_dac_refuses_nan_and_goes_to_zero_volts(paper):
    twin = Twin(paper)
    twin.dac.write(np.full(4, 1.0))
    with pytest.raises(CardError, match="channel 2"):
        twin.dac.write(np.array([1.0, 1.0, np.nan, 1.0]))
    np.testing.assert_array_equal(twin.dac.read_back(), np.zeros(4))
    with pytest.raises(CardError, match="4 channels"):
        twin.dac.write(np.zeros(3))


def test_advance_must_be_a_whole_number_of_steps(paper):
    twin = Twin(paper)
    with pytest.raises(ValueError, match="multiple of the physics step"):
        twin.advance(0.0015)
    with pytest.raises(ValueError, match="finite duration"):
        twin.advance(float("nan"))


# --------------------------------------------------------------------------- #
# Determinism
# --------------------------------------------------------------------------- #


def _trajectory(robot: Robot, seed: int) -> np.ndarray:
    options = TwinOptions(encoder_noise_counts=1.0, output_delay_s=0.002, friction_variation=0.1)
    twin = Twin(robot, seed=seed, options=options)
    twin.reset(robot.geometry.home_pose)
    pid = JointPid(robot, twin, kp=1500.0, kd=3.0)
    pid.enable()
    rows = []
    for k in range(400):
        pid.step(
            reference(robot, k * 1e-3, z_amp_m=0.02, yaw_amp_rad=0.05, freq_hz=0.5, ramp_s=0.5),
            1e-3,
        )
        s = twin.state()
        rows.append(
            np.concatenate(
                [
                    s.q,
                    s.q_dot,
                    s.pose,
                    s.motor_current_a,
                    s.actuator_force_n,
                    twin.encoder.read().astype(float),
                ]
            )
        )
    return np.array(rows)


def test_same_seed_same_inputs_bit_identical(config1):
    a = _trajectory(config1, seed=11)
    b = _trajectory(config1, seed=11)
    assert a.tobytes() == b.tobytes()
    c = _trajectory(config1, seed=12)
    assert a.tobytes() != c.tobytes(), "the seed must reach the optional noise"
