"""A casualty too heavy to lift (issue 11): start and goal are safe for it, no path between is.

The balanced model puts m_a g / 2 on the shoulder of a vertical humerus (147 N for a 30 kg upper
arm, under the 150 N limit), but lifting the arm off the ground loads the shoulder more than
holding it up (213 N at 7 deg of flexion): the goal is valid and every lift-off is not.
The planner answers NO_SOLUTION, not GOAL_INVALID, and its message names the force the direct
path would cross. (A goal that is itself unsafe, e.g. a 40 kg upper arm held vertically, stays
GOAL_INVALID with the limit: test_robust_planning.)
"""

import math
import re

import numpy as np
import pytest

from bioplan_planner.errors import NoSolutionError
from bioplan_planner.limb_planner import PlannerConfig, plan_limb_path
from bioplan_planner.scenarios import load_scenarios
from bioplan_safety.biomech import evaluate_safety
from bioplan_safety.biomech.casualty import CasualtySpec, resolve

FAST = dict(mp_time_budget=1.0, to_time_budget=0.4)
HEAVY = CasualtySpec(explicit_segments=True, upper_mass=30.0, fore_mass=3.0)


@pytest.fixture(scope='module')
def scen():
    return load_scenarios(None)


def test_heavy_casualty_safe_at_start_and_goal_has_no_safe_lift(scen):
    arm, _ = resolve(HEAVY)
    start, goal = scen.pose('rest').theta, scen.pose('raised_vertical').theta
    cfg = PlannerConfig(**FAST)
    # both ends are safe for this casualty: the refusal is about the path, not the poses
    held = evaluate_safety(arm, goal, cfg.force_model, cfg.limits)
    assert held.safe
    assert np.linalg.norm(held.reactions.shoulder_force) == pytest.approx(30.0 * arm.gravity / 2.0,
                                                                          rel=1e-6)
    assert evaluate_safety(arm, start, cfg.force_model, cfg.limits).safe
    with pytest.raises(NoSolutionError) as info:
        plan_limb_path(arm, start, goal, cfg, seed=1)
    err = info.value
    assert err.code == 'NO_SOLUTION'
    m = re.search(r'the direct path crosses a force limit for this casualty at \[([-0-9, ]+)\] '
                  r'deg: shoulder force ([0-9.]+) N reaches the limit 150 N', err.message)
    assert m, err.message
    # the named point is a real crossing: its shoulder force, recomputed, is over the limit
    where = [math.radians(float(v)) for v in m.group(1).split(',')]
    assert 0.0 < where[0] < math.radians(30.0)           # at lift-off, not in the held pose
    at = evaluate_safety(arm, where, cfg.force_model, cfg.limits)
    assert not at.safe and at.limiting == 'shoulder_force'
    assert float(m.group(2)) > cfg.limits.shoulder_force_max
    # the nominal Table I arm on the same request is plannable: the casualty is the cause
    ok = plan_limb_path(resolve(CasualtySpec())[0], start, goal, cfg, seed=1)
    assert ok.min_force_margin > 0.0


def test_heavy_casualty_robust_request_says_nominal_is_not_plannable_either(scen):
    arm, _ = resolve(HEAVY)
    start, goal = scen.pose('rest').theta, scen.pose('raised_vertical').theta
    with pytest.raises(NoSolutionError) as info:
        plan_limb_path(arm, start, goal, PlannerConfig(mass_uncertainty=0.2, **FAST), seed=1)
    err = info.value
    assert err.nominal_plannable is False and err.code == 'NO_SOLUTION'
    assert 'the nominal casualty alone is not plannable either' in err.message
    assert 'shoulder force' in err.message
