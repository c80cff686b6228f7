"""Bringup of the active car-body suspension stack.

- :mod:`rail_bringup.launcher`: starts the simulator, controller and recorder as separate
  processes (``ros2_ws/launch.sh``), with the parameter files of ``params/`` (installed to
  ``share/rail_bringup/params``).
"""
__version__ = '0.1.0'
