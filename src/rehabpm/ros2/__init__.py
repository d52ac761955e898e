"""The robot on ROS 2 over DDS (Cyclone DDS), with no ROS installation.

- :mod:`~rehabpm.ros2.bridge`: :class:`Ros2Bridge`, the run's side of the
  bridge (``rehabpm run --ros2``), and its :class:`Ros2Options`;
- :mod:`~rehabpm.ros2.sidecar`: the bridge's process (publishes, plans commands);
- :mod:`~rehabpm.ros2.commands`: commands from ROS 2 and their hand-over to the
  loop (:class:`SharedReferenceInbox`);
- :mod:`~rehabpm.ros2.dds`: the process's participant and the network it may
  use (:class:`NetworkOptions`, loopback only by default), ROS 2's QoS;
- :mod:`~rehabpm.ros2.msgs`: ROS 2 messages as DDS types, byte-compatible with Jazzy.

The names below are imported on first use: importing this package (e.g. for
:class:`NetworkOptions`) loads no DDS library.
"""

import importlib

__all__ = [
    "NetworkError",
    "NetworkOptions",
    "Ros2Bridge",
    "Ros2Options",
    "SharedReferenceInbox",
]

_MODULE_OF = {
    "NetworkError": "dds",
    "NetworkOptions": "dds",
    "Ros2Bridge": "bridge",
    "Ros2Options": "bridge",
    "SharedReferenceInbox": "commands",
}


def __getattr__(name: str):
    if name not in _MODULE_OF:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_MODULE_OF[name]}"), name)
