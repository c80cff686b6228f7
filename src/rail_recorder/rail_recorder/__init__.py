"""rosbag2-compatible MCAP recorder of the active car-body suspension stack.

- :mod:`rail_recorder.mcap_bag`: :class:`Ros2McapWriter` (no rclpy), QoS YAML, metadata.
- :mod:`rail_recorder.recorder_node`: :class:`RecorderNode` and the ``recorder`` command.
- :mod:`rail_recorder.recover`: read/repair a bag left by a killed recorder.
- :mod:`rail_recorder.player`: ``rail bag play``: republish a bag's topics with their
  recorded timing (the flags and schedule are ROS-free, in :mod:`rail_core.bag.playback`).
"""

__version__ = '0.1.0'
