# Recorder (bioplan_safety/recorder): every parameter, with its default.
recorder:
  ros__parameters:
    bags_dir: ''                  # '' = $BIOPLAN_ROOT/bags when set, else ./bags
    # Glob patterns ('*' stays within one name level, '**' crosses levels): every bioplan and
    # robot topic by default.
    topics: ['/bioplan/*', '/bioplan/scene/*', '/panda/*', '/panda_arm_controller/joint_trajectory']
    exclude_topics: ['']          # patterns never recorded ('' = none)
    discovery_period: 0.5         # how often new topics are looked for [s]
    flush_period: 0.25            # a kill -9 loses at most this much (plus one chunk) [s]
    chunk_size: 262144            # uncompressed bytes per MCAP chunk
    compression: zstd             # zstd | lz4 | none (chunk compression; ros2 bag reads all three)
    queue_limit: 200000           # messages waiting for the disk before new ones are dropped
    subscription_depth: 2000      # reader queue per topic
    match_timeout: 2.0            # a start waits this long for its subscriptions to match [s]
    record_on_start: ''           # a run id: start recording at once ('' = wait for the service)
    state_file: ''                # while a bag is open this file names it ('' = none; launch_graph sets <log dir>/recorder.recording)
    realtime_priority: 20         # SCHED_FIFO for the recorder's threads (below the monitor's 30); 0: off
