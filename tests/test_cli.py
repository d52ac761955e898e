"""The command line: numbers out, exit codes, errors as one line, negative numbers in."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import rehabpm.launch
from rehabpm.cli import app
from rehabpm.cli.run import print_run_summary
from rehabpm.geometry import Geometry, robot_file
from rehabpm.kinematics import inverse
from rehabpm.launch import is_distributed, network_options, plan_run
from rehabpm.paths import PAPER_DEPLOYMENT, deployment_file
from rehabpm.ros2.dds import NetworkError, NetworkOptions
from rehabpm.summary import RunSummary

HOME = np.array([0.0, 0.635, 0.0, 0.0])
Q_HOME_MECHANISM = np.array([0.6658, 0.6676, 0.6676, 0.635])  # MECHANISM.md, 4 decimals


def run(*args: str):
    return CliRunner().invoke(app, [str(a) for a in args])


def run_json(*args: str) -> dict:
    result = run(*args) if "--json" in args else run(*args, "--json")
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def assert_one_line_error(result, *fragments: str) -> None:
    assert result.exit_code == 2, result.output
    message = result.stderr.strip()
    assert message.startswith("error: "), message
    assert "\n" not in message, message
    assert "Traceback" not in result.output
    for fragment in fragments:
        assert fragment in message, (fragment, message)


# --------------------------------------------------------------------------- #
# ik / fk
# --------------------------------------------------------------------------- #


def test_ik_home_pose_json() -> None:
    out = run_json("ik", 0, 0.635, 0, 0)
    assert out["robot"] == "paper"
    assert out["pose"] == {"x": 0.0, "z": 0.635, "pitch": 0.0, "yaw": 0.0}
    q = np.array([out["q"][name] for name in ("q13", "q23", "q33", "q42")])
    np.testing.assert_allclose(q, Q_HOME_MECHANISM, atol=1e-4, rtol=0)
    np.testing.assert_allclose(q, inverse(Geometry.paper(), HOME), atol=1e-15, rtol=0)


def test_ik_table_shows_q_in_metres() -> None:
    result = run("ik", 0, 0.635, 0, 0)
    assert result.exit_code == 0, result.output
    for name, value in zip(
        ("q13", "q23", "q33", "q42"), inverse(Geometry.paper(), HOME), strict=True
    ):
        assert name in result.stdout
        assert f"{value:.9f}" in result.stdout


def test_ik_full_lists_every_joint_consistently() -> None:
    out = run_json("ik", 0.03, 0.7, 0.1, -0.05, "--full")
    joints = out["joints"]
    expected = [f"q{limb}{j}" for limb in (1, 2, 3) for j in range(1, 7)]
    assert list(joints) == [*expected, "q41", "q42", "q43", "q44"]
    for name in ("q13", "q23", "q33", "q42"):
        assert joints[name] == pytest.approx(out["q"][name], abs=1e-12)
    # RPU leg (table 2): q41 tilts the leg in the X-Z plane, q43 = pitch + q41, q44 = -yaw.
    assert joints["q41"] == pytest.approx(-np.arctan2(0.03, 0.7), abs=1e-12)
    assert joints["q43"] == pytest.approx(0.1 + joints["q41"], abs=1e-12)
    assert joints["q44"] == pytest.approx(0.05, abs=1e-12)


def test_fk_of_ik_returns_the_home_pose() -> None:
    q = run_json("ik", 0, 0.635, 0, 0)["q"]
    out = run_json("fk", *(repr(q[name]) for name in ("q13", "q23", "q33", "q42")))
    assert out["converged"] is True
    assert out["status"] == "OK"
    assert out["residual_m"] <= 1e-12
    pose = np.array([out["pose"][name] for name in ("x", "z", "pitch", "yaw")])
    np.testing.assert_allclose(pose, HOME, atol=1e-9, rtol=0)


def test_fk_table_reports_convergence() -> None:
    q = inverse(Geometry.paper(), HOME)
    result = run("fk", *(repr(float(v)) for v in q))
    assert result.exit_code == 0, result.output
    assert "converged: True" in result.stdout
    assert "status: OK" in result.stdout
    assert "0.635000000" in result.stdout


def test_fk_not_converged_exits_1() -> None:
    # Equal lengths of 0.7 m: within every stroke, but no assembly of the home mode.
    result = run("fk", 0.7, 0.7, 0.7, 0.7, "--json")
    assert result.exit_code == 1, result.output
    out = json.loads(result.stdout)
    assert out["converged"] is False
    assert out["status"] != "OK"


def test_fk_outside_stroke_is_an_error() -> None:
    assert_one_line_error(run("fk", 0.5, 0.7, 0.7, 0.7), "q13", "outside its stroke")


# --------------------------------------------------------------------------- #
# Negative numbers (click would read "-0.1" as an option)
# --------------------------------------------------------------------------- #

POSE = (-0.05, 0.7, -0.1, -0.05)


@pytest.mark.parametrize(
    "args",
    [
        ["ik", "-0.05", "0.7", "-0.1", "-0.05"],
        ["ik", "--json", "-0.05", "0.7", "-0.1", "-0.05"],
        ["ik", "-5e-2", "0.7", "-.1", "-0.05E0"],
        ["ik", "-0.05", "0.7", "--robot", "paper", "-0.1", "-0.05"],
        ["ik", "--json", "--", "-0.05", "0.7", "-0.1", "-0.05"],
    ],
)
def test_negative_positional_numbers(args: list[str]) -> None:
    out = run_json(*args)
    assert out["pose"] == dict(zip(("x", "z", "pitch", "yaw"), POSE, strict=True))
    expected = inverse(Geometry.paper(), np.array(POSE))
    q = np.array([out["q"][name] for name in ("q13", "q23", "q33", "q42")])
    np.testing.assert_allclose(q, expected, atol=1e-15, rtol=0)


def test_the_documented_negative_example_reaches_the_kinematics() -> None:
    # `rehabpm ik 0 0.635 -0.1 0` parses; the pose itself is below q13's stroke.
    assert_one_line_error(
        run("ik", 0, 0.635, -0.1, 0), "pitch=-0.1", "STROKE_LIMIT", "q13 = 0.647045 m"
    )


@pytest.mark.parametrize("guess_form", ["spaced", "equals"])
def test_fk_negative_guess(guess_form: str) -> None:
    q = [repr(float(v)) for v in inverse(Geometry.paper(), HOME)]
    guess = ["-0.01", "0.64", "-0.02", "0.01"]
    if guess_form == "spaced":
        option = ["--guess", *guess]
    else:
        option = [f"--guess={guess[0]}", *guess[1:]]
    out = run_json("fk", *q, *option)
    assert out["guess"] == {"x": -0.01, "z": 0.64, "pitch": -0.02, "yaw": 0.01}
    pose = np.array([out["pose"][name] for name in ("x", "z", "pitch", "yaw")])
    np.testing.assert_allclose(pose, HOME, atol=1e-9, rtol=0)


def test_fk_guess_with_too_few_values() -> None:
    assert_one_line_error(
        run("fk", 0.7, 0.7, 0.7, 0.7, "--guess", 0, 0.6, -0.1), "--guess", "4 values, got 3"
    )


def test_unknown_option_is_still_reported() -> None:
    result = run("ik", 0, 0.635, 0, 0, "--jsn")
    assert result.exit_code == 2
    assert "--jsn" in result.output


# --------------------------------------------------------------------------- #
# Errors: one line on stderr, exit code 2
# --------------------------------------------------------------------------- #


def test_unreachable_pose() -> None:
    assert_one_line_error(
        run("ik", 0, 1.2, 0, 0), "not reachable", "STROKE_LIMIT", "outside its stroke"
    )


def test_spherical_limit_is_named() -> None:
    assert_one_line_error(run("ik", 0, 0.75, 0.8, 0), "not reachable", "spherical joint")


@pytest.mark.parametrize(
    ("value", "fragment"), [("abc", "YAW"), ("nan", "finite"), ("inf", "finite")]
)
def test_bad_numbers(value: str, fragment: str) -> None:
    assert_one_line_error(run("ik", 0, 0.635, 0, value), fragment)


def test_broken_toml_names_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "broken.toml"
    bad.write_text('name = "broken"\n[geometry\ncentral_joint_x_m = 0.0\n', encoding="utf-8")
    assert_one_line_error(run("ik", 0, 0.635, 0, 0, "--robot", bad), str(bad), "not valid TOML")


def test_invalid_value_names_file_and_key(tmp_path: Path) -> None:
    text = robot_file("paper").read_text(encoding="utf-8")
    assert "spherical_max_deg = 38.0" in text
    bad = tmp_path / "negative_cone.toml"
    bad.write_text(text.replace("spherical_max_deg = 38.0", "spherical_max_deg = -5.0"), "utf-8")
    assert_one_line_error(
        run("fk", 0.7, 0.7, 0.7, 0.7, "--robot", bad),
        str(bad),
        "geometry.limits.spherical_max_deg",
    )


def test_missing_robot_file(tmp_path: Path) -> None:
    missing = tmp_path / "nowhere.toml"
    assert_one_line_error(run("ik", 0, 0.635, 0, 0, "--robot", missing), str(missing))


def test_unknown_bundled_name_lists_the_bundled_robots() -> None:
    assert_one_line_error(
        run("ik", 0, 0.635, 0, 0, "--robot", "no_such_robot"),
        "no_such_robot",
        "paper",
        "upv_lab_config1",
    )


@pytest.mark.parametrize("name", ["upv_lab_config1", "upv_lab_config1.toml"])
def test_robot_by_bundled_name(name: str) -> None:
    geometry = Geometry.upv_lab_config1()
    out = run_json("ik", *geometry.home_pose, "--robot", name)
    assert out["robot"] == "upv_lab_config1"
    q = np.array([out["q"][n] for n in ("q13", "q23", "q33", "q42")])
    np.testing.assert_allclose(q, inverse(geometry, geometry.home_pose), atol=1e-15, rtol=0)
    # The lab's central joint is offset (x4 = 0.15 m): q42 is not z.
    assert abs(q[3] - geometry.home_pose[1]) > 1e-3


def test_robot_by_path() -> None:
    out = run_json("ik", 0, 0.65, 0, 0, "--robot", robot_file("upv_lab_config1"))
    assert out["robot"] == "upv_lab_config1"


# --------------------------------------------------------------------------- #
# workspace, demo, help
# --------------------------------------------------------------------------- #


def test_workspace_png_and_singularity_crossings(tmp_path: Path) -> None:
    png = tmp_path / "ws.png"
    out = run_json("workspace", "--out", png)
    data = png.read_bytes()
    assert data.startswith(b"\x89PNG\r\n\x1a\n")
    assert len(data) > 20_000
    assert out["path"] == str(png)
    assert out["robot"] == "paper"
    for key in ("reachable_fraction_x_z", "reachable_fraction_yaw_pitch"):
        assert 0.1 < out[key] < 1.0
    # MECHANISM.md: at x = 0, z = 0.68 m, det J changes sign at yaw = -0.135 and
    # +0.145 rad (pitch = 0), and near pitch = +0.2 rad (yaw = 0).
    assert (out["line_x_m"], out["line_z_m"]) == (0.0, 0.68)
    yaw = np.array(out["yaw_crossings_rad"])
    assert np.min(np.abs(yaw - -0.135)) < 0.01
    assert np.min(np.abs(yaw - 0.145)) < 0.01
    pitch = np.array(out["pitch_crossings_rad"])
    assert np.min(np.abs(pitch - 0.2)) < 0.03


def test_workspace_table_output(tmp_path: Path) -> None:
    result = run("workspace", "--out", tmp_path / "ws.png", "--resolution", 41)
    assert result.exit_code == 0, result.output
    assert "-0.133" in result.stdout and "+0.147" in result.stdout
    assert "wrote" in result.stdout


def test_workspace_unwritable_output(tmp_path: Path) -> None:
    target = tmp_path / "no_such_folder" / "ws.png"
    assert_one_line_error(run("workspace", "--out", target, "--resolution", 21), str(target))


def test_demo_writes_the_workspace_figure(tmp_path: Path) -> None:
    folder = tmp_path / "demo"
    result = run("demo", "--out", folder)
    assert result.exit_code == 0, result.output
    png = folder / "workspace.png"
    assert png.read_bytes().startswith(b"\x89PNG")
    assert str(png) in result.stdout.replace("\n", "")
    assert "0.665751455" in result.stdout  # IK of home
    assert "converged: True" in result.stdout  # FK of it


COMMANDS = [
    ["ik"], ["fk"], ["workspace"], ["demo"], ["urdf"], ["render"], ["run"], ["node"],
    ["inspect"], ["report"], ["recover"], ["faults"], ["twin"], ["twin", "export"],
    ["experiment"], ["experiment", "paper"],
]  # fmt: skip


@pytest.mark.parametrize("command", [[], *COMMANDS])
def test_help(command: list[str]) -> None:
    result = run(*command, "--help")
    assert result.exit_code == 0, result.output
    assert "Usage" in result.stdout


def test_help_lists_the_commands_in_order() -> None:
    text = run("--help").stdout
    names = [c[0] for c in COMMANDS if len(c) == 1 and c[0] not in ("twin", "experiment")]
    places = [text.index(f"│ {name} ") for name in [*names, "twin", "experiment"]]
    assert places == sorted(places)


def test_the_package_loads_no_heavy_library_and_runs_as_a_module() -> None:
    # The commands that need MuJoCo, matplotlib, mcap or cyclonedds import them when they run;
    # `python -m rehabpm.cli` is how a distributed run starts its `rehabpm node` processes.
    code = (
        "import sys, rehabpm.cli; "
        "print([m for m in ('mujoco', 'matplotlib', 'mcap', 'cyclonedds') if m in sys.modules])"
    )
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert loaded.returncode == 0, loaded.stderr
    assert loaded.stdout.strip() == "[]"
    module = subprocess.run(
        [sys.executable, "-m", "rehabpm.cli", "ik", "0", "0.635", "0", "0", "--json"],
        capture_output=True,
        text=True,
    )
    assert module.returncode == 0, module.stderr
    assert json.loads(module.stdout)["robot"] == "paper"


# --------------------------------------------------------------------------- #
# run: the summary, the wiring (rehabpm.launch), distributed groups
# --------------------------------------------------------------------------- #


@pytest.fixture(scope="module")
def lockstep_run(tmp_path_factory):
    """A short lockstep run of the paper's deployment through the CLI: its output and folder."""
    out = tmp_path_factory.mktemp("run")
    result = run("run", PAPER_DEPLOYMENT, "--duration", "0.2", "--lockstep", "--out", out)
    assert result.exit_code == 0, result.output
    return result, out


def test_run_prints_the_summary_it_wrote(lockstep_run, capsys) -> None:
    result, out = lockstep_run
    assert result.stdout.startswith(
        "deployment 'paper_pid': completed, lockstep executor at 1000 Hz"
    )
    for fragment in ("tracking error", "q42", "cycle statistics", "compute", "overruns"):
        assert fragment in result.stdout
    assert f"wrote {out / 'summary.json'}" in result.stdout.replace("\n", "")
    # The summary read back from summary.json prints the same.
    summary = RunSummary.from_dict(json.loads((out / "summary.json").read_text()))
    print_run_summary(summary, out)
    assert capsys.readouterr().out == result.stdout


def test_plan_run_wires_the_ros2_bridge_only_when_asked() -> None:
    plain = plan_run(PAPER_DEPLOYMENT)
    assert plain.attachments == () and plain.realtime is None
    assert plan_run(PAPER_DEPLOYMENT, realtime=False).realtime is False
    with pytest.raises(ValueError, match="cannot be --lockstep"):
        plan_run(PAPER_DEPLOYMENT, ros2=True, realtime=False)
    with pytest.raises(NetworkError, match="domain_id 999"):
        plan_run(PAPER_DEPLOYMENT, ros2=True, network=network_options(domain_id=999))
    plan = plan_run(deployment_file("paper_pid_ros2"), ros2=True, ros2_rate_hz=20.0)
    try:
        assert plan.realtime is True
        assert [a.name for a in plan.attachments] == ["ros2"]
        assert plan.attachments[0].options.rate_hz == 20.0
        assert plan.attachments[0].options.network == NetworkOptions()
    finally:
        for attachment in plan.attachments:
            attachment.close()  # it never started: let go of its shared memory


def test_network_options() -> None:
    assert network_options() == NetworkOptions()
    assert network_options(peers=[]).peers == NetworkOptions().peers
    options = network_options(domain_id=3, interface="eth0", peers=["10.0.0.2"], multicast=True)
    assert (options.domain_id, options.interface, options.peers) == (3, "eth0", ("10.0.0.2",))
    assert options.multicast and not options.loopback_only


def test_is_distributed(tmp_path: Path) -> None:
    assert is_distributed(deployment_file("paper_pid_distributed"))
    assert not is_distributed(PAPER_DEPLOYMENT)
    assert not is_distributed(tmp_path / "nowhere.toml")  # the loader says what is wrong


def test_a_distributed_run_prints_each_group_and_fails_on_a_missing_summary(
    lockstep_run, tmp_path: Path, monkeypatch
) -> None:
    _, out = lockstep_run
    written = json.loads((out / "summary.json").read_text())

    def launch(path, *, duration_s, out_dir):  # the groups' processes, as they ended
        assert (duration_s, out_dir) == (1.0, tmp_path)
        return {
            "exit_codes": {"loop": 0, "reference": -9},
            "summaries": {"loop": written, "reference": None},
            "logs": {"loop": "", "reference": "killed\n"},
        }

    monkeypatch.setattr(rehabpm.launch, "launch", launch)
    result = run(
        "run", deployment_file("paper_pid_distributed"), "--duration", 1, "--out", tmp_path
    )
    assert result.exit_code == 1, result.output
    assert f"logs in {tmp_path}" in result.stderr.replace("\n", "")
    assert "group loop (exit code 0)" in result.stdout
    assert "deployment 'paper_pid': completed" in result.stdout
    assert "error: group 'reference' ended with code -9 and no summary; log:" in result.stderr
    assert "killed" in result.stderr
