<?xml version="1.0"?>
<package format="3">
  <name>tube_arrange</name>
  <version>0.1.0</version>
  <description>
    A dual-arm YuMi that recognises a rack of mixed clinical test tubes with a 3D sensor, plans
    which tube to move where, how to grasp it and how to move (combined task and motion planning),
    executes over EGM and CAN, and recovers from failures by looking again and re-planning.
  </description>
  <maintainer email="dev@tube-arrange.invalid">tube_arrange developers</maintainer>
  <license>BSD-3-Clause</license>

  <buildtool_depend>catkin</buildtool_depend>
  <build_depend>message_generation</build_depend>
  <build_depend>genpy</build_depend>

  <depend>rospy</depend>
  <depend>std_msgs</depend>
  <depend>geometry_msgs</depend>
  <depend>sensor_msgs</depend>
  <depend>visualization_msgs</depend>
  <depend>actionlib</depend>
  <depend>actionlib_msgs</depend>
  <depend>tf2_ros</depend>

  <exec_depend>message_runtime</exec_depend>
  <exec_depend>robot_state_publisher</exec_depend>
  <exec_depend>rviz</exec_depend>
  <exec_depend>rosservice</exec_depend>
  <exec_depend>rostopic</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-protobuf</exec_depend>
  <!-- From PyPI (pinned in requirements.txt): pybullet, ompl, ruckig, toppra, open3d, torch, python-can. -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>catkin</build_type>
  </export>
</package>
