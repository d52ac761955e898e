"""The generated MJCF: its body frames are the kinematics' DH frames; export and render."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from rehabpm.cli import app
from rehabpm.kinematics import inverse_full, limb_frames, transform_f_m
from rehabpm.robot import Robot
from rehabpm.twin import Twin, build_mjcf
from rehabpm.twin.render import gl_unavailable_reason, render_rgb
from strategies import HOME_REGIONS

runner = CliRunner()


@pytest.mark.parametrize("name", ["paper", "upv_lab_config1", "upv_5p_config1"])
def test_body_frames_are_the_dh_frames(name):
    robot = Robot.load(name)
    twin = Twin(robot)
    low, high = (np.array(b) for b in HOME_REGIONS[name])
    for pose in low + (high - low) * np.random.default_rng(5).random((10, 4)):
        twin.reset(pose)
        bodies = twin.body_transforms()
        frames = limb_frames(robot.geometry, inverse_full(robot.geometry, pose))
        expected = {"platform": transform_f_m(pose), "rpu_body": frames.rpu[1],
                    "rpu_rod": frames.rpu[2], "rpu_cross": frames.rpu[3]}  # fmt: skip
        for i in range(3):
            expected[f"ups{i + 1}_cross"] = frames.ups[i, 1]
            expected[f"ups{i + 1}_body"] = frames.ups[i, 2]
            expected[f"ups{i + 1}_rod"] = frames.ups[i, 3]
        assert set(bodies) == set(expected)
        for body, T in expected.items():
            np.testing.assert_allclose(bodies[body], T, atol=1e-12, err_msg=body)


def test_the_model_has_the_robots_drives_and_masses():
    robot = Robot.paper()
    text = build_mjcf(robot)
    for value in robot.drives.reflected_inertia_kg:
        assert f'armature="{float(value)!r}"' in text
    assert f'mass="{robot.inertia.platform.mass_kg!r}"' in text
    assert text.count("<connect ") == 3
    assert text.count('<joint name="brake') == 4
    assert 'contact="disable"' in text


def test_twin_export_writes_a_model_mujoco_loads(tmp_path):
    import mujoco

    out = tmp_path / "robot.xml"
    result = runner.invoke(app, ["twin", "export", "--out", str(out), "--robot", "upv_lab_config1"])
    assert result.exit_code == 0, result.output
    assert out.read_text() == build_mjcf(Robot.load("upv_lab_config1"))
    model = mujoco.MjModel.from_xml_path(str(out))
    assert (model.nq, model.nv, model.nu, model.neq) == (13, 13, 4, 7)


def test_twin_export_reports_a_bad_robot(tmp_path):
    result = runner.invoke(
        app, ["twin", "export", "--out", str(tmp_path / "x.xml"), "--robot", "nope"]
    )
    assert result.exit_code == 2
    assert "no bundled robot" in result.output


needs_gl = pytest.mark.skipif(
    gl_unavailable_reason() is not None, reason=f"offscreen rendering: {gl_unavailable_reason()}"
)


@needs_gl
def test_render_draws_the_robot(tmp_path):
    from matplotlib import image

    out = tmp_path / "robot.png"
    result = runner.invoke(
        app, ["render", "--pose", "0.03", "0.70", "-0.05", "0.03", "--out", str(out),
              "--width", "320", "--height", "240"],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    rgb = image.imread(out)
    assert rgb.shape[:2] == (240, 320)
    # The robot's colours are in the picture: orange platform, blue housings.
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    assert np.count_nonzero((r > 0.6) & (g < 0.55) & (b < 0.35)) > 200
    assert np.count_nonzero((b > 0.4) & (r < 0.25)) > 200


@needs_gl
def test_render_follows_the_pose():
    twin = Twin(Robot.paper())
    twin.reset([0.0, 0.64, 0.0, 0.0])
    low = render_rgb(twin, width=160, height=120)
    twin.reset([0.0, 0.75, 0.0, 0.0])
    high = render_rgb(twin, width=160, height=120)
    assert np.mean(np.abs(low.astype(int) - high.astype(int))) > 0.5


def test_render_refuses_bad_input(tmp_path):
    result = runner.invoke(
        app, ["render", "--pose", "0", "2", "0", "0", "--out", str(tmp_path / "a.png")]
    )
    assert result.exit_code == 2
    assert "not reachable" in result.output
    with pytest.raises(ValueError, match="outside"):
        render_rgb(Twin(Robot.paper()), width=5000)
