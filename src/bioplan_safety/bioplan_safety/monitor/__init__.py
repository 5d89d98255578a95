"""The live safety monitor: its ROS-free core, the casualty tracker, the scene and the node."""
