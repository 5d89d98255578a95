# Parameters of the whole bioplan graph, one section per node (ROS 2 parameter file format).
# The launcher passes this one file to every node; each node reads its own section. Parameters
# not given here keep the node's defaults, documented with every parameter in each package's
# config/<node>.yaml and in the README's parameter table.
mock_franka_driver:
  ros__parameters:
    # SCHED_FIFO for the 1 kHz thread: p99 period jitter 0.84 ms instead of 5 ms on a loaded
    # 2-core VM (driver_bench); falls back to normal scheduling with a warning without permission.
    realtime_priority: 40
    # Driver-side watchdog: hold when the monitor's status (50 Hz heartbeat) is older than this.
    monitor_timeout_ms: 250.0
safety_monitor:
  ros__parameters:
    # A shared 2-core machine stalls processes for up to ~0.1 s (measured by driver_bench);
    # these keep FAULT for real outages (a dead driver is seen within 0.3 s, well inside the
    # 0.5 s the fault drills demand) rather than scheduler hiccups.
    silence_timeout: 0.3
    stale_timeout: 0.25
recorder:
  ros__parameters: {}
planner:
  ros__parameters: {}
executor:
  ros__parameters: {}
