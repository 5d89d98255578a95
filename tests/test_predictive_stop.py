"""The predictive stop on the whole graph: a casualty heavier than planned, whose forces would cross
the limit late in the motion, is stopped before that waypoint, and the bag shows that neither the
monitor's measured force nor the mock driver's true force ever crossed it (issue 11).

Setup. Planner and monitor share a lowered shoulder limit ``LIMIT``; the plan is made for Table I
(5 / 3 kg) on ``raised_to_abducted_90`` (the held arm lowered out to the side onto the ground:
under the plan's model, balanced, the shoulder force grows as the humerus nears horizontal, so the
crossing comes late, after the arm has been weighed). The true arm's masses are chosen from the
plan's own predicted force profile: both segments scaled by k = ``OVERSHOOT`` * LIMIT / (the
plan's peak), so the true force (linear in the masses) crosses the limit just before that peak
and nowhere earlier. The mock carries that arm with the plan's distribution (``load.model``
balanced), so the truth follows the prediction and the crossing is real, not a model artefact.

The monitor's measured reactions use the plan's masses (docs/decisions.md, issue 11): with a
heavier arm its measured shoulder force reads low by the weight difference, which is exactly why
the stop has to be predictive. The mock's ground truth (``~/true_reactions``) is recorded beside it.
"""

from __future__ import annotations

import math
import re
from dataclasses import replace

import numpy as np
import pytest
from e2e_helpers import read_bag, set_parameters

from bioplan_msgs.msg import ErrorCodes, SafetyStatus

pytestmark = pytest.mark.realtime

#: shoulder limit of planner and monitor [N] (Table I's arm held vertically: 24.5 N)
LIMIT = 45.0
#: the true force's peak over the limit [-]
OVERSHOOT = 1.08
SCENARIO = 'raised_to_abducted_90'
TRUE_REACTIONS = '/mock_franka_driver/true_reactions'
RESOLUTION = math.radians(1.0)


def _norm(v) -> float:
    return math.sqrt(v.x * v.x + v.y * v.y + v.z * v.z)


def _densify(waypoints: np.ndarray, times: np.ndarray):
    """Points at most RESOLUTION apart per joint, their fractional waypoint and plan time."""
    pts, where = [waypoints[:1]], [np.zeros(1)]
    for k in range(len(waypoints) - 1):
        a, b = waypoints[k], waypoints[k + 1]
        m = max(1, int(math.ceil(float(np.max(np.abs(b - a))) / RESOLUTION)))
        f = np.arange(1, m + 1) / m
        pts.append(a + f[:, None] * (b - a))
        where.append(k + f)
    where = np.concatenate(where)
    return np.concatenate(pts), where, np.interp(where, np.arange(len(times)), times)


def _shoulder_profile(arm, thetas, model):
    from bioplan_safety.biomech import solve_reactions_batch
    rx = solve_reactions_batch(arm, thetas, model)
    return np.linalg.norm(rx.shoulder_force, axis=1), np.asarray(rx.ground_supported, bool)


def test_heavier_casualty_is_stopped_before_the_late_crossing(graph_with, operator):
    from bioplan_safety.biomech import casualty
    from bioplan_safety.bags.writer import DEFAULT_TOPICS
    graph_with({'planner': {'shoulder_force_max': LIMIT},
                'safety_monitor': {'shoulder_force_max': LIMIT},
                'mock_franka_driver': {'load.model': 'balanced', 'tau_noise_std': 0.05},
                'recorder': {'topics': [*DEFAULT_TOPICS, TRUE_REACTIONS]}})
    s = {x.name: x for x in operator.list_scenarios().scenarios}[SCENARIO]
    plan = operator.plan(s.start_pose, s.goal_pose, seed=3)
    assert plan.success, plan.message
    traj = plan.trajectory
    arm = casualty.arm_of(casualty.spec_from_msg(traj.casualty), traj.side)
    assert (arm.upper_mass, arm.fore_mass) == (5.0, 3.0)
    waypoints = np.array([p.positions for p in traj.trajectory.points])
    times = np.array([p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec
                      for p in traj.trajectory.points])
    dense, where, plan_time = _densify(waypoints, times)

    # The plan's prediction for its own casualty: safe under the limit everywhere.
    nominal, ground = _shoulder_profile(arm, dense, traj.force_model)
    peak = float(nominal.max())
    assert peak < LIMIT, f'plan predicts {peak:.1f} N over the {LIMIT} N limit'
    # The true casualty: both masses x k, from the plan's own profile.
    k = OVERSHOOT * LIMIT / peak
    true_arm = replace(arm, upper_mass=k * arm.upper_mass, fore_mass=k * arm.fore_mass)
    true, _ = _shoulder_profile(true_arm, dense, traj.force_model)   # solved, not scaled
    over = np.flatnonzero(true >= LIMIT)
    assert over.size and true[0] < LIMIT, (k, true[0])
    crossing = int(over[0])
    crossing_waypoint = int(math.ceil(where[crossing] - 1e-9))
    lifted = np.flatnonzero(~ground)
    lift_end = plan_time[lifted[-1]]
    print(f'plan: {len(waypoints)} waypoints, {times[-1]:.1f} s, nominal shoulder peak '
          f'{peak:.1f} N; true arm x{k:.3f} ({true_arm.upper_mass:.2f} / {true_arm.fore_mass:.2f} '
          f'kg): crosses {LIMIT} N at waypoint {where[crossing]:.2f} (plan time '
          f'{plan_time[crossing]:.2f} s of the {lift_end:.2f} s off the ground)')
    # late in the lift: after more than half of the time the arm is off the ground
    assert plan_time[crossing] > 0.5 * lift_end

    results = set_parameters(operator.node, 'mock_franka_driver',
                             {'load.upper_mass': true_arm.upper_mass,
                              'load.fore_mass': true_arm.fore_mass})
    assert all(x.successful for x in results), [x.reason for x in results]
    robot = operator.plan_robot(plan.plan_id, seed=3)
    assert robot.success, robot.message
    result = operator.execute(plan.plan_id, record=True).result
    assert not result.success and result.error_code == ErrorCodes.SAFETY_STOP, result.message

    messages = read_bag(result.bag_path)
    statuses = [m for topic, _, m in messages
                if topic == '/bioplan/safety_status' and m.plan_id == plan.plan_id]
    truth = [m for topic, _, m in messages if topic == TRUE_REACTIONS]
    stops = [m for m in statuses if m.state == SafetyStatus.STOP]
    assert stops, 'no STOP in the bag'
    stop = stops[0]
    print(f'STOP at waypoint {stop.waypoint}: {stop.reason}')
    # predictive, before the crossing waypoint, with the lead time in the reason and the fields
    assert stop.reason.startswith('predictive stop, lead time'), stop.reason
    m = re.search(r'lead time ([0-9.]+) s', stop.reason)
    assert m, stop.reason
    lead = float(m.group(1))
    assert lead > 0.0 and stop.predicted_lead_time == pytest.approx(lead, abs=0.051)
    assert 0 <= stop.waypoint < crossing_waypoint
    assert stop.waypoint < stop.predicted_crossing_waypoint <= crossing_waypoint
    # the arm was weighed: the bound that triggered it is the identified heavier arm
    assert stop.upper_mass_observable and stop.fore_mass_observable
    assert abs(stop.identified_upper_mass - true_arm.upper_mass) < 0.1 * true_arm.upper_mass
    assert abs(stop.identified_fore_mass - true_arm.fore_mass) < 0.1 * true_arm.fore_mass
    # the robot held there: no later status got to the crossing waypoint
    assert max(x.waypoint for x in statuses) < crossing_waypoint
    # no status before the stop was a measured STOP, and the measured force never crossed
    measured = [_norm(x.measured.shoulder_force) for x in statuses]
    assert max(measured) < LIMIT, max(measured)
    # the truth never crossed either (recorded at the mock's load rate, while attached)
    assert len(truth) > 100
    true_max = max(_norm(x.shoulder_force) for x in truth)
    print(f'lead {lead:.1f} s; measured shoulder max {max(measured):.1f} N, true max '
          f'{true_max:.1f} N (limit {LIMIT} N, the true arm would have reached '
          f'{float(true.max()):.1f} N)')
    assert true_max < LIMIT
