"""ros.rclpy_private.clock_now_ns: the node's own clock, read without building a Time."""

from __future__ import annotations

import os

import pytest
import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.parameter import Parameter

from bioplan_safety.ros.rclpy_private import clock_now_ns


@pytest.mark.parametrize('clock_type', [ClockType.ROS_TIME, ClockType.SYSTEM_TIME,
                                        ClockType.STEADY_TIME])
def test_it_reads_the_same_clock_as_now(clock_type):
    clock = Clock(clock_type=clock_type)
    before = clock.now().nanoseconds
    value = clock_now_ns(clock)
    after = clock.now().nanoseconds
    assert before <= value <= after and value > 0


def test_a_node_on_sim_time_gets_sim_time_not_the_wall_clock(rclpy_context):
    node = rclpy.create_node(f'clock_now_ns_{os.getpid()}', context=rclpy_context,
                             parameter_overrides=[Parameter('use_sim_time', value=True)])
    try:
        clock = node.get_clock()
        # No /clock published yet: ROS time is active and still zero.
        assert clock.ros_time_is_active
        assert clock_now_ns(clock) == clock.now().nanoseconds == 0
    finally:
        node.destroy_node()
