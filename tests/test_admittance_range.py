"""Admittance over the exercise's whole range (issue 25).

A patient pushes, pulls, and pushes and pulls (up to 40 N m at the knee) in the active
knee flexion-extension on the default robot. The box the patient may move the robot in is
the exercise's knee range (65-82 deg here); the admittance brakes only within its stated
braking distance of a bound. Mass and damping are fitted by least squares from the
recorded ``/wrench`` and ``/pose_reference`` where the reference is farther than that
distance from every bound, by this module's own code (not the product's metrics), and
must be the configured ones within 10 %.

Before issue 25 the same fit over the whole recording, braking zones included, came out
34-41 % off on the lab's configuration with a 12 N m pusher (the issue's finding): the
box then was a fixed band around the path and a push spent most of its time braking at
its edges. With these profiles the whole-recording fit is still off (the mass comes out
negative): the braking zones are not the law, which is why they are left out.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from rehabpm.exercises import DEFAULT_ROBOT, run_exercise
from rehabpm.recording.reader import read_arrays
from test_exercises_voluntary import pushing_patient

KNEE_RANGE = {"knee_min_deg": 65.0, "knee_max_deg": 82.0}
PROFILES = {
    "push": [[0, 0], [2.5, 0], [4.5, 40], [5.5, 40], [6.5, 0]],
    "pull": [[0, 0], [2.5, 0], [4.5, -40], [5.5, -40], [6.5, 0]],
    "push_pull": [[0, 0], [2.5, 0], [3.5, 25], [4.5, 25], [5.0, 0], [6.5, -40], [7.5, -40],
                  [8.5, 0], [9.5, 20], [10.5, 0]],
}  # fmt: skip
"""Knee extension torque in time (N m; negative: flexion): relaxed for the tare and the
settle, then the effort (the push-pull goes through the whole range and back)."""
MASS_KG = [200.0, 200.0]
"""The lab's active set on x and z."""
DAMPING_N_S_PER_M = {"push": [2026.2, 2052.4], "pull": [2026.2, 2052.4],
                     "push_pull": [2026.2, 2052.4]}  # fmt: skip
"""Configured on x and z: the active set's 894 raised so that the 40 N m peak's force
(up to 114 N on x at the range's extended end, knee 65 deg) moves the platform at 75 % of
the 0.08 m/s speed limit (the plan's note says so). The push-pull's peak is its 40 N m
pull; the push's and the pull's are 40 N m: the same damping."""


def _fit(time_s, force, position, rows):
    """``(M, D)`` of ``F = M a + D v`` by least squares over ``rows`` (central differences;
    a row's neighbours must be in too)."""
    v = (position[2:] - position[:-2]) / (time_s[2:] - time_s[:-2])
    dt = np.diff(time_s)
    a = (position[2:] - position[1:-1]) / dt[1:] - (position[1:-1] - position[:-2]) / dt[:-1]
    a /= 0.5 * (time_s[2:] - time_s[:-2])
    use = rows[1:-1] & rows[:-2] & rows[2:]
    (m, d), *_ = np.linalg.lstsq(np.stack([a[use], v[use]], axis=1), force[1:-1][use], rcond=None)
    return float(m), float(d)


@pytest.mark.parametrize("profile", sorted(PROFILES))
def test_the_configured_mass_and_damping_hold_outside_the_braking_zones(tmp_path, profile):
    patient = pushing_patient(tmp_path, "P-0040", PROFILES[profile])
    result = run_exercise(
        "knee_flexion_extension", patient, robot=DEFAULT_ROBOT, mode="active",
        parameters={**KNEE_RANGE, "repetitions": 1, "warmup_repetitions": 0}, duration_s=11.0,
        out_dir=tmp_path / "run", report=False,
    )  # fmt: skip
    summary = result.run.summary
    assert summary.status.value == "completed"
    assert summary.safety.events == ()
    admittance = {c.name: c for c in result.run.graph.order}["admittance"]
    # Nothing but the box's bounds limited the pose: no IK refusal, no stroke, no block.
    assert (admittance.ik_rejections, admittance.stroke_brakings,
            admittance.blocked_brakings) == (0, 0, 0)  # fmt: skip
    experiment = json.loads((tmp_path / "run" / "experiment.json").read_text())
    configured = experiment["admittance"]
    assert configured["mass"][:2] == MASS_KG
    assert configured["damping"][:2] == pytest.approx(DAMPING_N_S_PER_M[profile], abs=0.1)
    assert configured["stiffness"][:2] == [0.0, 0.0]
    box = experiment["admittance_box"]
    # The box is the knee range's: its x and z extremes are the path's ends.
    ends = result.plan.path[[0, -1]]
    np.testing.assert_allclose(box["pose_min"][:2], ends[:, :2].min(axis=0), atol=1e-12)
    np.testing.assert_allclose(box["pose_max"][:2], ends[:, :2].max(axis=0), atol=1e-12)
    assert box["pose_min"][2:] == box["pose_max"][2:] == [0.0, 0.0]  # pitch and yaw held

    arrays = read_arrays(tmp_path / "run" / "recording", topics=["/wrench", "/pose_reference"])
    wrench, reference = arrays["/wrench"], arrays["/pose_reference"]
    t = (wrench.stamp_ns - wrench.stamp_ns[0]) * 1e-9
    assert np.array_equal(wrench.stamp_ns, reference.stamp_ns)
    force = wrench.fields["force"][:, [0, 2]]
    pose = reference.fields["position"][:, [0, 2]]
    lo, hi = np.array(box["pose_min"][:2]), np.array(box["pose_max"][:2])
    distance = np.array(box["braking_distance"][:2])
    assert distance == pytest.approx(0.08**2 / (2 * 0.5) + 0.5 * 0.08 * 1e-3)
    free = np.all((pose - lo > distance) & (hi - pose > distance), axis=1)
    assert free.sum() > 2000  # seconds of motion and rest away from every bound
    for k, axis in enumerate("xz"):
        moved = np.ptp(pose[free, k])
        assert moved > 0.3 * (hi[k] - lo[k] - 2 * distance[k]), axis  # across the range
        m, d = _fit(t, force[:, k], pose[:, k], free)
        assert m == pytest.approx(configured["mass"][k], rel=0.10), (axis, m)
        assert d == pytest.approx(configured["damping"][k], rel=0.10), (axis, d)
        # The product's own metric says the same.
        fit = result.metrics["admittance_fit"][axis]
        assert fit["outside_braking_zones"] is True
        assert fit["damping"] == pytest.approx(d, rel=1e-9)
