<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>synchro_bag</name>
  <version>0.1.0</version>
  <description>Bag tools for synchronizer runs: info, metrics, the performance diagram, re-simulation, playback and campaign reports.</description>
  <maintainer email="synchro@example.org">synchro maintainers</maintainer>
  <license>MIT</license>

  <!-- playback publishes the stored bytes with rclpy; the message packages give the types -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <!-- Python packages from PyPI (requirements.txt) -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- mcap, mcap-ros2-support (schema-driven decoding of uncommon types), and the
       repository's own synchro_sim and synchro_msgs_py (pip install -e .) have no rosdep keys -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
