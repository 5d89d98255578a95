"""A second process for the interface tests: serves GetPlan and echoes SafetyStatus, altered.

``/test/get_plan_slow_first`` answers the first request for a plan id only after 3 s (a lost or
late answer, for call_service's retries), repeated ones at once; the message counts the requests.
The action ``/test/reject_all`` (ExecutePlan) rejects every goal at once.
"""

import threading
import time

import rclpy
from rclpy.action import ActionServer, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.executors import MultiThreadedExecutor

from bioplan_msgs.action import ExecutePlan
from bioplan_msgs.msg import ErrorCodes, SafetyStatus
from bioplan_msgs.srv import GetPlan
from bioplan_safety.ros.lifecycle import init_node_process, spin_until_stopped
from bioplan_safety.ros.qos import LATCHED_QOS


def main(args=None):
    stop = init_node_process(args)
    node = rclpy.create_node('interface_echo')

    def get_plan(request, response):
        response.success = False
        response.error_code = ErrorCodes.UNKNOWN_PLAN
        response.message = f'no plan with id {request.plan_id!r}'
        response.trajectory.plan_id = request.plan_id
        return response

    publisher = node.create_publisher(SafetyStatus, '/test/status_echo', LATCHED_QOS)

    def echo(msg):
        msg.reason = 'echo: ' + msg.reason
        msg.waypoint += 1
        publisher.publish(msg)

    requests = []
    lock = threading.Lock()

    def get_plan_slow_first(request, response):
        with lock:
            first = request.plan_id not in requests
            requests.append(request.plan_id)
            count = len(requests)
        if first:
            time.sleep(3.0)
        response = get_plan(request, response)
        response.message = f'request {count}'
        return response

    node.create_service(GetPlan, '/test/get_plan', get_plan)
    node.create_service(GetPlan, '/test/get_plan_slow_first', get_plan_slow_first,
                        callback_group=ReentrantCallbackGroup())
    node.create_subscription(SafetyStatus, '/test/status', echo, LATCHED_QOS)
    ActionServer(node, ExecutePlan, '/test/reject_all', execute_callback=lambda _: ExecutePlan.Result(),
                 goal_callback=lambda _: GoalResponse.REJECT)
    executor = MultiThreadedExecutor(num_threads=3)
    executor.add_node(node)
    try:
        spin_until_stopped(executor, stop)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
