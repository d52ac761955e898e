"""The robot on ROS 2: run the paper's loop with the bridge, and listen as a ROS 2 node would.

The bridge publishes from its own process (a sidecar); this script is another
DDS participant on the same host and domain (loopback only, the defaults),
reading ``/joint_states`` and ``/diagnostics`` exactly as ``ros2 topic echo``
would. See docs/ros2.md for a real ROS 2 machine and rviz2.
"""

from pathlib import Path

from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

from rehabpm.paths import DEPLOYMENTS
from rehabpm.ros2.bridge import Ros2Bridge, Ros2Options
from rehabpm.ros2.dds import NetworkOptions, participant, ros2_qos
from rehabpm.ros2.msgs import DiagnosticArray, JointState, dds_topic
from rehabpm.run import load_deployment, robot_of, run_deployment

REPO = Path(__file__).resolve().parents[1]

# A listener, before the robot starts (volatile topics: what was sent earlier is gone).
dp = participant(NetworkOptions())
qos = ros2_qos(1000)
states = DataReader(dp, Topic(dp, dds_topic("/joint_states"), JointState, qos=qos), qos=qos)
diagnostics = DataReader(
    dp, Topic(dp, dds_topic("/diagnostics"), DiagnosticArray, qos=qos), qos=qos
)

deployment = load_deployment(DEPLOYMENTS / "paper_pid_ros2.toml")
bridge = Ros2Bridge(deployment, robot_of(deployment), Ros2Options(rate_hz=50.0))
run = run_deployment(deployment, duration_s=3.0, realtime=True, attachments=[bridge], record=False)

received = [s for s in states.take(N=1000) if isinstance(s, JointState)]
last = received[-1]
published = run.summary.attachments["ros2"]["published"]["/joint_states"]
print(f"{len(received)} /joint_states in 3 s (the bridge published {published})")
print("joints:", " ".join(last.name))
positions = dict(zip(last.name, last.position, strict=True))
print("actuated (m):", {n: round(positions[n], 5) for n in ("q13", "q23", "q33", "q42")})
status = [s for s in diagnostics.take(N=100) if isinstance(s, DiagnosticArray)][-1]
for s in status.status:
    print(f"diagnostics  {s.name}: {s.message}")

assert len(received) >= 0.9 * 50 * 3.0 - 10, len(received)
assert len(last.name) == 22 and last.header.frame_id == "base"
assert run.summary.attachments["ros2"]["error"] is None
