<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>usv_formation</name>
  <version>0.1.0</version>
  <description>USV formation navigation with hybrid deep reinforcement learning: a G-PPO virtual leader and MHA-MAPPO followers with ORCA speed selection, a fast batched numpy engine, ROS 2 nodes and MCAP recording.</description>
  <maintainer email="maintainers@usv-formation.org">usv_formation maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- ROS 2 Jazzy -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>rosidl_parser</exec_depend>  <!-- message types' field definitions: the CDR padding of ros/wire.py -->

  <!-- Python: keys of ros/rosdistro rosdep/python.yaml. System packages where the key has them
       (their versions are the distribution's, not the pins of requirements.txt), *-pip keys
       (and mcap-ros2-support) install from PyPI. -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-torch</exec_depend>
  <exec_depend>python3-tensorboard-pip</exec_depend>  <!-- torch.utils.tensorboard: training curves -->
  <exec_depend>python3-gymnasium-pip</exec_depend>
  <exec_depend>python3-stable-baselines3-pip</exec_depend>  <!-- the SAC / DDPG leaders -->
  <exec_depend>python3-rosbags-pip</exec_depend>  <!-- bag writing and reading -->
  <exec_depend>mcap-ros2-support</exec_depend>  <!-- the second bag reader; pulls in mcap -->

  <!-- pip-only: pettingzoo pyais
       No rosdep key exists for these (ros/rosdistro rosdep/python.yaml); rosdep cannot install
       them. Install them with pip (pip install -r requirements.txt installs every pinned
       dependency, these included); see README.md, "Installing on a ROS 2 machine".
       pettingzoo: the followers' Parallel environment; pyais: usv-formation ais-import. -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
