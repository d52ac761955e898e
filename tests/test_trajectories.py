"""The paper's movements: continuity, the paper's path, checks against limits and singularities."""

from __future__ import annotations

import numpy as np
import pytest

from rehabpm.geometry import Geometry
from rehabpm.trajectories import (
    PaperMovement1,
    PaperMovement2,
    TrajectoryError,
    check_trajectory,
    paper_movement_1,
    paper_movement_2,
    smoothstep,
)

DT = 1e-3


@pytest.fixture(scope="module")
def paper() -> Geometry:
    return Geometry.paper()


def sampled(movement) -> np.ndarray:
    t = np.arange(0.0, movement.duration_s + DT / 2, DT)
    return np.array([movement.pose(float(x)) for x in t])


def derivatives(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    v = np.diff(poses, axis=0) / DT
    a = np.diff(v, axis=0) / DT
    return v, a, np.diff(a, axis=0)


@pytest.mark.parametrize("movement", [PaperMovement1(), PaperMovement2()], ids=["1", "2"])
def test_movements_are_continuous_up_to_acceleration(movement):
    poses = sampled(movement)
    v, a, da = derivatives(poses)
    # Starts at rest at home, no kick: velocity and acceleration start at 0.
    np.testing.assert_allclose(poses[0], [0.0, 0.635, 0.0, 0.0], atol=1e-15)
    assert np.max(np.abs(v[0])) < 1e-6 and np.max(np.abs(a[0])) < 1e-3
    # C2: the acceleration changes by little per millisecond everywhere
    # (a step would show as a jump of order the peak acceleration).
    peak = np.max(np.abs(a), axis=0)
    jumps = np.max(np.abs(da), axis=0)
    for i in np.flatnonzero(peak > 0):
        assert jumps[i] < 0.01 * peak[i], (
            f"coordinate {i}: jump {jumps[i]:.2e} vs peak {peak[i]:.2e}"
        )
    # Ends at rest.
    assert np.max(np.abs(v[-1])) < 1e-6 and np.max(np.abs(a[-1])) < 1e-3


def test_movement_1_moves_z_and_yaw_only(paper):
    m = paper_movement_1(paper)
    poses = sampled(m)
    np.testing.assert_array_equal(poses[:, 0], 0.0)
    np.testing.assert_array_equal(poses[:, 2], 0.0)
    lo, hi = m.steady_interval_s
    steady = poses[int(lo / DT) : int(hi / DT)]
    assert steady[:, 1].max() == pytest.approx(m.z_center_m + m.z_amplitude_m, abs=1e-6)
    assert steady[:, 1].min() == pytest.approx(m.z_center_m - m.z_amplitude_m, abs=1e-6)
    assert np.abs(steady[:, 3]).max() == pytest.approx(m.yaw_amplitude_rad, abs=1e-6)
    assert m.duration_s == pytest.approx(2 * m.ramp_s + m.cycles / m.frequency_hz)


def test_movement_2_follows_the_papers_path(paper):
    m = paper_movement_2(paper)
    np.testing.assert_allclose(m.pose(0.0)[:2], (0.0, 0.635))
    np.testing.assert_allclose(m.pose(m.line_1_s)[:2], (0.05, 0.69), atol=1e-15)
    np.testing.assert_allclose(m.pose(m.ellipse_start_s)[:2], (0.05, 0.75), atol=1e-15)
    # First segment: on the straight line from (0, 0.635) to (0.05, 0.69).
    for t in np.linspace(0.1, m.line_1_s - 0.1, 7):
        x, z = m.pose(float(t))[:2]
        assert (z - 0.635) * 0.05 == pytest.approx(x * 0.055, abs=1e-15)
    # Second: x stays 0.05 while z goes 0.69 -> 0.75.
    for t in np.linspace(m.line_1_s, m.ellipse_start_s, 7):
        assert m.pose(float(t))[0] == pytest.approx(0.05, abs=1e-15)
    # Then the ellipse: every point on it, whole turns, ending at the top point.
    ax, az = m.ellipse_axes_m
    cx, cz = 0.05, 0.75 - az
    for t in np.linspace(m.ellipse_start_s, m.duration_s, 50):
        x, z = m.pose(float(t))[:2]
        assert ((x - cx) / ax) ** 2 + ((z - cz) / az) ** 2 == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(m.pose(m.duration_s)[:2], (0.05, 0.75), atol=1e-12)
    poses = sampled(m)
    np.testing.assert_array_equal(poses[:, 2:], 0.0)
    assert poses[:, 0].max() == pytest.approx(cx + ax, abs=1e-6)
    ellipse = poses[int(m.ellipse_start_s / DT) :]
    assert ellipse[:, 1].min() == pytest.approx(cz - az, abs=1e-6)


def test_checks_report_their_margins(paper):
    check = check_trajectory(PaperMovement1(), paper, duration_s=PaperMovement1().duration_s)
    assert check.samples == 1601
    assert 0.5 < check.min_det_ratio < 1.0 and check.max_condition < 300
    assert check.q_min_margin_m > 0.01


@pytest.mark.parametrize(
    ("factory", "parameters", "message"),
    [
        (
            paper_movement_1,
            {"z_amplitude_m": 0.05},
            "leaves the limits.*q13 = .* outside its stroke",
        ),
        (paper_movement_1, {"z_center_m": 0.95}, "leaves the limits"),
        (paper_movement_1, {"yaw_amplitude_rad": 0.12}, "too close to a singularity.*det J"),
        (paper_movement_2, {"ellipse_axes_m": (0.03, 0.2)}, "leaves the limits"),
        (paper_movement_1, {"frequency_hz": 0.0}, "frequency_hz: expected > 0"),
        (paper_movement_1, {"cycles": 0}, "cycles: expected an integer >= 1"),
        (paper_movement_2, {"direction": 2}, "direction: expected"),
        (paper_movement_2, {"corner_1_m": (0.0, float("nan"))}, "corner_1_m: expected 2 finite"),
    ],
)
def test_trajectories_outside_the_limits_are_refused(paper, factory, parameters, message):
    with pytest.raises((TrajectoryError, ValueError), match=message):
        factory(paper, **parameters)


def test_smoothstep_is_c2_at_its_ends():
    h = 1e-4
    for u in (0.0, 1.0):
        first = (smoothstep(u + h) - smoothstep(u - h)) / (2 * h)
        second = (smoothstep(u + h) - 2 * smoothstep(u) + smoothstep(u - h)) / h**2
        assert abs(first) < 1e-7 and abs(second) < 1e-2
    assert smoothstep(0.5) == pytest.approx(0.5)
