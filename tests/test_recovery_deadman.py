"""The operator deadman on a recovery motion, with real processes: a retreat started with a
deadman (as the operator station starts it) holds with OPERATOR_LOST when the heartbeats stop;
the same goal without one (the CLI's default) runs to its end."""
from __future__ import annotations

import threading
import time

import pytest

pytestmark = pytest.mark.realtime

OPERATOR = 'test-recovery-deadman'


def interrupted_lift(operator, seed: int):
    """Plan the default scenario and cancel its execution 40 % in: the arm held mid-lift."""
    r = operator.list_scenarios()
    scenario = {s.name: s for s in r.scenarios}[r.default_scenario]
    plan = operator.plan(scenario.start_pose, scenario.goal_pose, seed=seed)
    assert plan.success, plan.message
    robot = operator.plan_robot(plan.plan_id, seed=seed)
    assert robot.success, robot.message
    pts = robot.robot_plan.joint_trajectory.points
    duration = pts[-1].time_from_start.sec + 1e-9 * pts[-1].time_from_start.nanosec
    outcome = operator.execute(plan.plan_id, record=False, cancel_after=0.4 * duration)
    from bioplan_msgs.msg import ErrorCodes
    assert outcome.result.error_code == ErrorCodes.CANCELED, outcome.result.message
    return plan.plan_id


def test_a_retreat_with_a_deadman_holds_when_the_heartbeats_stop(graph, operator):
    from bioplan_msgs.msg import ErrorCodes
    plan_id = interrupted_lift(operator, seed=1)
    progress = []
    beating = threading.Event()
    beating.set()

    def beat():
        while beating.is_set():
            operator.send_heartbeat(OPERATOR)
            time.sleep(0.1)
    beater = threading.Thread(target=beat, daemon=True)
    beater.start()
    try:
        done = {}
        mover = threading.Thread(target=lambda: done.setdefault('outcome', operator.retreat(
            plan_id, record=False, on_feedback=lambda fb: progress.append(fb.progress),
            deadman_id=OPERATOR, deadman_timeout=1.0, heartbeat_rate=0.0)), daemon=True)
        mover.start()
        deadline = time.monotonic() + 30.0
        while not (progress and progress[-1] > 0.05) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert progress and progress[-1] > 0.05, 'the retreat did not start moving'
        beating.clear()                             # the operator is gone
        t_lost = time.monotonic()
        mover.join(timeout=30.0)
        ended = time.monotonic()
    finally:
        beating.clear()
    r = done['outcome'].result
    assert r.error_code == ErrorCodes.OPERATOR_LOST, (r.error_code, r.message)
    assert 'operator presence lost' in r.message
    assert progress[-1] < 0.95, 'the retreat ran to its end without its operator'
    print(f'retreat held {ended - t_lost:.2f} s after the last heartbeat, at {100 * progress[-1]:.0f} %')


def test_a_retreat_without_a_deadman_runs_to_its_end(graph, operator):
    plan_id = interrupted_lift(operator, seed=2)
    r = operator.retreat(plan_id, record=False).result
    assert r.success, r.message
