"""The planner node in a real process, called over ROS from the test process.

Uses the repository's shared fixtures (root conftest.py): ``node_process`` starts an installed
executable the way `ros2 run` does, ``ros_node`` is a spun rclpy node in the test process.
"""

import math
import threading
import time

import numpy as np
import pytest

from bioplan_msgs.msg import ErrorCodes
from bioplan_msgs.srv import GetPlan, ListScenarios, PlanLimbTrajectory
from bioplan_safety import names
from bioplan_safety.ros.services import call_service
from bioplan_safety.ros.processes import wait_until

PLANNER = ('bioplan_planner', 'planner')
FAST = ['--ros-args', '-p', 'mp_time_budget:=0.8', '-p', 'to_time_budget:=0.4']
DEG = math.pi / 180.0


def _plan(node, timeout=30.0, **fields):
    return call_service(node, PlanLimbTrajectory, names.PLAN_LIMB_SERVICE,
                        PlanLimbTrajectory.Request(**fields), timeout=timeout)


@pytest.fixture
def planner(node_process, ros_node):
    proc = node_process(*PLANNER, *FAST)
    client = ros_node.create_client(ListScenarios, names.LIST_SCENARIOS_SERVICE)
    assert wait_until(lambda: client.service_is_ready() or not proc.alive(), 30.0)
    assert proc.alive(), proc.log_text()
    return proc


def test_list_plan_and_get(planner, ros_node):
    ls = call_service(ros_node, ListScenarios, names.LIST_SCENARIOS_SERVICE,
                      ListScenarios.Request())
    assert ls.success and ls.error_code == ErrorCodes.SUCCESS
    assert ls.default_scenario == 'rest_to_raised_vertical' and len(ls.scenarios) == 5
    assert 'bitstar' in ls.planners and 'balanced' in ls.force_models
    pose_names = {p.name for p in ls.poses}
    assert {'rest', 'raised_vertical', 'across_chest'} <= pose_names

    r = _plan(ros_node, start_pose='rest', goal_pose='raised_vertical', seed=3)
    assert r.success, r.message
    assert r.error_code in (ErrorCodes.SUCCESS, ErrorCodes.OPTIMIZATION_FAILED)
    t = r.trajectory
    n = len(t.trajectory.points)
    assert n >= 2 and len(t.grasp_poses) == n and len(t.predicted_forces) == n
    assert len(t.force_margins) == n and t.min_force_margin > 0.0
    assert t.plan_id == r.plan_id and t.side == 'right' and t.force_model == 'balanced'
    assert list(t.trajectory.joint_names)[0] == 'shoulder_flexion'
    assert t.trajectory.points[-1].positions[0] == pytest.approx(90 * DEG, abs=1e-12)
    assert t.to_position_length <= t.mp_position_length + 1e-6 or t.to_improved
    g = call_service(ros_node, GetPlan, names.GET_PLAN_SERVICE, GetPlan.Request(plan_id=r.plan_id))
    assert g.success and g.trajectory.plan_id == r.plan_id
    assert len(g.trajectory.trajectory.points) == n

    # joint values instead of names, left side
    j = _plan(ros_node, start_joints=[0.0] * 5, goal_joints=[90 * DEG, 0, 0, 0, 0], side='left',
              planner='rrtconnect', seed=1)
    assert j.success, j.message
    assert j.trajectory.side == 'left' and j.trajectory.planner == 'rrtconnect'


def test_bad_requests_answered_with_codes_and_node_keeps_serving(planner, ros_node):
    nan = float('nan')
    cases = [
        (dict(start_joints=[0, 0, nan, 0, 0], goal_pose='rest'), ErrorCodes.INVALID_ARGUMENT),
        (dict(start_joints=[0.0, 0, 0], goal_pose='rest'), ErrorCodes.INVALID_ARGUMENT),
        (dict(start_pose='handstand', goal_pose='rest'), ErrorCodes.UNKNOWN_POSE),
        (dict(start_pose='rest', goal_pose='raised_vertical', force_model='magic'),
         ErrorCodes.UNKNOWN_MODEL),
        (dict(start_pose='rest', goal_pose='raised_vertical', planner='dijkstra'),
         ErrorCodes.UNKNOWN_PLANNER),
        (dict(start_pose='rest', goal_pose='raised_vertical', side='middle'),
         ErrorCodes.UNKNOWN_SIDE),
        (dict(start_pose='rest', goal_joints=[0, 0, 0, 170 * DEG, 0]), ErrorCodes.GOAL_INVALID),
        (dict(start_pose='rest', goal_joints=[0, -30 * DEG, 0, 0, 0]), ErrorCodes.GOAL_INVALID),
        (dict(start_joints=[0, -30 * DEG, 0, 0, 0], goal_pose='rest'), ErrorCodes.START_INVALID),
        (dict(start_pose='rest', goal_pose='raised_vertical', mp_time_budget=-1.0),
         ErrorCodes.INVALID_ARGUMENT),
        (dict(start_pose='rest', goal_pose='raised_vertical', to_time_budget=1e6),
         ErrorCodes.INVALID_ARGUMENT),
        (dict(start_pose='rest', goal_pose='raised_vertical', force_model='shoulder_relief',
              mp_time_budget=0.3, seed=1), ErrorCodes.NO_SOLUTION),
    ]
    for fields, code in cases:
        r = _plan(ros_node, **fields)
        assert not r.success and r.error_code == code, (fields, r.error_code, r.message)
        assert r.message and r.plan_id == ''
    g = call_service(ros_node, GetPlan, names.GET_PLAN_SERVICE, GetPlan.Request(plan_id='nope'))
    assert not g.success and g.error_code == ErrorCodes.UNKNOWN_PLAN
    ok = _plan(ros_node, start_pose='rest', goal_pose='abducted_90', seed=2)
    assert ok.success, ok.message
    assert planner.alive()


def test_second_concurrent_plan_is_busy_and_queries_stay_responsive(planner, ros_node):
    # A request that always uses its whole MP budget (no solution exists under shoulder relief).
    slow = PlanLimbTrajectory.Request(start_pose='rest', goal_pose='raised_vertical',
                                      force_model='shoulder_relief', mp_time_budget=4.0, seed=1)
    client = ros_node.create_client(PlanLimbTrajectory, names.PLAN_LIMB_SERVICE)
    assert client.wait_for_service(timeout_sec=10.0)
    done = threading.Event()
    first = client.call_async(slow)
    first.add_done_callback(lambda _: done.set())
    time.sleep(1.0)      # let the node start planning the first request
    t0 = time.monotonic()
    second = _plan(ros_node, start_pose='rest', goal_pose='abducted_90', seed=1)
    ls = call_service(ros_node, ListScenarios, names.LIST_SCENARIOS_SERVICE,
                      ListScenarios.Request())
    answered_while_planning = not done.is_set()
    assert second.error_code == ErrorCodes.BUSY and not second.success, second.message
    assert ls.success
    assert answered_while_planning, f'queries waited for the plan ({time.monotonic() - t0:.2f} s)'
    assert done.wait(20.0)
    assert first.result().error_code == ErrorCodes.NO_SOLUTION
    # and once it is done the node plans again
    assert _plan(ros_node, start_pose='rest', goal_pose='abducted_90', seed=1).success


def test_invalid_parameter_stops_the_node(node_process):
    proc = node_process(*PLANNER, '--ros-args', '-p', 'planner:=nope', log_name='bad_planner')
    assert wait_until(lambda: not proc.alive(), 30.0)
    assert proc.returncode() == 1
    assert 'nope' in proc.log_text()


# --------------------------------------------------------------------- issue 16: isolation
from bioplan_planner.plan_worker import PlanWorker


def test_former_crash_pairs_are_planned_through_the_node(planner, ros_node, repro):
    # the operator request (and a second pair of the same kind): bitstar, the default
    for start, goal in repro.FORMER_CRASH_PAIRS:
        for seed in (1, 2):
            r = _plan(ros_node, start_joints=start, goal_joints=goal, seed=seed)
            assert r.success, r.message
            assert r.error_code in (ErrorCodes.SUCCESS, ErrorCodes.OPTIMIZATION_FAILED), r.message
            assert r.trajectory.planner == 'bitstar'
    assert planner.alive()


def _isolated_planner(node_process, ros_node, *params, log_name):
    args = [a for p in params for a in ('-p', p)]
    proc = node_process(*PLANNER, *FAST, *args, log_name=log_name)
    client = ros_node.create_client(ListScenarios, names.LIST_SCENARIOS_SERVICE)
    assert wait_until(lambda: client.service_is_ready() or not proc.alive(), 30.0)
    assert proc.alive(), proc.log_text()
    return proc


def test_a_crashing_worker_is_answered_by_the_fallback(node_process, ros_node):
    proc = _isolated_planner(node_process, ros_node, 'worker_fault:=crash:bitstar',
                             log_name='planner_crash_drill')
    start, goal = [0.0] * 5, [90 * DEG, 0, 0, 0, 0]
    for _ in range(2):        # the second request finds a restarted worker
        r = _plan(ros_node, start_joints=start, goal_joints=goal, seed=1)
        assert r.success and r.error_code == ErrorCodes.PLANNER_CRASHED, r.message
        assert r.trajectory.planner == 'rrtconnect'
        assert 'bitstar crashed' in r.message and 'SIGSEGV' in r.message, r.message
        assert 'fallback rrtconnect' in r.message and '1.5708' in r.message, r.message
        assert r.trajectory.min_force_margin > 0.0
    ok = _plan(ros_node, start_joints=start, goal_joints=goal, planner='rrtstar', seed=1)
    assert ok.success and ok.error_code in (ErrorCodes.SUCCESS, ErrorCodes.OPTIMIZATION_FAILED)
    assert proc.alive()
    assert 'killed by SIGSEGV' in proc.log_text()


def test_a_crash_without_fallback_is_refused_with_its_code(node_process, ros_node):
    _isolated_planner(node_process, ros_node, 'worker_fault:=crash:bitstar', "fallback_planner:=''",
                      log_name='planner_crash_no_fallback')
    r = _plan(ros_node, start_pose='rest', goal_pose='raised_vertical', seed=1)
    assert not r.success and r.error_code == ErrorCodes.PLANNER_CRASHED, r.message
    assert 'no fallback' in r.message and r.plan_id == ''
    ls = call_service(ros_node, ListScenarios, names.LIST_SCENARIOS_SERVICE,
                      ListScenarios.Request())
    assert ls.success


def test_a_hung_worker_is_killed_at_its_deadline_and_queries_keep_answering(node_process,
                                                                           ros_node):
    _isolated_planner(node_process, ros_node, 'worker_fault:=hang:bitstar',
                      'worker_deadline_factor:=1.0', 'worker_deadline_grace:=1.0',
                      log_name='planner_hang_drill')
    client = ros_node.create_client(PlanLimbTrajectory, names.PLAN_LIMB_SERVICE)
    assert client.wait_for_service(timeout_sec=10.0)
    done = threading.Event()
    fut = client.call_async(PlanLimbTrajectory.Request(
        start_pose='rest', goal_pose='raised_vertical', mp_time_budget=0.5, to_time_budget=0.5,
        seed=1))
    fut.add_done_callback(lambda _: done.set())
    time.sleep(0.5)
    ls = call_service(ros_node, ListScenarios, names.LIST_SCENARIOS_SERVICE,
                      ListScenarios.Request())
    assert ls.success and not done.is_set()
    assert done.wait(30.0)
    r = fut.result()
    # deadline (0.5 + 0.5) * 1.0 + 1.0 = 2 s; then the fallback answers
    assert r.success and r.error_code == ErrorCodes.PLANNER_CRASHED, r.message
    assert 'overran its budget' in r.message and 'no answer within 2.0 s' in r.message
    assert r.trajectory.planner == 'rrtconnect'


def test_worker_outcomes_without_ros(short_config):
    # the supervisor alone: ok, typed error, crash, then a fresh worker answers again
    w = PlanWorker(fault='crash:sorrtstar')
    try:
        w.start()
        assert w.wait_ready()
        ok = w.plan('right', [0.0] * 5, [90 * DEG, 0, 0, 0, 0], short_config, seed=1)
        assert ok.status == 'ok' and ok.result.dense_valid
        assert ok.elapsed >= ok.result.total_time
        bad = w.plan('right', [0.0] * 5, [0, 0, 0, 170 * DEG, 0], short_config)
        assert bad.status == 'error' and bad.code == 'GOAL_INVALID'
        first_pid = w.pid
        crash = w.plan('right', [0.0] * 5, [90 * DEG, 0, 0, 0, 0],
                       short_config.with_overrides(planner='sorrtstar'))
        assert crash.status == 'crashed' and 'SIGSEGV' in crash.message
        assert w.restarts == 1 and w.crashes == 1
        again = w.plan('right', [0.0] * 5, [90 * DEG, 0, 0, 0, 0], short_config, seed=1)
        assert again.status == 'ok' and again.pid != first_pid
        np.testing.assert_array_equal(again.result.path, ok.result.path)   # same seed
    finally:
        w.close()


def test_random_valid_pairs_are_all_answered_with_valid_paths(node_process, ros_node):
    """200 seeded random pairs of the valid set at a reduced budget, through the node: every
    request answered, no crash, every returned path valid on an independent 1-degree re-check."""
    from bioplan_safety.biomech import ArmModel, CollisionModel, evaluate_safety_batch
    from bioplan_planner.limb_planner import SafetyProblem
    from bioplan_planner.objective import dense_path
    from bioplan_planner.random_pairs import random_pairs

    proc = node_process(*PLANNER, '--ros-args', '-p', 'mp_time_budget:=0.25', '-p',
                        'to_time_budget:=0.1', log_name='planner_random_pairs')
    client = ros_node.create_client(ListScenarios, names.LIST_SCENARIOS_SERVICE)
    assert wait_until(lambda: client.service_is_ready() or not proc.alive(), 30.0)
    arm = ArmModel.default('right')
    cm = CollisionModel(arm)
    lo, hi = np.asarray(arm.lower), np.asarray(arm.upper)
    codes = {}
    for i, (start, goal) in enumerate(random_pairs(SafetyProblem(arm), 200, seed=16)):
        r = _plan(ros_node, start_joints=start.tolist(), goal_joints=goal.tolist(), seed=i)
        assert r.message, i                                  # answered
        codes[r.error_code] = codes.get(r.error_code, 0) + 1
        assert r.error_code not in (ErrorCodes.INTERNAL_ERROR, ErrorCodes.PLANNER_CRASHED,
                                    ErrorCodes.BUSY), (i, r.message)
        if not r.success:
            assert r.error_code == ErrorCodes.NO_SOLUTION, (i, r.message)
            continue
        path = np.array([p.positions for p in r.trajectory.trajectory.points])
        np.testing.assert_allclose(path[0], start, atol=1e-12)
        np.testing.assert_allclose(path[-1], goal, atol=1e-12)
        dense = dense_path(path, 1.0 * DEG)
        assert np.all(dense >= lo - 1e-12) and np.all(dense <= hi + 1e-12), i
        assert all(cm.is_collision_free(t) for t in dense), i
        assert np.all(evaluate_safety_batch(arm, dense, 'balanced').safe), i
    assert proc.alive()
    print(f'codes over 200 random pairs: {codes}')
    assert sum(codes.values()) == 200
