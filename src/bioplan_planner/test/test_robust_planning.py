"""Robust planning over a casualty box: every returned path re-checked at the box's corners."""

import math

import numpy as np
import pytest

from bioplan_planner.errors import GoalInvalidError, NoSolutionError
from bioplan_planner.limb_planner import PlannerConfig, RobustSafetyProblem, plan_limb_path
from bioplan_planner.objective import dense_path
from bioplan_planner.scenarios import load_scenarios
from bioplan_safety.biomech import ArmModel, evaluate_safety_batch
from bioplan_safety.biomech.identify import box_arms, box_values
from bioplan_safety.biomech.casualty import CasualtySpec, resolve

DEG = math.pi / 180.0
FAST = dict(mp_time_budget=1.0, to_time_budget=0.4)


@pytest.fixture(scope='module')
def scen():
    return load_scenarios(None)


def test_box_values_equal_the_explicit_corners():
    """Two solves per geometry give every mass corner exactly (linearity in the masses)."""
    arm = ArmModel.from_anthropometry(90.0, 1.85, 'male')
    rng = np.random.default_rng(3)
    th = rng.uniform(arm.lower_array, arm.upper_array, (300, 5))
    for model in ('balanced', 'min_reaction', 'elbow_relief'):
        bv = box_values(arm, th, model, mass_uncertainty=0.25, length_uncertainty=0.1)
        worst = evaluate_safety_batch(arm, th, model).margin
        for corner in box_arms(arm, 0.25, 0.1):
            worst = np.minimum(worst, evaluate_safety_batch(corner, th, model).margin)
        fin = np.isfinite(worst)
        assert np.array_equal(fin, np.isfinite(bv.margin))
        assert np.allclose(bv.margin[fin], worst[fin], atol=1e-9)
        # few rows take the scalar solver: the same numbers
        small = box_values(arm, th[:6], model, mass_uncertainty=0.25, length_uncertainty=0.1)
        f6 = fin[:6]
        assert np.allclose(small.margin[f6], worst[:6][f6], atol=1e-9)


@pytest.mark.parametrize('name', ['rest_to_raised_vertical', 'rest_to_across_chest',
                                  'raised_to_abducted_90'])
def test_robust_path_is_safe_at_every_corner(scen, name):
    sc = scen.scenarios[name]
    spec = CasualtySpec(body_mass=85.0, height=1.8, sex='male', mass_uncertainty=0.2,
                        length_uncertainty=0.1)
    arm, spec = resolve(spec)
    cfg = PlannerConfig(mass_uncertainty=0.2, length_uncertainty=0.1, **FAST)
    r = plan_limb_path(arm, scen.pose(sc.start).theta, scen.pose(sc.goal).theta, cfg, seed=2)
    dense = dense_path(r.path, cfg.resolution)
    corners = box_arms(arm, 0.2, 0.1)
    assert len(corners) == 16
    margins = [evaluate_safety_batch(c, dense, 'balanced').margin for c in corners]
    worst = np.min(margins, axis=0)
    assert np.all(worst > 0.0)
    assert r.robust_min_force_margin == pytest.approx(min(worst.min(),
                                                           r.nominal_min_force_margin), abs=1e-9)
    assert r.robust_min_force_margin <= r.nominal_min_force_margin
    assert r.min_force_margin == r.robust_min_force_margin


def test_box_unplannable_but_nominal_plannable_says_so(scen):
    """Masses where the nominal motion is safe and +-20 % is not: NO_SOLUTION, nominal plannable.
    A vertical humerus carries m_a g / 2 at the shoulder: 137 N for 28 kg, 165 N at +20 %."""
    arm, _ = resolve(CasualtySpec(explicit_segments=True, upper_mass=28.0, fore_mass=3.0))
    start, goal = scen.pose('raised_vertical').theta, scen.pose('elbow_bent_90_raised').theta
    nominal = plan_limb_path(arm, start, goal, PlannerConfig(**FAST), seed=1)
    assert nominal.min_force_margin > 0.0
    with pytest.raises(NoSolutionError, match='nominal casualty alone is plannable') as info:
        plan_limb_path(arm, start, goal, PlannerConfig(mass_uncertainty=0.2, **FAST), seed=1)
    assert info.value.nominal_plannable is True and info.value.code == 'NO_SOLUTION'
    assert 'casualty box' in info.value.message


def test_a_forty_kg_upper_arm_cannot_be_lifted(scen):
    """Far too heavy for any lift: refused with the limit that the goal would cross, no path."""
    arm, _ = resolve(CasualtySpec(explicit_segments=True, upper_mass=40.0, fore_mass=3.0))
    with pytest.raises(GoalInvalidError, match=r'shoulder force 196\.2 N reaches the limit 150 N'):
        plan_limb_path(arm, scen.pose('rest').theta, scen.pose('raised_vertical').theta,
                       PlannerConfig(mass_uncertainty=0.1, **FAST), seed=1)


def test_robust_problem_refuses_what_a_corner_refuses():
    arm = ArmModel.default()
    p = RobustSafetyProblem(arm, mass_uncertainty=0.3)
    th = np.array([[60 * DEG, 0, 0, 20 * DEG, 0]])
    heavy = ArmModel.default(upper_mass=5.0 * 1.3, fore_mass=3.0 * 1.3)
    # the heavy corner (both masses +30 %) sets every ratio of a lifted arm (t2 = 0 here)
    assert p.force_ratios(th)[0, 0] == pytest.approx(
        evaluate_safety_batch(heavy, th).values[0, 0] / 150.0)
    assert p.force_ratios(th)[0, 1] == pytest.approx(
        evaluate_safety_batch(heavy, th).values[0, 1] / 400.0)
    light = ArmModel.default(upper_mass=5.0 * 0.7, fore_mass=3.0 * 0.7)
    assert p.margins(th)[0] < evaluate_safety_batch(light, th).margin[0]
