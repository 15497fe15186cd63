<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>mpr_ros</name>
  <version>0.1.0</version>
  <description>
    Metric Policy Representations (IJCAI-22) on ROS 2 Jazzy: an encoder phi maps the ego agent's own
    observation history to a policy representation whose L2 distances match opponent-policy distances (d2),
    and a DQN/PPO learner conditioned on it. A ROS-free core (envs, distance, encoder, learners, study) and
    thin rclpy nodes around it, with rosbag2-compatible MCAP recording.
  </description>
  <maintainer email="mpr_ros@example.com">mpr_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <!--
    Run-time dependencies, each imported by mpr_ros/ or msg_bridge/, or (builtin_interfaces) read by them:
    test/test_package.py derives this list from the code's imports and the bag schemas' packages, and fails
    on a missing or an unused entry.
  -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <!-- launch/graph.launch.py (`ros2 launch mpr_ros graph.launch.py`); not on PyPI, so not in requirements.txt -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <!-- msg_bridge/bag/schema.py reads the installed .msg files of the recorded types and their dependencies
       (std_msgs/Header and rosgraph_msgs/Clock hold builtin_interfaces/Time) and parses them with rosidl_adapter -->
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rosidl_adapter</exec_depend>
  <!-- the typed robot topics of config/push_robot.yaml, whose classes adapter_node imports by name -->
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-sklearn</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!--
    Also needed at run time, but deliberately not declared as rosdep keys: torch (exact CPU pin), gymnasium,
    pettingzoo, safetensors, mcap, zstandard and lz4 (the bag chunks' compression), for the optional
    football extra gfootball (requirements-football.txt), and for the optional ray extra (studies on Ray)
    ray (requirements-ray.txt). Candidate keys would be python3-torch,
    python3-pettingzoo-pip, python3-mcap-pip, but we could not verify they exist in rosdistro, and an unknown
    key makes `rosdep install` fail. This package is installed with pip from requirements.txt (see
    scripts/venv.sh; on a ROS install from apt, requirements-jazzy-apt.txt: docs/install.md), which pins
    them exactly (gymnasium comes with pettingzoo); torch must stay at the 2.13.0 CPU wheel, which no distro
    package provides. mpe2, POT, rosbags and mcap-ros2-support are for
    the tests and benches only.
  -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
