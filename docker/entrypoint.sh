#!/bin/bash
# Source ROS 2 Jazzy and the bioplan workspace, then run the command.
set -e
. /bioplan/ros2_ws/env.sh
exec "$@"
