"""Recovery motions with the limb held (bioplan_executor.execution.recovery_core): admission rules and the
retreat / resume / recover / release trajectories on a real stage-3 plan (no ROS)."""

import math

import numpy as np
import pytest

from bioplan_safety.names import SafetyState

from bioplan_safety.biomech.model import ArmModel, grasp_pose_batch
from bioplan_safety.robot.panda import PandaModel
from bioplan_executor.errors import UnreachableError
from bioplan_executor.execution.core import ExecutionError
from bioplan_executor.execution.recovery_core import (HeldContext, RecoveryObservation,
                                                      RecoveryParams, RecoveryPlanner, admit,
                                                      nearest_on_path)
from bioplan_executor.robot.planner import RobotPlanner, interpolate_joint_path

LIFT = (np.zeros(5), np.array([math.pi / 2, 0, 0, 0, 0]))   # Fig. 4: rest -> raised vertical


@pytest.fixture(scope='module')
def setup():
    panda = PandaModel.load()
    arm = ArmModel.default('right')
    limb = interpolate_joint_path(*LIFT, 30)
    result = RobotPlanner(panda).plan_limb(arm, limb, seed=1)
    ctx = HeldContext('lift', 'right', result.wMb, result.eMg, result.trajectory.positions,
                      limb, tuple(result.trajectory.joint_names))
    return panda, arm, result, ctx, RecoveryPlanner(panda)


def _obs(q, **kw):
    kw.setdefault('limb_joints', None)
    return RecoveryObservation(monitor_live=kw.pop('monitor_live', True), driver_live=True, q=q,
                               dq=np.zeros(7), safety_state=kw.pop('state', SafetyState.OK), **kw)


def test_nearest_on_path_is_a_fractional_index():
    P = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    assert nearest_on_path(P, np.array([0.25, 0.1])) == pytest.approx((0.25, 0.1))
    s, gap = nearest_on_path(P, np.array([1.0, 0.5]))
    assert s == pytest.approx(1.5) and gap == pytest.approx(0.0)


def test_admission_rules_each_refuse_with_their_code(setup):
    panda, arm, result, ctx, _ = setup
    P = ctx.robot_path
    k = int(0.4 * len(P))
    q = P[k]
    params = RecoveryParams()
    limb_k = result.limb_thetas[k]

    def code(mode, obs, held=ctx, plan=None):
        with pytest.raises(ExecutionError) as exc:
            admit(mode, held, obs, params, plan)
        assert 'instead' in str(exc.value) or ':' in str(exc.value)   # says what to do
        return exc.value.code

    assert code('retreat', _obs(q, monitor_live=False)) == 'NO_MONITOR'
    assert code('retreat', _obs(q), held=None) == 'NOT_HOLDING'
    other = HeldContext('left', 'left', ctx.wMb, ctx.eMg, P, ctx.limb_path)
    assert code('resume', _obs(q), plan=other) == 'WRONG_SIDE'
    moved = ctx.wMb.copy()
    moved[0, 3] += 0.05
    elsewhere = HeldContext('b', 'right', moved, ctx.eMg, P, ctx.limb_path)
    assert code('resume', _obs(q), plan=elsewhere) == 'BASE_MOVE_NEEDED'
    assert code('resume', _obs(q, state=SafetyState.STOP)) == 'SAFETY_STOP'
    assert code('retreat', _obs(q + 0.2)) == 'LIMB_MISMATCH'
    assert code('retreat', _obs(q, limb_joints=limb_k + np.array([0, 0, 0.3, 0, -0.3]))) == 'LIMB_MISMATCH'
    assert code('release', _obs(q, ground_supported=False)) == 'NOT_RESTING'
    # issue 21, I10: a NaN speed is not rest (nan > limit is False): a fault, for every mode
    nan_dq = np.zeros(7)
    nan_dq[2] = math.nan
    for mode in ('resume', 'retreat', 'release'):
        obs = _obs(q, ground_supported=True, limb_joints=limb_k)
        obs.dq = nan_dq
        assert code(mode, obs) == 'SAFETY_FAULT'
        obs = _obs(q, ground_supported=True, limb_joints=limb_k)
        obs.q = np.where(np.arange(7) == 0, math.inf, q)
        assert code(mode, obs) == 'SAFETY_FAULT'
    # and what is admitted
    s, gap = admit('retreat', ctx, _obs(q, state=SafetyState.STOP, limb_joints=limb_k), params)
    assert abs(s - k) < 1e-6 and gap < 1e-9
    assert admit('release', ctx, _obs(P[0], ground_supported=True), params) is None


def test_retreat_reverses_the_executed_configurations_to_the_start(setup):
    panda, arm, result, ctx, planner = setup
    P = ctx.robot_path
    k = int(0.4 * len(P))
    q_now = 0.5 * (P[k] + P[k + 1])                     # stopped between two waypoints
    s, _ = nearest_on_path(P, q_now)
    motion = planner.along_plan('retreat', ctx, q_now, s)
    Q = motion.trajectory.positions
    assert np.array_equal(Q[0], q_now)
    assert np.allclose(Q[1:], P[:k + 1][::-1])          # the same configurations, reversed
    assert np.allclose(Q[-1], P[0])
    assert np.all(np.diff(motion.trajectory.times) > 0)
    v = np.asarray(motion.trajectory.velocities)
    assert np.allclose(v[0], 0) and np.allclose(v[-1], 0)
    assert motion.planning_time < 0.5


def test_resume_continues_from_the_nearest_waypoint_ahead(setup):
    panda, arm, result, ctx, planner = setup
    P = ctx.robot_path
    k = int(0.4 * len(P))
    q_now = 0.5 * (P[k] + P[k + 1])
    s, _ = nearest_on_path(P, q_now)
    Q = planner.along_plan('resume', ctx, q_now, s).trajectory.positions
    assert np.allclose(Q[1:], P[k + 1:]) and np.allclose(Q[-1], P[-1])
    with pytest.raises(ExecutionError):
        planner.along_plan('resume', ctx, P[-1], float(len(P) - 1))


def test_recover_to_rest_keeps_the_base_and_starts_at_the_current_joints(setup):
    panda, arm, result, ctx, planner = setup
    k = int(0.4 * len(ctx.robot_path))
    q_now, theta_now = ctx.robot_path[k], result.limb_thetas[k]
    limb = interpolate_joint_path(theta_now, np.zeros(5), 10)
    motion = planner.recover(ctx, q_now, arm, limb)
    Q = np.asarray(motion.trajectory.positions)
    assert np.array_equal(Q[0], q_now)
    assert np.max(np.abs(np.diff(Q, axis=0))) < 0.25
    # the hand carries the grasp along the new limb path from the same base
    p = panda.with_hand_to_grasp(ctx.eMg)
    reached = ctx.wMb @ p.grasp_pose(Q[-1])
    goal = grasp_pose_batch(arm, np.zeros((1, 5)))[0]
    assert np.linalg.norm(reached[:3, 3] - goal[:3, 3]) < 2e-3
    assert motion.planning_time < 2.0


def test_recover_refuses_unreachable_with_the_fixed_base(setup):
    panda, arm, result, ctx, planner = setup
    q_now = ctx.robot_path[0]
    above_head = np.array([math.pi, 0, 0, 0, 0])        # the hand would have to come from below
    with pytest.raises(UnreachableError):
        planner.recover(ctx, q_now, arm, interpolate_joint_path(np.zeros(5), above_head, 12))


def test_release_backs_the_hand_away_and_up(setup):
    panda, arm, result, ctx, planner = setup
    q0 = ctx.robot_path[0]
    motion = planner.release(ctx, q0, arm, np.zeros(5))
    Q = motion.trajectory.positions
    start, end = panda.tcp_pose(Q[0]), panda.tcp_pose(Q[-1])
    approach = start[:3, 2]
    moved = end[:3, 3] - start[:3, 3]
    p = planner.params
    assert float(moved @ -approach) > 0.8 * p.release_retreat
    up = ctx.wMb[:3, :3].T @ np.array([0, 0, 1.0])
    assert float(moved @ up) > 0.05
