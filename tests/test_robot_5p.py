"""The UPV lab's "5P" robot, configuration 1 (robots/upv_5p_config1.toml).

Checked against the facts of shared/data/upv-lab-labc/README.md (the lab's
controller study: Scaglia, Valles, Diaz-Rodriguez, Pulloquinga, Zamora-Ortiz,
Valera 2025; data CC BY 4.0, Lab-Robotica-UPV).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from rehabpm.geometry import Geometry
from rehabpm.kinematics import forward, inverse
from rehabpm.kinematics.jacobian import singularity_indices
from rehabpm.paths import ROBOTS, TRAJECTORIES
from rehabpm.robot import Robot
from rehabpm.trajectories import CommandLimits, TrajectoryError, check_trajectory
from rehabpm.twin import Twin
from tests_paths import REPO

LABC = REPO.parent / "shared" / "data" / "upv-lab-labc"
NAME = "upv_5p_config1"


@pytest.fixture(scope="module")
def robot() -> Robot:
    return Robot.load(NAME)


@pytest.fixture(scope="module")
def ellipse() -> np.ndarray:
    """The lab's ellipse reference, rows ``(x, z, pitch, yaw)`` at 100 Hz."""
    path = LABC / "ref_cart.txt"
    if not path.is_file():
        pytest.skip(f"the lab's ellipse reference not found at {path} (shared/data/upv-lab-labc)")
    return np.loadtxt(path)


class Rows:
    """A reference file as a trajectory: its rows at ``period_s``, linear in between."""

    def __init__(self, rows: np.ndarray, period_s: float = 0.01) -> None:
        self.rows, self.period_s = rows, period_s
        self.duration_s = (len(rows) - 1) * period_s

    def pose(self, t_s: float) -> np.ndarray:
        u = min(max(t_s / self.period_s, 0.0), len(self.rows) - 1.0)
        k = min(int(u), len(self.rows) - 2)
        a = u - k
        return (1.0 - a) * self.rows[k] + a * self.rows[k + 1]


def test_geometry_is_the_labs_vector(robot) -> None:
    g = robot.geometry
    assert Geometry.upv_5p_config1().name == NAME
    assert g.x4_m == 0.15
    np.testing.assert_allclose(np.linalg.norm(g.p_f_A0, axis=1), [0.5, 0.45, 0.45], atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(g.p_m_a, axis=1), 0.3, atol=1e-15)
    base = np.degrees(np.arctan2(g.p_f_A0[:, 1], g.p_f_A0[:, 0]))
    platform = np.degrees(np.arctan2(g.p_m_a[:, 1], g.p_m_a[:, 0]))
    # 1.221730 rad and 0.174533 rad, limb 2 at +y and limb 3 at -y.
    np.testing.assert_allclose(base, [180.0, 70.0, -70.0], atol=1e-4)
    np.testing.assert_allclose(platform, [180.0, 10.0, -10.0], atol=1e-4)
    np.testing.assert_array_equal(g.q_min_m, [0.791, 0.787, 0.789, 0.717])
    np.testing.assert_array_equal(g.q_max_m, [1.151, 1.147, 1.149, 1.077])


def test_ellipse_needs_the_strokes_and_conditioning_the_readme_states(robot, ellipse) -> None:
    g = robot.geometry
    result = inverse(g, ellipse)
    assert result.ok.all()
    # README: q between 0.952 and 1.101 m (the UPS limbs; the central limb
    # measures 0.926-1.072 m) and cond J 11.7-13.8 along the ellipse.
    ups = result.q[:, :3]
    assert ups.min() == pytest.approx(0.952, abs=5e-4)
    assert ups.max() == pytest.approx(1.101, abs=5e-4)
    assert result.q[:, 3].min() == pytest.approx(0.926, abs=5e-4)
    assert result.q[:, 3].max() == pytest.approx(1.072, abs=5e-4)
    det, cond = singularity_indices(g, ellipse)
    assert cond.min() == pytest.approx(11.7, abs=0.05)
    assert cond.max() == pytest.approx(13.8, abs=0.05)
    det_home, _ = singularity_indices(g, g.home_pose)
    assert np.all(np.sign(det) == np.sign(det_home))


def test_ellipse_round_trips_through_inverse_and_forward(robot, ellipse) -> None:
    g = robot.geometry
    q = inverse(g, ellipse).q
    back = forward(g, q)
    assert back.converged.all()
    np.testing.assert_allclose(back.pose, ellipse, atol=1e-9, rtol=0)


def test_ellipse_check_refuses_only_the_velocity_step_at_5_s(robot, ellipse) -> None:
    """The published reference starts its ellipse with x already moving (0.08 m/s).

    At the file's 100 Hz the step is a 1.55 m/s^2 joint acceleration at t = 4.99 s,
    beyond the check's 1 m/s^2; every other criterion passes.
    """
    trajectory = Rows(ellipse)
    with pytest.raises(TrajectoryError, match=r"at t = 4\.990 s: joint acceleration 1\.55"):
        check_trajectory(trajectory, robot.geometry, duration_s=trajectory.duration_s)
    # Without the acceleration criterion (only the velocity step trips it):
    # every sample in limits, in the home working mode, far from singularities.
    limits = CommandLimits(max_joint_acceleration_m_s2=float("inf"))
    check = check_trajectory(
        trajectory, robot.geometry, duration_s=trajectory.duration_s, limits=limits
    )
    assert check.samples == len(ellipse)
    assert check.max_condition == pytest.approx(13.76, abs=0.01)
    assert check.min_det_ratio == pytest.approx(0.768, abs=0.001)  # of det J at home
    assert check.q_min_margin_m == pytest.approx(0.0050, abs=1e-4)
    # Away from row 500 the joint accelerations are below 0.07 m/s^2.
    q = inverse(robot.geometry, ellipse).q
    accel = np.abs(np.diff(q, 2, axis=0)) / 0.01**2
    peak = np.max(accel, axis=1)
    assert np.flatnonzero(peak > 1.0).tolist() == [499]
    assert np.max(np.delete(peak, 499)) < 0.07


def test_bodies_are_the_identified_ones(robot) -> None:
    i = robot.inertia
    for body in i.ups_body:
        assert body.mass_kg == 4.1050
        assert body.com_m == (-0.0364, -0.0350, 0.1918)
        assert body.inertia_kg_m2 == (0.0882, 0.0890, 0.0105)
    assert (i.ups_rod.mass_kg, i.ups_rod.com_m) == (1.2620, (0.0, 0.0, -0.1785))
    assert i.ups_rod.inertia_kg_m2 == (0.0444, 0.0444, 0.0001)
    assert (i.rpu_body.mass_kg, i.rpu_body.com_m) == (5.5890, (0.0006, 0.0110, 0.2575))
    assert i.rpu_body.inertia_kg_m2 == (0.1889, 0.1856, 0.0067)
    # The rod along z here (along y in the source); its axial 0.0000 set to 1e-5.
    assert (i.rpu_rod.mass_kg, i.rpu_rod.com_m) == (1.8450, (0.0, 0.0, -0.1922))
    assert i.rpu_rod.inertia_kg_m2 == (0.0070, 0.0070, 1e-5)
    assert (i.platform.mass_kg, i.platform.com_m) == (8.5558, (0.0494, -0.0003, 0.0380))
    assert i.platform.inertia_kg_m2 == (0.0925, 0.3504, 0.4393)


def test_encoder_gearing_is_3_13_on_every_limb(robot) -> None:
    paper = Robot.load("paper")
    m_per_count = robot.drives.screw_lead_m / robot.drives.gear_ratio / robot.cards.counts_per_turn
    np.testing.assert_allclose(m_per_count, np.array([2e-5, 2e-5, 2e-5, 1e-5]) * 3 / 13, rtol=1e-15)
    # Inherited from paper.toml (their arrays compare by their text).
    assert robot.amplifier == paper.amplifier
    assert repr(robot.cards) == repr(paper.cards)
    assert repr(robot.force_sensor) == repr(paper.force_sensor)
    assert robot.drives.motor == paper.drives.motor


def test_twin_holds_at_home_with_brakes_on(robot) -> None:
    twin = Twin(robot)
    twin.reset(robot.geometry.home_pose)
    before = twin.encoder.read().astype(np.int64)
    twin.advance(1.0)
    s = twin.state()
    assert s.brakes_locked.all()
    drift = (twin.encoder.read().astype(np.int64) - before + 2**31) % 2**32 - 2**31
    assert np.max(np.abs(drift)) <= 1, f"drift {drift} counts"
    np.testing.assert_allclose(s.pose, robot.geometry.home_pose, atol=1e-4, rtol=0)
    assert s.closure_error_m <= 1e-6


def test_commands_accept_it(robot, tmp_path) -> None:
    from typer.testing import CliRunner

    from rehabpm.cli import app

    runner = CliRunner()
    g = robot.geometry
    result = runner.invoke(app, ["ik", *map(str, g.home_pose), "--robot", NAME, "--json"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert out["robot"] == NAME
    q = np.array([out["q"][n] for n in ("q13", "q23", "q33", "q42")])
    np.testing.assert_allclose(q, inverse(g, g.home_pose), atol=1e-15, rtol=0)
    urdf = tmp_path / "5p.urdf"
    result = runner.invoke(app, ["urdf", "--out", str(urdf), "--robot", NAME])
    assert result.exit_code == 0, result.output
    # The committed robots/upv_5p_config1.urdf is this command's output.
    assert urdf.read_text() == (ROBOTS / f"{NAME}.urdf").read_text()


def test_bundled_ellipse_is_the_published_file() -> None:
    bundled = TRAJECTORIES / "upv_labc_ref_cart.txt"
    published = LABC / "ref_cart.txt"
    if not published.is_file():
        pytest.skip(f"the lab's ellipse reference not found at {published}")
    assert bundled.read_bytes() == published.read_bytes()


def test_ellipse_as_rows_trajectory_passes_the_check_close_to_the_file(robot, ellipse) -> None:
    """The smoothed, splined rows pass the check and stay within 1.3 mm of the file."""
    from rehabpm.kinematics import inverse as ik
    from rehabpm.trajectories import rows_trajectory

    trajectory = rows_trajectory(robot.geometry, "upv_labc_ref_cart")
    assert trajectory.hold == 10
    assert trajectory.duration_s == pytest.approx(52.3)
    # It starts (and ends) at rest at the file's first row, the robot's home pose.
    np.testing.assert_allclose(trajectory.pose(0.0), ellipse[0], atol=1e-12)
    np.testing.assert_allclose(trajectory.pose(trajectory.duration_s), ellipse[-1], atol=1e-12)
    np.testing.assert_allclose(robot.geometry.home_pose, ellipse[0], atol=0)
    times = (np.arange(len(ellipse)) + trajectory.hold) * 0.01
    poses = np.array([trajectory.pose(t) for t in times])
    deviation = np.abs(poses - ellipse)
    assert deviation[:, 0].max() == pytest.approx(1.30e-3, abs=0.05e-3)  # at the step
    assert deviation[600:5100].max() < 6e-5  # elsewhere
    # Joint accelerations at 1 kHz below a fifth of the check's limit.
    t = np.arange(0.0, trajectory.duration_s, 1e-3)
    q = ik(robot.geometry, np.array([trajectory.pose(x) for x in t])).q
    assert np.abs(np.diff(q, 2, axis=0)).max() / 1e-6 < 0.2


def test_rows_refuse_bad_files(tmp_path) -> None:
    from rehabpm.trajectories import load_rows

    with pytest.raises(FileNotFoundError, match="no file"):
        load_rows(tmp_path / "missing.txt")
    (tmp_path / "three.txt").write_text("0 0.9 0\n0 0.9 0\n")
    with pytest.raises(ValueError, match=r"three\.txt: expected at least 2 rows of 4 numbers"):
        load_rows(tmp_path / "three.txt")
    (tmp_path / "nan.txt").write_text("0 0.9 0 0\n0 nan 0 0\n")
    with pytest.raises(ValueError, match="non-finite value in row 2"):
        load_rows(tmp_path / "nan.txt")
