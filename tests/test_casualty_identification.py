"""The robot weighing the arm it lifts: identification and the predictive stop, whole graph.

The mock driver's true casualty is its own (``load.upper_mass``, ``load.fore_mass``); the plan
assumes another. Everything is read back from the bag the recorder wrote. (The predictive stop's
whole-graph drill is tests/test_predictive_stop.py; on the tracker alone,
src/bioplan_safety/test/test_casualty_tracker.py; measured by identify_bench.)
"""

from __future__ import annotations

import math

import pytest
from e2e_helpers import plan_default, read_bag

from bioplan_msgs.msg import ErrorCodes

pytestmark = pytest.mark.realtime


def _statuses(bag_path):
    return [m for topic, _, m in read_bag(bag_path) if topic == '/bioplan/safety_status']


def _run(operator, scenario=None, seed=3):
    if scenario is None:
        plan, _ = plan_default(operator, seed=seed)
    else:
        s = {x.name: x for x in operator.list_scenarios().scenarios}[scenario]
        plan = operator.plan(s.start_pose, s.goal_pose, seed=seed)
        assert plan.success, plan.message
        robot = operator.plan_robot(plan.plan_id, seed=seed)
        assert robot.success, robot.message
    outcome = operator.execute(plan.plan_id, record=True)
    return plan, outcome.result


def _at_fraction(statuses, n_waypoints, fraction):
    """The last status of the plan before ``fraction`` of its waypoints was reached."""
    last = None
    for s in statuses:
        if 0 <= s.waypoint <= fraction * (n_waypoints - 1):
            last = s
    return last


def test_identified_masses_converge_by_mid_lift_with_noise(graph_with, operator):
    """True masses 20 % above the plan's (Table I), 0.05 N*m of torque noise, the Fig. 4 lift:
    within 10 % of the mock's true masses before 60 % of the lift."""
    graph_with({'mock_franka_driver': {'load.upper_mass': 6.0, 'load.fore_mass': 3.6,
                                       'tau_noise_std': 0.05}})
    plan, result = _run(operator)
    assert result.success, result.message
    assert plan.trajectory.casualty.upper_mass == 5.0      # the plan's (wrong) assumption
    statuses = _statuses(result.bag_path)
    n = len(plan.trajectory.trajectory.points)
    s = _at_fraction(statuses, n, 0.6)
    assert s is not None and s.upper_mass_observable and s.fore_mass_observable, s
    err_a = abs(s.identified_upper_mass - 6.0) / 6.0
    err_b = abs(s.identified_fore_mass - 3.6) / 3.6
    print(f'at waypoint {s.waypoint}/{n - 1}: upper {s.identified_upper_mass:.3f} +- '
          f'{s.identified_upper_mass_se:.3f}, fore {s.identified_fore_mass:.3f} +- '
          f'{s.identified_fore_mass_se:.3f} kg, {s.identification_samples} samples, residual '
          f'{s.identification_residual:.4f} N*m')
    assert err_a < 0.10 and err_b < 0.10
    # resting on the ground at the start: reported as not observable, no estimate
    first = next(x for x in statuses if x.plan_id == plan.plan_id)
    assert first.identification_samples == 0 and not first.upper_mass_observable
    assert math.isnan(first.identified_upper_mass)
    # the status of the monitor is what the operator prints
    st = operator.status()
    assert st.identification_samples >= s.identification_samples


def test_muscle_tone_bias_is_reported(graph_with, operator):
    """Passive joint stiffness biases the passive model: the residual and the standard errors
    say so (compared with the same lift without tone, in the same graph)."""
    graph_with({'mock_franka_driver': {'tau_noise_std': 0.05}})
    plan, clean = _run(operator)
    assert clean.success, clean.message
    ref = _statuses(clean.bag_path)[-1]
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    from bioplan_safety.ros.services import call_service
    value = ParameterValue(type=ParameterType.PARAMETER_DOUBLE_ARRAY,
                           double_array_value=[2.0, 2.0, 2.0, 2.0, 2.0])
    r = call_service(operator.node, SetParameters, '/mock_franka_driver/set_parameters',
                     SetParameters.Request(parameters=[Parameter(name='load.muscle_stiffness',
                                                                 value=value)]), 10.0)
    assert all(x.successful for x in r.results), [x.reason for x in r.results]
    plan2, toned = _run(operator, seed=4)
    if not toned.success:   # the tone may hold the arm off the plan: then the monitor says so
        assert toned.error_code in (ErrorCodes.SAFETY_STOP, ErrorCodes.TRACKING_ERROR), toned.message
    tone = [s for s in _statuses(toned.bag_path) if s.identification_samples > 0][-1]
    print(f'clean: upper {ref.identified_upper_mass:.3f} +- {ref.identified_upper_mass_se:.3f} '
          f'fore {ref.identified_fore_mass:.3f} +- {ref.identified_fore_mass_se:.3f} residual '
          f'{ref.identification_residual:.4f}; tone: upper {tone.identified_upper_mass:.3f} +- '
          f'{tone.identified_upper_mass_se:.3f} fore {tone.identified_fore_mass:.3f} +- '
          f'{tone.identified_fore_mass_se:.3f} residual {tone.identification_residual:.4f}')
    # With k = 2 N*m/rad the estimate is biased, even unphysical (figures: docs/decisions.md,
    # issue 11); what must not happen is that it looks as good as the clean one: the residual
    # and the standard errors say the passive model does not fit.
    bias = max(abs(tone.identified_upper_mass - 5.0), abs(tone.identified_fore_mass - 3.0))
    assert bias > 0.5                                      # the tone does bias it
    assert tone.identification_residual > 3.0 * ref.identification_residual
    assert tone.identified_upper_mass_se > 3.0 * ref.identified_upper_mass_se
    assert tone.identified_fore_mass_se > 3.0 * ref.identified_fore_mass_se
