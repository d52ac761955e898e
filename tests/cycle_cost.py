"""The cost of a component's cycle as a ratio to a reference timed in the same run.

An absolute bound in microseconds measures the machine as much as the code; the
ratio to ``rehabpm.kinematics.inverse`` on one pose (a closed form whose cost is
stable) does not. The two are timed alternately, call by call, so that a change
of clock frequency or load during the measurement affects both alike.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from rehabpm.kinematics import inverse
from rehabpm.robot import Robot


def median_cost_ratio(update: Callable[[], object], robot: Robot, *, calls: int = 2000) -> float:
    """Median time of ``update()`` over the median time of ``inverse`` on the home pose."""
    geometry, pose = robot.geometry, robot.geometry.home_pose
    update_s, reference_s = [], []
    for _ in range(calls):
        t0 = time.perf_counter()
        update()
        t1 = time.perf_counter()
        inverse(geometry, pose)
        t2 = time.perf_counter()
        update_s.append(t1 - t0)
        reference_s.append(t2 - t1)
    return float(np.median(update_s) / np.median(reference_s))
