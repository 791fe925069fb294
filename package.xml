<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>trendid_ros</name>
  <version>0.1.0</version>
  <description>Online grasp-weight prediction for a SCARA food-grasping cell with a latent Trend ID
    (Fujii et al., few-shot adaptation to non-stationary environments via latent trend embedding).</description>
  <maintainer email="trendid@example.com">trendid_ros developers</maintainer>
  <license>Apache-2.0</license>

  <!-- ROS packages the nodes and the launch file import -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <!-- this repository's msg_schemas/trendid_interfaces: its .msg files give the bag types -->
  <exec_depend>trendid_interfaces</exec_depend>

  <!-- Python libraries with a rosdep key -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>

  <!-- pip only (no rosdep key that gives these versions), installed by
       `pip install .` from setup.py's install_requires, not by rosdep:
       torch==2.13.0 (CPU build; a bare torch requirement pulls CUDA), rosbags>=0.11,
       mcap>=1.1, mujoco==4.2.0 (the MuJoCo world, docs/WORLD.md) -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>rosgraph_msgs</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
