"""MP + TO on the arm of the biomechanical core: validity checked independently, codes, cost.

Validity is re-checked here with the core directly (range of motion, CollisionModel,
evaluate_safety_batch) at <= 1 degree per joint, not with the planner's own checker.
"""

import math

import numpy as np
import pytest

from bioplan_safety.biomech import CollisionModel, evaluate_safety_batch

from bioplan_planner.errors import (GoalInvalidError, InvalidArgumentError, NoSolutionError,
                                    StartInvalidError, UnknownModelError, UnknownPlannerError)
from bioplan_planner.limb_planner import PlannerConfig, SafetyProblem, plan_limb_path
from bioplan_planner.mp import MPConfig, available_planners, plan_motion
from bioplan_planner.objective import dense_path, path_cost
from bioplan_planner.optimizer import TOConfig, optimize_path, resample_keeping_vertices
from bioplan_planner.scenarios import load_scenarios

DEG = math.pi / 180.0


def _independent_check(arm, path, model='balanced'):
    """Every configuration at <= 1 deg per joint: in ROM, collision-free, force-safe."""
    dense = dense_path(path, 1.0 * DEG)
    assert np.max(np.abs(np.diff(dense, axis=0))) <= 1.0 * DEG + 1e-12
    lo, hi = np.array(arm.lower), np.array(arm.upper)
    assert np.all(dense >= lo - 1e-12) and np.all(dense <= hi + 1e-12)
    cm = CollisionModel(arm)
    assert all(cm.is_collision_free(t) for t in dense)
    sb = evaluate_safety_batch(arm, dense, model)
    assert np.all(sb.safe)
    return float(np.min(sb.margin))


SCENARIOS = list(load_scenarios().scenarios.values())


@pytest.mark.parametrize('scenario', SCENARIOS, ids=[s.name for s in SCENARIOS])
def test_default_scenarios_yield_valid_paths(arm, short_config, scenario):
    ss = load_scenarios()
    start, goal = ss.pose(scenario.start).theta, ss.pose(scenario.goal).theta
    r = plan_limb_path(arm, start, goal, short_config, seed=1)
    np.testing.assert_array_equal(r.path[0], start)
    np.testing.assert_array_equal(r.path[-1], goal)
    margin = _independent_check(arm, r.path)
    _independent_check(arm, r.mp_path)
    assert r.min_force_margin == pytest.approx(margin, abs=1e-12)
    # TO never raises the cost; the reported lengths are the dense ones of the returned path
    assert r.to.cost <= r.mp.cost + 1e-12
    pc = path_cost(arm_fk(arm, dense_path(r.path, 1.0 * DEG)))
    # (the answer is resampled on the same polyline: the 1-degree measure moves by ~1e-7)
    assert r.to.cost == pytest.approx(pc.total, rel=1e-5)
    assert r.lower_bound <= r.to.cost + 1e-9
    assert r.grasp_poses.shape == (len(r.path), 4, 4)
    assert len(r.force_margins) == len(r.path)


def arm_fk(arm, thetas):
    from bioplan_safety.biomech import grasp_pose_batch
    return grasp_pose_batch(arm, thetas)


def test_ompl_calls_the_python_objective(arm, poses):
    pb = SafetyProblem(arm)
    r = plan_motion(pb, poses['across_chest'], poses['abducted_135'] if 'abducted_135' in poses
                    else load_scenarios().pose('abducted_135').theta,
                    MPConfig(time_budget=1.0, stall_batches=2), seed=3)
    assert r.motion_cost_calls > 0 and r.heuristic_calls > 0 and r.edges_checked > 0
    # the cost OMPL reports is the objective evaluated by our motionCost along the path
    assert r.planner_cost == pytest.approx(r.cost, rel=1e-9)
    assert len(r.path) > 2          # the straight line is blocked here: a real search


def test_seeded_mp_is_reproducible(arm):
    ss = load_scenarios()
    pb = SafetyProblem(arm)
    cfg = MPConfig(time_budget=30.0, stall_batches=2)   # the early stop, not the clock, ends it
    a = plan_motion(pb, ss.pose('across_chest').theta, ss.pose('abducted_135').theta, cfg, seed=7)
    b = plan_motion(pb, ss.pose('across_chest').theta, ss.pose('abducted_135').theta, cfg, seed=7)
    assert a.stop_reason == b.stop_reason == 'stall'
    np.testing.assert_array_equal(a.path, b.path)


@pytest.mark.parametrize('planner', ['rrtconnect', 'rrtstar'])
def test_other_planners(arm, poses, planner):
    r = plan_limb_path(arm, poses['rest'], poses['across_chest'],
                       PlannerConfig(planner=planner, mp_time_budget=0.5, to_time_budget=0.3),
                       seed=2)
    _independent_check(arm, r.path)
    assert r.planner == planner


def test_aitstar_eitstar_are_either_available_or_refused(arm, poses):
    for name in ('aitstar', 'eitstar'):
        cfg = PlannerConfig(planner=name, mp_time_budget=0.5, to_enabled=False)
        if name in available_planners():
            _independent_check(arm, plan_limb_path(arm, poses['rest'], poses['raised_vertical'],
                                                   cfg, seed=1).path)
        else:
            with pytest.raises(UnknownPlannerError, match='bindings|available'):
                plan_limb_path(arm, poses['rest'], poses['raised_vertical'], cfg)


def test_bad_requests_get_their_codes(arm, poses, short_config):
    rest = poses['rest']
    cases = [
        (dict(start=[0, 0, float('nan'), 0, 0], goal=rest), InvalidArgumentError, 'INVALID_ARGUMENT'),
        (dict(start=[0, 0, 0, 0], goal=rest), InvalidArgumentError, 'INVALID_ARGUMENT'),
        (dict(start=rest, goal=[0, 0, 0, 170 * DEG, 0]), GoalInvalidError, 'GOAL_INVALID'),
        (dict(start=[0, -30 * DEG, 0, 0, 0], goal=rest), StartInvalidError, 'START_INVALID'),
        (dict(start=rest, goal=[0, 0, 0, 0, 0], config=dict(force_model='nope')), UnknownModelError,
         'UNKNOWN_MODEL'),
        (dict(start=rest, goal=rest, config=dict(planner='dijkstra')), UnknownPlannerError,
         'UNKNOWN_PLANNER'),
    ]
    for kw, exc, code in cases:
        with pytest.raises(exc) as ei:
            cfg = PlannerConfig(**kw.pop('config')) if 'config' in kw else short_config
            plan_limb_path(arm, kw['start'], kw['goal'], cfg)
        assert ei.value.code == code
    with pytest.raises(GoalInvalidError, match='elbow_flexion'):
        plan_limb_path(arm, rest, [0, 0, 0, 170 * DEG, 0], short_config)
    with pytest.raises(StartInvalidError, match='collision'):
        plan_limb_path(arm, [0, -30 * DEG, 0, 0, 0], rest, short_config)


def test_shoulder_relief_cannot_lift_the_arm_off_the_ground(arm, poses):
    # Paper Fig. 4: the imbalanced distributions exceed the limits as the arm leaves the
    # ground; between ground support (< ~6.5 deg) and safe elevations there is no safe state.
    cfg = PlannerConfig(force_model='shoulder_relief', mp_time_budget=0.4, to_enabled=False)
    with pytest.raises(NoSolutionError) as ei:
        plan_limb_path(arm, poses['rest'], poses['raised_vertical'], cfg, seed=1)
    assert ei.value.code == 'NO_SOLUTION'


def test_to_shortens_a_detour_and_keeps_validity(arm, poses):
    pb = SafetyProblem(arm)
    # a valid but wasteful path: raise the arm, swing it out sideways and back, then down
    a, b = poses['rest'], poses['raised_vertical']
    detour = np.array([a, [60 * DEG, 40 * DEG, 0, 0, 0], [90 * DEG, 60 * DEG, 0, 60 * DEG, 0], b])
    assert np.all(pb.valid_batch(dense_path(detour, DEG)))
    # generous budget: the result, not the speed, is under test (SLSQP converges long before)
    to = optimize_path(pb, detour, TOConfig(time_budget=20.0))
    assert to.improved and to.cost.total < 0.9 * to.input_cost.total
    _independent_check(arm, to.path)
    np.testing.assert_array_equal(to.path[0], a)
    np.testing.assert_array_equal(to.path[-1], b)


def test_to_without_time_keeps_the_input_and_says_so(arm, poses):
    pb = SafetyProblem(arm)
    path = np.array([poses['rest'], poses['raised_vertical']])
    to = optimize_path(pb, path, TOConfig(time_budget=1e-9))
    assert not to.improved and to.status == 'slsqp_failed'
    np.testing.assert_array_equal(to.path, path)
    assert 'MP path kept' in to.message


def test_to_never_raises_cost_on_mp_paths(arm):
    ss = load_scenarios()
    pb = SafetyProblem(arm)
    for name in ('rest_to_across_chest', 'raised_to_abducted_90'):
        sc = ss.scenario(name)
        mp = plan_motion(pb, ss.pose(sc.start).theta, ss.pose(sc.goal).theta,
                         MPConfig(time_budget=0.6, stall_batches=2), seed=4)
        to = optimize_path(pb, mp.path, TOConfig(time_budget=0.5))
        assert to.cost.total <= mp.cost + 1e-12
        _independent_check(arm, to.path)


def test_resample_keeps_vertices():
    p = np.array([[0.0, 0, 0, 0, 0], [1, 0, 0, 0, 0], [1, 2, 0, 0, 0]])
    r = resample_keeping_vertices(p, 10)
    assert len(r) == 10
    for v in p:
        assert np.min(np.abs(r - v).sum(axis=1)) == 0.0
    # the extra points lie on the original segments
    assert np.all((r[:, 1] == 0) | (r[:, 0] == 1))
