<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>rail_recorder</name>
  <version>0.1.0</version>
  <description>MCAP recorder of the active car-body suspension stack: subscribes to topics as
    serialized CDR and writes rosbag2-compatible MCAP (ros2 profile, ros2msg schemas), flushed
    periodically so that a killed run stays readable up to the last flush.</description>
  <maintainer email="rail-active-suspension@example.com">Active suspension team</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rail_msgs_py</exec_depend>
  <exec_depend>rail_core</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- also needs the Python `mcap` writer (PyPI: mcap; pinned in ros2_ws/requirements.txt) -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
