"""The model-based controllers (components/model_based.py, docs/control.md).

Each law is checked against its formula with the model evaluated independently
(DynamicsModel and DriveModel called here), then each controller runs the lab's
ellipse on the twin (the 5P robot) at the lab's 100 Hz and at 1 kHz.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rehabpm.components.model_based import (
    ComputedTorque,
    IterativeLearning,
    LinearAlgebraController,
    PDGravity,
    ilc_learning_rate,
)
from rehabpm.dynamics import DynamicsModel
from rehabpm.dynamics.drives import DriveModel
from rehabpm.kinematics import inverse
from rehabpm.robot import Robot
from rehabpm.rt import Clock, ComponentState
from test_components import feed, running

ROBOT = "upv_5p_config1"


@pytest.fixture(scope="module")
def robot() -> Robot:
    return Robot.load(ROBOT)


@pytest.fixture(scope="module")
def models(robot):
    return DynamicsModel(robot), DriveModel.of(robot)


def controller(cls, robot, props, period_s=0.01):
    c = cls("controller", props)
    ports = {name: feed(c, name) for name in ("q", "v", "q_ref", "pose")}
    return running(c, clock=Clock(period_s), robot=robot), ports


# Volts are compared to 1e-9 relative: e = r - q of joints near 1 m keeps ~1e-12 m of
# rounding, which the gains make ~1e-11 of the command.


def write(ports, q, v, r, pose) -> None:
    ports["q"].write(q)
    ports["v"].write(v)
    ports["q_ref"].write(r)
    ports["pose"].write(pose)


def at_home(robot):
    pose = np.asarray(robot.geometry.home_pose, dtype=float)
    return pose, inverse(robot.geometry, pose)


def test_drive_model_is_the_robot_files_motor_and_screw(robot) -> None:
    d = robot.drives
    drive = DriveModel.of(robot)
    G = 2 * math.pi * 13 / 3 / 0.010  # the 5P's 13:3 reduction on a 10 mm lead
    kt, R = d.motor.torque_constant_nm_per_a, d.motor.terminal_resistance_ohm
    # Stall: 1 DAC volt is 24/5 V at the motor, (24/5)/R A, eta G kt (24/5)/R N.
    assert drive.newtons_per_volt()[0] == pytest.approx(0.9 * G * kt * 4.8 / R, rel=1e-12)
    assert drive.newtons_per_volt()[0] == pytest.approx(1188.0, abs=0.5)
    assert drive.emf_v_s_per_m[0] == pytest.approx(G / (317.0 * 2 * math.pi / 60), rel=1e-12)
    assert drive.armature_kg[0] == pytest.approx(142e-7 * G**2, rel=1e-12)
    # Force at 0.05 m/s: the back-EMF term alone is 0.85 V at the DAC.
    out = [0.0] * 4
    drive.volts([0.0] * 4, [0.05] * 4, out)
    assert out[0] == pytest.approx(0.85, abs=0.01)


def test_pdg_is_pd_plus_gravity_with_the_back_emf_at_the_desired_speed(robot, models) -> None:
    model, drive = models
    kp, kd = 27394.0, 109.75
    c, p = controller(PDGravity, robot, {"kp_n_per_m": [kp] * 4, "kd_n_s_per_m": [kd] * 4})
    pose, q0 = at_home(robot)
    r = q0.copy()
    write(p, q0, np.zeros(4), r, pose)
    c.update()  # first cycle: no error, no reference motion: gravity alone
    expected = drive.volts(model.gravity(pose.tolist()), [0.0] * 4, [0.0] * 4)
    np.testing.assert_allclose(c.output("u").value, expected, rtol=1e-9, atol=1e-12)
    e = np.array([0.0005, -0.0002, 0.0, 0.0003])
    v = np.array([0.001, 0.0, -0.002, 0.0])
    r2 = r + 0.0001  # the reference moves 0.1 mm: v_ref = (3 r2 - 4 r + r) / (2 T)
    write(p, r2 - e, v, r2, pose)
    c.update()
    v_ref = (3 * r2 - 3 * r) / (2 * 0.01)
    force = kp * e + kd * (v_ref - v) + np.array(model.gravity(pose.tolist()))
    expected = drive.volts(force.tolist(), v_ref.tolist(), [0.0] * 4)
    np.testing.assert_allclose(c.output("u").value, expected, rtol=1e-9, atol=1e-12)


def test_ctc_is_the_model_times_the_servo_acceleration(robot, models) -> None:
    model, drive = models
    w, zeta = 20.0, 0.8
    c, p = controller(
        ComputedTorque, robot, {"natural_frequency_rad_s": [w] * 4, "damping_ratio": zeta}
    )
    pose, q0 = at_home(robot)
    e = np.array([0.0004, 0.0, -0.0003, 0.0001])
    v = np.array([0.002, -0.001, 0.0, 0.003])
    write(p, q0 - e, v, q0, pose)
    c.update()  # the first cycle: the reference's history is itself, v_ref = a_ref = 0
    a = w * w * e + 2 * zeta * w * (0.0 - v)
    load = drive.drive_forces(a.tolist(), v.tolist(), [0.0] * 4, 0.005, [0.0] * 4)
    force = np.array(model.joint_forces(pose.tolist(), v.tolist(), a.tolist())) + load
    expected = drive.volts(force.tolist(), v.tolist(), [0.0] * 4)
    np.testing.assert_allclose(c.output("u").value, expected, rtol=1e-9, atol=1e-12)


def test_labc_is_the_two_stage_law(robot, models) -> None:
    """v* = (r_next - k1 e - q) / T, a* = (v* - k2 (v*_prev - v) - v) / T, F = model(a*)."""
    model, drive = models
    T = 0.01
    c, p = controller(LinearAlgebraController, robot, {"k1": 0.75, "k2": 0.5}, period_s=T)
    assert c.gains == (0.75, 0.5)
    pose, q0 = at_home(robot)
    e = np.array([0.001, -0.0005, 0.0, 0.0002])  # r - q
    v = np.zeros(4)
    v_star_prev = None
    for _ in range(2):  # a constant reference: r_next = r
        write(p, q0 - e, v, q0, pose)
        c.update()
        v_star = (q0 - 0.75 * e - (q0 - e)) / T
        previous = v if v_star_prev is None else v_star_prev
        a = (v_star - 0.5 * (previous - v) - v) / T
        load = drive.drive_forces(a.tolist(), v.tolist(), v_star.tolist(), 0.005, [0.0] * 4)
        force = np.array(model.joint_forces(pose.tolist(), v.tolist(), a.tolist())) + load
        expected = np.clip(drive.volts(force.tolist(), v.tolist(), [0.0] * 4), -5.0, 5.0)
        np.testing.assert_allclose(c.output("u").value, expected, rtol=1e-9, atol=1e-12)
        v_star_prev = v_star


def test_labc_gains_keep_the_decay_per_second_at_another_period(robot) -> None:
    c, _ = controller(LinearAlgebraController, robot, {"k1": 0.75, "k2": 0.5}, period_s=0.001)
    k1, k2 = c.gains
    assert k1 == pytest.approx(0.75**0.1, rel=1e-12) and k2 == pytest.approx(0.5**0.1, rel=1e-12)
    assert k1**10 == pytest.approx(0.75, rel=1e-12)


def test_commands_saturate_and_a_non_finite_input_gives_zero_volts(robot) -> None:
    c, p = controller(LinearAlgebraController, robot, {"u_max_v": [1.0] * 4})
    pose, q0 = at_home(robot)
    write(p, q0 - 0.01, np.zeros(4), q0, pose)  # 10 mm: far beyond 1 V
    c.update()
    np.testing.assert_array_equal(np.abs(c.output("u").value), np.ones(4))
    write(p, q0, [0.0, math.nan, 0.0, 0.0], q0, pose)
    c.update()
    np.testing.assert_array_equal(c.output("u").value, np.zeros(4))
    assert c.state is ComponentState.RUNTIME_ERROR
    assert "non-finite" in c.error_reason


def test_an_unreachable_measured_pose_gives_zero_volts(robot) -> None:
    c, p = controller(ComputedTorque, robot, {"natural_frequency_rad_s": [20.0] * 4})
    _, q0 = at_home(robot)
    write(p, q0, np.zeros(4), q0, [0.0, 5.0, 0.0, 0.0])  # 5 m high: no such pose
    c.update()
    np.testing.assert_array_equal(c.output("u").value, np.zeros(4))
    assert c.state is ComponentState.RUNTIME_ERROR
    assert "model failed" in c.error_reason


def test_ilc_learning_rate_is_the_labs() -> None:
    assert ilc_learning_rate(6) == pytest.approx(2 ** (10 / 15) - 1, rel=1e-15)
    assert ilc_learning_rate(1) == pytest.approx(1.0)  # 2^(10/10) - 1
    with pytest.raises(ValueError, match="N >= 1"):
        ilc_learning_rate(0)


def test_ilc_refuses_a_period_that_is_not_whole_control_periods(robot) -> None:
    c = IterativeLearning("ilc", {
        "kp_n_per_m": [1.0] * 4, "kd_n_s_per_m": [1.0] * 4,
        "period_s": 7.855, "start_s": 0.0, "repetitions": 2,
    })  # fmt: skip
    for name in ("q", "v", "q_ref", "pose"):
        feed(c, name)
    assert not c.configure({"clock": Clock(0.01), "robot": robot})
    assert "not a whole number" in c.error_reason


# --------------------------------------------------------------------------- #
# On the twin: the lab's ellipse on the 5P, with a study run's variations
# --------------------------------------------------------------------------- #


@pytest.fixture(scope="module")
def ellipse_runs(tmp_path_factory):
    """Every controller, 8 s of the ellipse at 100 Hz, pair 0 of seed 0 (study.runs)."""
    from rehabpm.study.runs import CONTROLLERS, RunSpec, run_one, run_seed

    out = tmp_path_factory.mktemp("ellipse")
    return {c: run_one(RunSpec(c, 0, run_seed(0, 0), duration_s=8.0), out / c) for c in CONTROLLERS}


def test_every_controller_tracks_the_ellipse_without_a_safety_event(ellipse_runs) -> None:
    for name, entry in ellipse_runs.items():
        assert entry["status"] == "completed", name
        assert entry["safety_events"] == [], name
        # Within 4 mm of the reference everywhere (the PID's worst: 2.9 mm, on limb 4).
        assert max(entry["metrics"]["max_error_m"]) < 4e-3, name


def test_ctc_and_labc_track_better_than_the_pid_on_every_joint(ellipse_runs) -> None:
    pid = np.array(ellipse_runs["pid"]["metrics"]["rmse_m"])
    for name in ("ctc", "labc"):
        rmse = np.array(ellipse_runs[name]["metrics"]["rmse_m"])
        assert np.all(rmse < 0.5 * pid), (name, rmse, pid)


@pytest.mark.parametrize("controller", ["pid", "pdg", "ctc", "labc", "ilc"])
def test_every_controller_runs_at_1_khz(controller, tmp_path) -> None:
    from rehabpm.study.runs import RunSpec, run_one, run_seed

    entry = run_one(RunSpec(controller, 0, run_seed(0, 0), rate_hz=1000.0, duration_s=3.0),
                    tmp_path)  # fmt: skip
    assert entry["status"] == "completed" and entry["safety_events"] == []
    assert max(entry["metrics"]["rmse_m"]) < 1.0e-3
    # At 1 kHz the command has a band above 50 Hz to measure.
    assert all(share is not None and 0.0 <= share < 1.0 for share in entry["metrics"]["hf_share"])


def test_ilc_learns_across_the_ellipses_repetitions(robot) -> None:
    """The second ellipse is tracked better than the first: what was learnt is used."""
    from rehabpm.run import run_deployment
    from rehabpm.study.runs import controller_deployment

    period, start = 7.85, 5.1
    run = run_deployment(controller_deployment(ROBOT, "ilc"), duration_s=start + 2 * period,
                         activity={"period_s": 0.01})  # fmt: skip
    assert not run.summary.safety.events
    t = run.result.trace_time_s
    error = run.result.trace["encoders.q"] - run.result.trace["ik.q_ref"]

    def rms(k: int) -> np.ndarray:
        window = (t >= start + k * period + 0.5) & (t < start + (k + 1) * period)
        return np.sqrt(np.mean(error[window] ** 2, axis=0))

    first, second = rms(0), rms(1)
    # Measured: 0.71 -> 0.39 mm on limbs 1-3, 0.90 -> 0.70 mm on limb 4 (four times the
    # rotor inertia, the same gains: it learns more slowly, 0.57 mm after four ellipses).
    assert np.all(second[:3] < 0.6 * first[:3]), (first, second)
    assert second[3] < 0.85 * first[3], (first, second)
