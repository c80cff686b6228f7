"""Simulator node of the active car-body suspension stack.

- :mod:`rail_sim_node.plant`: the ROS-free plant (sampled vehicle model, actuator lag with
  force/rate limits, sensor noise) and the track feed.
- :mod:`rail_sim_node.params`: parameter schema, validation, plant construction.
- :mod:`rail_sim_node.sim_node`: the rclpy node (``sim_node`` console script).
"""
__version__ = '0.1.0'
