"""References from outside the loop, planned ahead: a target pose or a joint trajectory.

A command (ROS 2's ``/pose_command`` or ``/joint_trajectory``, docs/ros2.md)
becomes a :class:`SampledTrajectory`: a table that takes over from what the
loop follows without a step, checked like every trajectory before motion
(:func:`~rehabpm.trajectories.check_trajectory` with the
:class:`~rehabpm.trajectories.CommandLimits`).
"""

from __future__ import annotations

import math

import numpy as np

from rehabpm.kinematics import Status, forward, inverse
from rehabpm.trajectories import CommandLimits, TrajectoryError, check_trajectory, pose_vector

__all__ = ["SampledTrajectory", "plan_joint_trajectory", "plan_pose_command"]


class SampledTrajectory:
    """A reference planned ahead as a table, taking over from ``previous`` at ``start_s``.

    ``pose(t)`` is ``previous.pose(t)`` before ``start_s``, the table linearly
    interpolated (every ``period_s``) from ``start_s`` on, and its last row after
    the end. Times are the executor's clock (absolute), so a loop may adopt it
    at any moment before ``start_s`` without a step: until then it equals what
    the loop was already following. :meth:`detach` drops ``previous`` once the
    clock is past ``start_s`` (so chains of commands do not accumulate).
    """

    __slots__ = ("_n", "based_on", "end_s", "period_s", "poses", "previous", "seq", "source",
                 "start_s")  # fmt: skip

    def __init__(self, start_s: float, period_s: float, poses: np.ndarray, previous=None,
                 source: str = "") -> None:  # fmt: skip
        poses = np.array(poses, dtype=float)
        if poses.ndim != 2 or poses.shape[1] != 4 or poses.shape[0] < 1:
            raise ValueError(f"SampledTrajectory: poses must be (n, 4), got {poses.shape}")
        if not np.all(np.isfinite(poses)):
            raise ValueError("SampledTrajectory: poses must be finite")
        if not (period_s > 0.0 and math.isfinite(start_s)):
            raise ValueError(f"SampledTrajectory: bad start {start_s} or period {period_s}")
        self.start_s = float(start_s)
        self.period_s = float(period_s)
        self.poses = poses
        self._n = poses.shape[0]
        self.end_s = self.start_s + (self._n - 1) * self.period_s
        self.previous = previous
        self.source = source
        self.seq = 0
        """Which command this is (set by whoever sends it); 0: none."""
        self.based_on = 0
        """The ``seq`` of the reference it was planned from (0: the initial hold)."""

    @classmethod
    def adopt(cls, start_s: float, period_s: float, poses: np.ndarray, previous=None):
        """A table checked elsewhere (e.g. by the planner of another process): ``poses`` is
        used as given, not copied nor checked again (the real-time side)."""
        self = cls.__new__(cls)
        self.start_s, self.period_s, self.poses = float(start_s), float(period_s), poses
        self._n = poses.shape[0]
        self.end_s = self.start_s + (self._n - 1) * self.period_s
        self.previous, self.source, self.seq, self.based_on = previous, "adopted", 0, 0
        return self

    def pose(self, t_s: float) -> np.ndarray:
        u = (t_s - self.start_s) / self.period_s
        if u < 0.0:
            if self.previous is not None:
                return self.previous.pose(t_s)
            return self.poses[0].copy()
        k = int(u)
        if k >= self._n - 1:
            return self.poses[-1].copy()
        w = u - k
        return self.poses[k] + w * (self.poses[k + 1] - self.poses[k])

    def detach(self, now_s: float) -> None:
        if now_s >= self.start_s:
            self.previous = None


def _quintic_blend(p0, v0, a0, p1, T: float, times: np.ndarray) -> np.ndarray:
    """Quintic from ``(p0, v0, a0)`` to ``(p1, 0, 0)`` over ``T``, at ``times`` in [0, T]."""
    p0, v0, a0, p1 = (np.asarray(v, dtype=float) for v in (p0, v0, a0, p1))
    d = p1 - p0 - v0 * T - 0.5 * a0 * T * T
    dv = -v0 - a0 * T
    da = -a0
    c3 = (10 * d - 4 * dv * T + 0.5 * da * T * T) / T**3
    c4 = (-15 * d + 7 * dv * T - da * T * T) / T**4
    c5 = (6 * d - 3 * dv * T + 0.5 * da * T * T) / T**5
    t = np.asarray(times)[:, None]
    return p0 + v0 * t + 0.5 * a0 * t * t + c3 * t**3 + c4 * t**4 + c5 * t**5


def _state_of(trajectory, t_s: float, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pose, velocity and acceleration of ``trajectory`` at ``t_s`` (backward differences)."""
    p0, p1, p2 = (np.asarray(trajectory.pose(t_s - k * h), dtype=float) for k in (0, 1, 2))
    return p0, (p0 - p1) / h, (p0 - 2 * p1 + p2) / (h * h)


def _checked(table: SampledTrajectory, geometry, limits: CommandLimits) -> SampledTrajectory:
    class _FromStart:
        def pose(self, t: float) -> np.ndarray:
            return table.pose(table.start_s + t)

    check_trajectory(
        _FromStart(), geometry, duration_s=table.end_s - table.start_s,
        sample_period_s=limits.check_period_s, limits=limits,
    )  # fmt: skip
    return table


def plan_pose_command(
    geometry, current, start_s: float, target, *, period_s: float,
    limits: CommandLimits = CommandLimits(),
) -> SampledTrajectory:  # fmt: skip
    """Move from where ``current`` is at ``start_s`` to rest at ``target`` (x, z, pitch, yaw).

    The motion is a quintic from the current pose, velocity and acceleration
    (so nothing jumps at the hand-over) to the target at rest, as slow as the
    joint speed and acceleration limits need (with a 20 % margin), sampled every
    ``period_s`` and checked by :func:`check_trajectory` like every internal
    reference.

    Raises:
        TrajectoryError: the target or the way there leaves the limits, comes too
            close to a singularity or needs more than ``limits.max_duration_s``.
    """
    target = np.array(pose_vector(target, "pose command"))
    p0, v0, a0 = _state_of(current, start_s, period_s)
    ends = inverse(geometry, np.stack([p0, target]))
    if ends.status[1] != Status.OK:
        raise TrajectoryError(
            f"pose command {np.round(target, 5).tolist()} is out of reach: "
            f"{Status(int(ends.status[1])).name}"
        )
    dq = float(np.max(np.abs(ends.q[1] - ends.q[0])))
    margin = 0.8
    T = max(
        limits.min_duration_s,
        1.875 * dq / (margin * limits.max_joint_speed_m_s),
        math.sqrt(5.78 * dq / (margin * limits.max_joint_acceleration_m_s2)),
    )
    last: TrajectoryError | None = None
    while T <= limits.max_duration_s:
        times = np.arange(0.0, T + 0.5 * period_s, period_s)
        table = SampledTrajectory(start_s, period_s, _quintic_blend(p0, v0, a0, target, T, times),
                                  previous=current, source="pose command")  # fmt: skip
        try:
            return _checked(table, geometry, limits)
        except TrajectoryError as exc:
            if "too fast" not in str(exc):
                raise
            last = exc
            T *= 1.5
    raise TrajectoryError(f"pose command needs more than {limits.max_duration_s} s: {last}")


def plan_joint_trajectory(
    geometry, current, start_s: float, times_s, q_points, *, period_s: float,
    limits: CommandLimits = CommandLimits(),
) -> SampledTrajectory:  # fmt: skip
    """Follow actuated-joint waypoints ``q_points`` (n, 4) at ``times_s`` after ``start_s``.

    From the current reference state at ``start_s`` the joints follow a cubic
    spline through the waypoints (the current state first, with its velocity;
    at rest at the last waypoint). Every sample is turned into a pose by the
    forward kinematics and the whole table is checked by :func:`check_trajectory`.

    Raises:
        TrajectoryError: bad waypoints (times not increasing, not finite), a
            waypoint out of the strokes, or a sample leaving the limits.
    """
    from scipy.interpolate import CubicSpline

    times = np.asarray(times_s, dtype=float)
    q_points = np.asarray(q_points, dtype=float)
    if times.ndim != 1 or q_points.shape != (times.size, 4) or times.size < 1:
        raise TrajectoryError(
            f"joint trajectory: expected n times and n x 4 positions, got {times.shape} "
            f"and {q_points.shape}"
        )
    if not (np.all(np.isfinite(times)) and np.all(np.isfinite(q_points))):
        raise TrajectoryError("joint trajectory: times and positions must be finite")
    if times[0] <= 0.0 or np.any(np.diff(times) <= 0.0):
        raise TrajectoryError("joint trajectory: time_from_start must be > 0 and increasing")
    if times[-1] > limits.max_duration_s:
        raise TrajectoryError(
            f"joint trajectory lasts {times[-1]:.1f} s, more than {limits.max_duration_s} s"
        )
    for k, q in enumerate(q_points):
        if np.any(q < geometry.q_min_m) or np.any(q > geometry.q_max_m):
            raise TrajectoryError(
                f"joint trajectory point {k}: {np.round(q, 5).tolist()} m is outside the "
                f"strokes [{np.round(geometry.q_min_m, 4).tolist()}, "
                f"{np.round(geometry.q_max_m, 4).tolist()}]"
            )
    p0, v0, _ = _state_of(current, start_s, period_s)
    first = inverse(geometry, np.stack([p0, p0 + v0 * 1e-4]))
    if np.any(first.status != Status.OK):
        raise TrajectoryError("joint trajectory: the current reference is out of reach")
    q0, dq0 = first.q[0], (first.q[1] - first.q[0]) / 1e-4
    spline = CubicSpline(np.concatenate([[0.0], times]), np.vstack([q0, q_points]),
                         bc_type=((1, dq0), (1, np.zeros(4))))  # fmt: skip
    # The forward kinematics every 10 ms (knots), a C2 spline of the poses between:
    # the poses differ from forward() of the joint spline by far less than the
    # encoder's resolution, at a tenth of the cost.
    n_knots = max(math.ceil(times[-1] / 0.01), 2)
    knot_t = np.linspace(0.0, times[-1], n_knots + 1)
    q = spline(knot_t)
    if np.any(q < geometry.q_min_m) or np.any(q > geometry.q_max_m):
        raise TrajectoryError("joint trajectory: the spline between the points leaves the strokes")
    result = forward(geometry, q, guess=np.broadcast_to(p0, q.shape))
    if not np.all(result.converged):
        k = int(np.flatnonzero(~np.asarray(result.converged))[0])
        raise TrajectoryError(
            f"joint trajectory: no pose for the joints at t = {knot_t[k]:.3f} s "
            f"({np.round(q[k], 5).tolist()} m)"
        )
    pose_spline = CubicSpline(knot_t, result.pose, bc_type=((1, v0), (1, np.zeros(4))))
    sample_t = np.arange(0.0, times[-1] + 0.5 * period_s, period_s)
    table = SampledTrajectory(start_s, period_s, pose_spline(sample_t), previous=current,
                              source="joint trajectory")  # fmt: skip
    return _checked(table, geometry, limits)
