"""Components distributed over processes (and hosts): cross-process connections as DDS topics.

A deployment with a ``[distributed]`` section names groups of components;
each group runs in its own process (``rehabpm node DEPLOYMENT --group
NAME``), and a connection between groups becomes a DDS topic
``rt/rehabpm/<deployment>/<component>/<port>`` of
:class:`~rehabpm.ros2.msgs.PortSample`:

- :mod:`~rehabpm.distributed.plan`: the groups, the connections that cross
  them (:func:`plan_groups`), each group's deployment (:func:`group_deployment`);
- :mod:`~rehabpm.distributed.remote`: the proxies in the loop's process
  (remote inputs replay the sender's samples with a playout delay; remote
  outputs send), and what a port means across processes;
- :mod:`~rehabpm.distributed.transport`: the run's side
  (:class:`DistributedTransport`): shared memory, start-up, the end;
- :mod:`~rehabpm.distributed.sidecar`: the DDS side, a sidecar process per
  group (as for the ROS 2 bridge) that meets the loop in shared memory
  (:mod:`rehabpm.rt.shm`).

Cross-process connections must flow one way between groups (no cycle of
groups): a receiving process starts when every remote input has its first
sample, a sending one when every remote output has its readers.
"""

from rehabpm.distributed.plan import (
    DistributedSpec,
    GroupPlan,
    RemotePort,
    group_deployment,
    plan_groups,
    topic_of,
)
from rehabpm.distributed.transport import DistributedTransport

__all__ = [
    "DistributedSpec",
    "DistributedTransport",
    "GroupPlan",
    "RemotePort",
    "group_deployment",
    "plan_groups",
    "topic_of",
]
