"""ros.lifecycle.spin_until_stopped / BackgroundSpinner: a subscription destroyed while spinning."""

from __future__ import annotations

import os
import threading

import rclpy
from rclpy.executors import SingleThreadedExecutor
from std_msgs.msg import String

from bioplan_safety.ros.lifecycle import BackgroundSpinner
from bioplan_safety.ros.processes import wait_until


def test_destroying_subscriptions_under_a_spinning_executor_does_not_kill_it(rclpy_context):
    """rclpy 7.1 raises InvalidHandle out of spin_once when a subscription is destroyed while the
    executor builds its wait set; with 500 subscriptions on the node that happens within a few
    hundred destructions (measured: 235-321). The spinner must survive it and keep serving."""
    node = rclpy.create_node(f'spinner_churn_{os.getpid()}', context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    spinner = BackgroundSpinner(executor, period=0.001)
    died = []
    previous_hook = threading.excepthook
    threading.excepthook = lambda args: died.append(args.exc_value)
    try:
        got = []
        keep = [node.create_subscription(String, f'/spinner_churn/keep{k}', got.append, 10)
                for k in range(500)]
        for _ in range(3000):
            node.destroy_subscription(node.create_subscription(String, '/spinner_churn/x',
                                                               got.append, 10))
        assert not died, died[:1]
        assert spinner.alive
        # Still serving: a message on a kept subscription reaches its callback.
        publisher = node.create_publisher(String, keep[0].topic_name, 10)
        assert wait_until(lambda: publisher.get_subscription_count() == 1, 10.0)
        assert wait_until(lambda: (publisher.publish(String(data='after')), bool(got))[1], 10.0,
                          period=0.1)
        assert got[0].data == 'after'
    finally:
        threading.excepthook = previous_hook
        spinner.stop()
        node.destroy_node()
