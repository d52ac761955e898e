"""References from outside: planned commands, their hand-over to the loop, ROS 2 messages."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rehabpm.commands import SampledTrajectory, plan_joint_trajectory, plan_pose_command
from rehabpm.components.reference import ExternalReference, ReferenceInbox
from rehabpm.kinematics import forward, inverse, pitch_yaw_from_quaternion
from rehabpm.kinematics import quaternion_from_pitch_yaw as pose_quaternion
from rehabpm.paths import ROBOTS
from rehabpm.robot import Robot
from rehabpm.ros2 import msgs as msg
from rehabpm.ros2.commands import COMMAND_BYTES, SharedReferenceInbox, joint_waypoints, pose_of
from rehabpm.rt import Clock, ComponentState
from rehabpm.rt.shm import SharedBlock, new_name
from rehabpm.trajectories import CommandLimits, Hold, TrajectoryError

PERIOD_S = 1e-3
LIMITS = CommandLimits()
TARGET_A = np.array([0.01, 0.665, 0.04, 0.06])  # x, z, pitch, yaw: m and rad
TARGET_B = np.array([-0.01, 0.645, -0.04, -0.05])


@pytest.fixture(scope="module")
def robot() -> Robot:
    return Robot.load(ROBOTS / "paper.toml")


@pytest.fixture(scope="module")
def geometry(robot):
    return robot.geometry


@pytest.fixture(scope="module")
def first(geometry) -> SampledTrajectory:
    """From rest at home to rest at TARGET_A, taking over at 0.2 s."""
    return plan_pose_command(geometry, Hold(geometry.home_pose), 0.2, TARGET_A, period_s=PERIOD_S)


@pytest.fixture(scope="module")
def second(geometry, first) -> SampledTrajectory:
    """Handing over mid-motion (40 % into ``first``, off its grid) to TARGET_B."""
    start = first.start_s + 0.4 * (first.end_s - first.start_s) + 0.37 * PERIOD_S
    return plan_pose_command(geometry, first, start, TARGET_B, period_s=PERIOD_S)


def joint_motion(geometry, trajectory, t_from: float, t_to: float):
    """Joint positions on the 1 kHz clock over ``[t_from, t_to]`` and their differences."""
    t = np.arange(math.floor(t_from / PERIOD_S), math.ceil(t_to / PERIOD_S) + 1) * PERIOD_S
    poses = np.array([trajectory.pose(float(x)) for x in t])
    result = inverse(geometry, poses)
    assert np.all(result.status == 0)
    v = np.diff(result.q, axis=0) / PERIOD_S
    return t, poses, v, np.diff(v, axis=0) / PERIOD_S


def end_joint_speed(geometry, table: SampledTrajectory) -> float:
    """The joints' speed over the table's last period, m/s."""
    q = inverse(geometry, np.array([table.pose(table.end_s - PERIOD_S), table.pose(table.end_s)]))
    return float(np.abs(np.diff(q.q, axis=0)).max() / PERIOD_S)


# --------------------------------------------------------------------------- #
# SampledTrajectory
# --------------------------------------------------------------------------- #


def test_sampled_trajectory_takes_over_interpolates_and_ends_on_its_last_row():
    previous = Hold([0.0, 0.6, 0.0, 0.0])
    rows = np.array([[0.0, 0.7, 0.0, 0.0], [0.01, 0.72, 0.02, -0.02], [0.03, 0.71, 0.0, 0.04]])
    table = SampledTrajectory(1.0, 0.1, rows, previous=previous, source="test")
    assert table.end_s == pytest.approx(1.2, abs=1e-15)
    assert (table.seq, table.based_on, table.source) == (0, 0, "test")
    np.testing.assert_array_equal(table.pose(0.999), [0.0, 0.6, 0.0, 0.0])  # previous
    np.testing.assert_array_equal(table.pose(1.0), rows[0])
    np.testing.assert_allclose(table.pose(1.025), 0.75 * rows[0] + 0.25 * rows[1], atol=1e-15)
    np.testing.assert_allclose(table.pose(1.15), 0.5 * rows[1] + 0.5 * rows[2], atol=1e-15)
    np.testing.assert_allclose(table.pose(1.2), rows[2], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(table.pose(50.0), rows[2])
    out = table.pose(60.0)
    out[:] = 99.0
    np.testing.assert_array_equal(table.poses[-1], rows[2])  # pose() hands out a copy
    table.detach(0.99)  # not yet at the start: the hand-over still needs previous
    assert table.previous is previous
    table.detach(1.0)
    assert table.previous is None
    np.testing.assert_array_equal(table.pose(0.5), rows[0])  # without previous: first row


@pytest.mark.parametrize(
    ("start", "period", "poses", "match"),
    [
        (0.0, 0.1, np.zeros((3, 3)), "must be"),
        (0.0, 0.1, np.zeros((0, 4)), "must be"),
        (0.0, 0.1, np.full((2, 4), np.nan), "finite"),
        (0.0, 0.0, np.zeros((2, 4)), "bad start"),
        (math.inf, 0.1, np.zeros((2, 4)), "bad start"),
    ],
)
def test_sampled_trajectory_refuses_bad_tables(start, period, poses, match):
    with pytest.raises(ValueError, match=match):
        SampledTrajectory(start, period, poses)


# --------------------------------------------------------------------------- #
# Orientation from a quaternion
# --------------------------------------------------------------------------- #


def test_pitch_and_yaw_round_trip_through_a_quaternion():
    rng = np.random.default_rng(11)
    worst = 0.0
    for pitch, yaw in rng.uniform(-3.0, 3.0, size=(500, 2)):
        back = pitch_yaw_from_quaternion(*pose_quaternion(pitch, yaw))
        worst = max(worst, abs(back[0] - pitch), abs(back[1] - yaw))
    assert worst <= 1e-12, worst  # measured 4.4e-16


def test_a_roll_and_a_non_unit_quaternion_are_refused():
    x, y, z, w = pose_quaternion(0.1, -0.2)
    for roll, refused in ((1e-3, True), (1e-8, False)):
        # q_pose * q_roll: Ry(pitch) Rz(yaw) Rx(roll), roll about the platform's x
        rx, rw = math.sin(roll / 2), math.cos(roll / 2)
        q = (w * rx + x * rw, y * rw + z * rx, z * rw - y * rx, w * rw - x * rx)
        if refused:
            with pytest.raises(ValueError, match="roll the mechanism cannot make"):
                pitch_yaw_from_quaternion(*q)
        else:
            np.testing.assert_allclose(pitch_yaw_from_quaternion(*q), (0.1, -0.2), atol=1e-7)
    with pytest.raises(ValueError, match="not a unit quaternion"):
        pitch_yaw_from_quaternion(1.01 * x, 1.01 * y, 1.01 * z, 1.01 * w)
    with pytest.raises(ValueError, match="not a unit quaternion"):
        pitch_yaw_from_quaternion(x, y, z, math.nan)
    scaled = [(1 + 1e-4) * c for c in (x, y, z, w)]  # within 1e-3: normalised
    np.testing.assert_allclose(pitch_yaw_from_quaternion(*scaled), (0.1, -0.2), atol=1e-12)


# --------------------------------------------------------------------------- #
# plan_pose_command
# --------------------------------------------------------------------------- #


def test_a_pose_command_from_a_hold_is_smooth_and_ends_at_rest_on_target(geometry, first):
    assert first.start_s == 0.2 and first.period_s == PERIOD_S
    assert first.source == "pose command"
    t, poses, v, a = joint_motion(geometry, first, 0.0, first.end_s + 0.2)
    before = poses[t < 0.2 - 1e-9]
    np.testing.assert_array_equal(before, np.broadcast_to(geometry.home_pose, before.shape))
    speed, accel = np.abs(v).max(), np.abs(a).max()
    assert speed <= LIMITS.max_joint_speed_m_s, speed  # measured 0.080 m/s
    assert accel <= LIMITS.max_joint_acceleration_m_s2, accel  # measured 0.27 m/s^2
    assert speed >= 0.5 * LIMITS.max_joint_speed_m_s, "as slow as the limits need, not slower"
    np.testing.assert_allclose(first.pose(first.end_s), TARGET_A, rtol=0, atol=1e-9)
    np.testing.assert_allclose(first.pose(first.end_s + 5.0), TARGET_A, rtol=0, atol=1e-9)
    end_speed = end_joint_speed(geometry, first)
    assert end_speed <= 1e-5, end_speed  # at rest: measured 1.4e-7 m/s over the last cycle
    assert np.abs(v[t[1:] > first.end_s + PERIOD_S]).max() == 0.0


def test_a_pose_command_handing_over_mid_motion_is_continuous(geometry, first, second):
    start = second.start_s
    assert second.previous is first
    np.testing.assert_allclose(second.pose(start), first.pose(start), rtol=0, atol=1e-12)
    # The velocity at the hand-over is first's (backward differences over one period).
    v_first = (first.pose(start) - first.pose(start - PERIOD_S)) / PERIOD_S
    v_second = (second.pose(start + PERIOD_S) - second.pose(start)) / PERIOD_S
    assert np.abs(v_first).max() > 0.01, "it really hands over in motion"
    np.testing.assert_allclose(v_second, v_first, rtol=0, atol=5e-4)  # measured 9e-5
    _, _, v, a = joint_motion(geometry, second, start - 0.2, second.end_s + 0.2)
    speed, accel = np.abs(v).max(), np.abs(a).max()
    assert speed <= LIMITS.max_joint_speed_m_s, speed  # measured 0.088 m/s
    assert accel <= LIMITS.max_joint_acceleration_m_s2, accel  # measured 0.93 m/s^2
    np.testing.assert_allclose(second.pose(second.end_s + 1.0), TARGET_B, rtol=0, atol=1e-9)
    assert end_joint_speed(geometry, second) <= 1e-5


def test_an_unreachable_pose_command_is_refused(geometry):
    with pytest.raises(TrajectoryError, match="out of reach"):
        plan_pose_command(
            geometry, Hold(geometry.home_pose), 0.1, [0.0, 1.5, 0.0, 0.0], period_s=PERIOD_S
        )
    with pytest.raises(TrajectoryError, match="singularity"):  # reachable, too near one
        plan_pose_command(
            geometry, Hold(geometry.home_pose), 0.1, [0.02, 0.665, 0.1, 0.05], period_s=PERIOD_S
        )


# --------------------------------------------------------------------------- #
# plan_joint_trajectory
# --------------------------------------------------------------------------- #


def test_a_joint_trajectory_ends_at_its_last_waypoint(geometry):
    poses = geometry.home_pose + np.array(
        [[0.0, 0.01, 0.0, 0.02], [0.005, 0.02, 0.02, 0.03], [0.0, 0.015, 0.01, 0.0]]
    )
    q = inverse(geometry, poses).q
    table = plan_joint_trajectory(
        geometry, Hold(geometry.home_pose), 0.3, [1.0, 2.0, 3.0], q, period_s=PERIOD_S
    )
    assert (table.start_s, table.source) == (0.3, "joint trajectory")
    assert table.end_s == pytest.approx(3.3, abs=1e-9)
    last = forward(geometry, q[-1], guess=poses[-1]).pose
    error = np.abs(table.pose(table.end_s + 1.0) - last).max()
    assert error <= 1e-6, error  # measured 9e-15
    np.testing.assert_allclose(table.pose(0.3), geometry.home_pose, rtol=0, atol=1e-12)
    _, _, v, a = joint_motion(geometry, table, 0.0, 3.5)
    assert np.abs(v).max() <= LIMITS.max_joint_speed_m_s
    assert np.abs(a).max() <= LIMITS.max_joint_acceleration_m_s2
    # Through the waypoints: the joints at each waypoint's time (the pose spline
    # between forward() knots every 10 ms is within far less than a micrometre).
    for k, tk in enumerate((1.0, 2.0)):
        q_at = inverse(geometry, table.pose(0.3 + tk))
        assert np.abs(q_at - q[k]).max() <= 1e-6


@pytest.mark.parametrize(
    ("times", "q_of", "match"),
    [
        ([1.0, 1.0], lambda q: [q, q], "increasing"),
        ([2.0, 1.0], lambda q: [q, q], "increasing"),
        ([0.0, 1.0], lambda q: [q, q], "increasing"),
        (
            [1.0, 2.0],
            lambda q: [q, q + np.array([0.0, 0.0, 0.0, 0.5])],
            "point 1: .* outside the strokes",
        ),
        ([1.0, 2.0], lambda q: [q[:3], q[:3]], "n x 4"),
        ([1.0, 2.0], lambda q: [q], "n x 4"),
        ([1.0, 2.0], lambda q: [q, q * math.nan], "finite"),
        ([200.0], lambda q: [q], "more than 120"),
    ],
)
def test_bad_joint_trajectories_are_refused(geometry, times, q_of, match):
    q = inverse(geometry, geometry.home_pose)
    with pytest.raises(TrajectoryError, match=match):
        plan_joint_trajectory(
            geometry, Hold(geometry.home_pose), 0.1, times, np.array(q_of(q)), period_s=PERIOD_S
        )


# --------------------------------------------------------------------------- #
# ExternalReference and its inboxes
# --------------------------------------------------------------------------- #


def external(robot, inbox, clock) -> ExternalReference:
    c = ExternalReference("reference")
    assert c.configure({"clock": clock, "robot": robot, "reference_inbox": inbox})
    assert c.start()
    return c


def max_joint_step(geometry, poses: np.ndarray) -> float:
    """The largest joint motion between two consecutive cycles, m."""
    return float(np.abs(np.diff(inverse(geometry, poses).q, axis=0)).max())


STEP_M = LIMITS.max_joint_speed_m_s * PERIOD_S
"""No step: no joint moves more in one cycle than the speed limit allows."""


def run_cycles(component, clock, k_from: int, k_to: int) -> np.ndarray:
    out = []
    for k in range(k_from, k_to):
        clock.now_s = k * PERIOD_S
        component.update()
        out.append(component.output("pose_ref").value.copy())
    return np.array(out)


def test_external_reference_holds_adopts_ahead_and_counts_late(robot, geometry, first):
    clock = Clock(PERIOD_S)
    inbox = ReferenceInbox()
    c = external(robot, inbox, clock)
    assert isinstance(inbox.active, Hold)
    held = run_cycles(c, clock, 0, 100)
    np.testing.assert_array_equal(held, np.broadcast_to(geometry.home_pose, held.shape))
    inbox.pending = first  # starts at 0.2 s, the clock is at 0.099 s: ahead
    poses = run_cycles(c, clock, 100, 1500)
    assert (inbox.adopted, inbox.late) == (1, 0)
    assert inbox.active is first and c.trajectory is first
    assert first.previous is None, "let go once past its start"
    expected = np.array([first.pose(k * PERIOD_S) for k in range(100, 1500)])
    np.testing.assert_array_equal(poses, expected)
    step = max_joint_step(geometry, np.vstack([held, poses]))
    assert 0.5 * STEP_M <= step <= STEP_M, step  # it moves, and no step at the adoption
    np.testing.assert_allclose(poses[-1], TARGET_A, atol=1e-9)

    # A reference whose start the clock has passed is late: counted, not adopted.
    late = plan_pose_command(geometry, first, 1.45, TARGET_B, period_s=PERIOD_S)
    inbox.pending = late
    after = run_cycles(c, clock, 1500, 1600)
    assert (inbox.adopted, inbox.late) == (1, 1)
    assert inbox.active is first
    np.testing.assert_allclose(after, np.broadcast_to(TARGET_A, after.shape), atol=1e-9)
    run_cycles(c, clock, 1600, 1610)  # the same pending again is not counted twice
    assert (inbox.adopted, inbox.late) == (1, 1)
    assert c.state is ComponentState.RUNNING


def write_command(block: SharedBlock, table: SampledTrajectory, seq: int, based_on: int) -> None:
    """The block the sidecar writes: ``seq, based_on, start_s, period_s, n, 0, 0, 0`` + poses."""
    header = [seq, based_on, table.start_s, table.period_s, table.poses.shape[0], 0, 0, 0]
    block.write(np.concatenate([np.array(header, dtype=np.float64), table.poses.ravel()]))


def test_shared_inbox_adopts_only_commands_planned_from_the_active_reference(robot, geometry):
    commands = SharedBlock(new_name("cmd"), COMMAND_BYTES, create=True)
    acks = SharedBlock(new_name("ack"), 64, create=True)
    try:
        hold = Hold(geometry.home_pose)
        inbox = SharedReferenceInbox(commands, acks, hold)
        assert inbox.pending is None

        def acked():
            raw = acks.read_new()
            return None if raw is None else np.frombuffer(raw, dtype=np.int64).tolist()

        assert acked() == [0, 0, 0]
        clock = Clock(PERIOD_S)
        c = external(robot, inbox, clock)
        run_cycles(c, clock, 0, 50)
        one = plan_pose_command(geometry, hold, 0.1, TARGET_A, period_s=PERIOD_S)
        write_command(commands, one, seq=1, based_on=0)
        poses = run_cycles(c, clock, 50, 600)
        assert (inbox.adopted, inbox.late) == (1, 0)
        assert acked() == [1, 1, 0]
        assert c.trajectory.seq == 1 and c.trajectory.based_on == 0
        np.testing.assert_array_equal(poses, [one.pose(k * PERIOD_S) for k in range(50, 600)])

        # Planned from the hold (seq 0) while the loop follows seq 1: never adopted,
        # however far ahead it starts.
        stale = plan_pose_command(geometry, hold, 1.0, TARGET_B, period_s=PERIOD_S)
        write_command(commands, stale, seq=2, based_on=0)
        poses = before = run_cycles(c, clock, 600, 1300)
        assert (inbox.adopted, inbox.late) == (1, 1)
        assert acked() == [1, 1, 1]
        np.testing.assert_array_equal(poses, [one.pose(k * PERIOD_S) for k in range(600, 1300)])

        # Planned from seq 1: adopted, and it takes over without a step.
        good = plan_pose_command(geometry, one, 1.4, TARGET_B, period_s=PERIOD_S)
        write_command(commands, good, seq=3, based_on=1)
        poses = run_cycles(c, clock, 1300, 2500)
        assert (inbox.adopted, inbox.late) == (2, 1)
        assert acked() == [3, 2, 1]
        expected = np.array([good.pose(k * PERIOD_S) for k in range(1300, 2500)])
        np.testing.assert_allclose(poses, expected, rtol=0, atol=1e-15)
        assert max_joint_step(geometry, np.vstack([before, poses])) <= STEP_M
        np.testing.assert_allclose(poses[-1], TARGET_B, atol=1e-9)
    finally:
        commands.close()
        acks.close()


# --------------------------------------------------------------------------- #
# ROS 2 messages into commands
# --------------------------------------------------------------------------- #


def pose_message(x=0.01, y=0.0, z=0.66, pitch=0.05, yaw=-0.03, frame="base", q=None):
    qx, qy, qz, qw = q if q is not None else pose_quaternion(pitch, yaw)
    return msg.PoseStamped(
        header=msg.Header(frame_id=frame),
        pose=msg.Pose(
            position=msg.Point(x=x, y=y, z=z), orientation=msg.Quaternion(x=qx, y=qy, z=qz, w=qw)
        ),
    )


def test_pose_of_a_valid_message():
    np.testing.assert_allclose(pose_of(pose_message()), [0.01, 0.66, 0.05, -0.03], atol=1e-14)
    np.testing.assert_allclose(pose_of(pose_message(frame="")), [0.01, 0.66, 0.05, -0.03])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"frame": "world"}, "frame 'world': only 'base'"),
        ({"y": 0.01}, "y = 0.01 m"),
        ({"x": math.nan}, "non-finite"),
        ({"q": (math.sin(0.005), 0.0, 0.0, math.cos(0.005))}, "roll"),
        ({"q": (0.0, 0.0, 0.0, 2.0)}, "unit quaternion"),
    ],
)
def test_pose_of_refuses_what_the_platform_cannot_do(kwargs, match):
    with pytest.raises(ValueError, match=match):
        pose_of(pose_message(**kwargs))


def trajectory_message(names, points):
    return msg.JointTrajectory(
        joint_names=list(names),
        points=[
            msg.JointTrajectoryPoint(
                positions=list(p), time_from_start=msg.Duration(sec=int(t), nanosec=ns)
            )
            for t, ns, p in points
        ],
    )


def test_joint_waypoints_reorders_to_the_actuated_joints():
    message = trajectory_message(
        ["q42", "q13", "q33", "q23"],
        [(1, 500_000_000, [0.6, 0.7, 0.72, 0.71]), (3, 0, [0.61, 0.75, 0.73, 0.74])],
    )
    times, q = joint_waypoints(message)
    np.testing.assert_array_equal(times, [1.5, 3.0])
    np.testing.assert_array_equal(q, [[0.7, 0.71, 0.72, 0.6], [0.75, 0.74, 0.73, 0.61]])


@pytest.mark.parametrize(
    ("names", "points", "match"),
    [
        (
            ["q13", "q23", "q33", "q41"],
            [(1, 0, [0.7] * 4)],
            r"names \['q13', 'q23', 'q33', 'q41'\]",
        ),
        (["q13", "q23", "q33"], [(1, 0, [0.7] * 3)], "expected the actuated"),
        (["q13", "q13", "q33", "q42"], [(1, 0, [0.7] * 4)], "expected the actuated"),
        (["q13", "q23", "q33", "q42"], [], "no points"),
        (["q13", "q23", "q33", "q42"], [(1, 0, [0.7] * 4), (2, 0, [0.7] * 3)], "point 1: 3"),
    ],
)
def test_joint_waypoints_refuses_wrong_messages(names, points, match):
    with pytest.raises(ValueError, match=match):
        joint_waypoints(trajectory_message(names, points))
