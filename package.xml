<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ued_ros</name>
  <version>0.1.0</version>
  <description>Regret-based curricula (Unsupervised Environment Design: DR, PLR, PLR-robust, ACCEL,
    PAIRED, REPAIRED, CLUTR) for SAC students on level-parameterised MuJoCo, as a ROS 2 node
    graph: simulator, policy, curriculum, teacher and recorder nodes.</description>
  <maintainer email="ued-ros@example.org">ued_ros developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ued_ros_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-threadpoolctl</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- Not in rosdep's default sources: installed with pip (requirements.txt). -->
  <!-- torch==2.13.0, gymnasium[mujoco]==1.4.0, mujoco, rosbags -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
