"""The dynamic model's cost, as ratios to ``rehabpm.kinematics.inverse`` in the same run.

Times, on the chosen robot at poses of its home region (median of ``--repeats``
rounds, each the mean of ``--number`` calls):

1. one pose: ``inverse`` (its scalar fast path), ``gravity_forces``, ``inverse_dynamics``;
2. a batch of ``--batch`` poses (default 1000): the same three.

Prints the medians and each dynamic call's ratio to ``inverse`` of the same
size. It measures, it does not assert (``benchmarks/README.md``).

Run: ``python benchmarks/bench_dynamics.py [--robot paper] [--batch 1000]``.
"""

from __future__ import annotations

import argparse
import statistics
import timeit

import numpy as np

from rehabpm.dynamics import gravity_forces, inverse_dynamics
from rehabpm.kinematics import inverse
from rehabpm.robot import Robot


def median_s(call, number: int, repeats: int) -> float:
    return statistics.median(t / number for t in timeit.repeat(call, number=number, repeat=repeats))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default="paper")
    parser.add_argument("--batch", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--number", type=int, default=200)
    args = parser.parse_args()
    robot = Robot.load(args.robot)
    home = robot.geometry.home_pose
    rng = np.random.default_rng(0)
    poses = home + rng.uniform(0.0, 1.0, (args.batch, 4)) * np.array([0.01, 0.02, 0.02, 0.02])
    v = rng.normal(size=poses.shape) * 0.1
    a = rng.normal(size=poses.shape)
    pose, pose_dot, pose_ddot = poses[0].copy(), v[0].copy(), a[0].copy()
    few = max(1, args.number // 20)
    cases = [
        ("single", "inverse", lambda: inverse(robot.geometry, pose), args.number),
        ("single", "gravity_forces", lambda: gravity_forces(robot, pose), args.number),
        ("single", "inverse_dynamics",
         lambda: inverse_dynamics(robot, pose, pose_dot, pose_ddot), args.number),
        ("batch", "inverse", lambda: inverse(robot.geometry, poses), few),
        ("batch", "gravity_forces", lambda: gravity_forces(robot, poses), few),
        ("batch", "inverse_dynamics", lambda: inverse_dynamics(robot, poses, v, a), few),
    ]  # fmt: skip
    rows = [
        (size, name, median_s(call, number, args.repeats)) for size, name, call, number in cases
    ]
    reference = {size: t for size, name, t in rows if name == "inverse"}
    print(f"robot {args.robot}, batch {args.batch}, medians of {args.repeats} rounds")
    for size, name, t in rows:
        label = f"{size} ({args.batch})" if size == "batch" else size
        print(f"{label:14s} {name:18s} {t * 1e6:10.1f} us   x{t / reference[size]:7.1f} inverse")


if __name__ == "__main__":
    main()
