"""The robot description: loading, values reaching the dataclasses, derived values, validation."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from rehabpm.geometry import robot_file
from rehabpm.paths import ROBOTS
from rehabpm.robot import Decoding, Inertia, Robot, RobotFileError
from strategies import assert_within

REPO = Path(__file__).resolve().parents[1]
PAPER_TOML = ROBOTS / "paper.toml"
AMPLIFIER_LINES = (
    "[amplifier]\n",
    "supply_voltage_v = 24.0\n",
    "full_duty_input_v = 5.0\n",
    "current_limit_a = 20.0\n",
)


@pytest.fixture(scope="module")
def paper() -> Robot:
    return Robot.paper()


def robot_values(robot: Robot) -> dict[str, object]:
    """Every value of a robot as plain Python (arrays as lists) so that two loads compare."""
    d, a, c, i = robot.drives, robot.amplifier, robot.cards, robot.inertia
    g = robot.geometry
    return {
        "name": robot.name,
        "p_f_A0": g.p_f_A0.tolist(),
        "p_m_a": g.p_m_a.tolist(),
        "x4_m": g.x4_m,
        "home_pose": g.home_pose.tolist(),
        "q_min_m": g.q_min_m.tolist(),
        "q_max_m": g.q_max_m.tolist(),
        "inertia": (i.ups_body, i.ups_rod, i.rpu_body, i.rpu_rod, i.platform),
        "motor": d.motor,
        "screw_lead_m": d.screw_lead_m.tolist(),
        "gear_ratio": d.gear_ratio.tolist(),
        "screw_efficiency": d.screw_efficiency.tolist(),
        "coulomb_friction_n": d.coulomb_friction_n.tolist(),
        "viscous_friction_n_s_per_m": d.viscous_friction_n_s_per_m.tolist(),
        "brake_holding_torque_nm": d.brake_holding_torque_nm,
        "amplifier": a,
        "cards": (
            c.counts_per_turn,
            c.counter_bits,
            c.decoding,
            c.index_angle_rad.tolist(),
            c.dac_bits,
            c.dac_range_v,
            c.watchdog_timeout_s,
        ),
    }


# --------------------------------------------------------------------------- #
# Loading the paper's robot
# --------------------------------------------------------------------------- #


def test_three_ways_to_load_the_paper_agree(monkeypatch, paper) -> None:
    monkeypatch.chdir(REPO)
    by_path = Robot.load("robots/paper.toml")
    by_name = Robot.load("paper")
    expected = robot_values(paper)
    assert robot_values(by_path) == expected
    assert robot_values(by_name) == expected
    assert by_name.source == PAPER_TOML
    assert by_path.source.resolve() == PAPER_TOML
    assert paper.name == "paper"
    assert paper.drives.motor.terminal_resistance_ohm == 0.299


def test_paper_values_reach_the_dataclasses(paper) -> None:
    m = paper.drives.motor
    assert m.terminal_resistance_ohm == 0.299
    assert m.terminal_inductance_h == pytest.approx(0.082e-3, rel=1e-15)
    assert m.torque_constant_nm_per_a == 0.0302
    assert m.speed_constant_rpm_per_v == 317.0
    assert m.rotor_inertia_kg_m2 == pytest.approx(142e-7, rel=1e-15)
    assert m.no_load_current_a == 0.137
    assert m.nominal_voltage_v == 24.0
    assert m.max_continuous_current_a == 6.0

    d = paper.drives
    assert_within(d.screw_lead_m, [0.01, 0.01, 0.01, 0.005], 0.0)
    assert_within(d.gear_ratio[:3], 1.0, 0.0)
    assert d.gear_ratio[3] == pytest.approx(13 / 3, abs=1e-12)
    assert_within(d.screw_efficiency, 0.9, 0.0)
    assert_within(d.coulomb_friction_n, [10.0, 10.0, 10.0, 20.0], 0.0)
    assert_within(d.viscous_friction_n_s_per_m, [50.0, 50.0, 50.0, 200.0], 0.0)
    assert d.brake_holding_torque_nm == 0.4
    assert d.screw_lead_m.shape == (4,)
    assert not d.screw_lead_m.flags.writeable

    a = paper.amplifier
    assert (a.supply_voltage_v, a.full_duty_input_v, a.current_limit_a) == (24.0, 5.0, 20.0)

    c = paper.cards
    assert c.counts_per_turn == 500
    assert c.counter_bits == 32
    assert c.decoding is Decoding.X1
    assert int(c.decoding) == 1
    assert_within(c.index_angle_rad, 0.0, 0.0)
    assert c.dac_bits == 12
    assert c.dac_range_v == (-5.0, 5.0)
    assert c.watchdog_timeout_s == 0.05


def test_paper_inertia_values(paper) -> None:
    i = paper.inertia
    assert len(i.ups_body) == 3
    for body in i.ups_body:
        assert body.mass_kg == 8.573
        assert body.com_m == (0.0, 0.0, 0.1946)
        assert body.inertia_kg_m2 == (0.171, 0.187, 0.021)
    assert i.ups_rod.mass_kg == 0.863
    assert i.ups_rod.com_m == (0.0, 0.0, -0.2625)
    assert i.rpu_body.mass_kg == 8.813
    assert i.rpu_rod.mass_kg == 1.735
    assert i.rpu_rod.inertia_kg_m2 == (0.0312, 0.0309, 0.0006)
    assert i.platform.mass_kg == 9.820
    assert i.platform.com_m == (0.0039, -0.0018, 0.0371)
    assert i.platform.inertia_kg_m2 == (0.264, 0.217, 0.479)


# --------------------------------------------------------------------------- #
# Derived values
# --------------------------------------------------------------------------- #


def test_motor_rad_per_m(paper) -> None:
    G = paper.drives.motor_rad_per_m
    assert G.shape == (4,)
    assert_within(G[:3], 628.3185307179587, 1e-9)
    assert G[3] == pytest.approx(2 * math.pi * (13 / 3) / 0.005, rel=1e-12)
    assert G[3] == pytest.approx(5445.427266222309, rel=1e-12)


def test_reflected_inertia_and_brake_force(paper) -> None:
    d = paper.drives
    G = np.array([2 * math.pi / 0.01] * 3 + [2 * math.pi * (13 / 3) / 0.005])
    assert_within(d.reflected_inertia_kg / (142e-7 * G**2), 1.0, 1e-12)
    assert d.reflected_inertia_kg[0] == pytest.approx(5.6058, rel=1e-4)
    assert d.reflected_inertia_kg[3] == pytest.approx(421.06, rel=1e-4)
    assert_within(d.brake_holding_force_n / (0.4 * G), 1.0, 1e-12)
    assert d.brake_holding_force_n[0] == pytest.approx(251.327, rel=1e-5)


def test_total_coulomb_friction(paper) -> None:
    d = paper.drives
    own = 0.0302 * 0.137 * d.motor_rad_per_m
    assert_within(d.total_coulomb_friction_n, np.array([10.0, 10.0, 10.0, 20.0]) + own, 1e-12)
    assert d.motor.friction_torque_nm == pytest.approx(0.0302 * 0.137, rel=1e-15)


def test_back_emf_and_counts_per_rad(paper) -> None:
    assert paper.drives.motor.back_emf_v_s_per_rad == pytest.approx(
        60 / (2 * math.pi * 317), rel=1e-15
    )
    assert paper.drives.motor.back_emf_v_s_per_rad == pytest.approx(0.030124, rel=1e-4)
    assert paper.cards.counts_per_motor_rad == pytest.approx(500 / (2 * math.pi), rel=1e-15)
    assert paper.cards.counts_per_motor_rad == pytest.approx(79.577, rel=1e-5)


@pytest.mark.parametrize(
    ("mode", "decoding", "factor"), [("x2", Decoding.X2, 2), ("x4", Decoding.X4, 4)]
)
def test_decoding_mode_scales_counts_per_rad(tmp_path, mode, decoding, factor) -> None:
    path = tmp_path / f"{mode}.toml"
    path.write_text(PAPER_TOML.read_text().replace('decoding = "x1"', f'decoding = "{mode}"', 1))
    cards = Robot.load(path).cards
    assert cards.decoding is decoding
    assert cards.counts_per_motor_rad == pytest.approx(500 * factor / (2 * math.pi), rel=1e-15)


# --------------------------------------------------------------------------- #
# based_on
# --------------------------------------------------------------------------- #


def test_upv_config1_has_own_geometry_and_paper_drives(paper) -> None:
    config1 = Robot.load("upv_lab_config1")
    assert config1.name == "upv_lab_config1"
    assert config1.geometry.x4_m == 0.15
    assert paper.geometry.x4_m == 0.0
    assert_within(config1.geometry.home_pose, [0.0, 0.65, 0.0, 0.0], 0.0)
    assert_within(np.linalg.norm(config1.geometry.p_m_a, axis=1), 0.3, 1e-15)
    mine, theirs = robot_values(config1), robot_values(paper)
    for key in ("inertia", "motor", "screw_lead_m", "gear_ratio", "screw_efficiency"):
        assert mine[key] == theirs[key], key
    for key in ("coulomb_friction_n", "viscous_friction_n_s_per_m", "brake_holding_torque_nm"):
        assert mine[key] == theirs[key], key
    assert mine["amplifier"] == theirs["amplifier"]
    assert mine["cards"] == theirs["cards"]
    assert config1.drives.motor.terminal_resistance_ohm == 0.299
    assert config1.cards.counts_per_turn == 500


def test_based_on_file_overrides_a_whole_section(tmp_path) -> None:
    text = robot_file("upv_lab_config1").read_text()
    path = tmp_path / "derived.toml"
    path.write_text(
        text + "\n[amplifier]\nsupply_voltage_v = 12.0\nfull_duty_input_v = 10.0\n"
        "current_limit_a = 3.0\n"
    )
    robot = Robot.load(path)
    assert robot.amplifier.supply_voltage_v == 12.0
    assert robot.amplifier.full_duty_input_v == 10.0
    assert robot.amplifier.current_limit_a == 3.0
    assert robot.drives.motor.terminal_resistance_ohm == 0.299
    assert robot.geometry.x4_m == 0.15


# --------------------------------------------------------------------------- #
# Inertia scaling
# --------------------------------------------------------------------------- #


def test_with_leg_mass_scale_scales_legs_not_platform(paper) -> None:
    i: Inertia = paper.inertia
    s = i.with_leg_mass_scale(1e-3)
    for before, after in zip(i.ups_body, s.ups_body, strict=True):
        assert after.mass_kg == pytest.approx(8.573e-3, rel=1e-15)
        assert_within(after.inertia_kg_m2, np.array(before.inertia_kg_m2) * 1e-3, 1e-18)
        assert after.com_m == before.com_m
    for name, mass in (("ups_rod", 0.863), ("rpu_body", 8.813), ("rpu_rod", 1.735)):
        before, after = getattr(i, name), getattr(s, name)
        assert after.mass_kg == pytest.approx(mass * 1e-3, rel=1e-15), name
        assert_within(after.inertia_kg_m2, np.array(before.inertia_kg_m2) * 1e-3, 1e-18)
        assert after.com_m == before.com_m
    assert s.platform == i.platform
    assert s.platform.mass_kg == 9.820
    assert s.platform.inertia_kg_m2 == (0.264, 0.217, 0.479)
    # The original is unchanged, and with_inertia carries the scaled bodies.
    assert i.rpu_body.mass_kg == 8.813
    assert paper.with_inertia(s).inertia.ups_rod.mass_kg == pytest.approx(0.863e-3, rel=1e-15)


# --------------------------------------------------------------------------- #
# Invalid files
# --------------------------------------------------------------------------- #


def _drop_amplifier(text: str) -> str:
    lines = text.splitlines(keepends=True)
    kept = [line for line in lines if line not in AMPLIFIER_LINES]
    assert len(lines) - len(kept) == len(AMPLIFIER_LINES)
    return "".join(kept)


@pytest.mark.parametrize(
    ("old", "new", "expected"),
    [
        (
            'decoding = "x1"',
            'decoding = "x3"',
            "cards.encoder.decoding: Value error, expected one of 'x1', 'x2', 'x4', got 'x3'",
        ),
        (
            "range_v = [-5.0, 5.0]",
            "range_v = [-3.0, 3.0]",
            "cards.dac.range_v: Value error, expected one of the card's ranges",
        ),
        (
            "screw_lead_m = [0.010, 0.010, 0.010, 0.005]",
            "screw_lead_m = [0.010, -0.010, 0.010, 0.005]",
            "drives.screw_lead_m.1: Input should be greater than 0 (got -0.01)",
        ),
        (
            "screw_efficiency = [0.90, 0.90, 0.90, 0.90]",
            "screw_efficiency = [0.90, 0.90, 1.5, 0.90]",
            "drives.screw_efficiency.2: Input should be less than or equal to 1 (got 1.5)",
        ),
        ("[amplifier]", None, "amplifier: Field required"),
        (
            "brake_holding_torque_nm = 0.4",
            "brake_holding_torque_nm = 0.4\nbogus_key = 1",
            "drives.bogus_key: Extra inputs are not permitted",
        ),
        (
            "torque_constant_nm_per_a = 0.0302",
            "torque_constant_nm_per_a = nan",
            "drives.motor.torque_constant_nm_per_a",
        ),
        ("bits = 12", "bits = 12.5", "cards.dac.bits"),
    ],
)
def test_invalid_file_names_file_and_key(tmp_path, old, new, expected) -> None:
    text = PAPER_TOML.read_text()
    assert text.count(old) == 1
    text = _drop_amplifier(text) if new is None else text.replace(old, new, 1)
    path = tmp_path / "broken.toml"
    path.write_text(text)
    with pytest.raises(RobotFileError) as info:
        Robot.load(path)
    message = str(info.value)
    assert message.startswith(f"{path}: invalid robot description\n")
    assert expected in message


def test_range_error_lists_the_card_ranges(tmp_path) -> None:
    path = tmp_path / "range.toml"
    path.write_text(PAPER_TOML.read_text().replace("range_v = [-5.0, 5.0]", "range_v = [0, 3]"))
    with pytest.raises(RobotFileError, match=r"\(-10\.0, 10\.0\)\] V \(got \[0, 3\]\)"):
        Robot.load(path)


def test_based_on_a_derived_file_is_refused(tmp_path) -> None:
    # upv_lab_config1 is itself based on paper: a chain is refused.
    text = PAPER_TOML.read_text().replace(
        'name = "paper"', 'name = "chain"\nbased_on = "upv_lab_config1"', 1
    )
    path = tmp_path / "chain.toml"
    path.write_text(text)
    with pytest.raises(RobotFileError) as info:
        Robot.load(path)
    assert str(info.value) == (
        f"{path}: based_on = 'upv_lab_config1' is itself based on another file"
    )


def test_based_on_must_be_a_name(tmp_path) -> None:
    path = tmp_path / "number.toml"
    path.write_text(PAPER_TOML.read_text().replace('name = "paper"', 'name = "n"\nbased_on = 3'))
    with pytest.raises(RobotFileError) as info:
        Robot.load(path)
    assert str(info.value) == f"{path}: based_on: expected a bundled robot name"


def test_unknown_based_on_is_refused(tmp_path) -> None:
    path = tmp_path / "unknown_base.toml"
    path.write_text(
        PAPER_TOML.read_text().replace('name = "paper"', 'name = "u"\nbased_on = "nonexistent"')
    )
    with pytest.raises(RobotFileError) as info:
        Robot.load(path)
    message = str(info.value)
    assert message.startswith(f"{path}: based_on: ")
    assert "no bundled robot description named 'nonexistent'" in message
    assert "(known: paper, upv_5p_config1, upv_lab_config1)" in message


def test_non_toml_and_missing_files_are_refused(tmp_path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[drives\nscrew_lead_m = 1\n")
    with pytest.raises(RobotFileError) as info:
        Robot.load(bad)
    assert str(info.value).startswith(f"{bad}: not valid TOML (")
    missing = tmp_path / "missing.toml"
    with pytest.raises(RobotFileError) as info:
        Robot.load(missing)
    assert str(info.value).startswith(f"{missing}: cannot read robot description (")


@pytest.mark.parametrize(
    ("old", "new"),
    [("[geometry]", "[geometry"), ('name = "paper"', 'name = "u"\nbased_on = "nonexistent"')],
    ids=["non_toml", "unknown_based_on"],
)
def test_file_level_errors_are_robot_file_errors(tmp_path, old, new) -> None:
    path = tmp_path / "broken.toml"
    path.write_text(PAPER_TOML.read_text().replace(old, new, 1))
    with pytest.raises(RobotFileError) as info:
        Robot.load(path)
    assert str(path) in str(info.value)


def test_based_on_inherits_the_geometry_section(tmp_path) -> None:
    path = tmp_path / "amplifier_only.toml"
    path.write_text(
        'name = "amplifier_only"\nbased_on = "paper"\n\n[amplifier]\n'
        "supply_voltage_v = 12.0\nfull_duty_input_v = 5.0\ncurrent_limit_a = 3.0\n"
    )
    robot = Robot.load(path)
    assert robot.amplifier.supply_voltage_v == 12.0
    assert robot.name == "amplifier_only"
    np.testing.assert_array_equal(robot.geometry.p_f_A0, Robot.paper().geometry.p_f_A0)
    assert robot.name == "amplifier_only"
    np.testing.assert_array_equal(robot.geometry.p_f_A0, Robot.paper().geometry.p_f_A0)
    assert_within(robot.geometry.home_pose, [0.0, 0.635, 0.0, 0.0], 0.0)
