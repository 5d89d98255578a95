# Mock Franka driver (bioplan_executor/mock_franka_driver): every parameter, with its default.
# All except initial_positions and realtime_priority can be changed at run time
# (ros2 param set /mock_franka_driver load.axial_push 200.0); values are validated and a bad one
# is refused with a reason. Floats must be written as floats (1000.0, not 1000).
mock_franka_driver:
  ros__parameters:
    rate_hz: 1000.0                 # control + publishing rate [Hz] (the Panda's 1 kHz)
    interpolation: cubic            # cubic (Hermite where velocities are given) | linear
    tracking_time_constant: 0.0     # measured joints lag the desired ones [s]; 0: ideal tracking
    start_tolerance: 0.01           # largest jump to a first trajectory point at t = 0 [rad]
    tau_noise_std: 0.05             # Gaussian noise on tau_J [N*m] (std per joint)
    tau_bias: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]   # constant tau_J offset [N*m]
    tau_ext_filter_hz: 20.0         # cut-off of tau_ext_hat_filtered [Hz]
    seed: -1                        # noise seed (-1: from the OS)
    monitor_timeout_ms: 0.0         # hold (REFLEX) without a safety status for this long; 0: off
    start_at_plan: true             # place the idle robot at a new robot plan's first configuration
    ground_truth_decimation: 10     # ~/true_wrench every N-th cycle (0: never)
    initial_positions: [0.0, -0.7853981633974483, 0.0, -2.356194490192345, 0.0, 1.5707963267948966, 0.7853981633974483]
    realtime_priority: 40           # SCHED_FIFO priority of the control thread; 0: normal scheduling
                                    # (falls back to normal, with a warning, without CAP_SYS_NICE)
    load:
      enabled: true
      model: min_reaction           # the "true" arm: one of bioplan_safety.biomech.FORCE_MODELS
      side: plan                    # plan (from /bioplan/limb_plan) | right | left
      upper_mass: 5.0               # [kg] (paper Table I)
      fore_mass: 3.0                # [kg] forearm + hand (Table I)
      upper_length: 0.22            # [m] shoulder to elbow (Table I)
      fore_length: 0.25             # [m] elbow to wrist (Table I); grasp at 0.22 of 0.25
      rate_hz: 100.0                # limb IK + reactions update [Hz]
      attach_position_tolerance: 0.01      # [m] the hand picks the arm up within this distance
      attach_orientation_tolerance: 0.05   # [rad] ... and this rotation
      muscle_stiffness: [0.0, 0.0, 0.0, 0.0, 0.0]   # passive joint stiffness [N*m/rad]
      muscle_rest: [0.0, 0.0, 0.0, 0.0, 0.0]        # relaxed limb configuration [rad]
      axial_push: 0.0               # robot push along the humerus towards the shoulder [N]
      initial_joints: [0.0, 0.0, 0.0, 0.0, 0.0]     # arm pose before a limb plan arrives [rad]
      ground_tolerance: 0.025       # resting-contact tolerance of the ground support rule [m]
      ik_max_iterations: 10         # limb IK iterations per update (warm-started)
      null_space_weight: 0.01       # straight arm: the IK settles the rotation/pronation split at muscle_rest's (passive tissues) [m/rad]
    faults:
      nan_tau: false                # NaN in tau_J (joint nan_joint; -1: all)
      nan_joint: -1
      freeze_stamp: false           # stamps stop advancing
      stamp_delay_ms: 0.0           # stamps lag the sample time (stale data)
      out_of_order: false           # every other sample stamped two periods back
      jacobian_stamp_offset_ms: 0.0 # Jacobian stamp - state stamp (mismatch)
      drop_jacobian: false          # no zero Jacobian
      silence: false                # publish nothing (hung driver)
      user_stop: false              # user stop pressed: hold, robot_mode USER_STOPPED
