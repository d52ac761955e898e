"""Cartesian references as pure functions of time: ``trajectory.pose(t_s) -> (4,)``.

Poses are ``(x, z, pitch, yaw)`` in m and rad (MECHANISM.md). Every
trajectory starts at its ``start`` pose with zero velocity and acceleration
and blends into its motion with a quintic smoothstep over ``ramp_s``, so
position, velocity and acceleration are continuous: the controller never
sees a step in the reference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from rehabpm.kinematics import (
    Status,
    inverse,
    limit_violation_message,
    singularity_indices,
)

__all__ = [
    "CommandLimits",
    "Hold",
    "PaperMovement1",
    "PaperMovement2",
    "SampledRows",
    "Sinusoid",
    "Trajectory",
    "TrajectoryError",
    "check_trajectory",
    "load_rows",
    "paper_movement_1",
    "paper_movement_2",
    "pose_vector",
    "rows_trajectory",
    "smoothstep",
]


class Trajectory(Protocol):
    def pose(self, t_s: float) -> np.ndarray: ...


def smoothstep(u: float) -> float:
    """Quintic ``10u^3 - 15u^4 + 6u^5`` on ``[0, 1]`` (0 outside below, 1 above): C2 blend."""
    if u <= 0.0:
        return 0.0
    if u >= 1.0:
        return 1.0
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))


def pose_vector(values: object, name: str) -> tuple[float, float, float, float]:
    arr = np.asarray(values, dtype=float)
    if arr.shape != (4,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected 4 finite numbers (x, z, pitch, yaw), got {values!r}")
    return tuple(float(v) for v in arr)


@dataclass(frozen=True)
class Hold:
    """Stay at ``pose``."""

    pose_value: tuple[float, float, float, float]

    def __post_init__(self) -> None:
        object.__setattr__(self, "pose_value", pose_vector(self.pose_value, "Hold.pose"))

    def pose(self, t_s: float) -> np.ndarray:
        return np.array(self.pose_value)


@dataclass(frozen=True)
class Sinusoid:
    """``center + amplitude * sin(2 pi f t + phase)`` per coordinate, blended in from ``start``.

    ``pose(t) = start + s(t / ramp_s) * (center + amplitude sin(2 pi f t + phase) - start)``
    with ``s`` the quintic :func:`smoothstep`.
    """

    start: tuple[float, float, float, float]
    center: tuple[float, float, float, float]
    amplitude: tuple[float, float, float, float]
    frequency_hz: tuple[float, float, float, float]
    phase_rad: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    ramp_s: float = 1.0

    def __post_init__(self) -> None:
        for name in ("start", "center", "amplitude", "frequency_hz", "phase_rad"):
            object.__setattr__(self, name, pose_vector(getattr(self, name), f"Sinusoid.{name}"))
        if not (math.isfinite(self.ramp_s) and self.ramp_s > 0.0):
            raise ValueError(f"Sinusoid.ramp_s: expected a positive time, got {self.ramp_s}")

    def pose(self, t_s: float) -> np.ndarray:
        w = smoothstep(t_s / self.ramp_s)
        out = np.empty(4)
        for i in range(4):
            target = self.center[i] + self.amplitude[i] * math.sin(
                2.0 * math.pi * self.frequency_hz[i] * t_s + self.phase_rad[i]
            )
            out[i] = self.start[i] + w * (target - self.start[i])
        return out


# --------------------------------------------------------------------------- #
# The paper's two movements
# --------------------------------------------------------------------------- #


class TrajectoryError(ValueError):
    """A trajectory leaves the robot's limits or comes too close to a singularity."""


def _smoothstep_integral(u: float) -> float:
    """``∫_0^u smoothstep``: ``2.5u^4 - 3u^5 + u^6`` on ``[0, 1]``, linear beyond."""
    if u <= 0.0:
        return 0.0
    if u >= 1.0:
        return 0.5 + (u - 1.0)
    return u**4 * (2.5 + u * (-3.0 + u))


@dataclass(frozen=True)
class PaperMovement1:
    """Movement 1 of the paper: z and yaw sinusoidal, x and pitch constant.

    ``pose(t) = start + w(t) * (center - start + amplitude * sin(2 pi f t))`` on
    ``z`` and ``yaw``, with the envelope ``w(t) = s(t / ramp_s) s((T - t) / ramp_s)``
    (``s`` the quintic smoothstep, ``T`` the duration): it starts and ends at
    ``start`` at rest, position, velocity and acceleration continuous. The
    steady part is ``cycles`` periods between the two ramps.

    Attributes (all configurable; defaults chosen inside the paper geometry's
    singularity-free region around home, the paper gives no values):
        start: ``(x, z, pitch, yaw)`` where it starts and ends (home).
        z_center_m, z_amplitude_m: ``z`` oscillates about ``z_center_m``.
        yaw_center_rad, yaw_amplitude_rad: the same for yaw.
        frequency_hz: of both sinusoids. ``cycles``: whole periods at full amplitude.
        ramp_s: duration of the blend in and of the blend out.
    """

    start: tuple[float, float, float, float] = (0.0, 0.635, 0.0, 0.0)
    z_center_m: float = 0.665
    z_amplitude_m: float = 0.025
    yaw_center_rad: float = 0.0
    yaw_amplitude_rad: float = 0.04
    frequency_hz: float = 0.25
    cycles: int = 3
    ramp_s: float = 2.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", pose_vector(self.start, "PaperMovement1.start"))
        for name in ("z_center_m", "z_amplitude_m", "yaw_center_rad", "yaw_amplitude_rad"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"PaperMovement1.{name}: expected a finite number")
        if not (self.frequency_hz > 0 and math.isfinite(self.frequency_hz)):
            raise ValueError(f"PaperMovement1.frequency_hz: expected > 0, got {self.frequency_hz}")
        if not (isinstance(self.cycles, int) and self.cycles >= 1):
            raise ValueError(f"PaperMovement1.cycles: expected an integer >= 1, got {self.cycles}")
        if not (self.ramp_s > 0 and math.isfinite(self.ramp_s)):
            raise ValueError(f"PaperMovement1.ramp_s: expected > 0, got {self.ramp_s}")

    @property
    def period_s(self) -> float:
        return 1.0 / self.frequency_hz

    @property
    def duration_s(self) -> float:
        return 2.0 * self.ramp_s + self.cycles * self.period_s

    @property
    def steady_interval_s(self) -> tuple[float, float]:
        """The part at full amplitude (whole periods), for per-cycle analysis."""
        return self.ramp_s, self.ramp_s + self.cycles * self.period_s

    def pose(self, t_s: float) -> np.ndarray:
        T = self.duration_s
        t = min(max(t_s, 0.0), T)
        w = smoothstep(t / self.ramp_s) * smoothstep((T - t) / self.ramp_s)
        phase = math.sin(2.0 * math.pi * self.frequency_hz * (t - self.ramp_s))
        x0, z0, pitch0, yaw0 = self.start
        z = z0 + w * (self.z_center_m - z0 + self.z_amplitude_m * phase)
        yaw = yaw0 + w * (self.yaw_center_rad - yaw0 + self.yaw_amplitude_rad * phase)
        return np.array([x0, z, pitch0, yaw])

    def parameters(self) -> dict:
        return {"name": "paper_movement_1", **_fields(self), "duration_s": self.duration_s}


@dataclass(frozen=True)
class PaperMovement2:
    """Movement 2 of the paper: two straight lines in the X-Z plane, then an ellipse.

    From ``start`` (x, z) = (0, 0.635) along a straight line to ``corner_1_m``
    (0.05, 0.69), then to ``corner_2_m`` (0.05, 0.75), then ``cycles`` turns of an
    ellipse through ``corner_2_m`` (its top point) with semi-axes
    ``ellipse_axes_m`` (along x, along z); pitch = yaw = 0 throughout.

    Each line is travelled rest to rest with the quintic smoothstep (zero
    velocity and acceleration at both ends), so the corners are C2. On the
    ellipse the angle's rate ramps up from 0 with a smoothstep over
    ``ramp_s``, stays at ``2 pi / period_s``, and ramps down to rest at the top
    point: position, velocity and acceleration are continuous everywhere.

    Attributes (configurable; the paper gives the corners, not the timing or the ellipse):
        start, corner_1_m, corner_2_m: ``(x, z)`` points, m.
        line_1_s, line_2_s: duration of each line.
        ellipse_axes_m: ``(a_x, a_z)`` semi-axes. ``period_s``: one turn at full speed.
        cycles: whole turns, ramps included (it ends at the top point). ``direction``: +1
            counter-clockwise seen from +Y (x grows first), -1 clockwise.
    """

    start: tuple[float, float] = (0.0, 0.635)
    corner_1_m: tuple[float, float] = (0.05, 0.69)
    corner_2_m: tuple[float, float] = (0.05, 0.75)
    line_1_s: float = 3.0
    line_2_s: float = 2.0
    ellipse_axes_m: tuple[float, float] = (0.015, 0.03)
    period_s: float = 4.0
    cycles: int = 3
    ramp_s: float = 2.0
    direction: int = 1

    def __post_init__(self) -> None:
        for name in ("start", "corner_1_m", "corner_2_m", "ellipse_axes_m"):
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != (2,) or not np.all(np.isfinite(value)):
                raise ValueError(f"PaperMovement2.{name}: expected 2 finite numbers (x, z)")
            object.__setattr__(self, name, (float(value[0]), float(value[1])))
        for name in ("line_1_s", "line_2_s", "period_s", "ramp_s"):
            v = getattr(self, name)
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"PaperMovement2.{name}: expected a positive time, got {v}")
        if min(self.ellipse_axes_m) <= 0:
            raise ValueError("PaperMovement2.ellipse_axes_m: expected positive semi-axes")
        if not (isinstance(self.cycles, int) and self.cycles >= 1):
            raise ValueError(f"PaperMovement2.cycles: expected an integer >= 1, got {self.cycles}")
        if self.direction not in (1, -1):
            raise ValueError(f"PaperMovement2.direction: expected +1 or -1, got {self.direction}")
        if self.cycles * self.period_s <= self.ramp_s:
            raise ValueError("PaperMovement2: cycles * period_s must exceed ramp_s")

    @property
    def ellipse_start_s(self) -> float:
        return self.line_1_s + self.line_2_s

    @property
    def duration_s(self) -> float:
        return self.ellipse_start_s + 2.0 * self.ramp_s + self._steady_s

    @property
    def steady_interval_s(self) -> tuple[float, float]:
        """The ellipse at full speed, for per-cycle analysis."""
        start = self.ellipse_start_s + self.ramp_s
        return start, start + self._steady_s

    @property
    def _steady_s(self) -> float:
        # The two ramps together turn by one ramp's worth at full rate, so the
        # full-rate part is shortened by ramp_s: the ellipse makes exactly
        # `cycles` turns and stops at its top point.
        return self.cycles * self.period_s - self.ramp_s

    def _angle(self, t: float) -> float:
        """Ellipse angle ``t`` after the ellipse starts, rad (0 at the top point)."""
        omega = 2.0 * math.pi / self.period_s
        r = self.ramp_s
        if t <= r:
            return omega * r * _smoothstep_integral(t / r)
        angle = 0.5 * omega * r
        steady = self._steady_s
        if t <= r + steady:
            return angle + omega * (t - r)
        u = min((t - r - steady) / r, 1.0)
        # The rate falls as omega (1 - s(u)): its integral is u - S(u).
        return angle + omega * steady + omega * r * (u - _smoothstep_integral(u))

    def pose(self, t_s: float) -> np.ndarray:
        t = min(max(t_s, 0.0), self.duration_s)
        if t < self.line_1_s:
            a, b, s = self.start, self.corner_1_m, smoothstep(t / self.line_1_s)
            x, z = a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1])
        elif t < self.ellipse_start_s:
            a, b = self.corner_1_m, self.corner_2_m
            s = smoothstep((t - self.line_1_s) / self.line_2_s)
            x, z = a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1])
        else:
            phi = self.direction * self._angle(t - self.ellipse_start_s)
            ax, az = self.ellipse_axes_m
            cx, cz = self.corner_2_m[0], self.corner_2_m[1] - az
            x, z = cx + ax * math.sin(phi), cz + az * math.cos(phi)
        return np.array([x, z, 0.0, 0.0])

    def parameters(self) -> dict:
        return {"name": "paper_movement_2", **_fields(self), "duration_s": self.duration_s}


def _fields(obj) -> dict:
    from dataclasses import fields

    out = {}
    for f in fields(obj):
        value = getattr(obj, f.name)
        out[f.name] = list(value) if isinstance(value, tuple) else value
    return out


# --------------------------------------------------------------------------- #
# A reference given as rows (a file)
# --------------------------------------------------------------------------- #


def load_rows(path: str | Path) -> np.ndarray:
    """Rows ``x z pitch yaw`` (m, m, rad, rad) of a whitespace-separated text file, ``(n, 4)``.

    Raises:
        FileNotFoundError: no such file.
        ValueError: not numbers, not 4 columns, fewer than 2 rows or a non-finite value
            (the file and the row named).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"trajectory rows: no file {path}")
    try:
        rows = np.loadtxt(path, dtype=float, ndmin=2)
    except ValueError as exc:
        raise ValueError(f"{path}: expected rows of 4 numbers (x z pitch yaw): {exc}") from exc
    if rows.shape[1] != 4 or rows.shape[0] < 2:
        raise ValueError(
            f"{path}: expected at least 2 rows of 4 numbers (x z pitch yaw), got {rows.shape}"
        )
    bad = ~np.all(np.isfinite(rows), axis=1)
    if np.any(bad):
        raise ValueError(f"{path}: non-finite value in row {int(np.argmax(bad)) + 1}")
    return rows


class SampledRows:
    """Poses given as rows at a fixed period, smoothed and interpolated by a cubic spline.

    A recorded or published reference may start or stop with a step in velocity
    (the lab's ellipse starts with x already moving at 0.08 m/s): followed as
    published, that is an infinite acceleration. So the rows are first held
    for half a smoothing window at each end, then filtered by a normalised
    Hann window ``smoothing_s`` long (zero phase: no delay), then interpolated
    by a cubic spline with zero velocity at both ends (``scipy.interpolate.
    CubicSpline``, ``bc_type="clamped"``): position, velocity and acceleration
    are continuous. A velocity step becomes a ramp about ``smoothing_s / 2``
    long; a slow motion is barely changed (the lab's 7.85 s ellipse by at
    most 0.05 mm of its 100 mm, ``tests/test_robot_5p.py``). ``smoothing_s = 0``
    only splines the rows.

    Time 0 is the first (held) row: row ``k`` of the file is at
    ``t = (k + hold) * period_s``, ``hold = round(smoothing_s / (2 period_s))``;
    the trajectory lasts ``(n - 1 + 2 hold) * period_s`` and then holds its
    last pose.
    """

    def __init__(self, rows: object, period_s: float, smoothing_s: float = 0.2) -> None:
        rows = np.asarray(rows, dtype=float)
        if rows.ndim != 2 or rows.shape[1] != 4 or rows.shape[0] < 2:
            raise ValueError(f"SampledRows: expected (n >= 2, 4) rows, got shape {rows.shape}")
        if not np.all(np.isfinite(rows)):
            raise ValueError("SampledRows: non-finite rows")
        if not (math.isfinite(period_s) and period_s > 0.0):
            raise ValueError(f"SampledRows.period_s: expected a positive time, got {period_s}")
        if not (math.isfinite(smoothing_s) and smoothing_s >= 0.0):
            raise ValueError(f"SampledRows.smoothing_s: expected a time >= 0, got {smoothing_s}")
        from scipy.interpolate import CubicSpline
        from scipy.signal.windows import hann

        self.period_s = float(period_s)
        self.smoothing_s = float(smoothing_s)
        self.hold = round(smoothing_s / (2.0 * period_s))
        padded = np.concatenate([
            np.repeat(rows[:1], self.hold, axis=0), rows, np.repeat(rows[-1:], self.hold, axis=0)
        ])  # fmt: skip
        if self.hold > 0:
            window = hann(2 * self.hold + 3)[1:-1]  # 2 hold + 1 non-zero taps
            window /= window.sum()
            edges = np.concatenate([
                np.repeat(padded[:1], self.hold, axis=0), padded,
                np.repeat(padded[-1:], self.hold, axis=0),
            ])  # fmt: skip
            padded = np.stack(
                [np.convolve(edges[:, i], window, mode="valid") for i in range(4)], axis=1
            )
        self.rows = padded
        self.duration_s = (len(padded) - 1) * self.period_s
        times = np.arange(len(padded)) * self.period_s
        spline = CubicSpline(times, padded, axis=0, bc_type="clamped")
        # Per interval k and coordinate i: c[0..3][k][i] of sum_j c_j (t - t_k)^(3 - j).
        self._c = [spline.c[j].tolist() for j in range(4)]
        self._last = len(padded) - 2
        self.start = tuple(float(v) for v in padded[0])

    def pose(self, t_s: float) -> np.ndarray:
        t = min(max(t_s, 0.0), self.duration_s)
        k = min(int(t / self.period_s), self._last)
        d = t - k * self.period_s
        c0, c1, c2, c3 = self._c[0][k], self._c[1][k], self._c[2][k], self._c[3][k]
        return np.array([((c0[i] * d + c1[i]) * d + c2[i]) * d + c3[i] for i in range(4)])


# --------------------------------------------------------------------------- #
# Checks before motion
# --------------------------------------------------------------------------- #


@dataclass(frozen=True)
class TrajectoryCheck:
    """What :func:`check_trajectory` measured over the samples."""

    samples: int
    min_det_ratio: float
    """Smallest ``det J(p) / det J(home)`` (``J = dq/dpose``): 1 at home, 0 at a singularity."""
    max_condition: float
    q_min_margin_m: float
    """Smallest distance of any joint to its stroke limits, m."""


@dataclass(frozen=True)
class CommandLimits:
    """What a trajectory must respect: every trajectory before motion (:func:`check_trajectory`)
    and every reference from outside (``check_period_s`` is the sampling of the latter)."""

    max_joint_speed_m_s: float = 0.1
    max_joint_acceleration_m_s2: float = 1.0
    min_det_ratio: float = 0.5
    max_condition: float = 300.0
    min_duration_s: float = 0.5
    max_duration_s: float = 120.0
    check_period_s: float = 0.01


def check_trajectory(
    trajectory: Trajectory,
    geometry,
    *,
    duration_s: float,
    sample_period_s: float = 0.01,
    limits: CommandLimits = CommandLimits(),
) -> TrajectoryCheck:
    """Refuse a trajectory that leaves the limits or comes close to a singularity.

    Samples ``trajectory.pose`` every ``sample_period_s`` over ``[0, duration_s]``
    (and at the end). Every sample must be reachable (strokes and joint cones,
    through the IK), keep the sign of ``det J`` of the home pose (so it stays in
    the home working mode), keep ``|det J| >= limits.min_det_ratio |det J(home)|`` and
    keep the condition number of ``J`` at most ``limits.max_condition`` (the paper's
    geometry has about 105 at home), and keep every joint's speed and
    acceleration (finite differences of the samples) within the limits.

    Raises:
        TrajectoryError: naming the first offending time, pose and reason.
    """
    n = max(math.floor(duration_s / sample_period_s), 1)
    times = np.append(np.arange(n) * sample_period_s, duration_s)
    poses = np.array([trajectory.pose(float(t)) for t in times])
    if not np.all(np.isfinite(poses)):
        k = int(np.flatnonzero(~np.all(np.isfinite(poses), axis=1))[0])
        raise TrajectoryError(f"trajectory: non-finite pose at t = {times[k]:.3f} s")
    result = inverse(geometry, poses)
    bad = np.flatnonzero(result.status != Status.OK)
    if bad.size:
        k = int(bad[0])
        reason = limit_violation_message(geometry, poses[k], result.q[k])
        raise TrajectoryError(
            f"trajectory leaves the limits at t = {times[k]:.3f} s, pose "
            f"{np.round(poses[k], 5).tolist()}: {Status(int(result.status[k])).name}: {reason}"
        )
    det_home, _ = singularity_indices(geometry, geometry.home_pose)
    det, cond = singularity_indices(geometry, poses)
    ratio = det / det_home
    for k in range(len(times)):
        if ratio[k] < limits.min_det_ratio or cond[k] > limits.max_condition:
            raise TrajectoryError(
                f"trajectory comes too close to a singularity at t = {times[k]:.3f} s, pose "
                f"{np.round(poses[k], 5).tolist()}: det J / det J(home) = {ratio[k]:.3f} "
                f"(limit {limits.min_det_ratio}), cond J = {cond[k]:.1f} "
                f"(limit {limits.max_condition})"
            )
    dt = np.diff(times)
    speed = np.diff(result.q, axis=0) / dt[:, None]
    accel = np.diff(speed, axis=0) / dt[1:, None]
    for name, values, limit in (
        ("speed", speed, limits.max_joint_speed_m_s),
        ("acceleration", accel, limits.max_joint_acceleration_m_s2),
    ):
        bad = np.flatnonzero(np.max(np.abs(values), axis=1) > limit)
        if bad.size:
            k = int(bad[0])
            raise TrajectoryError(
                f"trajectory too fast at t = {times[k]:.3f} s: joint {name} "
                f"{np.max(np.abs(values[k])):.3f} exceeds {limit} (m/s or m/s^2)"
            )
    margin = float(np.min(np.minimum(result.q - geometry.q_min_m, geometry.q_max_m - result.q)))
    return TrajectoryCheck(len(times), float(ratio.min()), float(cond.max()), margin)


def paper_movement_1(geometry, **parameters) -> PaperMovement1:
    """Movement 1 (:class:`PaperMovement1`), checked by :func:`check_trajectory` on ``geometry``.

    ``start`` defaults to the geometry's home pose.

    Raises:
        TrajectoryError: a sample leaves the limits or comes too close to a singularity.
    """
    parameters.setdefault("start", tuple(float(v) for v in geometry.home_pose))
    movement = PaperMovement1(**parameters)
    check_trajectory(movement, geometry, duration_s=movement.duration_s)
    return movement


def rows_trajectory(
    geometry, file: str | Path, *, period_s: float = 0.01, smoothing_s: float = 0.2
) -> SampledRows:
    """The rows of ``file`` (a path or a bundled name, :func:`rehabpm.paths.trajectory_file`)
    as a :class:`SampledRows`, checked by :func:`check_trajectory` on ``geometry``.

    Raises:
        FileNotFoundError: no such file nor bundled trajectory.
        ValueError: the file is not rows of 4 finite numbers.
        TrajectoryError: a sample leaves the limits, comes too close to a singularity
            or moves too fast.
    """
    from rehabpm.paths import trajectory_file

    rows = load_rows(trajectory_file(str(file)))
    trajectory = SampledRows(rows, period_s, smoothing_s)
    check_trajectory(trajectory, geometry, duration_s=trajectory.duration_s)
    return trajectory


def paper_movement_2(geometry, **parameters) -> PaperMovement2:
    """Movement 2 (:class:`PaperMovement2`), checked by :func:`check_trajectory` on ``geometry``.

    Raises:
        TrajectoryError: a sample leaves the limits or comes too close to a singularity.
    """
    movement = PaperMovement2(**parameters)
    check_trajectory(movement, geometry, duration_s=movement.duration_s)
    return movement


# --------------------------------------------------------------------------- #
# References from outside (ROS 2 commands): planned and checked off the loop
# --------------------------------------------------------------------------- #
