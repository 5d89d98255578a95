# Source this file (bash): `. ros2_ws/env.sh`. Gives ROS 2 Jazzy (system or wheels), the science
# stack and, once built, the bioplan workspace overlay. Do not source it in a subshell or a pipe.
_bioplan_ws="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
export BIOPLAN_ROOT="$(dirname "$_bioplan_ws")"
# Small matrices everywhere: BLAS threads only contend (measured: TO 2.4 s with 2 threads, 0.5 s with 1).
export OPENBLAS_NUM_THREADS="${OPENBLAS_NUM_THREADS:-1}"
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

# Without ros2cli (the wheels have none) offer `ros2 run PKG EXE [ARGS]` with the same lookup:
# <prefix>/lib/<pkg>/<exe> for the first prefix in AMENT_PREFIX_PATH that has it.
if ! command -v ros2 >/dev/null 2>&1; then
  ros2() {
    if [ "${1:-}" != run ] || [ $# -lt 3 ]; then
      echo "ros2: only 'ros2 run <package> <executable> [args]' is available without ros2cli" >&2
      return 2
    fi
    local pkg="$2" exe="$3" prefix
    shift 3
    local IFS=:
    for prefix in $AMENT_PREFIX_PATH; do
      if [ -x "$prefix/lib/$pkg/$exe" ]; then
        "$prefix/lib/$pkg/$exe" "$@"
        return
      fi
    done
    echo "ros2 run: no executable '$exe' in package '$pkg' (is the workspace built?)" >&2
    return 1
  }
fi
