"""Geometry presets and robot-file validation."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from rehabpm.geometry import Geometry, GeometryFileError, robot_file
from strategies import assert_within


def test_paper_preset_matches_mechanism_table() -> None:
    g = Geometry.paper()
    r, rm = 0.40, 0.20
    b_fd, b_fi, b_md, b_mi = (math.radians(a) for a in (50, 40, 40, 30))
    expected_base = [
        (-r, 0, 0),
        (r * math.cos(b_fd), r * math.sin(b_fd), 0),
        (r * math.cos(b_fi), -r * math.sin(b_fi), 0),
    ]
    expected_platform = [
        (-rm, 0, 0),
        (rm * math.cos(b_md), rm * math.sin(b_md), 0),
        (rm * math.cos(b_mi), -rm * math.sin(b_mi), 0),
    ]
    assert_within(g.p_f_A0, expected_base, 1e-15)
    assert_within(g.p_m_a, expected_platform, 1e-15)
    assert g.x4_m == 0.0
    assert_within(g.home_pose, [0.0, 0.635, 0.0, 0.0], 0.0)
    assert_within(g.q_min_m, [0.6537, 0.6474, 0.6502, 0.549], 0.0)
    assert_within(g.q_max_m - g.q_min_m, 0.28, 1e-12)
    assert g.spherical_max_rad == pytest.approx(math.radians(38))
    assert g.universal_max_rad == pytest.approx(math.pi / 2)


def test_upv_config1_preset() -> None:
    g = Geometry.upv_lab_config1()
    assert g.x4_m == 0.15
    assert_within(np.linalg.norm(g.p_f_A0, axis=1), 0.4, 1e-15)
    assert_within(np.linalg.norm(g.p_m_a, axis=1), 0.3, 1e-15)
    assert_within(g.p_f_A0[1], (0.0, 0.4, 0.0), 1e-15)
    assert_within(g.p_m_a[2], (0.0, -0.3, 0.0), 1e-15)
    angle_3 = math.degrees(math.atan2(g.p_f_A0[2, 1], g.p_f_A0[2, 0]))
    assert angle_3 == pytest.approx(-45.0)


def test_cartesian_points_are_accepted(tmp_path) -> None:
    text = robot_file("paper").read_text()
    text = text.replace(
        "base = { radius_m = 0.40, angle_deg = 180.0 }", "base = { point_m = [-0.4, 0.0, 0.01] }"
    )
    path = tmp_path / "custom.toml"
    path.write_text(text)
    g = Geometry.load(path)
    assert_within(g.p_f_A0[0], (-0.4, 0.0, 0.01), 0.0)


@pytest.mark.parametrize(
    ("old", "new", "key", "expected"),
    [
        (
            "prismatic_min_m = [0.6537,",
            "prismatic_min_m = [-0.6537,",
            "prismatic_min_m.0",
            "greater than 0",
        ),
        (
            "spherical_max_deg = 38.0",
            "spherical_max_deg = 'wide'",
            "spherical_max_deg",
            "valid number",
        ),
        (
            "home_pose = [0.0, 0.635, 0.0, 0.0]",
            "home_pose = [0.0, 0.635, 0.0]",
            "home_pose",
            "at least 4 items",
        ),
        (
            "central_joint_x_m = 0.0",
            "central_joint_x_m = 0.0\nbogus = 1",
            "geometry.bogus",
            "Extra inputs",
        ),
        (
            "base = { radius_m = 0.40, angle_deg = 180.0 }",
            "base = { radius_m = 0.40 }",
            "ups.0.base",
            "angle_deg",
        ),
        ("prismatic_max_m = [0.9337,", "prismatic_max_m = [0.6, ", "limits", "must be below"),
    ],
)
def test_invalid_file_names_file_key_and_expectation(tmp_path, old, new, key, expected) -> None:
    text = robot_file("paper").read_text()
    assert old in text
    path = tmp_path / "broken.toml"
    path.write_text(text.replace(old, new, 1))
    with pytest.raises(GeometryFileError) as info:
        Geometry.load(path)
    message = str(info.value)
    assert str(path) in message
    assert key in message
    assert expected in message


def test_unreadable_and_non_toml_files(tmp_path) -> None:
    with pytest.raises(GeometryFileError, match="cannot read"):
        Geometry.load(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[geometry\n")
    with pytest.raises(GeometryFileError, match="not valid TOML"):
        Geometry.load(bad)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"p_f_A0": np.zeros((2, 3))}, "p_f_A0: expected shape"),
        ({"p_m_a": np.full((3, 3), np.nan)}, "finite"),
        ({"q_min_m": np.full(4, 1.0)}, "must be below q_max_m"),
        ({"spherical_max_rad": 0.0}, r"spherical_max_rad: expected a value in \(0, pi\]"),
    ],
)
def test_direct_construction_validates(change: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        dataclasses.replace(Geometry.paper(), **change)
