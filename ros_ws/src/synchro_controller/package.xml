<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>synchro_controller</name>
  <version>0.1.0</version>
  <description>Shift-force controller for the synchronizer simulation node: open- and closed-loop profiles, campaigns, and rosbag2 (MCAP) recording of every run.</description>
  <maintainer email="synchro@example.org">synchro maintainers</maintainer>
  <license>MIT</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>synchro_sim_node</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-jsonschema</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- synchro_sim, synchro_msgs_py (with its rosbag2 writer) and the mcap library are
       Python packages of the repository's environment (pip install -e . / requirements.txt) -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
