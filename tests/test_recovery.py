"""After a STOP, with the robot still holding the arm: resume, retreat, recover, release (issue 15).

Every test runs the whole graph (launcher) and starts from the same situation: the Fig. 4 lift
(rest -> raised vertical, the default scenario) stopped by the operator at ~40 % (or by an
overload). Forces are read from the bag the recorder wrote during the recovery motion.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
from e2e_helpers import plan_default, read_bag, set_parameters, wait_for

from bioplan_msgs.msg import ErrorCodes, SafetyStatus
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool

from bioplan_safety import names

from bioplan_safety.ros.convert import from_vector3, stamp_to_ns
from bioplan_safety.ros.qos import LATCHED_QOS
pytestmark = pytest.mark.realtime

DEG = math.pi / 180.0


def _forces(status) -> np.ndarray:
    m = status.measured
    return np.array([np.linalg.norm(from_vector3(m.shoulder_force)),
                     np.linalg.norm(from_vector3(m.elbow_force)), abs(m.elbow_torque)])


def _stopped_mid_lift(operator, seed: int, at: float = 0.4, stop=None):
    """Plan the Fig. 4 lift, execute it recorded, stop it at ``at`` of the motion; returns
    (plan response, robot response, execute result). ``stop`` (default: the operator's stop)."""
    plan, robot = plan_default(operator, seed=seed)
    box, feedback = {}, []

    def run():
        box['outcome'] = operator.execute(plan.plan_id, record=False, on_feedback=feedback.append)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    assert wait_for(lambda: feedback and feedback[-1].progress >= at, 60.0), 'the lift did not get there'
    (stop or operator.stop)()
    thread.join(timeout=30.0)
    result = box['outcome'].result
    assert result.error_code == ErrorCodes.SAFETY_STOP, result.message
    assert wait_for(lambda: operator.status().state == SafetyStatus.STOP, 5.0)
    return plan, robot, result


def _limb_joints(operator) -> np.ndarray:
    return np.asarray(operator.status().limb_joints, dtype=float)


def _plan_limb(plan) -> np.ndarray:
    return np.array([p.positions for p in plan.trajectory.trajectory.points])


def _run_statuses(path):
    return [m for topic, _, m in read_bag(path) if topic == names.SAFETY_STATUS_TOPIC]


def test_lift_reconstruction_follows_the_true_limb_and_holds_still(graph, operator):
    """(0) The monitor's limb configuration is the driver's true one along the whole lift
    (within 1 deg), and a straight arm held for 60 s does not drift (< 1 deg)."""
    truth, statuses = [], []
    node = operator.node
    subs = [node.create_subscription(JointState, '/mock_franka_driver/limb_state', truth.append, 1000),
            node.create_subscription(SafetyStatus, names.SAFETY_STATUS_TOPIC, statuses.append,
                                     LATCHED_QOS)]
    plan, _ = plan_default(operator, seed=11)
    outcome = operator.execute(plan.plan_id, record=False)
    assert outcome.result.success, outcome.result.message
    lift = list(statuses)
    truth_t = np.array([stamp_to_ns(m.header.stamp) for m in truth])
    truth_q = np.array([m.position for m in truth])
    errors = []
    ours = [s for s in lift if len(s.limb_joints) == 5 and s.plan_id == plan.plan_id]
    # From 0.5 s on (the approach's hold at the start): before, the simulated arm is being put
    # at the new plan's start (the driver places the robot and rebuilds its arm), a transient of
    # the simulator seen once as one status 61 deg off, not of the reconstruction.
    t_first = stamp_to_ns(ours[0].sample_stamp)
    for s in ours:
        t = stamp_to_ns(s.sample_stamp)
        if t < t_first + 500_000_000:
            continue
        k = int(np.argmin(np.abs(truth_t - t)))
        if abs(truth_t[k] - t) <= 10_000_000:
            errors.append(np.max(np.abs(np.asarray(s.limb_joints) - truth_q[k])))
    assert len(errors) > 200, len(errors)
    print(f'lift: {len(errors)} statuses, reconstruction error max {max(errors) / DEG:.3f} deg')
    assert max(errors) < 1.0 * DEG, max(errors) / DEG
    # Held still with the arm straight up for 60 s.
    start = _limb_joints(operator)
    assert abs(start[3]) < 2 * DEG, 'the arm is not straight'
    worst = 0.0
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline:
        time.sleep(1.0)
        worst = max(worst, float(np.max(np.abs(_limb_joints(operator) - start))))
    true_end = np.asarray(truth[-1].position)
    print(f'held 60 s: drift {worst / DEG:.3f} deg, from the truth {np.max(np.abs(start - true_end)) / DEG:.3f} deg')
    assert worst < 1.0 * DEG, worst / DEG
    assert np.max(np.abs(_limb_joints(operator) - true_end)) < 1.0 * DEG
    for sub in subs:
        node.destroy_subscription(sub)


def test_operator_stop_mid_lift_then_resume_completes_and_no_monitor_refuses(graph, operator):
    plan, robot, _ = _stopped_mid_lift(operator, seed=12)
    refused = operator.resume()                 # latched: reset first
    assert refused.result.error_code == ErrorCodes.SAFETY_STOP, refused.result.message
    assert 'reset' in refused.result.message
    assert operator.reset().success
    assert wait_for(lambda: operator.status().state in (SafetyStatus.OK, SafetyStatus.WARN), 5.0)
    feedback = []
    outcome = operator.resume(on_feedback=feedback.append)
    r = outcome.result
    assert r.success, r.message
    assert r.plan_id == plan.plan_id and r.bag_path and feedback
    final = np.array(robot.robot_plan.joint_trajectory.points[-1].positions)
    states = [m for topic, _, m in read_bag(r.bag_path) if topic == names.ROBOT_STATE_TOPIC]
    assert np.max(np.abs(np.array(states[-1].measured_joint_state.position) - final)) < 0.02
    goal = _plan_limb(plan)[-1]
    assert np.max(np.abs(_limb_joints(operator) - goal)) < 3 * DEG
    # No monitor alive: refused before anything moves.
    graph.processes['safety_monitor'].kill()
    time.sleep(0.5)
    gone = operator.retreat(record=False)
    assert gone.result.error_code == ErrorCodes.NO_MONITOR, gone.result.message


def test_operator_stop_mid_lift_then_retreat_to_the_start(graph, operator):
    plan, robot, _ = _stopped_mid_lift(operator, seed=13)
    outcome = operator.retreat()                # no reset needed: the monitor's recovery rule
    r = outcome.result
    assert r.success, r.message
    start = _plan_limb(plan)[0]
    assert wait_for(lambda: np.max(np.abs(_limb_joints(operator) - start)) < 3 * DEG, 3.0), \
        np.degrees(_limb_joints(operator) - start)
    statuses = _run_statuses(r.bag_path)
    assert len(statuses) > 50
    forces = np.array([_forces(s) for s in statuses if s.measured.model == 'measured'])
    limits = np.array([150.0, 400.0, 10.0])
    assert np.all(forces.max(axis=0) < limits), forces.max(axis=0)
    assert operator.status().measured.ground_supported
    assert not operator.status().recovery             # the rule ended with the motion


def test_recover_to_rest_from_the_raised_arm(graph, operator):
    _stopped_mid_lift(operator, seed=14)
    outcome = operator.recover(to='rest')
    r = outcome.result
    assert r.success, r.message
    assert r.plan_id and r.planning_time > 0.0
    assert wait_for(lambda: np.max(np.abs(_limb_joints(operator))) < 3 * DEG, 3.0), \
        np.degrees(_limb_joints(operator))
    unknown = operator.recover(to='no_such_pose', record=False)
    assert unknown.result.error_code == ErrorCodes.UNKNOWN_POSE, unknown.result.message


def test_overload_drill_retreat_never_exceeds_the_stop_and_release_at_rest(graph, operator):
    def push():
        results = set_parameters(operator.node, 'mock_franka_driver', {'load.axial_push': 400.0})
        assert all(x.successful for x in results)
    plan, _, _ = _stopped_mid_lift(operator, seed=15, stop=push)
    time.sleep(0.3)
    at_stop = _forces(operator.status())
    assert at_stop[0] > 150.0, at_stop                  # the push is still on: over the limit
    held_up = operator.release(record=False)
    assert held_up.result.error_code == ErrorCodes.NOT_RESTING, held_up.result.message
    outcome = operator.retreat()
    r = outcome.result
    assert r.success, r.message
    statuses = [s for s in _run_statuses(r.bag_path) if s.recovery]
    assert len(statuses) > 50
    forces = np.array([_forces(s) for s in statuses])
    tolerance = 0.05 * np.array([150.0, 400.0, 10.0])    # recovery_tolerance * limits
    print(f'at the stop {at_stop.round(1)}, max during the retreat {forces.max(axis=0).round(1)}')
    assert np.all(forces.max(axis=0) <= np.maximum(at_stop + tolerance, [150.0, 400.0, 10.0])), \
        (at_stop, forces.max(axis=0))
    assert forces[:, 0].max() <= at_stop[0] + tolerance[0]
    assert operator.status().measured.ground_supported
    grasp = []
    operator.node.create_subscription(Bool, names.GRASP_STATE_TOPIC, grasp.append, LATCHED_QOS)
    assert wait_for(lambda: grasp and grasp[-1].data, 5.0)
    released = operator.release()
    assert released.result.success, released.result.message
    assert wait_for(lambda: grasp and not grasp[-1].data, 5.0), 'the driver still reports the arm held'
    again = operator.retreat(record=False)
    assert again.result.error_code == ErrorCodes.NOT_HOLDING, again.result.message
    set_parameters(operator.node, 'mock_franka_driver', {'load.axial_push': 0.0})
