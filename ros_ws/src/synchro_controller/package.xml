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
  <!-- records through synchro_bag.recorder, the one recorder of the project -->
  <exec_depend>synchro_bag</exec_depend>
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
  <exec_depend>python3-jsonschema</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- the recorder writes bags with synchro_msgs_py's rosbag2 writer -->
  <exec_depend>python3-mcap</exec_depend>
  <!-- synchro_sim's exploration engine and methods (dask, SALib, pymoo, pyarrow) -->
  <exec_depend>python3-dask</exec_depend>
  <exec_depend>python3-salib</exec_depend>
  <exec_depend>python3-pymoo</exec_depend>
  <exec_depend>python3-pyarrow</exec_depend>
  <exec_depend>python3-mcap-ros2-support</exec_depend>
  <exec_depend>python3-distributed</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
