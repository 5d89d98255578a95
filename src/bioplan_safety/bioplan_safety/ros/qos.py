"""QoS profiles of the graph's topics (one place; every publisher and subscriber uses these)."""

from __future__ import annotations


from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)


# Latched state: a late joiner (the recorder, the operator GUI) gets the last value at once.
LATCHED_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)

# 1 kHz robot state and Jacobian. RELIABLE so the monitor sees every sample on a healthy link
# (a missed overload sample is a missed STOP); depth 100 = 100 ms of slack before the writer
# drops, far longer than a scheduling hiccup, short enough that nothing stale queues up.
ROBOT_STATE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=100,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)

# Operator deadman heartbeats (std_msgs/Header at ~10 Hz): a lost beat is replaced by the next,
# never re-sent, so BEST_EFFORT; a depth of 10 covers the executor's 50 Hz polling many times over.
HEARTBEAT_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=10,
    reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE)
# The scene (~20 Hz, for viewers): reliable (matches reliable and best-effort subscribers),
# shallow (a viewer wants the newest scene, not a backlog).
SCENE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=5,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)

# Commands (trajectories): reliable, not latched (a late driver must not replay an old command).
COMMAND_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=10,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


