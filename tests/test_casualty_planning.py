"""The casualty as a request input, through the planner node and the operator's command line.

Real processes: the planner node (fast budgets), the test's rclpy node, the `operator` executable.
"""

from __future__ import annotations

import json
import math
import subprocess

import numpy as np
import pytest

from bioplan_msgs.msg import CasualtyModel, ErrorCodes
from bioplan_msgs.srv import ListScenarios, PlanLimbTrajectory
from bioplan_planner.objective import dense_path
from bioplan_safety import names
from bioplan_safety.ros.convert import from_vector3
from bioplan_safety.ros.services import call_service
from bioplan_safety.biomech import ArmModel, evaluate_safety_batch
from bioplan_safety.biomech.identify import box_arms
from bioplan_safety.biomech.casualty import arm_of, spec_from_msg
from bioplan_safety.ros.processes import find_executable, wait_until

FAST = ['--ros-args', '-p', 'mp_time_budget:=1.0', '-p', 'to_time_budget:=0.4']


@pytest.fixture
def planner(node_process, ros_node):
    proc = node_process('bioplan_planner', 'planner', *FAST)
    client = ros_node.create_client(ListScenarios, names.LIST_SCENARIOS_SERVICE)
    assert wait_until(lambda: client.service_is_ready() or not proc.alive(), 30.0)
    assert proc.alive(), proc.log_text()
    return proc


def _plan(node, casualty: CasualtyModel, start='rest', goal='raised_vertical', seed=1):
    request = PlanLimbTrajectory.Request(start_pose=start, goal_pose=goal, seed=seed,
                                         casualty=casualty)
    return call_service(node, PlanLimbTrajectory, names.PLAN_LIMB_SERVICE, request, timeout=60.0)


def test_casualty_in_and_out_robust_box_and_refusals(planner, ros_node):
    # de Leva's casualty, +-20 % mass and +-10 % length: a robust plan, model filled in
    r = _plan(ros_node, CasualtyModel(body_mass=82.0, height=1.78, sex='male',
                                      mass_uncertainty=0.2, length_uncertainty=0.1))
    assert r.success, r.message
    c = r.trajectory.casualty
    assert c.source == 'anthropometry' and c.upper_mass == pytest.approx(0.0271 * 82.0)
    assert c.mass_uncertainty == pytest.approx(0.2) and c.length_uncertainty == pytest.approx(0.1)
    arm = arm_of(spec_from_msg(c))
    assert arm == ArmModel.from_anthropometry(82.0, 1.78, 'male')
    t = r.trajectory
    assert t.robust_min_force_margin <= t.nominal_min_force_margin
    assert t.min_force_margin == pytest.approx(t.robust_min_force_margin)
    # every returned path re-checked at the 16 corners of the box: safe
    path = np.array([p.positions for p in t.trajectory.points])
    dense = dense_path(path, math.radians(1.0))
    worst = min(evaluate_safety_batch(a, dense, t.force_model).margin.min()
                for a in box_arms(arm, 0.2, 0.1))
    assert worst > 0.0 and worst >= t.robust_min_force_margin - 1e-6
    # the predicted forces per waypoint are this casualty's, not Table I's
    f0 = np.array([np.linalg.norm(from_vector3(f.shoulder_force)) for f in t.predicted_forces])
    expected = evaluate_safety_batch(arm, path, t.force_model).values[:, 0]
    assert np.allclose(f0, expected, atol=1e-6)

    # empty = the node's default (Table I), reported as such
    d = _plan(ros_node, CasualtyModel())
    assert d.success and d.trajectory.casualty.source == 'default'
    assert (d.trajectory.casualty.upper_mass, d.trajectory.casualty.fore_mass) == (5.0, 3.0)

    # the box is unplannable, the nominal casualty is: NO_SOLUTION says so
    # (a humerus held vertical carries m_a g / 2 at the shoulder: 137 N nominal, 165 N at +20 %)
    box = _plan(ros_node, CasualtyModel(explicit_segments=True, upper_mass=28.0, fore_mass=3.0,
                                        mass_uncertainty=0.2),
                start='raised_vertical', goal='elbow_bent_90_raised')
    assert not box.success and box.error_code == ErrorCodes.NO_SOLUTION
    assert box.nominal_plannable and 'nominal casualty alone is plannable' in box.message
    assert len(box.trajectory.trajectory.points) == 0

    # too heavy for any lift: refused with the limit, no path
    heavy = _plan(ros_node, CasualtyModel(explicit_segments=True, upper_mass=40.0, fore_mass=3.0))
    assert not heavy.success and len(heavy.trajectory.trajectory.points) == 0
    assert heavy.error_code == ErrorCodes.GOAL_INVALID
    assert 'shoulder force 196.2 N reaches the limit 150 N' in heavy.message

    # bad values: INVALID_ARGUMENT naming the field; the node keeps serving
    for casualty, field in [
            (CasualtyModel(body_mass=70.0, height=3.0, sex='male'), 'height'),
            (CasualtyModel(body_mass=400.0, height=1.7, sex='female'), 'body_mass'),
            (CasualtyModel(body_mass=70.0, height=1.7, sex='unknown'), 'sex'),
            (CasualtyModel(body_mass=math.nan, height=1.7, sex='male'), 'body_mass'),
            (CasualtyModel(mass_uncertainty=1.0), 'mass_uncertainty'),
            (CasualtyModel(explicit_segments=True, upper_mass=-1.0, fore_mass=3.0), 'upper_mass'),
            (CasualtyModel(explicit_segments=True, upper_mass=5.0, fore_mass=0.0), 'fore_mass')]:
        bad = _plan(ros_node, casualty)
        assert not bad.success and bad.error_code == ErrorCodes.INVALID_ARGUMENT, bad.message
        assert f'casualty.{field}' in bad.message
    assert planner.alive()


def test_operator_plan_flags_and_casualty_json(planner, tmp_path):
    operator = find_executable('bioplan_executor', 'operator')
    out = subprocess.run([operator, 'plan', '--start', 'rest', '--goal', 'raised_vertical',
                          '--seed', '2', '--body-mass', '60', '--height', '1.65', '--sex', 'female',
                          '--mass-uncertainty', '0.2'], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    assert 'casualty (anthropometry): upper arm 1.53 kg' in out.stdout      # 2.55 % of 60 kg
    assert 'uncertainty mass +-20 %' in out.stdout and 'worst over the casualty box' in out.stdout

    spec = tmp_path / 'casualty.json'
    spec.write_text(json.dumps({'explicit': True, 'upper_mass': 7.5, 'fore_mass': 4.0}))
    out = subprocess.run([operator, '--json', 'plan', '--start', 'rest', '--goal',
                          'raised_vertical', '--seed', '2', '--casualty-json', str(spec)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    c = json.loads(out.stdout)['trajectory']['casualty']
    assert c['source'] == 'explicit' and (c['upper_mass'], c['fore_mass']) == (7.5, 4.0)
    assert c['upper_length'] == pytest.approx(0.22)

    spec.write_text(json.dumps({'explicit': True, 'uper_mass': 7.5}))
    out = subprocess.run([operator, 'plan', '--start', 'rest', '--goal', 'raised_vertical',
                          '--casualty-json', str(spec)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 1 and 'unknown field' in out.stdout
    out = subprocess.run([operator, 'plan', '--start', 'rest', '--goal', 'raised_vertical',
                          '--body-mass', '70', '--height', '3.1'], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 1 and 'INVALID_ARGUMENT' in out.stdout and 'casualty.height' in out.stdout
