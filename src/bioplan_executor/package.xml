<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>bioplan_executor</name>
  <version>0.1.0</version>
  <description>Robot side: Panda model, base-pose sampling, IK along the limb path, the executor action, the mock Franka driver, the launcher and the operator client.</description>
  <maintainer email="team@bioplan.invalid">bioplan team</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>bioplan_msgs</exec_depend>
  <exec_depend>bioplan_safety</exec_depend>
  <exec_depend>bioplan_planner</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>action_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
