"""Bridges from the framework to the outside world's tools and formats.

- :mod:`rehabpm.bridges.mcap`: rosbag2 directories with MCAP storage (ROS 2 Jazzy
  message schemas, CDR messages), segmented and crash-safe, readable by
  ``ros2 bag``, Foxglove and ``rosbags``; :func:`~rehabpm.bridges.mcap.recover`
  completes a bag left by a killed process;
- :mod:`rehabpm.bridges.recording`: the recorder's background writer, which drains
  a :class:`~rehabpm.rt.handoff.SnapshotRing` into such a bag.

The submodules are not imported here: importing them loads ``mcap`` and
``rosbags``, which code that only controls the robot does not need.
"""
