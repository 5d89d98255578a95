"""The executor with its real neighbours, each in its own process: the planner (limb plan), the
mock Franka driver, the recorder and the safety monitor.

Plan the default scenario, plan the robot motion, execute it with recording: success, the bag
exists, the result carries run id, margin and final state. Then a second run in which the
monitor is killed -9 mid-way: NO_MONITOR and the robot stops.
"""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from action_msgs.msg import GoalStatus
from rclpy.executors import MultiThreadedExecutor
from std_srvs.srv import Trigger

from bioplan_msgs.action import ExecutePlan
from bioplan_msgs.msg import FrankaRobotState, SafetyStatus
from bioplan_msgs.srv import PlanLimbTrajectory, PlanRobotMotion, StartRecording
from bioplan_safety import names
from bioplan_safety.ros.lifecycle import BackgroundSpinner
from bioplan_safety.ros.qos import COMMAND_QOS, LATCHED_QOS, ROBOT_STATE_QOS
from bioplan_safety.ros.services import call_service
from bioplan_safety.ros.rclpy_private import LockedActionClient
from bioplan_safety.ros.processes import NodeProcess, wait_until
from bioplan_executor.execution.node_io import LatestMessage
from bioplan_safety.ros.services import code_name

# Fast quasi-static limits (a run in seconds) and lenient liveness limits: this test is about
# the executor among real nodes on a shared 2-core machine, not about reaction times.
FAST = ['-p', 'monitor_timeout:=0.6', '-p', 'driver_timeout:=0.6', '-p', 'startup_wait:=1.0',
        '-p', 'robot.max_grasp_speed:=0.15', '-p', 'robot.max_grasp_angular_speed:=0.75',
        '-p', 'robot.joint_speed_fraction:=0.5']


@pytest.fixture(scope='module')
def real_graph(tmp_path_factory, starts_graph):
    tmp = tmp_path_factory.mktemp('real_graph')
    context = rclpy.context.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('test_executor_real_graph', context=context)
    poll = rclpy.create_node('_test_executor_real_poll', context=context)
    executor = MultiThreadedExecutor(num_threads=4, context=context)
    executor.add_node(node)
    spinner = BackgroundSpinner(executor)
    processes = {}

    def start(name, package, executable, *args):
        processes[name] = NodeProcess(package, executable, list(args), log_path=tmp / f'{name}.log').start()
        return processes[name]

    graph = {'node': node, 'tmp': tmp, 'processes': processes, 'start': start,
             'state': LatestMessage(poll, FrankaRobotState, names.ROBOT_STATE_TOPIC, ROBOT_STATE_QOS)}
    try:
        start('driver', 'bioplan_executor', 'mock_franka_driver', '--ros-args', '-p', 'seed:=2')
        # Lenient data-age limits: this test is about the executor among real nodes, on a
        # shared 2-core machine where a Python process can be descheduled for 100+ ms.
        start('monitor', 'bioplan_safety', 'safety_monitor', '--ros-args', '-p', 'stale_timeout:=0.6',
              '-p', 'silence_timeout:=0.6', '-p', 'pair_timeout:=0.3')
        start('recorder', 'bioplan_safety', 'recorder', '--ros-args', '-p', f'bags_dir:={tmp / "bags"}')
        start('planner', 'bioplan_planner', 'planner')
        start('executor', 'bioplan_executor', 'executor', '--ros-args', *FAST)
        graph['action'] = LockedActionClient(node, ExecutePlan, names.EXECUTE_ACTION)
        assert graph['action'].wait_for_server(timeout_sec=60.0), 'executor action not up'
        # every service a recorded run calls, the recorder's too: the executor gives a peer only
        # service_timeout (5 s here) to be discovered, and the recorder may come up last
        for srv_type, name in ((PlanLimbTrajectory, names.PLAN_LIMB_SERVICE), (PlanRobotMotion, names.PLAN_ROBOT_SERVICE),
                               (StartRecording, names.RECORDER_START_SERVICE)):
            assert node.create_client(srv_type, name).wait_for_service(timeout_sec=60.0), name
        yield graph
    finally:
        for process in reversed(list(processes.values())):
            process.stop(timeout=10.0)
        for name, process in processes.items():
            print(f'----- {name} (exit {process.returncode()}) -----\n{process.log_text()[-2500:]}')
        spinner.stop()
        poll.destroy_node()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def _reset_monitor(graph):
    """Clear a latched STOP/FAULT left by an earlier test (the real monitor latches)."""
    assert call_service(graph['node'], Trigger, names.MONITOR_RESET_SERVICE, Trigger.Request(),
                        timeout=30.0).success
    latest = []
    sub = graph['node'].create_subscription(SafetyStatus, names.SAFETY_STATUS_TOPIC, latest.append, LATCHED_QOS)
    ok = wait_until(lambda: latest and latest[-1].state in (SafetyStatus.OK, SafetyStatus.WARN), 10.0)
    graph['node'].destroy_subscription(sub)
    assert ok, f'monitor not OK after reset: {latest[-1].reason if latest else "no status"}'
    # A mock driver that has held on a STOP/FAULT places its robot at a new plan's start only
    # after its next command: an empty trajectory (hold) re-arms it.
    from trajectory_msgs.msg import JointTrajectory
    hold = graph['node'].create_publisher(JointTrajectory, names.TRAJECTORY_TOPIC, COMMAND_QOS)
    wait_until(lambda: hold.get_subscription_count() > 0, 5.0)
    hold.publish(JointTrajectory())
    time.sleep(0.2)
    graph['node'].destroy_publisher(hold)


def _plan(graph, seed):
    node = graph['node']
    _reset_monitor(graph)
    limb = call_service(node, PlanLimbTrajectory, names.PLAN_LIMB_SERVICE,
                        PlanLimbTrajectory.Request(start_pose='rest', goal_pose='raised_vertical', seed=seed),
                        timeout=120.0)
    assert limb.success, limb.message
    robot = call_service(node, PlanRobotMotion, names.PLAN_ROBOT_SERVICE,
                         PlanRobotMotion.Request(plan_id=limb.plan_id, seed=seed), timeout=120.0)
    assert robot.success, robot.message
    return limb, robot.robot_plan


def _execute(graph, plan_id, **goal):
    feedback = []
    future = graph['action'].send_goal_async(ExecutePlan.Goal(plan_id=plan_id, **goal),
                                             feedback_callback=lambda m: feedback.append(m.feedback))
    assert wait_until(future.done, 10.0)
    handle = future.result()
    assert handle.accepted
    return handle.get_result_async(), feedback


def test_plan_robot_plan_execute_and_record(real_graph):
    limb, robot_plan = _plan(real_graph, seed=1)
    result_future, feedback = _execute(real_graph, limb.plan_id, record=True)
    assert wait_until(result_future.done, 120.0), 'no result'
    response = result_future.result()
    result = response.result
    assert response.status == GoalStatus.STATUS_SUCCEEDED and result.success, \
        f'{code_name(result.error_code)}: {result.message}'
    assert result.run_id and Path(result.bag_path).is_file() and Path(result.bag_path).stat().st_size > 0
    assert math.isfinite(result.min_margin) and 0.0 < result.min_margin <= 1.0
    assert result.final_safety_state in (SafetyStatus.OK, SafetyStatus.WARN)
    assert feedback and feedback[-1].progress == pytest.approx(1.0)
    assert feedback[-1].waypoint_count == len(robot_plan.joint_trajectory.points)
    state = real_graph['state']
    state.poll()
    q = np.array(state.latest()[0].measured_joint_state.position)
    np.testing.assert_allclose(q, robot_plan.joint_trajectory.points[-1].positions, atol=0.01)


def test_monitor_killed_mid_run_aborts_with_no_monitor(real_graph):
    limb, _ = _plan(real_graph, seed=2)
    result_future, feedback = _execute(real_graph, limb.plan_id, speed_scale=0.5, record=True)
    assert wait_until(lambda: feedback and feedback[-1].progress > 0.2, 60.0), 'did not start moving'
    real_graph['processes']['monitor'].kill()
    t_kill = time.monotonic()
    assert wait_until(result_future.done, 30.0), 'no result'
    result = result_future.result().result
    print(f'monitor killed -> result after {1e3 * (time.monotonic() - t_kill):.0f} ms')
    assert code_name(result.error_code) == 'NO_MONITOR', result.message
    assert result.final_safety_state == SafetyStatus.FAULT
    assert Path(result.bag_path).is_file(), 'the recorder was not stopped on the abort'
    state = real_graph['state']
    state.poll()
    q0 = np.array(state.latest()[0].measured_joint_state.position)
    time.sleep(0.3)
    state.poll()
    q1 = np.array(state.latest()[0].measured_joint_state.position)
    assert np.max(np.abs(q1 - q0)) < 1e-4, 'the robot did not stop'
