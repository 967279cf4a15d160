<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>synchro_sim_node</name>
  <version>0.1.0</version>
  <description>Real-time, scaled and lockstep ROS 2 simulation node of a gearbox synchronizer (wraps synchro_sim).</description>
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
  <!-- synchro_sim and synchro_msgs_py are Python packages of the repository (pip install -e .) -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
