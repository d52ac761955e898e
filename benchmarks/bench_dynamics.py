"""The dynamic model's cost, as ratios to ``rehabpm.kinematics.inverse`` in the same run.

An absolute time measures the machine as much as the code; the ratio to one
single-pose ``inverse`` call (a closed form whose cost is stable) does not.

1. ``DynamicsModel`` (one sample per call, the control loop's form):
   ``gravity``, ``inverse``, ``joint_forces``, ``joint_mass_matrix``, each
   over ``--poses`` seeded random states of the robot's home region;
2. the vectorised functions on one pose (``gravity_forces``, ``inverse_dynamics``);
3. the vectorised functions on a batch of ``--batch`` poses (ratio to a batch ``inverse``).

Each round (``--repeats``) times every case as the mean of ``--number`` calls,
the reference ``inverse`` among them, the cases in turn, so that a change of
clock or load during the run affects the reference and the cases alike. The
ratio of a round is the case's mean over that round's reference; the script
prints the median and the worst (largest) ratio over the rounds, and the
machine (``uname -m``, the CPU model of ``/proc/cpuinfo``, the CPU count). It
measures, it does not assert (``benchmarks/README.md``).

Run: ``python benchmarks/bench_dynamics.py [--robot paper] [--repeats 15]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import numpy as np

from bench_kinematics import machine_info
from rehabpm.dynamics import DynamicsModel, gravity_forces, inverse_dynamics
from rehabpm.kinematics import inverse, inverse_full, jacobian
from rehabpm.robot import Robot

HOME_BOX = {
    # (low, high) of (x, z, pitch, yaw), m and rad: tests/strategies.py's HOME_REGIONS.
    "paper": ((-0.02, 0.64, -0.05, -0.05), (0.05, 0.75, 0.08, 0.05)),
    "upv_lab_config1": ((-0.10, 0.65, -0.05, -0.20), (0.10, 0.72, 0.15, 0.15)),
    "upv_5p_config1": ((-0.10, 0.88, -0.05, -0.15), (0.10, 0.98, 0.15, 0.10)),
}


def states(robot: Robot, n: int, seed: int = 0):
    """``n`` accepted poses with rates and accelerations, and their joint rates; lists."""
    rng = np.random.default_rng(seed)
    low, high = (np.array(v) for v in HOME_BOX.get(robot.name, HOME_BOX["paper"]))
    poses = rng.uniform(low, high, (8 * n, 4))
    poses = poses[inverse_full(robot.geometry, poses).status == 0][:n]
    v = rng.uniform(-1.0, 1.0, poses.shape) * np.array([0.3, 0.3, 1.0, 1.0])
    a = rng.uniform(-1.0, 1.0, poses.shape) * np.array([2.0, 2.0, 5.0, 5.0])
    q_dot = np.einsum("nij,nj->ni", jacobian(robot.geometry, poses), v)
    return poses, v, a, q_dot


def mean_call_s(call, args: list[tuple], number: int) -> float:
    """Mean time of ``call(*args[k])`` over ``number`` calls cycling through ``args``."""
    m = len(args)
    t0 = time.perf_counter()
    for k in range(number):
        call(*args[k % m])
    return (time.perf_counter() - t0) / number


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default="paper")
    parser.add_argument("--batch", type=int, default=1000)
    parser.add_argument("--poses", type=int, default=50)
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--number", type=int, default=400)
    args = parser.parse_args()
    robot = Robot.load(args.robot)
    g = robot.geometry
    model = DynamicsModel(robot)
    poses, v, a, q_dot = states(robot, args.poses)
    one = [tuple(x.tolist() for x in row) for row in zip(poses, v, a, q_dot, strict=True)]
    batch_poses, batch_v, batch_a, _ = states(robot, args.batch, seed=1)
    few = max(1, args.number // 40)
    single = [(p,) for p, *_ in one]
    single_np = [(np.array(p),) for p, *_ in one]
    cases = [
        # (group, name, call, arguments, calls per round); the reference first in each group
        ("one pose", "inverse", lambda p: inverse(g, p), single_np, args.number),
        ("one pose", "DynamicsModel.gravity", model.gravity, single, args.number),
        ("one pose", "DynamicsModel.inverse", model.inverse,
         [(p, vv, aa) for p, vv, aa, _ in one], args.number),
        ("one pose", "DynamicsModel.joint_forces", model.joint_forces,
         [(p, qd, aa) for p, _, aa, qd in one], args.number),
        ("one pose", "DynamicsModel.joint_mass_matrix", model.joint_mass_matrix, single,
         max(1, args.number // 4)),
        ("one pose", "gravity_forces", lambda p: gravity_forces(robot, p), single_np,
         max(1, args.number // 4)),
        ("one pose", "inverse_dynamics", lambda p, vv, aa: inverse_dynamics(robot, p, vv, aa),
         [(np.array(p), np.array(vv), np.array(aa)) for p, vv, aa, _ in one],
         max(1, args.number // 4)),
        (f"batch of {len(batch_poses)}", "inverse", lambda: inverse(g, batch_poses), [()], few),
        (f"batch of {len(batch_poses)}", "gravity_forces",
         lambda: gravity_forces(robot, batch_poses), [()], few),
        (f"batch of {len(batch_poses)}", "inverse_dynamics",
         lambda: inverse_dynamics(robot, batch_poses, batch_v, batch_a), [()], few),
    ]  # fmt: skip
    for _, _, call, arguments, _ in cases:  # warm up
        mean_call_s(call, arguments, min(20, len(arguments)))
    rounds = {(group, name): [] for group, name, *_ in cases}
    for _ in range(args.repeats):
        for group, name, call, arguments, number in cases:
            rounds[group, name].append(mean_call_s(call, arguments, number))
    print(
        f"machine: {platform.machine()}, {machine_info()['cpu_model']}, {os.cpu_count()} CPU(s); "
        f"robot {args.robot}; {args.repeats} rounds; {len(one)} states per single-pose case"
    )
    print(f"{'':28s} {'case':34s} {'median':>10s} {'ratio':>7s} {'worst':>7s}")
    for group, name, *_ in cases:
        reference = rounds[group, "inverse"]
        times = rounds[group, name]
        ratios = [t / r for t, r in zip(times, reference, strict=True)]
        print(
            f"{group:28s} {name:34s} {statistics.median(times) * 1e6:8.1f}us "
            f"x{statistics.median(ratios):6.1f} x{max(ratios):6.1f}"
        )


if __name__ == "__main__":
    main()
