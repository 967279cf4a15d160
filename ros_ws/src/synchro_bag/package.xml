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
  <!-- the live bridge: the reset service and the node's parameter services -->
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <!-- The repository's own Python packages (pip install -e . at the repository root), not colcon
       packages: the simulation model and the topic contract. -->
  <exec_depend>synchro_sim</exec_depend>
  <exec_depend>synchro_msgs_py</exec_depend>
  <!-- Python packages from PyPI (requirements.txt); keys named python3-<PyPI name> -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-mcap</exec_depend>
  <!-- synchro_sim's exploration engine and methods (dask, SALib, pymoo, pyarrow) -->
  <exec_depend>python3-dask</exec_depend>
  <exec_depend>python3-salib</exec_depend>
  <exec_depend>python3-pymoo</exec_depend>
  <exec_depend>python3-pyarrow</exec_depend>
  <!-- schema-driven decoding of types outside the contract -->
  <exec_depend>python3-mcap-ros2-support</exec_depend>
  <!-- the rosbag2 writer of rosbags, for bags written without the synchro recorder -->
  <exec_depend>python3-rosbags</exec_depend>
  <exec_depend>python3-foxglove-sdk</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
