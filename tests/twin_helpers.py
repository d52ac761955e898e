"""Helpers for the twin's tests: the mechanism's potential energy and a test-only joint PID.

Neither is product code: the potential is an independent statement of where
every body's centre of mass is (from the DH frames of the kinematics, not from
MuJoCo), and the PID only moves the twin so that its behaviour in motion can
be measured (the real controller is the component framework's).
"""

from __future__ import annotations

import numpy as np

from rehabpm.description.mjcf import CROSS_MASS_KG
from rehabpm.kinematics import inverse, inverse_full, jacobian, limb_frames, transform_f_m
from rehabpm.robot import Robot

GRAVITY_M_S2 = 9.81


def potential_energy_j(robot: Robot, pose: np.ndarray) -> float:
    """Gravity potential of every body at ``pose``, J (z up), from the DH frames."""
    g = robot.geometry
    inertia = robot.inertia
    frames = limb_frames(g, inverse_full(g, pose, check_limits=False))

    def height(T: np.ndarray, com: tuple[float, float, float]) -> float:
        return float((T[:3, :3] @ np.asarray(com) + T[:3, 3])[2])

    energy = 0.0
    for i in range(3):
        body = inertia.ups_body[i]
        energy += body.mass_kg * height(frames.ups[i, 2], body.com_m)
        energy += inertia.ups_rod.mass_kg * height(frames.ups[i, 3], inertia.ups_rod.com_m)
    # RPU: body in frame {1}; rod data in a frame with frame {1}'s axes at the rod tip.
    T1, T2, T3 = frames.rpu[1], frames.rpu[2], frames.rpu[3]
    energy += inertia.rpu_body.mass_kg * height(T1, inertia.rpu_body.com_m)
    rod_frame = T2.copy()
    rod_frame[:3, :3] = T1[:3, :3]
    energy += inertia.rpu_rod.mass_kg * height(rod_frame, inertia.rpu_rod.com_m)
    energy += CROSS_MASS_KG * float(T3[2, 3])
    energy += inertia.platform.mass_kg * height(transform_f_m(pose), inertia.platform.com_m)
    return GRAVITY_M_S2 * energy


def predicted_static_forces_n(robot: Robot, pose: np.ndarray, step: float = 1e-6) -> np.ndarray:
    """Actuator forces holding ``pose`` against gravity: ``f = J^-T dU/dp`` (virtual work)."""
    pose = np.asarray(pose, dtype=float)
    grad = np.array(
        [
            (potential_energy_j(robot, pose + e) - potential_energy_j(robot, pose - e)) / (2 * step)
            for e in np.eye(4) * step
        ]
    )
    return np.linalg.solve(jacobian(robot.geometry, pose).T, grad)


class JointPid:
    """A plain joint-space PID through the cards (counts in, volts out), for tests only."""

    def __init__(self, robot: Robot, twin, *, kp: float, kd: float, ki_over_kp: float = 5.0):
        self.robot = robot
        self.twin = twin
        self.kp = np.array(
            [kp, kp, kp, kp * robot.drives.motor_rad_per_m[3] / robot.drives.motor_rad_per_m[0] / 8]
        )
        self.kd = self.kp * (kd / kp)
        self.ki = self.kp * ki_over_kp
        self.counts_per_m = robot.drives.motor_rad_per_m * robot.cards.counts_per_motor_rad
        self.q0 = twin.state().q
        self.prev = None
        self.integral = np.zeros(4)
        self.k = 0

    def enable(self) -> None:
        self.twin.dio.write(watchdog=True)
        self.twin.dio.write(brake_release=True, amplifier_enable=True)

    def step(self, q_ref: np.ndarray, period_s: float) -> None:
        counts = self.twin.encoder.read().astype(np.int64)
        counts = (counts + 2**31) % 2**32 - 2**31
        q = self.q0 + counts / self.counts_per_m
        v = np.zeros(4) if self.prev is None else (q - self.prev) / period_s
        self.prev = q
        e = q_ref - q
        self.integral += e * period_s
        u = np.clip(self.kp * e + self.ki * self.integral - self.kd * v, -5.0, 5.0)
        self.twin.dac.write(u)
        self.k += 1
        self.twin.dio.write(watchdog=self.k % 2 == 0)
        self.twin.advance(period_s)


def reference(
    robot: Robot, t_s: float, *, z_amp_m: float, yaw_amp_rad: float, freq_hz: float, ramp_s: float
) -> np.ndarray:
    """A movement-1-like joint reference: z and yaw sinusoids around home, ramped in."""
    w = min(t_s / ramp_s, 1.0)
    s = np.sin(2 * np.pi * freq_hz * t_s)
    pose = robot.geometry.home_pose + w * np.array([0.0, z_amp_m * (1 + s), 0.0, yaw_amp_rad * s])
    return inverse(robot.geometry, pose)
