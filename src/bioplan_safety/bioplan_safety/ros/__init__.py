"""ROS glue shared by every node (graph names, QoS, conversions, parameters, rclpy workarounds, processes).

This package imports no rclpy itself: only the submodules that need it do."""
