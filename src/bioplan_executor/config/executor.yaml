# Parameters of the executor node (`ros2 run bioplan_executor executor --ros-args --params-file
# config/executor.yaml`). Every parameter is read-only (read at start-up); the defaults are the
# node's own, written out here so that one file documents them.
executor:
  ros__parameters:
    # --- supervision of an execution (execution.core.ExecutorParams) ---
    monitor_timeout: 0.3          # [s] safety status older than this: no live monitor -> NO_MONITOR
    driver_timeout: 0.25          # [s] robot state older than this: stale driver -> DRIVER_STALE
    supervise_rate: 50.0          # [Hz] supervision ticks (a cause is acted on within timeout + 1 tick)
    feedback_rate: 10.0           # [Hz] action feedback
    approach_speed_fraction: 0.1  # approach to the plan start: peak joint speed / Panda limit
    min_approach_duration: 0.5    # [s]
    max_approach_distance: 0.5    # [rad] refuse (NOT_READY) when the robot is further from the start
    hold_duration: 0.1            # [s] time_from_start of the hold point sent on a stop
    path_tolerance: 0.2           # [rad] measured vs commanded joints (<= 0: off) -> TRACKING_ERROR
    goal_tolerance: 0.01          # [rad] at the goal
    rest_velocity: 0.05           # [rad/s] at rest below this
    goal_time_tolerance: 2.0      # [s] after the nominal end to reach the goal
    stop_settle_timeout: 1.0      # [s] wait for the robot to rest after a stop
    startup_wait: 2.0             # [s] wait for a first status / robot state after start-up
    start_wait: 0.3               # [s] wait for the robot to be at the plan start before approaching
    record_tail: 0.5              # [s] keep recording after the end of a run
    service_timeout: 5.0          # [s] recorder calls, plan look-ups
    plan_fetch_timeout: 10.0      # [s] GetPlan call of the robot-motion service
    max_stored_plans: 100
    deadman_timeout: 1.0          # [s] goals with an operator deadman (GUI; CLI --deadman) that ask 0:
                                  #     no heartbeat for this long -> hold, OPERATOR_LOST
    max_deadman_timeout: 10.0     # [s] largest deadman timeout a goal may ask for
    # --- stage 3: base pose sampling, IK, timing (robot.planner.RobotPlannerParams) ---
    robot.max_samples: 200        # base-pose samples at most (a request's 0 means this)
    robot.time_budget: 10.0       # [s] (a request's 0 means this)
    robot.sigma: [0.01, 0.0025, 1.0e-6, 1.0e-6, 1.0e-6, 0.07]   # paper: variances over x y z roll pitch yaw
    robot.standoff: 0.55          # [m] base mean: horizontal distance from the path centre
    robot.base_height: 0.2        # [m] z of panda_link0 in the world
    robot.yaw_offset: 0.0         # [rad]
    robot.max_grasp_speed: 0.05   # [m/s] quasi-static (issue 5)
    robot.max_grasp_angular_speed: 0.25   # [rad/s]
    robot.joint_speed_fraction: 0.2       # of the Panda joint velocity limits
    robot.check_collisions: true
    robot.max_limb_step: 0.05     # [rad] densification of the limb path
    robot.other_arm_at_rest: true
    robot.lateral_tilt: 0.6       # [rad] eMg: hand rolled about the forearm away from the body
    robot.grasp_offset: [0.0, 0.0, 0.0]   # [m] eMg: grasp point in the TCP frame
    robot.grasp_consistency_tolerance: 0.002   # [m] plan grasp poses vs this node's arm model
