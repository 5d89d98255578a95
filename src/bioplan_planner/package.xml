<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>bioplan_planner</name>
  <version>0.1.0</version>
  <description>Biomechanically safe limb trajectory planning: OMPL BIT* then SciPy SLSQP, the planner node and its benchmark.</description>
  <maintainer email="team@bioplan.invalid">bioplan team</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>bioplan_msgs</exec_depend>
  <exec_depend>bioplan_safety</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
