"""Fault drills on the running graph (issue: end to end, item 5).

Each drill starts the whole graph, starts an execution and breaks something while the robot
moves. Times are read from the bag the recorder wrote (receive times on this host's clock) and
from the test's own clock, which is the same clock.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
from e2e_helpers import (check_bag_with_rosbags, joint_speeds, plan_default, read_bag,
                         set_parameters, wait_for)

from bioplan_msgs.msg import ErrorCodes, FrankaRobotState, SafetyStatus

# Real-time behaviour of the whole graph on a shared 2-core VM whose scheduler stalls processes
# for tens to hundreds of ms: a run that hits such a stall is repeated (twice at most); a real
# regression fails every run.
pytestmark = pytest.mark.realtime

ABORT_WITHIN_S = 0.5


def _execute_in_background(operator, plan_id, **kwargs):
    box = {}
    feedback = []

    def run():
        box['outcome'] = operator.execute(plan_id, on_feedback=feedback.append, **kwargs)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    assert wait_for(lambda: len(feedback) >= 3 and feedback[-1].progress > 0.05, 60.0), \
        'execution did not start moving'
    return thread, box, feedback


def _by_topic(messages):
    topics = {}
    for topic, t_ns, msg in messages:
        topics.setdefault(topic, []).append((t_ns * 1e-9, msg))
    return topics


def _kill_mid_execution(graph, operator, node: str, seed: int):
    """Plan, execute recorded, kill -9 ``node`` once the robot moves; (result, kill time, bag)."""
    plan, _ = plan_default(operator, seed=seed)
    thread, box, _ = _execute_in_background(operator, plan.plan_id, record=True)
    graph.processes[node].kill()
    t_kill = time.time()
    thread.join(timeout=30.0)
    result = box['outcome'].result
    assert not result.success
    return result, t_kill, _by_topic(read_bag(result.bag_path))


def test_kill_driver_mid_execution_aborts_within_500ms(graph, operator):
    result, t_kill, topics = _kill_mid_execution(graph, operator, 'mock_franka_driver', seed=5)
    assert result.error_code == ErrorCodes.DRIVER_STALE, result.message
    last_state = topics['/panda/robot_state'][-1][0]
    assert last_state <= t_kill + 0.05
    # The executor's reaction is in the bag: a hold command, and the monitor's FAULT on stale data.
    holds = [t for t, msg in topics['/panda_arm_controller/joint_trajectory'] if t > last_state]
    assert holds, 'no hold command after the driver died'
    assert holds[0] - last_state <= ABORT_WITHIN_S, f'abort took {holds[0] - last_state:.3f} s'
    faults = [t for t, s in topics['/bioplan/safety_status'] if t > last_state and s.state == SafetyStatus.FAULT]
    assert faults, 'the monitor did not report the stale driver'


def test_kill_monitor_stops_motion_within_500ms(graph, operator):
    result, t_kill, topics = _kill_mid_execution(graph, operator, 'safety_monitor', seed=6)
    assert result.error_code == ErrorCodes.NO_MONITOR, result.message
    states = [(t, s) for t, s in topics['/panda/robot_state'] if t > t_kill + ABORT_WITHIN_S]
    assert states, 'no robot state recorded after the monitor died'
    speeds = joint_speeds([s for _, s in states])
    assert speeds.max() < 1e-3, f'robot still moving {ABORT_WITHIN_S} s after the monitor died'
    assert states[-1][1].robot_mode != FrankaRobotState.ROBOT_MODE_MOVE


def test_overload_stops_holds_resets_and_runs_again(graph, operator):
    plan, robot = plan_default(operator, seed=7)
    thread, box, _ = _execute_in_background(operator, plan.plan_id, record=True)
    # An axial push along the humerus far above the shoulder limit (what a jammed grasp does).
    results = set_parameters(operator.node, 'mock_franka_driver', {'load.axial_push': 400.0})
    assert all(r.successful for r in results), [r.reason for r in results]
    thread.join(timeout=30.0)
    result = box['outcome'].result
    assert result.error_code == ErrorCodes.SAFETY_STOP, result.message
    # The drill's bag, read by an independent reader: every message canonical CDR (issue 12).
    counts = check_bag_with_rosbags(result.bag_path)
    assert counts.get('/panda/robot_state') and counts.get('/bioplan/scene/markers'), counts
    status = operator.status()
    assert status.state == SafetyStatus.STOP and status.latched

    held = []
    sub = operator.node.create_subscription(FrankaRobotState, '/panda/robot_state', held.append, 100)
    time.sleep(0.5)
    operator.node.destroy_subscription(sub)
    q = np.array([m.measured_joint_state.position for m in held])
    assert len(q) > 100 and np.ptp(q, axis=0).max() < 1e-3, 'the robot did not hold'

    set_parameters(operator.node, 'mock_franka_driver', {'load.axial_push': 0.0})
    refused = operator.execute(plan.plan_id, record=False)
    assert refused.result is None or refused.result.error_code == ErrorCodes.SAFETY_STOP
    # As an operator would: reset once the monitor (still latched) measures the load back within
    # the limits. Resetting earlier re-latches on samples from before the push was removed.
    assert wait_for(lambda: operator.status().margin > 0.0, 10.0), 'the overload did not go away'
    assert operator.reset().success
    assert wait_for(lambda: operator.status().state in (SafetyStatus.OK, SafetyStatus.WARN), 5.0)
    again = operator.execute(plan.plan_id, record=True)
    assert again.result.success, again.result.message


def test_two_hundred_malformed_requests_then_a_valid_run(graph, operator):
    from bioplan_msgs.srv import PlanLimbTrajectory  # noqa: F401 - the request type exercised

    scenarios = operator.list_scenarios()
    pose = scenarios.poses[0]
    n = len(pose.positions)
    good = list(pose.positions)
    other = scenarios.poses[1].name
    nan, inf = float('nan'), float('inf')
    plan_cases = [
        dict(start_pose='nope', goal_pose=other),
        dict(start_pose=pose.name, goal_pose='nope'),
        dict(start_joints=[nan] * n, goal_pose=other),
        dict(start_joints=[inf] + good[1:], goal_pose=other),
        dict(start_joints=good[:-1], goal_pose=other),
        dict(start_joints=good + [0.0], goal_pose=other),
        dict(start_pose=pose.name, goal_joints=[10.0] * n),
        dict(start_pose=pose.name, goal_joints=[-10.0] + good[1:]),
        dict(start_pose=pose.name, goal_pose=other, force_model='no_model'),
        dict(start_pose=pose.name, goal_pose=other, planner='no_planner'),
        dict(start_pose=pose.name, goal_pose=other, side='middle'),
        dict(start_pose=pose.name, goal_pose=other, mp_time_budget=-1.0),
        dict(start_pose=pose.name, goal_pose=other, mp_time_budget=nan),
        dict(start_pose=pose.name, goal_pose=other, to_time_budget=-5.0),
        dict(start_pose='', goal_pose=other),
        dict(start_pose=pose.name, goal_pose=''),
    ]
    answered = 0
    codes = set()
    for i in range(200):
        kind = i % 5
        if kind <= 1:
            case = plan_cases[i % len(plan_cases)]
            start = case.pop('start_pose', '')
            goal = case.pop('goal_pose', '')
            response = operator.plan(start, goal, timeout=60.0, **case)
        elif kind == 2:
            response = operator.get_plan(f'missing-{i}')
        elif kind == 3:
            response = operator.plan_robot(f'missing-{i}', max_samples=[0, -3, 5][i % 3])
        else:
            outcome = operator.execute(f'missing-{i}', speed_scale=[1.0, -1.0, 7.0, nan][i % 4],
                                       record=False)
            response = outcome.result
            if response is None:  # rejected at goal time: still an answer, but it carries no code
                answered += 1
                continue
        assert response.success is False, f'request {i} succeeded'
        assert response.error_code != ErrorCodes.SUCCESS and response.message, f'request {i}'
        assert response.error_code != ErrorCodes.INTERNAL_ERROR, f'request {i}: {response.message}'
        codes.add(response.error_code)
        answered += 1
    assert answered == 200
    assert {ErrorCodes.UNKNOWN_POSE, ErrorCodes.INVALID_ARGUMENT, ErrorCodes.UNKNOWN_PLAN,
            ErrorCodes.UNKNOWN_MODEL, ErrorCodes.UNKNOWN_PLANNER} <= codes
    assert not graph.dead_nodes()

    plan, _ = plan_default(operator, seed=8)
    outcome = operator.execute(plan.plan_id, record=False)
    assert outcome.result.success, outcome.result.message
    assert math.isfinite(outcome.result.min_margin)
