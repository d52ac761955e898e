"""The robot on ROS 2 over DDS, seen from another process on this host (loopback only).

One real-time run of ``deployments/paper_pid_ros2.toml`` with the bridge,
while ``tests/ros2_peer.py`` (its own process and DDS participant, as a ROS 2
node would have) listens to every topic and sends commands: one pose, one
with a y, one with a roll, one joint trajectory.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rehabpm.cli import app
from rehabpm.components.safety_events import SafetyMode
from rehabpm.description.urdf import build_urdf
from rehabpm.kinematics import forward, inverse
from rehabpm.kinematics import quaternion_from_pitch_yaw as pose_quaternion
from rehabpm.paths import DEPLOYMENTS, PAPER_DEPLOYMENT, ROBOTS
from rehabpm.recording.messages import typestore
from rehabpm.ros2.bridge import Ros2Bridge, Ros2Options
from rehabpm.ros2.dds import LOOPBACK_CONFIG_XML, NetworkError, NetworkOptions, cyclone_config_xml
from rehabpm.rt import DeploymentError
from rehabpm.run import load_deployment, robot_of, run_deployment

REPO = Path(__file__).resolve().parents[1]
ROS2_DEPLOYMENT = DEPLOYMENTS / "paper_pid_ros2.toml"
PEER = REPO / "tests" / "ros2_peer.py"
RATE_HZ = 50.0
TARGET = (0.01, 0.65, 0.03, 0.02)
JOINT_STEP = np.array([0.002, 0.002, 0.002, 0.0015])


def _peer(out: Path, seconds: float, commands: list[dict], *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, str(PEER), "--seconds", str(seconds), "--out", str(out),
         "--commands", json.dumps(commands), *extra],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )  # fmt: skip


def _run_with_bridge(path: Path, duration_s: float, options=None):
    deployment = load_deployment(path)
    bridge = Ros2Bridge(deployment, robot_of(deployment), options or Ros2Options(rate_hz=RATE_HZ))
    run = run_deployment(
        deployment, duration_s=duration_s, realtime=True, attachments=[bridge], record=False
    )
    return run


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    out = tmp_path_factory.mktemp("ros2") / "peer.json"
    robot = load_deployment(ROS2_DEPLOYMENT)
    geometry = robot_of(robot).geometry
    q_target = inverse(geometry, np.array(TARGET)) + JOINT_STEP
    commands = [
        {"at": 1.0, "pose": [TARGET[0], 0.0, TARGET[1], *pose_quaternion(*TARGET[2:])]},
        {"at": 2.5, "pose": [0.0, 0.01, 0.64, 0.0, 0.0, 0.0, 1.0]},
        {"at": 3.0, "pose": [0.0, 0.0, 0.64, math.sin(0.05), 0.0, 0.0, math.cos(0.05)]},
        {"at": 3.5, "joints": ["q42", "q13", "q23", "q33"],
         "points": [[1.5, q_target[3], *q_target[:3]]]},
    ]  # fmt: skip
    peer = _peer(out, 6.5, commands)
    try:
        run = _run_with_bridge(ROS2_DEPLOYMENT, 7.5)
    finally:
        _, err = peer.communicate(timeout=180)
    assert peer.returncode == 0, err.decode(errors="replace")[-3000:]
    return run, json.loads(out.read_text()), geometry, q_target


def test_a_separate_process_receives_every_joint_state_the_bridge_published(session):
    """Delivery, judged by what the bridge says it published, not by a rate: each of its
    diagnostics gives its count of states and the stamp of the last one, so the states
    published between two diagnostics are known, and every one must have arrived."""
    run, peer, _, _ = session
    stamps_ns = np.array(peer["/joint_states"]["stamps_ns"], dtype=np.int64)
    assert stamps_ns.size > 100
    assert np.all(np.diff(stamps_ns) > 0)  # in order, no duplicates
    # The diagnostics whose last state the peer had received by its end (the topics are
    # two readers: a diagnostic may come in before the state published just before it).
    told = [(n, s) for n, s in peer["bridge_published"] if 0 < s <= stamps_ns[-1]]
    assert len(told) >= 4, peer["bridge_published"]
    (n_first, s_first), (n_last, s_last) = told[0], told[-1]
    between = np.count_nonzero((stamps_ns > s_first) & (stamps_ns <= s_last))
    print(f"ros2: {between} states received of the {n_last - n_first} published over "
          f"{(s_last - s_first) / 1e9:.2f} s")  # fmt: skip
    assert s_last - s_first >= 3e9  # seconds of the run, not a moment
    assert between == n_last - n_first
    bridge = run.summary.attachments["ros2"]
    assert bridge["error"] is None
    assert bridge["rows_dropped"] == 0
    # The peer listened for 6.5 s of the 7.5 s run: it got at most what was published.
    assert peer["/joint_states"]["count"] <= bridge["published"]["/joint_states"]


def test_the_bridge_publishes_joint_states_at_the_configured_rate(session):
    """A timing property of the bridge's process (it publishes every 1/rate_hz while the
    loop runs): judged by the bridge's own count over its publishing span, in this
    module alone (``WALL_CLOCK_MODULES``). Measured here: 50.01 Hz of 50; while every core
    ran a CPU-bound process at nice 19, 49.98 and 50.10 Hz (the limit, 95 %, is 47.5 Hz).
    The lead's failure of the old test (45.2 Hz received) came with the time-independent
    tests running beside it at nice 19; it no longer shares the machine with them."""
    run, _, _, _ = session
    bridge = run.summary.attachments["ros2"]
    rate_hz = bridge["joint_states_rate_hz"]
    print(f"ros2: the bridge published /joint_states at {rate_hz:.2f} Hz of {RATE_HZ}, "
          f"{bridge['publish_late']} times far behind")  # fmt: skip
    assert rate_hz >= 0.95 * RATE_HZ, f"published at {rate_hz:.1f} Hz of {RATE_HZ}"
    assert bridge["publish_late"] == 0


def test_messages_decode_with_the_ros2_jazzy_typestore(session):
    _, peer, geometry, _ = session
    store = typestore()
    for topic, name in (("/joint_states", "sensor_msgs/msg/JointState"),
                        ("/platform_pose", "geometry_msgs/msg/PoseStamped"),
                        ("/tf", "tf2_msgs/msg/TFMessage"),
                        ("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray")):  # fmt: skip
        assert peer[topic]["first_cdr_hex"], topic
        for cdr in peer[topic]["first_cdr_hex"]:
            data = bytes.fromhex(cdr)
            message = store.deserialize_cdr(data, name)
            assert bytes(store.serialize_cdr(message, name)) == data
    js = store.deserialize_cdr(bytes.fromhex(peer["/joint_states"]["first_cdr_hex"][0]),
                               "sensor_msgs/msg/JointState")  # fmt: skip
    assert len(js.name) == 22 and len(js.position) == 22 and len(js.velocity) == 22
    assert js.header.frame_id == "base"
    # The actuated joints are the measured ones: at rest at home before any command.
    home_q = inverse(geometry, geometry.home_pose)
    actuated = [js.name.index(n) for n in ("q13", "q23", "q33", "q42")]
    assert np.max(np.abs(js.position[actuated] - home_q)) < 1e-3
    # Stamps are wall-clock (what rviz2 expects): within a day of now.
    import time

    assert abs(js.header.stamp.sec - time.time()) < 86400
    description = peer["/robot_description"]
    assert description["count"] == 1


def test_every_urdf_link_is_on_tf_and_every_joint_on_joint_states(session):
    import yourdfpy

    _, peer, _, _ = session
    urdf = yourdfpy.URDF.load(str(ROBOTS / "paper.urdf"), load_meshes=False,
                              build_scene_graph=False)  # fmt: skip
    links = set(urdf.link_map)
    children = {child for _, child in peer["tf_frames"]}
    assert children == links - {"base"}
    parents = {parent for parent, _ in peer["tf_frames"]}
    assert parents <= links
    joints = [j.name for j in urdf.robot.joints if j.type != "fixed"]
    assert sorted(peer["joint_names"]) == sorted(joints)
    # Each TF edge is a joint of the URDF (the tree rviz2 composes).
    edges = {(j.parent, j.child) for j in urdf.robot.joints}
    assert {tuple(e) for e in peer["tf_frames"]} == edges


def test_the_urdf_sent_is_the_robots(session):
    _, peer, _, _ = session
    assert peer["/robot_description"]["count"] == 1
    cdr = bytes.fromhex(peer["/robot_description"]["first_cdr_hex"][0])
    received = typestore().deserialize_cdr(cdr, "std_msgs/msg/String").data
    robot = robot_of(load_deployment(ROS2_DEPLOYMENT))
    assert received == build_urdf(robot) == (ROBOTS / "paper.urdf").read_text()


def test_commands_pass_the_limit_checks_and_are_refused_with_a_diagnostic(session):
    """The peer's commands go at its own times after its first state (the trajectory's
    waypoint at 3.5 + 1.5 s, plus the bridge's 0.1 s lead), and it listens 6.5 s; the run
    lasts 7.5 s. So the waypoint is reached before the run ends if the peer's first state
    came within 2.4 s of the run's start (printed: the peer's start after the bridge's
    first state)."""
    run, peer, geometry, q_target = session
    n_first, s_first = next((n, s) for n, s in peer["bridge_published"] if n > 0)
    published_first_ns = s_first - (n_first - 1) * round(1e9 / RATE_HZ)
    late_s = (peer["/joint_states"]["stamps_ns"][0] - published_first_ns) / 1e9
    print(f"ros2: the peer's first state {late_s:.2f} s after the bridge's first")
    assert late_s < 2.4
    commands = run.summary.attachments["ros2"]["commands"]
    assert commands["accepted"] == 2 and commands["refused"] == 2, commands
    assert commands["adopted"] == 2 and commands["late"] == 0
    refusals = peer["diagnostic_messages"]
    assert len(refusals) == 2
    assert "y = 0.01" in refusals[0] and "Y_f" in refusals[0]
    assert "roll" in refusals[1]
    names = set(peer["diagnostic_names"])
    assert {"rehabpm: control loop", "rehabpm: safety", "rehabpm: components",
            "rehabpm: ros2 bridge", "rehabpm: command refused"} <= names  # fmt: skip
    # The joint trajectory ended at rest at its waypoint: the measured platform is there.
    x, y, z, qx, qy, qz, qw = peer["last_pose"]
    expected = forward(geometry, q_target)
    assert y == 0.0
    assert abs(x - expected.pose[0]) < 1e-3 and abs(z - expected.pose[1]) < 1e-3
    assert np.allclose((qx, qy, qz, qw), pose_quaternion(*expected.pose[2:]), atol=5e-3)
    # Nothing unsafe was let through: the safety layer never stopped the robot.
    assert run.summary.safety.events == ()
    assert run.summary.safety.final_mode is SafetyMode.RUN


def test_a_deployment_with_an_internal_reference_refuses_commands(tmp_path):
    out = tmp_path / "peer.json"
    peer = _peer(out, 1.5, [{"at": 0.5, "pose": [0.0, 0.0, 0.64, 0.0, 0.0, 0.0, 1.0]}])
    try:
        run = _run_with_bridge(PAPER_DEPLOYMENT, 3.0)
    finally:
        _, err = peer.communicate(timeout=120)
    assert peer.returncode == 0, err.decode(errors="replace")[-3000:]
    result = json.loads(out.read_text())
    commands = run.summary.attachments["ros2"]["commands"]
    assert commands["accepted"] == 0 and commands["refused"] == 1
    assert commands["accepted_by_deployment"] is False
    assert any("internal" in m for m in result["diagnostic_messages"])


def test_bad_network_options_are_refused_before_anything_runs(monkeypatch):
    monkeypatch.setenv("ROS_DOMAIN_ID", "300")
    with pytest.raises(NetworkError, match="ROS_DOMAIN_ID"):
        NetworkOptions().resolved_domain()
    monkeypatch.setenv("ROS_DOMAIN_ID", "7")
    assert NetworkOptions().resolved_domain() == 7
    options = NetworkOptions()
    assert options.loopback_only
    xml = cyclone_config_xml(options)
    assert '<NetworkInterface name="lo"/>' in xml and "<AllowMulticast>false" in xml
    assert '<Peer address="127.0.0.1"/>' in xml
    assert not NetworkOptions(interface="eth0").loopback_only
    with pytest.raises(NetworkError, match="interface"):
        cyclone_config_xml(NetworkOptions(interface='lo"/><x'))


def test_options_travel_to_a_sidecar_as_data_and_come_back_the_same():
    options = NetworkOptions(domain_id=5, interface="eth0", multicast=True, peers=("10.0.0.2",))
    data = options.to_dict()
    assert json.loads(json.dumps(data)) == data
    assert NetworkOptions.from_dict(data) == options
    assert NetworkOptions.from_dict(options.describe()) == options
    # A command line's flags: what is not given takes the default; no peer is no peer.
    assert NetworkOptions.from_dict({"domain_id": None, "peers": None}) == NetworkOptions()
    assert NetworkOptions.from_dict({"peers": []}).peers == ()
    with pytest.raises(NetworkError, match="unknown keys"):
        NetworkOptions.from_dict({"domian_id": 3})
    ros2 = Ros2Options(rate_hz=20.0, command_lead_s=0.2, network=options)
    assert Ros2Options.from_dict(json.loads(json.dumps(ros2.to_dict()))) == ros2


def test_the_shipped_cyclone_config_is_the_default_and_cyclone_accepts_it():
    import xml.etree.ElementTree as ET

    from cyclonedds.domain import Domain

    path = ROBOTS / "cyclonedds_loopback.xml"
    shipped = ET.tostring(ET.parse(path).getroot(), encoding="unicode").replace("\n", "")
    assert ET.canonicalize(shipped) == ET.canonicalize(LOOPBACK_CONFIG_XML)
    Domain(97, f"file://{path}")  # parses and configures (raises on a bad config)


def test_rehabpm_urdf_writes_the_shipped_file(tmp_path):
    from typer.testing import CliRunner

    out = tmp_path / "robot.urdf"
    result = CliRunner().invoke(app, ["urdf", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert out.read_text() == (ROBOTS / "paper.urdf").read_text()


def test_rehabpm_node_refuses_an_unknown_group_and_a_plain_deployment():
    from typer.testing import CliRunner

    runner = CliRunner()
    result = runner.invoke(app, ["node", str(DEPLOYMENTS / "paper_pid_distributed.toml"),
                                 "--group", "nope", "--duration", "1"])  # fmt: skip
    assert result.exit_code != 0 and "no group 'nope'" in result.output
    result = runner.invoke(app, ["node", str(PAPER_DEPLOYMENT),
                                 "--group", "loop", "--duration", "1"])  # fmt: skip
    assert result.exit_code != 0 and "no [distributed] section" in result.output


def test_a_run_that_fails_before_starting_releases_the_bridges_shared_memory(tmp_path):
    import os

    deployment = load_deployment(ROS2_DEPLOYMENT)
    bridge = Ros2Bridge(deployment, robot_of(deployment))
    names = [b.name for b in (bridge.ring, bridge.status, bridge.commands, bridge.acks)]
    assert all(os.path.exists(f"/dev/shm/{n}") for n in names)
    with pytest.raises(DeploymentError, match="no component named 'nope'"):
        # Refused before anything starts: the bridge never started, yet lets go.
        run_deployment(deployment, duration_s=1.0, properties={"nope": {}},
                       attachments=[bridge], record=False)  # fmt: skip
    assert not any(os.path.exists(f"/dev/shm/{n}") for n in names)
