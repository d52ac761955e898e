"""Homing by index pulse and the guided bring-up steps, on the twin (``rehabpm.commissioning``).

The twin starts where its counters read 0; a misparked robot is a twin reset at
joints a little off the park pose, which homing must find from the index pulses
(the twin latches the exact count at each pulse, as the PCI-1784 does).
"""

from __future__ import annotations

import numpy as np
import pytest

from rehabpm.commissioning import (
    HomingRefusedError,
    MotionRefusedError,
    RealHardwareNotConfirmedError,
    Stop,
    brake_test,
    home_by_index,
    move_step,
    open_cards,
    watchdog_test,
)
from rehabpm.commissioning.homing import index_pitch_m
from rehabpm.description.mjcf import ModelOptions
from rehabpm.dynamics import DynamicsModel
from rehabpm.dynamics.drives import DriveModel
from rehabpm.kinematics import forward, inverse
from rehabpm.paths import DEPLOYMENTS, PAPER_DEPLOYMENT, patient_file
from rehabpm.patient import Patient
from rehabpm.robot import Robot
from rehabpm.twin import Twin, TwinOptions

FIVE_P = DEPLOYMENTS / "controllers" / "upv_5p_config1_pid.toml"


def misparked(name: str, offsets_mm: list[float], **kwargs) -> Twin:
    """A twin at rest ``offsets_mm`` off the park pose (its counters read 0 there)."""
    robot = Robot.load(f"robots/{name}.toml")
    home = robot.geometry.home_pose
    q = inverse(robot.geometry, home) + np.array(offsets_mm) * 1e-3
    twin = Twin(robot, **kwargs)
    twin.reset(forward(robot.geometry, q, guess=home).pose)
    return twin


def counts_error(twin: Twin, cards) -> np.ndarray:
    """How far, in counts, the joints the counters say (0 at the home pose) are from the truth."""
    robot = twin.robot
    per_m = robot.drives.motor_rad_per_m * robot.cards.counts_per_motor_rad
    raw = cards.encoder.read().astype(np.int64)
    signed = np.where(raw >= 2**31, raw - 2**32, raw)
    q_home = inverse(robot.geometry, robot.geometry.home_pose)
    return (q_home + signed / per_m - twin.state().q) * per_m


def assert_safe(twin: Twin) -> None:
    state = twin.state()
    assert state.brakes_engaged.all() and not state.amplifier_enabled
    np.testing.assert_array_equal(twin.dac.read_back(), np.zeros(4))


# --------------------------------------------------------------------------- #
# Homing
# --------------------------------------------------------------------------- #


def test_homing_one_axis_at_a_time_finds_how_far_off_the_park_pose_the_5p_rests() -> None:
    offsets_mm = [1.0, 0.8, -0.6, 0.3]  # within half an index pitch (1.15 / 0.58 mm)
    twin = misparked("upv_5p_config1", offsets_mm)
    before = twin.state().q.copy()
    with open_cards(FIVE_P, twin=twin) as cards:
        pitch = index_pitch_m(cards)
        result = home_by_index(cards, patient_clear=True)
        assert result.ok, result.reason
        # Each correction is the axis's misparking, to the count.
        per_m = twin.robot.drives.motor_rad_per_m * twin.robot.cards.counts_per_motor_rad
        corrections = np.array([a.correction_m for a in result.axes])
        np.testing.assert_array_less(np.abs(corrections - np.array(offsets_mm) * 1e-3) * per_m, 1.0)
        for a in result.axes:  # one axis at a time, the others braked, within one pitch
            assert a.search.axes == (a.axis,) and a.search.stop is Stop.INDEX
            assert a.search.braked_motion_m == 0.0
            assert 0 < abs(a.search.travelled_m[a.axis]) <= 1.1 * pitch[a.axis] + 1e-4
            assert a.back.stop is Stop.DONE
        # The counters now read 0 at the home pose: the joints they say are the truth.
        np.testing.assert_array_less(np.abs(counts_error(twin, cards)), 1.5)
        # Before homing they were off by the misparking (tens to hundreds of counts).
        assert np.all(np.abs(np.array(offsets_mm) * 1e-3 * per_m) > 50)
        np.testing.assert_allclose(twin.state().q, before, atol=1e-4)  # back where it was
    assert_safe(twin)


def test_the_papers_robot_refuses_one_axis_homing_and_homes_lifting_the_platform(tmp_path):
    axis_mode = tmp_path / "paper_axis.toml"
    text = PAPER_DEPLOYMENT.read_text()
    axis_mode.write_text(text.replace('mode = "lift"', 'mode = "axis"'))
    twin = misparked("paper", [0.0, 0.0, 0.0, 0.0])
    before = twin.state().q.copy()
    with open_cards(axis_mode, twin=twin) as cards:
        with pytest.raises(HomingRefusedError, match=r"one axis at a time is unsafe.*lift"):
            home_by_index(cards, patient_clear=True)
    np.testing.assert_array_equal(twin.state().q, before)  # refused before any motion
    offsets_mm = [0.5, 0.3, -0.3, 0.1]
    twin = misparked("paper", offsets_mm)
    with open_cards(PAPER_DEPLOYMENT, twin=twin) as cards:
        result = home_by_index(cards, patient_clear=True)
        assert result.ok, result.reason
        (search,) = {id(a.search): a.search for a in result.axes}.values()
        assert search.axes == (0, 1, 2, 3) and search.stop is Stop.INDEX
        assert all(c is not None for c in search.index_counts)
        np.testing.assert_array_less(np.abs(counts_error(twin, cards)), 1.5)
    assert_safe(twin)


def test_homing_is_refused_without_the_operators_word_or_with_a_leg_strapped() -> None:
    twin = misparked("upv_5p_config1", [0.5, 0.0, 0.0, 0.0])
    with open_cards(FIVE_P, twin=twin) as cards:
        with pytest.raises(HomingRefusedError, match="confirm that nobody is on the platform"):
            home_by_index(cards, patient_clear=False)
        twin.press_emergency_stop()
        with pytest.raises(HomingRefusedError, match="emergency stop is pressed"):
            home_by_index(cards, patient_clear=True)
    robot = Robot.load("robots/paper.toml")
    with_leg = Twin(robot, patient=Patient.load(patient_file("healthy_adult")))
    with open_cards(PAPER_DEPLOYMENT, twin=with_leg) as cards:
        with pytest.raises(HomingRefusedError, match="a leg is strapped"):
            home_by_index(cards, patient_clear=True)
    for t in (twin, with_leg):
        assert t.state().brakes_engaged.all() and not t.state().amplifier_enabled


def test_the_emergency_stop_ends_homing_at_once_with_brakes_on() -> None:
    twin = misparked("upv_5p_config1", [1.0, 0.0, 0.0, 0.0])
    trace: list[tuple[float, float]] = []
    with open_cards(FIVE_P, twin=twin) as cards:
        advance = cards.wait

        def wait(seconds: float) -> None:
            advance(seconds)
            trace.append((twin.time_s, float(twin.state().q[0])))
            if len(trace) == 100:  # mid-search
                twin.press_emergency_stop()

        cards.wait = wait
        result = home_by_index(cards, patient_clear=True)
        assert not result.ok and result.preset_counts is None
        assert result.axes[0].search.stop is Stop.EMERGENCY_STOP
        assert "emergency stop" in result.reason
        # The stop came at the next cycle: 0 V and brakes on within one period.
        state = twin.state()
        assert state.brakes_engaged.all() and not state.amplifier_enabled
        pressed_q = trace[99][1]
        assert abs(state.q[0] - pressed_q) < 0.005 * 0.01  # speed x two periods


def test_a_force_at_the_sensor_stops_the_motion() -> None:
    twin = misparked("upv_5p_config1", [0.0, 0.0, 0.0, 0.0],
                     options=TwinOptions(model=ModelOptions(footplate=True)))  # fmt: skip
    with open_cards(FIVE_P, twin=twin) as cards:
        twin.faults.ft_bias_drift(200.0)  # the force read changes by 200 N/s
        result = home_by_index(cards, patient_clear=True)
        search = result.axes[0].search
        assert search.stop is Stop.EXCESS_FORCE, search
        assert 30.0 < search.force_change_n < 40.0  # stopped at the first reading past 30 N
    assert_safe(twin)


def test_an_axis_held_fast_stops_on_its_following_error_without_pushing_harder() -> None:
    twin = misparked("upv_5p_config1", [0.0, 0.0, 0.0, 0.0])
    forces: list[float] = []
    per_amp = float(twin.robot.drives.force_per_amp_n[1])
    with open_cards(FIVE_P, twin=twin) as cards:
        advance = cards.wait

        def wait(seconds: float) -> None:
            advance(seconds)
            if twin.state().amplifier_enabled:
                state = twin.state()  # the motor's own force: its current
                forces.append(float(state.motor_current_a[1] * per_amp))

        cards.wait = wait
        twin.faults.stick_brake(1)  # its brake will not release: the axis is held fast
        result = move_step(cards, 1, -0.004, hold=None)
    assert result.data["stop"] == "FOLLOWING_ERROR"
    assert result.data["max_following_error_m"] < 0.001 + 0.002 * 0.005  # one cycle past
    # The motor pushed against the brake with at most the gravity hold, the limit (40 N),
    # its friction feed-forward and the back-EMF compensation at the reference speed.
    robot = twin.robot
    drives = DriveModel.of(robot)
    emf_n = drives.emf_v_s_per_m[1] / drives.ohm_per_newton[1] * 0.002
    hold = DynamicsModel(robot).gravity(list(robot.geometry.home_pose))[1]
    bound = hold + 40.0 + robot.drives.total_coulomb_friction_n[1] + emf_n
    assert max(abs(f) for f in forces) < bound, (max(forces), bound)
    assert max(abs(f) for f in forces) > hold + 20.0  # it did push: the limit was reached
    assert_safe(twin)


# --------------------------------------------------------------------------- #
# The guided steps
# --------------------------------------------------------------------------- #


class Held:
    """A dead-man hold released after ``n`` looks."""

    def __init__(self, n: int) -> None:
        self.n = n

    def held(self) -> bool:
        self.n -= 1
        return self.n >= 0


def test_a_guided_move_goes_its_millimetres_and_only_that_axis_moves() -> None:
    twin = misparked("upv_5p_config1", [0.0, 0.0, 0.0, 0.0])
    before = twin.state().q.copy()
    with open_cards(FIVE_P, twin=twin) as cards:
        result = move_step(cards, 1, 0.003, hold=Held(10**6))
    assert result.ok, result.detail
    moved = twin.state().q - before
    assert abs(moved[1] - 0.003) < 2e-5 + 5e-6  # the target's tolerance and a count
    np.testing.assert_array_less(np.abs(np.delete(moved, 1)), 1e-6)
    assert_safe(twin)


def test_releasing_the_dead_man_stops_the_move_and_a_long_move_is_refused() -> None:
    twin = misparked("upv_5p_config1", [0.0, 0.0, 0.0, 0.0])
    before = twin.state().q.copy()
    with open_cards(FIVE_P, twin=twin) as cards:
        with pytest.raises(MotionRefusedError, match="at most 5 mm"):
            move_step(cards, 0, 0.010, hold=Held(10**6))
        with pytest.raises(MotionRefusedError, match="at most 2 mm/s"):
            move_step(cards, 0, 0.002, hold=Held(10**6), speed_m_s=0.01)
        result = move_step(cards, 0, 0.004, hold=Held(200))  # released after 1 s of 2 s
    assert result.data["stop"] == "DEADMAN"
    moved = twin.state().q[0] - before[0]
    assert 0.0005 < moved < 0.002  # it had gone less than half the way
    assert_safe(twin)


def test_each_brake_holds_its_test_force_and_a_worn_one_is_found() -> None:
    twin = misparked("upv_5p_config1", [0.0, 0.0, 0.0, 0.0])
    with open_cards(FIVE_P, twin=twin) as cards:
        results = [brake_test(cards, axis) for axis in range(4)]
        assert all(r.ok for r in results), [r.detail for r in results]
        assert all(r.data["moved_m"] < 1e-4 for r in results)
        twin.faults.weaken_brake(2, 0.3)  # holds 30 % of its rating; the test pushes 50 %
        worn = brake_test(cards, 2)
    assert not worn.ok and "SLIPPED" in worn.detail
    # The push stopped at the first sign: the axis slipped less than a millimetre.
    assert 1e-4 < worn.data["moved_m"] < 1e-3
    assert_safe(twin)


def test_the_watchdog_step_sees_the_relay_open_and_a_welded_one_fail() -> None:
    twin = misparked("upv_5p_config1", [0.0, 0.0, 0.0, 0.0])
    with open_cards(FIVE_P, twin=twin) as cards:
        ok = watchdog_test(cards)
        assert ok.ok, ok.detail
        timeout = twin.robot.cards.watchdog_timeout_s
        assert timeout < ok.data["cut_after_s"] <= timeout + 0.011
        twin.faults.weld_watchdog_relay()
        welded = watchdog_test(cards)
    assert not welded.ok and "NOTHING cut the power" in welded.detail
    assert_safe(twin)


def test_a_real_backend_is_refused_without_the_confirmation(tmp_path) -> None:
    path = tmp_path / "advantech.toml"
    text = FIVE_P.read_text()
    table = '\n\n[hardware]\nbackend = "advantech"'
    path.write_text(text.replace('robot = "upv_5p_config1"', 'robot = "upv_5p_config1"' + table))
    with pytest.raises(RealHardwareNotConfirmedError, match="confirm with --real-hardware"):
        with open_cards(path):
            pass
    bad = tmp_path / "bad.toml"
    bad.write_text(text + "\n[commissioning.motion]\nmax_force_n = 1000.0\n")
    with pytest.raises(ValueError, match=r"commissioning.*motion.max_force_n"):
        with open_cards(bad):
            pass


# --------------------------------------------------------------------------- #
# The command line
# --------------------------------------------------------------------------- #


def cli(*args: str, input: str | None = None):
    from typer.testing import CliRunner

    from rehabpm.cli import app

    return CliRunner().invoke(app, list(args), input=input)


def test_hardware_home_homes_the_twin_and_writes_what_it_found(tmp_path) -> None:
    out = tmp_path / "homing.json"
    result = cli("hardware", "home", "--deployment", str(FIVE_P), "--patient-clear",
                 "--hold", "none", "--out", str(out))  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "homed" in result.output
    import json

    written = json.loads(out.read_text())
    assert written["ok"] and len(written["axes"]) == 4 and len(written["preset_counts"]) == 4
    refused = cli("hardware", "home", "--deployment", str(FIVE_P), "--hold", "none", input="n\n")
    assert refused.exit_code == 2 and "confirm that nobody is on the platform" in refused.output


def test_hardware_steps_move_test_the_brakes_and_the_watchdog_on_the_twin() -> None:
    base = ("--deployment", str(FIVE_P), "--yes")
    moved = cli("hardware", "step", "move", *base, "--axis", "1", "--distance-mm", "2",
                "--hold", "none")  # fmt: skip
    assert moved.exit_code == 0, moved.output
    assert "reached its target" in moved.output
    too_far = cli("hardware", "step", "move", *base, "--axis", "1", "--distance-mm", "20",
                  "--hold", "none")  # fmt: skip
    assert too_far.exit_code == 2 and "at most 5 mm" in too_far.output
    no_terminal = cli("hardware", "step", "move", *base, "--axis", "1", "--distance-mm", "2")
    assert no_terminal.exit_code == 2 and "held key from a terminal" in no_terminal.output
    brakes = cli("hardware", "step", "brake", *base)
    assert brakes.exit_code == 0, brakes.output
    assert brakes.output.count("held") == 4
    watchdog = cli("hardware", "step", "watchdog", *base)
    assert watchdog.exit_code == 0, watchdog.output
    assert "the watchdog relay opened" in watchdog.output
    declined = cli("hardware", "step", "brake", "--deployment", str(FIVE_P), input="n\n")
    assert declined.exit_code == 1


def test_every_step_refuses_a_real_backend_without_the_confirmation(tmp_path) -> None:
    path = tmp_path / "advantech.toml"
    table = '\n\n[hardware]\nbackend = "advantech"'
    text = FIVE_P.read_text()
    path.write_text(text.replace('robot = "upv_5p_config1"', 'robot = "upv_5p_config1"' + table))
    for args in (
        ("home", "--patient-clear"),
        ("step", "move", "--axis", "0", "--distance-mm", "1", "--yes"),
        ("step", "brake", "--yes"),
        ("step", "watchdog", "--yes"),
        ("check",),
    ):
        result = cli("hardware", *args, "--deployment", str(path))
        assert result.exit_code == 2, (args, result.output)
        assert "confirm with --real-hardware" in result.output
