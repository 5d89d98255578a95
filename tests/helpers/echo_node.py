"""A second process for the interface test: serves GetPlan and echoes SafetyStatus, altered."""

import rclpy
from rclpy.executors import SingleThreadedExecutor

from bioplan_msgs.msg import ErrorCodes, SafetyStatus
from bioplan_msgs.srv import GetPlan
from bioplan_safety.ros_common import LATCHED_QOS, init_node_process, spin_until_stopped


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

    node.create_service(GetPlan, '/test/get_plan', get_plan)
    node.create_subscription(SafetyStatus, '/test/status', echo, LATCHED_QOS)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        spin_until_stopped(executor, stop)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
