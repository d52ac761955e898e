"""Example 1: inverse and forward kinematics of the paper's robot, one pose and a batch.

Run: .venv/bin/python examples/01_inverse_forward.py
"""

import numpy as np

from rehabpm.geometry import Geometry
from rehabpm.kinematics import Status, forward, inverse, singularity_indices


def main() -> None:
    robot = Geometry.paper()
    pose = np.array([0.02, 0.68, 0.05, -0.03])  # x [m], z [m], pitch [rad], yaw [rad]

    q = inverse(robot, pose)  # one pose: an array, or an exception that says why
    print("q (m):", q.round(6))

    result = forward(robot, q)  # no guess: the solution in the home working mode
    print("pose back:", result.pose.round(9), "converged:", result.converged)
    assert result.converged and np.max(np.abs(result.pose - pose)) < 1e-10

    det, cond = singularity_indices(robot, pose)
    print(f"det J = {det:.3e}, cond J = {cond:.1f}")

    # A batch: a per-sample status instead of exceptions.
    poses = np.array([[0.0, 0.70, 0.0, 0.0], [0.0, 0.50, 0.0, 0.0]])
    batch = inverse(robot, poses)
    for p, code in zip(poses, batch.status, strict=True):
        print(p, Status(int(code)).name)
    assert batch.status.tolist() == [Status.OK, Status.STROKE_LIMIT]


if __name__ == "__main__":
    main()
