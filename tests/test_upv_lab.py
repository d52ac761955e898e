"""The UPV lab's real reference trajectory TRR8 (geometry configuration 1).

Rows hold the Cartesian reference and the joint reference the lab computed
with its own inverse kinematics, rounded to 1e-6 (shared/data/upv-lab).
"""

from __future__ import annotations

import numpy as np

from rehabpm.geometry import Geometry
from rehabpm.kinematics import forward, inverse
from strategies import assert_within


def test_inverse_reproduces_every_joint_row(upv_lab_trajectory) -> None:
    cart, joints = upv_lab_trajectory
    result = inverse(Geometry.upv_lab_config1(), cart)
    assert result.ok.all()  # every row of the lab's trajectory is within our limits
    assert_within(result.q, joints, 2e-6)


def test_forward_reproduces_every_cartesian_row(upv_lab_trajectory) -> None:
    cart, joints = upv_lab_trajectory
    g = Geometry.upv_lab_config1()
    from_home = forward(g, joints)
    assert from_home.converged.all()
    assert_within(from_home.pose, cart, 5e-5)
    # As a control loop would: each row warm-started from the previous solution.
    pose = from_home.pose[0]
    worst = 0.0
    for k in range(0, len(joints), 7):
        result = forward(g, joints[k], pose)
        assert result.converged
        pose = result.pose
        worst = max(worst, float(np.max(np.abs(pose - cart[k]))))
    assert worst <= 5e-5
