"""Admittance: exact discretisation, the modes, limits without wind-up, assist-as-needed."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from rehabpm.components import Admittance
from rehabpm.components.admittance import exact_discretisation
from rehabpm.kinematics import inverse_one
from rehabpm.robot import Robot
from rehabpm.rt import Clock, ComponentError, ComponentState, OutputPort, PortSpec
from rehabpm.rt.ports import LatestConnection

T = 1e-3
X0 = [0.0, 0.70, 0.0, 0.0]
WIDE = {
    "offset_min": [-2.0] * 4,
    "offset_max": [2.0] * 4,
    "pose_min": [-5.0] * 4,
    "pose_max": [5.0] * 4,
    "check_reachability": False,
    "max_velocity": [100.0] * 4,
}
"""Bounds that never bind, for the tests of the dynamics alone."""


@pytest.fixture(scope="module")
def robot() -> Robot:
    return Robot.paper()


class Rig:
    """An Admittance with test sources on its inputs."""

    def __init__(self, robot, inputs=("wrench_f", "reference"), **properties) -> None:
        self.c = Admittance("adm", properties)
        self.src = {}
        for name in inputs:
            port = self.c.input(name)
            src = OutputPort(PortSpec(name, port.spec.shape, unit=port.spec.unit), "test")
            port.connection = LatestConnection(src)
            self.src[name] = src
        assert self.c.configure({"robot": robot, "clock": Clock(T)})
        assert self.c.start()

    def step(self, axis_force=(0.0, 0.0, 0.0, 0.0), x0=X0, **others) -> np.ndarray:
        fx, fz, my, mz = axis_force
        self.src["wrench_f"].write([fx, 0.0, fz, 0.0, my, mz])
        self.src["reference"].write(x0)
        for name, value in others.items():
            self.src[name].write(value)
        self.c.update()
        return self.pose

    @property
    def pose(self) -> np.ndarray:
        return self.c.output("pose_ref").value.copy()

    @property
    def velocity(self) -> np.ndarray:
        return self.c.output("velocity").value.copy()

    @property
    def assist(self) -> np.ndarray:
        return self.c.output("assist").value.copy()


def fit_mass_damping(force: np.ndarray, x: np.ndarray) -> tuple[float, float]:
    """Least squares of ``M a + D v = F`` from positions by central differences.

    ``x[n]`` is the pose after the force ``force[n]`` was held over ``[nT, (n+1)T]``:
    the difference at sample n spans ``force[n]`` and ``force[n+1]``; their mean is
    the force at that instant.
    """
    v = (x[2:] - x[:-2]) / (2 * T)
    a = (x[2:] - 2 * x[1:-1] + x[:-2]) / T**2
    f = 0.5 * (force[1:-1] + force[2:])
    (M, D), *_ = np.linalg.lstsq(np.column_stack([a, v]), f, rcond=None)
    return float(M), float(D)


def test_exact_discretisation_is_the_analytic_step_response(robot):
    # Per axis (M, D, K, F): under-damped, over-damped, K = 0 and the lab's yaw.
    M = [10.0, 4.0, 5.0, 1000.0]
    D = [40.0, 100.0, 22.35, 4470.0]
    K = [1000.0, 400.0, 0.0, 0.0]
    F = (50.0, -30.0, 2.0, 10.0)
    rig = Rig(robot, mode="active", mass=M, damping=D, stiffness=K, **WIDE)
    worst = 0.0
    for n in range(1, 3001):
        e = rig.step(F) - X0
        t = n * T
        # Under-damped: zeta = 0.2.
        wn, z = math.sqrt(K[0] / M[0]), D[0] / (2 * math.sqrt(K[0] * M[0]))
        wd = wn * math.sqrt(1 - z * z)
        e0 = (
            F[0]
            / K[0]
            * (
                1
                - math.exp(-z * wn * t)
                * (math.cos(wd * t) + z / math.sqrt(1 - z * z) * math.sin(wd * t))
            )
        )
        v0 = F[0] / K[0] * wn / math.sqrt(1 - z * z) * math.exp(-z * wn * t) * math.sin(wd * t)
        # Over-damped: roots of 4 s^2 + 100 s + 400.
        r1, r2 = np.roots([M[1], D[1], K[1]]).real
        e1 = F[1] / K[1] * (1 + (r2 * math.exp(r1 * t) - r1 * math.exp(r2 * t)) / (r1 - r2))
        # K = 0: x = F/D (t - tau (1 - exp(-t / tau))), tau = M / D.
        e2 = F[2] / D[2] * (t - M[2] / D[2] * (1 - math.exp(-t * D[2] / M[2])))
        e3 = F[3] / D[3] * (t - M[3] / D[3] * (1 - math.exp(-t * D[3] / M[3])))
        v2 = F[2] / D[2] * (1 - math.exp(-t * D[2] / M[2]))
        expected = np.array([e0, e1, e2, e3])
        worst = max(worst, float(np.max(np.abs(e - expected))))
        assert rig.velocity[0] == pytest.approx(v0, abs=1e-9)
        assert rig.velocity[2] == pytest.approx(v2, abs=1e-9)
    assert worst < 1e-9


def test_the_augmented_exponential_handles_k_zero():
    phi, gamma = exact_discretisation(200.0, 894.0, 0.0, T)
    a = 894.0 / 200.0
    decay = math.exp(-a * T)
    np.testing.assert_allclose(phi, [1.0, (1 - decay) / a, 0.0, decay], rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(
        gamma, [(T - (1 - decay) / a) / 894.0, (1 - decay) / 894.0], rtol=1e-9
    )


def test_a_constant_force_with_k_zero_reaches_f_over_d(robot):
    F = (50.0, -30.0, 2.0, 10.0)
    rig = Rig(robot, mode="active", **WIDE)  # the lab's active set
    for _ in range(6000):  # 27 time constants M/D = 0.224 s
        rig.step(F)
    np.testing.assert_allclose(rig.velocity, np.array(F) / [894.0, 894.0, 22.35, 4470.0], rtol=1e-9)


def test_the_damping_fitted_from_the_record_is_the_configured_one(robot):
    rig = Rig(robot, mode="active", **WIDE)
    t = np.arange(6000) * T
    fx = 40 * np.sin(2 * np.pi * 0.5 * t) + 25 * np.sin(2 * np.pi * 1.3 * t + 1.0)
    x = np.array([rig.step((f, 0.0, 0.0, 0.0))[0] for f in fx])
    M, D = fit_mass_damping(fx, x)
    assert D == pytest.approx(894.0, rel=0.01)
    assert M == pytest.approx(200.0, rel=0.02)


def test_resistive_mode_adds_its_damping(robot):
    rig = Rig(robot, mode="resistive", resistive_damping=[894.0, 0.0, 0.0, 0.0], **WIDE)
    t = np.arange(6000) * T
    fx = 40 * np.sin(2 * np.pi * 0.5 * t) + 25 * np.sin(2 * np.pi * 1.3 * t + 1.0)
    x = np.array([rig.step((f, 0.0, 0.0, 0.0))[0] for f in fx])
    _, D = fit_mass_damping(fx, x)
    assert D == pytest.approx(1788.0, rel=0.01)


def test_resistive_force_opposes_the_motion(robot):
    extra = {"resistive_damping": [894.0, 0, 0, 0], "resistive_force": [20.0, 0, 0, 0]}
    rig = Rig(robot, mode="resistive", **extra, **WIDE)
    for _ in range(8000):
        rig.step((50.0, 0.0, 0.0, 0.0))
    # Terminal velocity: D v + F_c tanh(v / v_s) = F, D = 1788, F_c = 20 N, v_s = 0.01 m/s.
    v = brentq(lambda v: 1788.0 * v + 20.0 * math.tanh(v / 0.01) - 50.0, 0.0, 1.0)
    assert rig.velocity[0] == pytest.approx(v, rel=1e-6)
    assert v < 30.0 / 1788.0 * 1.05  # most of the 20 N is felt


def test_pushing_into_the_pose_box_does_not_wind_up(robot):
    rig = Rig(robot, mode="active")  # default bounds: x in [-0.10, 0.12]
    for _ in range(2000):  # 2 s at 150 N: unbounded, x would reach 0.30 m
        rig.step((150.0, 0.0, 0.0, 0.0))
    assert rig.pose[0] == 0.12
    assert rig.velocity[0] == 0.0
    assert rig.c.offset[0] == pytest.approx(0.12, abs=1e-15)
    previous = rig.pose[0]
    for k in range(3):
        x = rig.step((-150.0, 0.0, 0.0, 0.0))[0]
        assert x < previous, f"cycle {k}"
        previous = x
    assert rig.pose[0] < 0.12 - 1e-6


def test_the_offset_bound_holds_without_wind_up(robot):
    rig = Rig(robot, mode="active", offset_max=[0.15, 0.15, 0.05, 0.35])
    for _ in range(2000):
        rig.step((0.0, 0.0, 10.0, 0.0))  # pitch: 10 N m / 22.35 = 0.45 rad/s
    assert rig.pose[2] == 0.05 and rig.velocity[2] == 0.0
    rig.step((0.0, 0.0, -10.0, 0.0))
    assert rig.pose[2] < 0.05


def test_an_unreachable_pose_is_never_output_and_the_way_back_is_immediate(robot):
    # Without the stroke margin and the braking: the IK's own limit reverts the step.
    rig = Rig(robot, mode="active", stroke_margin_m=0.0, joint_deceleration_m_s2=1e6)
    zs = []
    for _ in range(2000):
        pose = rig.step((0.0, -300.0, 0.0, 0.0))
        inverse_one(robot.geometry, *pose)  # raises if not reachable
        zs.append(pose[1])
    assert rig.c.ik_rejections > 0
    assert 0.62 < zs[-1] < 0.64  # 300 N / 894 N s/m for 2 s would be 0.67 m lower
    assert rig.velocity[1] >= 0.0
    previous = zs[-1]
    for k in range(3):
        z = rig.step((0.0, 300.0, 0.0, 0.0))[1]
        assert z > previous, f"cycle {k}"
        previous = z


def test_the_joints_slow_down_before_their_strokes(robot):
    # Pushed down hard: the joints stop 3.5 mm inside their strokes (the safety layer keeps
    # 3 mm), slowing within 0.5 m/s^2, and the IK never has to refuse a step.
    rig = Rig(robot, mode="active")
    qs = []
    for _ in range(2000):
        pose = rig.step((0.0, -300.0, 0.0, 0.0))
        qs.append(inverse_one(robot.geometry, *pose))
    q = np.array(qs)
    assert rig.c.ik_rejections == 0
    # (to a micrometre: the step is scaled as if the IK were linear over one cycle)
    assert np.min(q - robot.geometry.q_min_m) >= 0.0035 - 1e-6
    assert np.min(q[-1] - robot.geometry.q_min_m) < 0.004  # it got there
    qd = np.diff(q, axis=0) / T
    qdd = np.diff(qd, axis=0) / T
    stopping = np.flatnonzero(np.abs(qd).max(axis=1) > 1e-6)[-1]  # the last moving step
    fastest = int(np.argmax(np.abs(qd[:, 3])))
    braking = qdd[fastest : stopping - 1]  # from the top speed to the arrival
    assert braking.shape[0] > 50
    assert np.max(np.abs(braking)) <= 0.5 * 1.05


def test_blocked_directions_stop_only_that_direction(robot):
    rig = Rig(robot, inputs=("wrench_f", "reference", "blocked"), mode="active")
    for _ in range(500):
        rig.step((100.0, -100.0, 0.0, 0.0), blocked=[1.0, -1.0, 0.0, 0.0])
        np.testing.assert_array_equal(rig.pose, X0)
        assert rig.velocity[0] <= 0.0 and rig.velocity[1] >= 0.0
    rig.step((-100.0, 100.0, 0.0, 0.0), blocked=[1.0, -1.0, 0.0, 0.0])
    assert rig.pose[0] < 0.0 and rig.pose[1] > X0[1]
    # Unblocked, the first push moves at once.
    rig2 = Rig(robot, inputs=("wrench_f", "reference", "blocked"), mode="active")
    rig2.step((100.0, 0.0, 0.0, 0.0), blocked=[0.0, 0.0, 0.0, 0.0])
    assert rig2.pose[0] > 0.0


def test_a_direction_blocked_while_moving_brakes_within_the_deceleration(robot):
    # The patient's range of motion blocks +x while the pose moves that way: it slows to
    # rest at limit_deceleration (0.5 m/s^2), not in one cycle (the safety layer's
    # reference acceleration check would stop the run).
    rig = Rig(robot, inputs=("wrench_f", "reference", "blocked"), mode="active")
    for _ in range(300):
        rig.step((40.0, 0.0, 0.0, 0.0), blocked=[0.0, 0.0, 0.0, 0.0])
    v0 = rig.velocity[0]
    assert v0 > 0.02
    xs = [rig.pose[0]]
    for _ in range(400):
        xs.append(rig.step((40.0, 0.0, 0.0, 0.0), blocked=[1.0, 0.0, 0.0, 0.0])[0])
    v = np.diff(xs) / T
    assert np.all(np.diff(v) / T >= -0.5 * (1.0 + 1e-9))
    assert v[-1] == 0.0 and rig.velocity[0] == 0.0
    # It stopped within v0^2 / (2 a) (and a cycle) of where the block began.
    assert xs[-1] - xs[0] <= v0**2 / (2 * 0.5) + v0 * T


@pytest.mark.parametrize("mode", ["passive", "isometric"])
def test_position_modes_output_the_reference_exactly(robot, mode):
    rig = Rig(robot, mode=mode)
    for n in range(1000):
        x0 = [0.03 * math.sin(n * T), 0.70 + 0.02 * math.sin(2 * n * T), 0.1 * n * T, 0.0]
        pose = rig.step((80.0, -50.0, 3.0, 5.0), x0=x0)
        np.testing.assert_array_equal(pose, x0)
    assert not rig.velocity.any() and not rig.assist.any()


def test_force_ref_is_subtracted(robot):
    rig = Rig(robot, inputs=("wrench_f", "reference", "force_ref"), mode="active")
    for _ in range(100):
        rig.step((30.0, -20.0, 1.0, 2.0), force_ref=[30.0, -20.0, 1.0, 2.0])
    np.testing.assert_array_equal(rig.pose, X0)
    rig2 = Rig(robot, mode="active", force_ref=[10.0, 0.0, 0.0, 0.0])
    rig2.step((10.0, 0.0, 0.0, 0.0))
    np.testing.assert_array_equal(rig2.pose, X0)


def circle(t: float) -> list[float]:
    """A sagittal reference: 5 cm in x, 4 cm in z, 0.1 Hz."""
    w = 2 * math.pi * 0.1
    return [0.05 * math.sin(w * t), 0.70 + 0.04 * (1 - math.cos(w * t)), 0.0, 0.0]


def test_assistance_brings_a_passive_patient_along_the_reference(robot):
    rig = Rig(robot, mode="active_assisted")
    error = []
    for n in range(15000):
        x0 = circle(n * T)
        pose = rig.step(x0=x0)  # the patient does not push
        error.append(math.hypot(pose[0] - x0[0], pose[1] - x0[1]))
    error = np.array(error)
    assert error[5000:].max() < 0.02  # within 2 cm after 5 s (measured 1.9 cm)
    assert np.abs(rig.assist[:2]).max() > 10.0  # the assistance does the work
    # Without assistance the pose stays where it started: 8 cm away at t = 5 s.
    still = Rig(robot, mode="active_assisted", assist_gain=[0.0] * 4)
    far = max(
        math.hypot(*(still.step(x0=circle(n * T))[:2] - np.array(circle(n * T)[:2])))
        for n in range(5000)
    )
    assert far > 0.079


def test_assistance_fades_by_the_forgetting_factor_once_the_patient_does_the_work(robot):
    # The patient's force puts the pose on the reference in one cycle (a jump the speed
    # limits would refuse): speed and braking limits are lifted for this test of forgetting.
    rig = Rig(
        robot, mode="active_assisted", max_velocity=[100.0] * 4, limit_deceleration=[1e6] * 4,
        joint_deceleration_m_s2=1e6,
    )  # fmt: skip
    p = rig.c.properties
    for n in range(10000):
        rig.step(x0=circle(n * T))
    f = math.exp(-T / p.assist_forgetting_s)
    gT = np.array(p.assist_gain) * T
    phi = [exact_discretisation(p.mass[k], p.damping[k], 0.0, T) for k in range(4)]
    assists = []
    for n in range(10000, 12001):
        # The patient supplies all the force that puts the pose on the next reference.
        x, v, x0, x0_next = rig.pose, rig.velocity, np.array(circle(n * T)), circle((n + 1) * T)
        assist_now = f * rig.assist + gT * (x0 - x)
        u = [
            (x0_next[k] - phi[k][0][0] * x[k] - phi[k][0][1] * v[k]) / phi[k][1][0]
            for k in range(4)
        ]
        patient = np.array(u) - assist_now
        rig.step(tuple(patient), x0=circle(n * T))
        assists.append(rig.assist[0])
        np.testing.assert_allclose(rig.pose, x0_next, atol=1e-12)
    assists = np.array(assists)
    assert abs(assists[0]) > 10.0
    # From then on no deficit: the assistance falls by f = exp(-T / 1 s) per cycle.
    np.testing.assert_allclose(assists[1:], assists[0] * f ** np.arange(1, 2001), rtol=1e-6)
    assert assists[-1] == pytest.approx(assists[0] * math.exp(-2.0), rel=1e-6)


def test_assistance_is_bounded(robot):
    rig = Rig(robot, mode="active_assisted", assist_max=[5.0, 5.0, 1.0, 1.0])
    for n in range(3000):
        rig.step(x0=circle(n * T))
        assert np.all(np.abs(rig.assist) <= [5.0, 5.0, 1.0, 1.0])
    assert rig.assist[0] == 5.0


def test_direction_gating_withdraws_assistance_from_a_patient_pushing_back(robot):
    rig = Rig(robot, mode="active_assisted", assist_direction_gating=True)
    # Cycle 0 has no reference velocity yet; from cycle 1 alpha falls 0.001 per cycle.
    for n in range(1001):  # the reference moves +x; the patient pushes -x
        rig.step((-30.0, 0.0, 0.0, 0.0), x0=[0.02 * n * T, 0.70, 0.0, 0.0])
        if n == 500:
            assert rig.c.alpha == pytest.approx(0.5, abs=1e-9)  # 1 /s from 1
    assert rig.c.alpha == 0.0
    assert not rig.assist.any()
    # Along the intended direction (within 45 degrees) alpha climbs back at 1 /s.
    for n in range(1001, 1301):
        rig.step((30.0, 25.0, 0.0, 0.0), x0=[0.02 * n * T, 0.70, 0.0, 0.0])
    assert rig.c.alpha == pytest.approx(0.3, abs=1e-9)


def test_a_non_finite_input_holds_the_pose(robot):
    rig = Rig(robot, mode="active")
    rig.step((10.0, 0.0, 0.0, 0.0))
    held = rig.pose
    rig.step((math.nan, 0.0, 0.0, 0.0))
    assert rig.c.state is ComponentState.RUNTIME_ERROR
    assert "non-finite" in rig.c.error_reason
    np.testing.assert_array_equal(rig.pose, held)


@pytest.mark.parametrize(
    ("properties", "key"),
    [
        ({"mass": [-1.0, 200.0, 5.0, 1000.0]}, "mass"),
        ({"damping": [894.0, math.nan, 22.35, 4470.0]}, "damping"),
        ({"stiffness": [0.0, 0.0, -5.0, 0.0]}, "stiffness"),
        ({"mode": "sideways"}, "mode"),
        ({"offset_min": [0.01, -0.15, -0.35, -0.35]}, "offset_min"),
        ({"pose_min": [0.2, 0.6, -0.25, -0.12]}, "pose_min"),
        ({"assist_forgetting_s": 0.0}, "assist_forgetting_s"),
        ({"unknown_key": 1.0}, "unknown_key"),
    ],
)
def test_bad_properties_are_refused_naming_the_key(properties, key):
    with pytest.raises(ComponentError, match=key):
        Admittance("adm", properties)


def test_an_unstable_assistance_or_resistance_is_refused_at_configure(robot):
    c = Admittance("adm", {"mode": "active_assisted", "assist_gain": [9000.0, 0, 0, 0]})
    with pytest.raises(ComponentError, match=r"assist_gain\[0\]"):
        c.configure({"robot": robot, "clock": Clock(T)})
    # The default gain is stable, and so is 1.5 times it (the margin is 1.8).
    c = Admittance("adm", {"mode": "active_assisted", "assist_gain": [4023.0, 0, 0, 0]})
    assert c.configure({"robot": robot, "clock": Clock(T)})
    c = Admittance("adm", {"mode": "resistive", "resistive_force": [0, 0, 400.0, 0]})
    with pytest.raises(ComponentError, match=r"resistive_force\[2\]"):
        c.configure({"robot": robot, "clock": Clock(T)})


def test_compliant_input_latches_and_yields_from_the_present_pose(robot):
    rig = Rig(robot, inputs=("wrench_f", "reference", "compliant"), mode="passive")
    x0 = [0.02, 0.72, 0.05, 0.0]
    rig.step(x0=x0, compliant=[0.0])
    np.testing.assert_array_equal(rig.pose, x0)
    rig.step((50.0, 0.0, 0.0, 0.0), x0=x0, compliant=[1.0])
    assert rig.c.compliant and rig.pose[0] > x0[0]
    # Latched: the input back at 0 and the reference moving change nothing; K = 0, D = 894.
    for _ in range(1499):
        rig.step((50.0, 0.0, 0.0, 0.0), x0=[0.0, 0.70, 0.0, 0.0], compliant=[0.0])
    assert rig.c.compliant
    v = 50.0 / 894.0 * (1.0 - math.exp(-1.5 * 894.0 / 200.0))  # from rest, 1.5 s
    assert rig.velocity[0] == pytest.approx(v, rel=1e-9)
    np.testing.assert_array_equal(rig.pose[1:], x0[1:])


def test_the_pose_stops_at_a_bound_within_the_deceleration(robot):
    # Pushed at 60 N towards x's bound 0.02 m away: the speed is capped (0.08 m/s) and
    # falls as sqrt(2 a d) near the bound, so the pose's acceleration stays within a.
    a = 0.5
    rig = Rig(robot, mode="active", pose_min=[-0.1, 0.6, -0.25, -0.12],
              pose_max=[X0[0] + 0.02, 0.85, 0.25, 0.12], check_reachability=False)  # fmt: skip
    xs = [rig.step((60.0, 0.0, 0.0, 0.0))[0] for _ in range(3000)]
    v = np.diff(xs) / T
    acc = np.diff(v) / T
    assert v.max() <= 0.08 + 1e-12
    assert xs[-1] == pytest.approx(X0[0] + 0.02, abs=1e-6)
    # Braking: from 0.08 m/s to 0 within the deceleration (one cycle's discretisation aside).
    arrival = int(np.flatnonzero(v > 0.0)[-1])  # the last step: the room's remainder
    assert np.min(acc[: arrival - 1]) >= -a * (1.0 + 1e-9)
    # The arrival takes what is left of the room (less than one step of the profile).
    assert np.min(acc) >= -1.1 * a


def test_the_law_holds_exactly_until_the_braking_distance_of_a_bound(robot):
    # 50 N towards x's bound 60 mm away, below the speed limit (50 / 894 = 0.056 m/s): the
    # bounded admittance follows the unbounded one sample for sample until the pose is
    # within braking_distance of the bound, and brakes only inside it.
    from rehabpm.components.admittance import braking_distance

    bound = X0[0] + 0.06
    box = {"pose_min": [-0.1, 0.6, -0.25, -0.12], "pose_max": [bound, 0.85, 0.25, 0.12]}
    bounded = Rig(robot, mode="active", check_reachability=False, **box)
    free = Rig(robot, mode="active", **WIDE)
    distance = braking_distance(0.08, 0.5, T)
    assert distance == pytest.approx(0.08**2 / (2 * 0.5) + 0.04 * T)
    xs, refs = [], []
    for _ in range(3000):
        xs.append(bounded.step((50.0, 0.0, 0.0, 0.0))[0])
        refs.append(free.step((50.0, 0.0, 0.0, 0.0))[0])
    xs, refs = np.array(xs), np.array(refs)
    outside = bound - xs > distance
    assert outside.sum() > 1000  # most of the push is in the free zone
    np.testing.assert_array_equal(xs[outside], refs[outside])
    # Braking begins inside the zone (at this speed v^2 / (2 a) = 3.1 mm from the bound).
    first = int(np.flatnonzero(xs != refs)[0])
    assert 0.0 < bound - xs[first - 1] <= distance
    assert xs[-1] == pytest.approx(bound, abs=1e-6)


def test_an_axis_whose_bounds_are_equal_is_held(robot):
    # pose_min == pose_max: the exercise prescribes that axis (the footplate's pitch).
    rig = Rig(robot, mode="active", pose_min=[-0.1, 0.6, 0.05, -0.12],
              pose_max=[0.12, 0.85, 0.05, 0.12], check_reachability=False)  # fmt: skip
    x0 = [0.0, 0.70, 0.05, 0.0]
    poses = np.array([rig.step((20.0, 0.0, 3.0, 0.0), x0=x0) for _ in range(500)])
    np.testing.assert_array_equal(poses[:, 2], 0.05)
    assert rig.velocity[2] == 0.0
    assert poses[-1, 0] > x0[0] + 0.005  # x still moves
    with pytest.raises(ComponentError, match=r"pose_min\[2\].*not be above"):
        Admittance("adm", {"pose_min": [-0.1, 0.6, 0.06, -0.12],
                           "pose_max": [0.12, 0.85, 0.05, 0.12]})  # fmt: skip
