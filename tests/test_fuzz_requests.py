"""Requests that try to kill the graph (issue 16, item 4): the executor's robot-motion service,
the execute action and the monitor's services, on the whole graph started by the launcher.

Every request must be answered (a code and a message, never INTERNAL_ERROR), no node may die,
and afterwards a plan still executes.
"""

from __future__ import annotations

import math
import random
import threading

import pytest
from e2e_helpers import plan_default, wait_for

from bioplan_msgs.msg import ErrorCodes, SafetyStatus

pytestmark = pytest.mark.realtime

NAN, INF = float('nan'), float('inf')


def _fuzz_ids(rng: random.Random, n: int) -> list[str]:
    alphabet = 'abcdefghijklmnopqrstuvwxyz0123456789-_/ .:%$\\\'"ü€\t'
    ids = ['', ' ', 'limb-', 'limb-0001-00000000', '../../etc/passwd', 'x' * 10_000, '\u0000',
           'limb-0001-' + 'f' * 8 + '\n']
    ids += [''.join(rng.choice(alphabet) for _ in range(rng.randint(1, 60))) for _ in range(n)]
    return ids


def _assert_answer(response, what):
    assert response is not None, f'{what}: no result'
    assert not response.success, f'{what}: succeeded'
    assert response.error_code not in (ErrorCodes.SUCCESS, ErrorCodes.INTERNAL_ERROR), \
        f'{what}: {response.error_code} {response.message}'
    assert response.message, what


def test_robot_motion_service_and_execute_action_with_bad_ids_and_arguments(graph, operator):
    rng = random.Random(16)
    for i, plan_id in enumerate(_fuzz_ids(rng, 30)):
        _assert_answer(operator.plan_robot(plan_id, seed=[-2**63, 2**63 - 1, 0][i % 3]),
                       f'plan_robot {plan_id[:30]!r}')
        outcome = operator.execute(plan_id, speed_scale=[1.0, 0.0, -0.5, NAN, INF, 1e300][i % 6],
                                   dry_run=bool(i % 2), record=bool(i % 3 == 0), timeout=60.0)
        assert outcome.accepted
        _assert_answer(outcome.result, f'execute {plan_id[:30]!r}')
    plan, _ = plan_default(operator, seed=2)
    for kw in (dict(max_samples=-1), dict(time_budget=NAN), dict(time_budget=-1.0),
               dict(time_budget=INF)):
        _assert_answer(operator.plan_robot(plan.plan_id, **kw), f'plan_robot {kw}')
    # a limb plan without a robot plan, and speed scales out of range for a real plan
    limb_only = operator.plan('rest', 'abducted_90', seed=1)
    assert limb_only.success, limb_only.message
    r = operator.execute(limb_only.plan_id, record=False).result
    assert r.error_code == ErrorCodes.NO_ROBOT_PLAN, r.message
    for scale in (NAN, INF, -1.0, 1.5):
        r = operator.execute(plan.plan_id, speed_scale=scale, record=False).result
        assert r.error_code == ErrorCodes.INVALID_ARGUMENT, (scale, r.message)
    assert not graph.dead_nodes()


def test_a_plan_for_the_other_side_is_answered(graph, operator):
    left = operator.plan('rest', 'raised_vertical', side='left', seed=1)
    assert left.success and left.trajectory.side == 'left', left.message
    robot = operator.plan_robot(left.plan_id, seed=1)
    assert robot.message
    if robot.success:
        # the driver simulates the right arm: the executor must check, not move blindly
        r = operator.execute(left.plan_id, dry_run=True, record=False).result
        assert r.message and r.error_code != ErrorCodes.INTERNAL_ERROR, r.message
    else:
        assert robot.error_code in (ErrorCodes.UNREACHABLE, ErrorCodes.UNKNOWN_SIDE), robot.message
    assert not graph.dead_nodes()
    # and the right arm still runs afterwards
    plan, _ = plan_default(operator, seed=4)
    assert operator.execute(plan.plan_id, record=False).result.success


def test_concurrent_goals_one_runs_the_others_are_busy(graph, operator):
    from bioplan_executor.operator.client import OperatorClient
    plan, _ = plan_default(operator, seed=5)
    clients = [OperatorClient(f'fuzz_concurrent_{i}') for i in range(3)]
    results = [None] * 3
    try:
        assert all(c.wait_for_graph(30.0) == [] for c in clients)

        def run(i):
            results[i] = clients[i].execute(plan.plan_id, record=(i == 0), timeout=120.0).result

        threads = [threading.Thread(target=run, args=(i,)) for i in range(3)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=150.0)
        codes = sorted(r.error_code for r in results)
        assert codes.count(ErrorCodes.SUCCESS) == 1, [(r.error_code, r.message) for r in results]
        assert codes.count(ErrorCodes.BUSY) == 2, [(r.error_code, r.message) for r in results]
    finally:
        for c in clients:
            c.close()
    assert not graph.dead_nodes()


@pytest.mark.parametrize('cancel_after', [0.0, 0.05, 0.4, 2.0])
def test_cancel_at_every_stage(graph, operator, cancel_after):
    """0 s: while the goal is being checked; 0.05-0.4 s: recorder start / waiting for the robot
    at the plan start; 2 s: in motion.  Each ends CANCELED (or, if it finished first, SUCCESS),
    the robot holds, and the next execution runs."""
    plan, _ = plan_default(operator, seed=6)
    outcome = operator.execute(plan.plan_id, record=True, cancel_after=cancel_after,
                               timeout=120.0)
    r = outcome.result
    assert r.error_code in (ErrorCodes.CANCELED, ErrorCodes.SUCCESS), r.message
    assert not graph.dead_nodes()
    # a cancel of a finished goal, and a second cancel, are answered
    handle = _finished_goal_handle(operator, plan.plan_id)
    for _ in range(2):
        done = threading.Event()
        fut = handle.cancel_goal_async()
        fut.add_done_callback(lambda _: done.set())
        assert done.wait(10.0)
    again = operator.execute(plan.plan_id, record=False, timeout=120.0).result
    assert again.success, again.message


def _finished_goal_handle(operator, plan_id):
    from bioplan_msgs.action import ExecutePlan
    client = operator._execute_client
    done = threading.Event()
    fut = client.send_goal_async(ExecutePlan.Goal(plan_id=plan_id, dry_run=True))
    fut.add_done_callback(lambda _: done.set())
    assert done.wait(10.0)
    handle = fut.result()
    res = handle.get_result_async()
    assert wait_for(lambda: res.done(), 30.0)
    return handle


def test_monitor_services_under_concurrent_stop_and_reset(graph, operator):
    from bioplan_executor.operator.client import OperatorClient
    clients = [OperatorClient(f'fuzz_monitor_{i}') for i in range(4)]
    answers = []
    lock = threading.Lock()
    try:
        assert all(c.wait_for_graph(30.0) == [] for c in clients)

        def hammer(i):
            c = clients[i]
            for k in range(25):
                r = c.stop() if (k + i) % 2 == 0 else c.reset()
                with lock:
                    answers.append(r)

        threads = [threading.Thread(target=hammer, args=(i,)) for i in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=120.0)
        assert len(answers) == 100 and all(a.message for a in answers)
    finally:
        for c in clients:
            c.close()
    assert operator.stop().success
    status = operator.status()
    assert wait_for(lambda: operator.status().state == SafetyStatus.STOP, 5.0)
    assert operator.reset().success
    assert wait_for(lambda: operator.status().state == SafetyStatus.OK, 5.0), status
    assert not graph.dead_nodes()
    plan, _ = plan_default(operator, seed=7)
    r = operator.execute(plan.plan_id, record=False).result
    assert r.success and math.isfinite(r.min_margin), r.message
