<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>rail_bringup</name>
  <version>0.1.0</version>
  <description>Bringup of the online stack: the launcher that starts the simulator, controller and recorder as separate processes, and their parameter files.</description>
  <maintainer email="rail-active-suspension@example.com">Active suspension team</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rail_sim_node</exec_depend>
  <exec_depend>rail_controller_node</exec_depend>
  <exec_depend>rail_recorder</exec_depend>
  <exec_depend>rail_core</exec_depend>
  <exec_depend>ament_index_python</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
