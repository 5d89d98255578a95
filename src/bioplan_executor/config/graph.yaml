# Parameters of the whole bioplan graph, one section per node (ROS 2 parameter file format).
# The launcher passes this file to every node; each node reads its own section.
mock_franka_driver:
  ros__parameters: {}
safety_monitor:
  ros__parameters: {}
recorder:
  ros__parameters: {}
planner:
  ros__parameters: {}
executor:
  ros__parameters: {}
