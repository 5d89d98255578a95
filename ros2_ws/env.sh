# Source this file (bash): `. ros2_ws/env.sh`. Gives ROS 2 Jazzy (system or wheels), the science
# stack and, once built, the bioplan workspace overlay. Do not source it in a subshell or a pipe.
_bioplan_ws="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
export BIOPLAN_ROOT="$(dirname "$_bioplan_ws")"
if [ -f /opt/ros/jazzy/setup.bash ] && [ "${BIOPLAN_FORCE_WHEELS:-0}" != 1 ]; then
  # shellcheck disable=SC1091
  . /opt/ros/jazzy/setup.bash
  export BIOPLAN_ROS_MODE=system
else
  export BIOPLAN_ROS_MODE=wheels
  export CMAKE_PREFIX_PATH="$_bioplan_ws/.venv${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}"
  export AMENT_PREFIX_PATH="$_bioplan_ws/.venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
  export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
fi
if [ -f "$_bioplan_ws/.venv/bin/activate" ]; then
  VIRTUAL_ENV_DISABLE_PROMPT=1 . "$_bioplan_ws/.venv/bin/activate"
fi
if [ -f "$_bioplan_ws/install/setup.bash" ]; then
  # shellcheck disable=SC1091
  . "$_bioplan_ws/install/setup.bash"
  # install/setup.bash rebuilds AMENT_PREFIX_PATH from the workspace chain; keep the wheels' prefix.
  if [ "$BIOPLAN_ROS_MODE" = wheels ]; then
    export AMENT_PREFIX_PATH="$AMENT_PREFIX_PATH:$_bioplan_ws/.venv"
  fi
fi
unset _bioplan_ws
