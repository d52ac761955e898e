"""Workspace figure: locating sign changes, and the singular surfaces it reports."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import rehabpm
from rehabpm.geometry import Geometry
from rehabpm.kinematics import singularity_indices
from rehabpm.reports.workspace_plot import (
    LINE_SAMPLES,
    SLICE_Z_M,
    WorkspaceSummary,
    locate_sign_changes,
    plot_workspace,
)

# --------------------------------------------------------------------------- #
# locate_sign_changes
# --------------------------------------------------------------------------- #


def test_roots_of_sine() -> None:
    v = np.linspace(0.1, 10.0, 2001)
    roots = locate_sign_changes(v, np.sin(v))
    np.testing.assert_allclose(roots, [math.pi, 2 * math.pi, 3 * math.pi], atol=1e-6, rtol=0)


def test_roots_with_curvature() -> None:
    # f'' != 0 at the roots: linear interpolation is off by about h^2 f'' / (8 f').
    v = np.linspace(-3.0, 3.0, 2000)
    roots = locate_sign_changes(v, v**2 - 2.0)
    np.testing.assert_allclose(roots, [-math.sqrt(2.0), math.sqrt(2.0)], atol=1e-6, rtol=0)


def test_descending_positions() -> None:
    v = np.linspace(10.0, 0.1, 2001)
    roots = locate_sign_changes(v, np.sin(v))
    np.testing.assert_allclose(roots, [3 * math.pi, 2 * math.pi, math.pi], atol=1e-6, rtol=0)


@given(
    root=st.floats(-0.9, 0.9),
    slope=st.floats(0.01, 100.0) | st.floats(-100.0, -0.01),
)
def test_linear_function_exact(root: float, slope: float) -> None:
    v = np.linspace(-1.0, 1.0, 101)
    d = slope * (v - root)
    roots = locate_sign_changes(v, d)
    assert len(roots) == 1
    assert roots[0] == pytest.approx(root, abs=1e-12)


def test_exact_zero_sample_counts_once() -> None:
    v = np.linspace(-1.0, 1.0, 201)  # v[100] == 0 exactly
    d = v.copy()
    assert d[100] == 0.0
    assert locate_sign_changes(v, d) == [0.0]


def test_run_of_zeros_gives_its_middle() -> None:
    assert locate_sign_changes([0.0, 1.0, 2.0, 3.0, 4.0], [-2.0, 0.0, 0.0, 0.0, 1.0]) == [2.0]


def test_touching_zero_is_not_a_crossing() -> None:
    v = np.linspace(-1.0, 1.0, 201)
    assert locate_sign_changes(v, v**2) == []
    assert locate_sign_changes([0.0, 1.0, 2.0], [0.0, 1.0, -1.0]) == [1.5]  # zero at the end


def test_non_finite_samples_break_the_line() -> None:
    assert locate_sign_changes([0.0, 1.0, 2.0], [-1.0, np.nan, 1.0]) == []
    assert locate_sign_changes([0.0, 1.0, 2.0, 3.0], [-1.0, 1.0, np.inf, -1.0]) == [0.5]


def test_shapes_are_checked() -> None:
    with pytest.raises(ValueError, match="1-D"):
        locate_sign_changes([0.0, 1.0], [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="1-D"):
        locate_sign_changes(np.zeros((2, 2)), np.zeros((2, 2)))


# --------------------------------------------------------------------------- #
# plot_workspace
# --------------------------------------------------------------------------- #


@pytest.fixture(scope="module")
def paper_summary(tmp_path_factory: pytest.TempPathFactory) -> WorkspaceSummary:
    return plot_workspace(
        Geometry.paper(), tmp_path_factory.mktemp("ws") / "paper.png", resolution=41
    )


def test_png_written(paper_summary: WorkspaceSummary) -> None:
    data = Path(paper_summary.path).read_bytes()
    assert data.startswith(b"\x89PNG\r\n\x1a\n")
    assert paper_summary.robot == "paper"
    assert paper_summary.home_pose == (0.0, 0.635, 0.0, 0.0)


def test_paper_crossings_match_mechanism(paper_summary: WorkspaceSummary) -> None:
    # MECHANISM.md, "Singularities".
    yaw = np.array(paper_summary.yaw_crossings_rad)
    pitch = np.array(paper_summary.pitch_crossings_rad)
    assert np.min(np.abs(yaw + 0.135)) < 0.01
    assert np.min(np.abs(yaw - 0.145)) < 0.01
    assert np.min(np.abs(pitch - 0.2)) < 0.03


def test_crossings_are_sign_changes_of_det(paper_summary: WorkspaceSummary) -> None:
    g = Geometry.paper()
    x, z = paper_summary.line_x_m, paper_summary.line_z_m
    assert z == SLICE_Z_M
    step = 0.8 / (LINE_SAMPLES - 1)  # the lines' sample spacing, rad
    pitch_axis, yaw_axis = np.eye(4)[2], np.eye(4)[3]
    cases = [(np.array([x, z, 0.0, yaw]), yaw_axis) for yaw in paper_summary.yaw_crossings_rad]
    cases += [(np.array([x, z, p, 0.0]), pitch_axis) for p in paper_summary.pitch_crossings_rad]
    assert len(cases) == 4
    for pose, along in cases:
        det, _ = singularity_indices(g, np.stack([pose - step * along, pose + step * along]))
        assert det[0] * det[1] < 0.0, pose
        det_at, _ = singularity_indices(g, pose)
        # Within 1 % of a sample spacing of the root: |det| well below its neighbours'.
        assert abs(det_at) < 1e-2 * max(abs(det[0]), abs(det[1])), pose


def test_home_side_of_the_singularities(paper_summary: WorkspaceSummary) -> None:
    # The home orientation lies between the two yaw crossings.
    yaw = paper_summary.yaw_crossings_rad
    assert min(yaw) < 0.0 < max(yaw)


def test_reachable_fractions(paper_summary: WorkspaceSummary) -> None:
    for fraction in (
        paper_summary.reachable_fraction_x_z,
        paper_summary.reachable_fraction_yaw_pitch,
        paper_summary.reachable_fraction_x_pitch,
    ):
        assert 0.1 < fraction < 1.0


def test_lab_config1_is_free_of_them_on_these_lines(tmp_path: Path) -> None:
    # MECHANISM.md: config 1 is nearly free of Type II singularities near home.
    summary = plot_workspace(Geometry.upv_lab_config1(), tmp_path / "lab.png", resolution=21)
    assert summary.yaw_crossings_rad == ()
    assert summary.pitch_crossings_rad == ()
    assert (tmp_path / "lab.png").stat().st_size > 0


def test_summary_to_dict_is_plain(paper_summary: WorkspaceSummary) -> None:
    out = paper_summary.to_dict()
    assert out["path"] == str(paper_summary.path)
    assert out["yaw_crossings_rad"] == list(paper_summary.yaw_crossings_rad)


def test_resolution_is_checked(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="resolution"):
        plot_workspace(Geometry.paper(), tmp_path / "x.png", resolution=5)


def test_kinematics_and_cli_do_not_import_matplotlib() -> None:
    src = str(Path(rehabpm.__file__).resolve().parents[1])
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([src, os.environ.get("PYTHONPATH", "")])}
    code = (
        "import sys, rehabpm.kinematics, rehabpm.cli; "
        "assert 'matplotlib' not in sys.modules, 'matplotlib imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True, env=env)
