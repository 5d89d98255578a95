# Parameters of the whole bioplan graph, one section per node (ROS 2 parameter file format).
# The launcher passes this one file to every node; each node reads its own section. Parameters
# not given here keep the node's defaults, documented with every parameter in each package's
# config/<node>.yaml and in the README's parameter table.
mock_franka_driver:
  ros__parameters:
    # SCHED_FIFO for the 1 kHz thread: what keeps the p99 period jitter under 1 ms on a loaded
    # machine (bench.driver; figures in docs/decisions.md); falls back to normal scheduling with
    # a warning without permission.
    realtime_priority: 40
    # Driver-side watchdog, a backstop behind the executor (which holds after 300 ms): hold when
    # the monitor's status (50 Hz heartbeat) is older than this.
    monitor_timeout_ms: 450.0
safety_monitor:
  ros__parameters: {}
recorder:
  ros__parameters: {}
planner:
  ros__parameters: {}
executor:
  ros__parameters: {}
