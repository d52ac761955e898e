"""Recording a run: the recorder's writer and the rosbag2 (MCAP) bags it writes.

- :mod:`~rehabpm.recording.writer`: drains the loop's ``Recorder`` into a bag,
  on a thread (``RecordingWriter``) or in a process of its own
  (``RecorderProcess``, whose child is :mod:`~rehabpm.recording.sidecar`);
- :mod:`~rehabpm.recording.bag`: ``Ros2BagWriter``, a segmented, crash-safe
  rosbag2 directory (its files: :mod:`~rehabpm.recording.segments`; its
  messages: :mod:`~rehabpm.recording.messages`);
- :mod:`~rehabpm.recording.recovery`: ``recover``, a bag completed after a crash;
- :mod:`~rehabpm.recording.reader`: ``read_bag``, ``bag_topics``.

Import them from their modules: each loads mcap and rosbags, which this
package itself does not (a process that only controls the robot may import it).
"""

__all__ = ["bag", "messages", "reader", "recovery", "segments", "sidecar", "writer"]
