# Safety monitor (bioplan_safety/safety_monitor): every parameter, with its default.
# Read at start-up. Floats must be written as floats (150.0, not 150).
safety_monitor:
  ros__parameters:
    # Biomechanical limits, paper Eq. 16 (strict: a value equal to its limit is over).
    shoulder_force_max: 150.0     # |r1| [N]
    elbow_force_max: 400.0        # |r2| [N]
    elbow_torque_max: 10.0        # |t2| [N*m] (the paper's "N/m" is a typo)
    warn_fraction: 0.8            # WARN above this fraction of any limit
    stop_samples: 1               # STOP after this many consecutive over-limit samples (N)
    # Data health (FAULT, latched). 250 ms is the driver's own watchdog; at the quasi-static grasp
    # speed (<= 5 cm/s) it is <= 12 mm of motion, and it rides out the ~0.1 s scheduling stalls
    # of a shared 2-core machine.
    stale_timeout: 0.25           # a sample older than this on arrival [s]
    future_tolerance: 0.05        # a sample stamped this far ahead of the monitor's clock [s]
    silence_timeout: 0.25         # no robot data for this long, once data flowed [s]
    pair_timeout: 0.1             # states and Jacobians stop pairing for this long (stamp time) [s]
    # At rest a data gap is most often the host stalling: wait this long before FAULT there.
    rest_timeout: 1.0             # stale/silence limit while the robot is at rest [s]
    rest_speed: 0.01              # moving while a joint is faster than this (and rest_timeout after) [rad/s]
    q_match_tolerance: 1.0e-06    # |ZeroJacobian.q - state q| of a pair [rad]
    jacobian_condition_max: 1000.0   # above: wrench not recoverable (near a Panda singularity)
    # Grasp vs limb model: beyond these IK residuals the hand is not holding the modelled limb
    # (WARN, reactions not judged).
    ik_position_tolerance: 0.02   # [m]
    ik_orientation_tolerance: 0.2 # [rad]
    ik_step_tolerance: 1.0e-04    # the warm limb IK stops below this joint step [rad]: one step per 1 kHz sample, ~1e-7 N
    ik_reference_weight: 0.01     # limb IK pull towards the executed plan at the grasp: fixes the straight arm's rotation/pronation split [m/rad]
    recovery_tolerance: 0.05      # recovery rule: an over-limit quantity may exceed its start value by 5 % of its limit
    default_model: balanced       # prediction model when the limb plan names none
    default_side: right           # arm side before a limb plan is known
    # tau_J - g(q) = J^T w_on_robot with w_on_robot the human's wrench on the robot (+1, the mock
    # driver's convention); -1 for the link-side torque convention of a real Panda (check once
    # with a known load).
    torque_sign: 1.0
    # Online identification of the casualty's segment masses from the measured wrench, and the
    # predictive stop (bioplan_safety.monitor.casualty_tracker). At 1 kHz the defaults do one batched
    # least-squares update of 10 samples every 100 ms (the hot path only appends).
    identify: true                # false: no identification, no predictive stop
    identify_decimation: 10       # use every n-th attached sample
    identify_batch: 10            # used samples per update
    identify_confidence: 2.0      # the predictive check uses the masses' bound m + k*se
    identify_max_relative_se: 0.1 # ... once se/m < this for both masses (an early, wide bound would stop every lift)
    identify_min_lever: 0.005     # effective moment arm a mass needs to be observable [m]
    predictive_stop: true         # WARN with the waypoint where the identified casualty crosses a limit, STOP before it
    predictive_stop_lead: 1.0     # STOP when that waypoint is the next one or this close [s]
    status_rate_hz: 50.0          # heartbeat rate of /bioplan/safety_status [Hz]
    diagnostics_period: 1.0       # /diagnostics (counters, callback time, sample age) [s]
    realtime_priority: 30         # SCHED_FIFO priority of the sample thread; 0: normal scheduling
    # The 3D scene (/bioplan/scene/*: markers, grasp wrench, limb and robot joints), built in the
    # executor thread from the latest measurement, off the sample path.
    scene_rate_hz: 25.0           # [Hz] (>= 20 Hz even when a loaded host skips a tick); 0: off
    scene_force_scale: 0.005      # force arrow length per newton [m/N] (100 N -> 0.5 m)
