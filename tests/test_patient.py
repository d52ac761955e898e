"""The patient's leg: files, anthropometry, passive torques, leg kinematics, knee load."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from rehabpm.paths import patient_file
from rehabpm.patient import (
    FootPlacement,
    LegUnreachableError,
    Patient,
    PatientFileError,
    Seat,
    knee_load,
    knee_load_one,
    leg_angles,
    leg_effort_plate_wrench,
    leg_static_plate_wrench,
    pose_for,
    reachable_knee_range,
)
from rehabpm.robot import Robot

G = 9.81
ROBOTS = ("paper", "upv_lab_config1")


@pytest.fixture(scope="module")
def healthy() -> Patient:
    return Patient.load("healthy_adult")


def raw_of(name: str) -> dict:
    return tomllib.loads(patient_file(name).read_text())


def leg_of(patient: Patient, robot_name: str):
    robot = Robot.load(robot_name)
    placement = FootPlacement.default_for(patient, robot)
    return patient, Seat.default_for(patient, robot, placement), placement, robot


# --------------------------------------------------------------------------- #
# Files
# --------------------------------------------------------------------------- #


@pytest.mark.parametrize("name", ["healthy_adult", "post_surgery_knee", "spastic_knee"])
def test_every_preset_loads_by_name(name):
    patient = Patient.load(name)
    assert patient.source == patient_file(name)
    assert patient.range_of_motion.contains(
        0.5 * (patient.range_of_motion.min_rad + patient.range_of_motion.max_rad)
    )


def test_the_presets_differ_where_they_should():
    healthy, surgery, spastic = (
        Patient.load(n) for n in ("healthy_adult", "post_surgery_knee", "spastic_knee")
    )
    assert math.degrees(surgery.range_of_motion.max_rad[1]) == pytest.approx(60.0)
    assert math.degrees(healthy.range_of_motion.max_rad[1]) == pytest.approx(135.0)
    assert healthy.spasticity is None and surgery.spasticity is None
    assert spastic.spasticity.velocity_threshold_rad_s == pytest.approx(math.radians(5.0))
    assert spastic.spasticity.gain_nm_s_per_rad == 60.0


@pytest.mark.parametrize(
    ("change", "key"),
    [
        (lambda r: r.update(body_mass_kg=float("nan")), "body_mass_kg"),
        (lambda r: r["range_of_motion"].update(knee_flexion_min_deg=140.0), "knee_flexion_min_deg"),
        (lambda r: r.update(shoe_size=42), "shoe_size"),
        (lambda r: r["joints"]["knee"].update(stifness_nm_per_rad=1.0), "joints.knee"),
        (lambda r: r.update(code="John Smith"), "code"),
        (lambda r: r.update(code="p-1"), "code"),
        (lambda r: r.update(sex="other"), "sex"),
        (lambda r: r["joints"]["hip"].update(damping_nm_s_per_rad=-1.0), "joints.hip"),
        (
            lambda r: r.update(voluntary={"knee_extension_torque_nm": [[0.0, 0.0], [0.0, 5.0]]}),
            "voluntary.knee_extension_torque_nm",
        ),
        (lambda r: r.pop("range_of_motion"), "range_of_motion"),
    ],
)
def test_an_invalid_file_is_refused_naming_the_key(tmp_path, change, key):
    raw = raw_of("healthy_adult")
    change(raw)
    path = tmp_path / "bad.toml"
    lines = []
    for k, v in raw.items():
        if not isinstance(v, dict):
            lines.append(f"{k} = {_toml(v)}")
    for k, v in raw.items():
        if isinstance(v, dict):
            _table(lines, k, v)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(PatientFileError) as info:
        Patient.load(path)
    text = str(info.value)
    assert str(path) in text and key in text, text


def _toml(value) -> str:
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, float) and math.isnan(value):
        return "nan"
    if isinstance(value, list):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return repr(value)


def _table(lines: list[str], name: str, table: dict) -> None:
    scalars = {k: v for k, v in table.items() if not isinstance(v, dict)}
    if scalars:
        lines.append(f"[{name}]")
        lines.extend(f"{k} = {_toml(v)}" for k, v in scalars.items())
    for k, v in table.items():
        if isinstance(v, dict):
            _table(lines, f"{name}.{k}", v)


def test_an_unknown_bundled_name_and_bad_toml_are_patient_file_errors(tmp_path):
    with pytest.raises(PatientFileError, match="no bundled patient named 'nobody'"):
        Patient.load("nobody")
    bad = tmp_path / "x.toml"
    bad.write_text("code = \n")
    with pytest.raises(PatientFileError, match="not valid TOML"):
        Patient.load(bad)


# --------------------------------------------------------------------------- #
# Anthropometry (de Leva 1996, table 4, male)
# --------------------------------------------------------------------------- #


def test_a_70_kg_1_75_m_man_has_de_levas_segments(healthy):
    assert (healthy.body_mass_kg, healthy.height_m, healthy.sex) == (70.0, 1.75, "male")
    thigh, shank, foot = healthy.thigh, healthy.shank, healthy.foot
    # Masses: 14.16 %, 4.33 %, 1.37 % of 70 kg.
    assert thigh.mass_kg == pytest.approx(9.912)
    assert shank.mass_kg == pytest.approx(3.031)
    assert foot.mass_kg == pytest.approx(0.959)
    # Lengths: 422.2, 434.0, 258.1 mm of a 1741 mm stature, scaled to 1.75 m.
    assert thigh.length_m == pytest.approx(0.42438, abs=1e-5)
    assert shank.length_m == pytest.approx(0.43624, abs=1e-5)
    assert foot.length_m == pytest.approx(0.25943, abs=1e-5)
    # CoM from the proximal end: 40.95 %, 44.59 %, 44.15 % (foot: from the heel).
    assert thigh.com_from_proximal_m == pytest.approx(0.17378, abs=1e-5)
    assert shank.com_m == pytest.approx((0.0, 0.0, -0.19452), abs=1e-5)
    assert foot.com_from_proximal_m == pytest.approx(0.11454, abs=1e-5)
    # Sagittal (about the flexion axis y) radii 32.9 %, 25.5 %, 25.7 % of the length.
    assert thigh.inertia_kg_m2[1] == pytest.approx(9.912 * (0.329 * 0.42438) ** 2, rel=1e-4)
    assert shank.inertia_kg_m2 == pytest.approx((0.035764, 0.037508, 0.0061195), rel=1e-4)
    assert foot.inertia_kg_m2[1] == pytest.approx(0.0042632, rel=1e-4)
    assert healthy.ankle_height_m == pytest.approx(0.039 * 1.75)


def test_a_segment_override_wins_over_the_table():
    raw = raw_of("healthy_adult")
    raw["segments"] = {"shank": {"length_m": 0.40, "mass_kg": 3.5}}
    patient = Patient.from_mapping(raw)
    assert patient.shank.length_m == 0.40 and patient.shank.mass_kg == 3.5
    assert patient.shank.com_from_proximal_m == pytest.approx(0.4459 * 0.40)


# --------------------------------------------------------------------------- #
# Passive torques
# --------------------------------------------------------------------------- #


def test_inside_the_range_the_joints_are_linear_springs_and_dampers(healthy):
    rest = np.array([j.rest_angle_rad for j in healthy.joints])
    np.testing.assert_allclose(healthy.passive_torques(rest, np.zeros(4)), 0.0, atol=1e-15)
    tau = healthy.passive_torques(rest + 0.1, np.full(4, 0.5))
    expected = [
        -(j.stiffness_nm_per_rad * 0.1 + j.damping_nm_s_per_rad * 0.5) for j in healthy.joints
    ]
    np.testing.assert_allclose(tau, expected, rtol=1e-12)


def test_beyond_the_range_an_end_stop_pushes_back_harder_the_deeper(healthy):
    knee = healthy.knee
    q_max = healthy.range_of_motion.max_rad[1]
    torques = []
    for depth in (0.0, 0.02, 0.05, 0.1):
        angles = np.array([1.0, q_max + depth, 0.0, 0.0])
        torques.append(healthy.passive_torques(angles, np.zeros(4))[1])
    linear = [
        -knee.stiffness_nm_per_rad * (q_max + d - knee.rest_angle_rad) for d in (0, 0.02, 0.05, 0.1)
    ]
    stop = np.array(torques) - linear
    np.testing.assert_allclose(stop, [0.0, -3.0, -7.5, -15.0], atol=1e-12)  # 150 N m/rad
    # Leaving the stop fast: the stop never pulls outwards (only the linear part remains).
    leaving = healthy.passive_torques(np.array([1.0, q_max + 0.01, 0.0, 0.0]), [0, -5.0, 0, 0])
    assert leaving[1] == pytest.approx(
        -knee.stiffness_nm_per_rad * (q_max + 0.01 - knee.rest_angle_rad)
        + knee.damping_nm_s_per_rad * 5.0
    )
    q_min = healthy.range_of_motion.min_rad[3]
    below = healthy.passive_torques(np.array([1.0, 1.0, 0.0, q_min - 0.04]), np.zeros(4))[3]
    ankle = healthy.ankle
    assert below - (
        -ankle.stiffness_nm_per_rad * (q_min - 0.04 - ankle.rest_angle_rad)
    ) == pytest.approx(6.0)


def test_spasticity_resists_only_fast_flexion():
    spastic = Patient.load("spastic_knee")
    raw = raw_of("spastic_knee")
    del raw["spasticity"]
    healthy_copy = Patient.from_mapping(raw)
    angles = np.array([0.9, 0.9, 0.0, -0.3])

    def extra(rate: float) -> float:
        rates = np.array([0.0, rate, 0.0, 0.0])
        return float(
            spastic.passive_torques(angles, rates)[1]
            - healthy_copy.passive_torques(angles, rates)[1]
        )

    threshold = math.radians(5.0)  # the preset's catch: 60 N m per rad/s above 5 deg/s
    assert extra(0.0) == 0.0
    assert extra(0.9 * threshold) == 0.0
    assert extra(-3.0) == 0.0  # extension shortens the quadriceps: no catch
    assert extra(threshold + 1.0) == pytest.approx(-60.0)
    assert extra(math.radians(180.0)) == pytest.approx(-60.0 * math.radians(175.0))


def test_the_voluntary_profile_is_piecewise_linear_and_held_at_its_ends():
    raw = raw_of("healthy_adult")
    raw["voluntary"] = {
        "knee_extension_torque_nm": [[1.0, 0.0], [2.0, 10.0], [4.0, 10.0], [5.0, 2.0]]
    }
    patient = Patient.from_mapping(raw)
    v = patient.voluntary
    assert [v.torque_nm(t) for t in (0.0, 1.0, 1.5, 3.0, 4.5, 5.0, 9.0)] == pytest.approx(
        [0.0, 0.0, 5.0, 10.0, 6.0, 2.0, 2.0]
    )
    rest = np.array([j.rest_angle_rad for j in patient.joints])
    tau = patient.passive_torques(rest, np.zeros(4), t_s=1.5)
    np.testing.assert_allclose(tau, [0.0, -5.0, 0.0, 0.0], atol=1e-12)  # extension = -flexion


# --------------------------------------------------------------------------- #
# Leg kinematics
# --------------------------------------------------------------------------- #


@pytest.mark.parametrize("robot_name", ROBOTS)
def test_leg_angles_and_pose_for_are_inverse(healthy, robot_name):
    leg = leg_of(healthy, robot_name)
    rng = np.random.default_rng(5)
    worst_pose = worst_angles = 0.0
    for _ in range(200):
        hip, knee = rng.uniform(0.5, 1.2), rng.uniform(0.3, 1.6)
        dorsi, rot = rng.uniform(-0.6, 0.3), rng.uniform(-0.2, 0.2)
        pose = pose_for(*leg, hip, knee, dorsi, rot)
        back = leg_angles(*leg, pose)
        worst_angles = max(worst_angles, float(np.max(np.abs(back - [hip, knee, rot, dorsi]))))
        worst_pose = max(
            worst_pose, float(np.max(np.abs(pose_for(*leg, *back[[0, 1, 3, 2]]) - pose)))
        )
    assert worst_angles <= 1e-9 and worst_pose <= 1e-9


def test_the_default_seat_puts_the_knee_at_50_degrees_at_home(healthy):
    patient, seat, placement, robot = leg_of(healthy, "paper")
    angles = np.degrees(leg_angles(patient, seat, placement, robot, robot.geometry.home_pose))
    # Thigh 20 deg below level, trunk reclined 20 deg: hip flexion -20 + 90 - 20 = 50 deg;
    # the shank 20 deg from the vertical with the sole level: dorsiflexion -20 deg.
    np.testing.assert_allclose(angles, [50.0, 50.0, 0.0, -20.0], atol=1e-9)
    assert seat.p_f_hip_m == pytest.approx((-0.548, 0.0, 1.313), abs=1e-3)
    # With pitch kept at home, pose_for leaves the ankle to follow.
    pose = pose_for(patient, seat, placement, robot, math.radians(50), math.radians(70))
    assert pose[2] == pytest.approx(robot.geometry.home_pose[2])


@pytest.mark.parametrize(
    ("robot_name", "low_deg", "high_deg"), [("paper", 13.7, 109.5), ("upv_lab_config1", 7.2, 98.1)]
)
def test_knee_flexion_20_to_75_degrees_is_inside_both_workspaces(
    healthy, robot_name, low_deg, high_deg
):
    low, high = reachable_knee_range(*leg_of(healthy, robot_name), step_m=0.01)
    assert math.degrees(low) == pytest.approx(low_deg, abs=0.1)
    assert math.degrees(high) == pytest.approx(high_deg, abs=0.1)
    assert math.degrees(low) <= 20.0 and math.degrees(high) >= 75.0


def test_an_ankle_out_of_reach_is_refused(healthy):
    leg = leg_of(healthy, "paper")
    with pytest.raises(LegUnreachableError, match="from the hip"):
        leg_angles(*leg, [0.5, 0.0, 0.0, 0.0])
    batch = leg_angles(*leg, np.tile(leg[3].geometry.home_pose, (3, 1)))
    assert batch.shape == (3, 4)


# --------------------------------------------------------------------------- #
# Knee load and the relaxed leg's plate wrench
# --------------------------------------------------------------------------- #


def ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def bodies_at(patient, seat, placement, robot, pose):
    """Knee, ankle, CoM positions and rotations of shank and foot, from the geometry alone."""
    hip, knee, rot, _ = leg_angles(patient, seat, placement, robot, pose)
    recline = seat.trunk_recline_rad
    alpha_t = hip - math.pi / 2 + recline
    alpha_s = alpha_t - knee
    H = np.array(seat.p_f_hip_m)
    K = H + patient.thigh.length_m * np.array([math.cos(alpha_t), 0, math.sin(alpha_t)])
    u_s = np.array([math.cos(alpha_s), 0, math.sin(alpha_s)])
    R_shank = ry(-(alpha_s + math.pi / 2)) @ rz(rot)
    sensor = robot.force_sensor
    R_f_m = ry(pose[2]) @ rz(pose[3])
    origin = np.array([pose[0], 0.0, pose[1]])
    p_m_ankle = sensor.mount_position_m + sensor.mount_rotation @ np.array(placement.p_s_ankle_m)
    A = origin + R_f_m @ p_m_ankle
    R_foot = R_f_m @ sensor.mount_rotation @ ry(placement.foot_pitch_rad)
    return {
        "K": K,
        "A": A,
        "shank": (K + patient.shank.com_from_proximal_m * u_s, R_shank),
        "foot": (A + R_foot @ np.array(patient.foot.com_m), R_foot),
    }


def test_knee_load_at_rest_is_the_weight_of_shank_and_foot(healthy):
    patient, seat, placement, robot = leg_of(healthy, "paper")
    pose = np.array([0.05, 0.70, 0.08, 0.0])
    b = bodies_at(patient, seat, placement, robot, pose)
    ms, mf = patient.shank.mass_kg, patient.foot.mass_kg
    # Nothing on the foot: the thigh holds shank and foot up.
    F = np.array([0, 0, (ms + mf) * G])
    M = np.cross(b["shank"][0] - b["K"], [0, 0, ms * G]) + np.cross(
        b["foot"][0] - b["K"], [0, 0, mf * G]
    )
    R = b["shank"][1]
    load = knee_load(patient, seat, placement, robot, pose, np.zeros(4), np.zeros(4), np.zeros(6))
    np.testing.assert_allclose(load, np.concatenate([R.T @ F, R.T @ M]), atol=1e-10)
    # A push of the plate on the foot: the knee takes it, moved to the knee.
    W = np.array([12.0, 0.0, 80.0, 0.0, 1.5, 0.0])
    load2 = knee_load(patient, seat, placement, robot, pose, np.zeros(4), np.zeros(4), W)
    F2 = F - W[:3]
    M2 = M - W[3:] - np.cross(b["A"] - b["K"], W[:3])
    np.testing.assert_allclose(load2, np.concatenate([R.T @ F2, R.T @ M2]), atol=1e-10)


def test_knee_load_in_motion_matches_finite_differences_of_the_momentum(healthy):
    """Newton-Euler against d/dt of the shank and foot momenta, differenced numerically."""
    patient, seat, placement, robot = leg_of(healthy, "paper")
    home = robot.geometry.home_pose
    amp = np.array([0.04, 0.03, 0.06, 0.05])
    freq = 2 * np.pi * np.array([1.1, 1.4, 0.9, 1.3])
    phase = np.array([0.0, 0.4, 1.0, 2.0])

    def pose_at(t):
        return home + amp * np.sin(freq * t + phase)

    def momenta(t, h=1e-5):
        """Linear momentum and angular momentum about O_f of shank + foot."""
        before, now, after = (
            bodies_at(patient, seat, placement, robot, pose_at(t + d)) for d in (-h, 0, h)
        )
        P = np.zeros(3)
        L = np.zeros(3)
        for name, seg in (("shank", patient.shank), ("foot", patient.foot)):
            c, R = now[name]
            v = (after[name][0] - before[name][0]) / (2 * h)
            W = (after[name][1] - before[name][1]) / (2 * h) @ R.T
            w = np.array([W[2, 1], W[0, 2], W[1, 0]])
            inertia = R @ np.diag(seg.inertia_kg_m2) @ R.T
            P += seg.mass_kg * v
            L += seg.mass_kg * np.cross(c, v) + inertia @ w
        return P, L

    wrench = np.array([15.0, -2.0, 60.0, 0.5, 2.0, -0.3])
    mg = np.array([0, 0, -G])
    for t in (0.1, 0.37, 0.8):
        h = 1e-4
        (P0, L0), (P1, L1) = momenta(t - h), momenta(t + h)
        dP, dL = (P1 - P0) / (2 * h), (L1 - L0) / (2 * h)
        b = bodies_at(patient, seat, placement, robot, pose_at(t))
        masses = patient.shank.mass_kg + patient.foot.mass_kg
        F_k = dP - masses * mg - wrench[:3]
        gravity_moment = sum(
            np.cross(b[n][0], seg.mass_kg * mg)
            for n, seg in (("shank", patient.shank), ("foot", patient.foot))
        )
        M_k = (
            dL - np.cross(b["K"], F_k) - wrench[3:] - np.cross(b["A"], wrench[:3]) - gravity_moment
        )
        R = b["shank"][1]
        expected = np.concatenate([R.T @ F_k, R.T @ M_k])
        pose_dot = amp * freq * np.cos(freq * t + phase)
        pose_ddot = -amp * freq**2 * np.sin(freq * t + phase)
        got = knee_load(patient, seat, placement, robot, pose_at(t), pose_dot, pose_ddot, wrench)
        np.testing.assert_allclose(got, expected, atol=2e-4)
        one = knee_load_one(patient, seat, placement, robot, pose_at(t).tolist(), pose_dot.tolist(),
                            pose_ddot.tolist(), wrench.tolist())  # fmt: skip
        np.testing.assert_allclose(one, got, rtol=0, atol=1e-12)


def test_the_relaxed_legs_plate_wrench_does_the_work_of_its_potential(healthy):
    """Virtual work: the leg's generalised force on (x, z, pitch, yaw) is -dU/dpose, U the
    gravity potential of the three segments plus the energy of the joint springs."""
    patient, seat, placement, robot = leg_of(healthy, "paper")

    def potential(pose):
        q = leg_angles(patient, seat, placement, robot, pose)
        b = bodies_at(patient, seat, placement, robot, pose)
        alpha_t = q[0] - math.pi / 2 + seat.trunk_recline_rad
        thigh_com = np.array(seat.p_f_hip_m) + patient.thigh.com_from_proximal_m * np.array(
            [math.cos(alpha_t), 0, math.sin(alpha_t)]
        )
        U = G * (patient.thigh.mass_kg * thigh_com[2] + patient.shank.mass_kg * b["shank"][0][2]
                 + patient.foot.mass_kg * b["foot"][0][2])  # fmt: skip
        for j, joint in enumerate(patient.joints):
            U += 0.5 * joint.stiffness_nm_per_rad * (q[j] - joint.rest_angle_rad) ** 2
        return U

    for pose in ([0.0, 0.635, 0.0, 0.0], [0.06, 0.70, -0.05, 0.0], [-0.05, 0.66, 0.1, 0.0]):
        pose = np.array(pose)
        h = 1e-6
        grad = np.array(
            [(potential(pose + e) - potential(pose - e)) / (2 * h) for e in np.eye(4) * h]
        )
        W = leg_static_plate_wrench(patient, seat, placement, robot, pose)
        th = pose[2]
        generalised = np.array([W[0], W[2], W[4], W[3] * math.sin(th) + W[5] * math.cos(th)])
        np.testing.assert_allclose(generalised, -grad, atol=1e-5)


@pytest.mark.parametrize("robot_name", ROBOTS)
def test_a_knee_torque_loads_the_plate_along_the_hip_ankle_line_by_virtual_work(
    healthy, robot_name
):
    """A knee extension torque tau, the other joints relaxed: the generalised force on
    (x, z, pitch, yaw) is the torque's work per pose displacement, -tau d knee / d pose;
    the force lies on the hip-ankle line, tau / d (d: the knee's distance from it)."""
    patient, seat, placement, robot = leg_of(healthy, robot_name)
    tau = 12.0
    for pose in ([0.0, 0.66, 0.0, 0.0], [0.03, 0.64, 0.05, 0.0], [-0.05, 0.70, -0.08, 0.0]):
        pose = np.array(pose)
        h = 1e-6
        knee = [leg_angles(patient, seat, placement, robot, pose + e)[1] for e in np.eye(4) * h]
        knee_back = [leg_angles(patient, seat, placement, robot, pose - e)[1]
                     for e in np.eye(4) * h]  # fmt: skip
        dknee = (np.array(knee) - np.array(knee_back)) / (2 * h)
        W = leg_effort_plate_wrench(patient, seat, placement, robot, pose, tau)
        th = pose[2]
        generalised = np.array([W[0], W[2], W[4], W[3] * math.sin(th) + W[5] * math.cos(th)])
        np.testing.assert_allclose(generalised, -tau * dknee, atol=1e-6)
        # Along the line from the hip to the ankle, tau / d of it.
        q = leg_angles(patient, seat, placement, robot, pose)
        ankle = bodies_at(patient, seat, placement, robot, pose)["A"]
        line = ankle - np.array(seat.p_f_hip_m)
        a, b = patient.thigh.length_m, patient.shank.length_m
        d = a * b * math.sin(q[1]) / np.linalg.norm(line)
        np.testing.assert_allclose(W[:3], tau / d * line / np.linalg.norm(line), atol=1e-9)
        # Flexion is the opposite load.
        flexing = leg_effort_plate_wrench(patient, seat, placement, robot, pose, -tau)
        np.testing.assert_allclose(flexing, -W, atol=1e-12)
