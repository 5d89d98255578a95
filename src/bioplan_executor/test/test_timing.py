"""Quasi-static time parameterisation: every segment within the speed limits, at rest at the ends."""
import numpy as np
import pytest

from bioplan_safety.robot.panda import InvalidArgumentError, PandaModel
from bioplan_executor.robot.planner import RobotPlanner, interpolate_joint_path
from bioplan_executor.robot.timing import (TimedTrajectory, TimingParams, check_speed_limits,
                                           hermite_peak_speed, split_time, time_parameterize)
from bioplan_safety.biomech.model import ArmModel, reference_poses


@pytest.fixture(scope='module')
def panda():
    return PandaModel.load()


@pytest.fixture(scope='module')
def planned():
    planner = RobotPlanner(PandaModel.load())
    R = reference_poses('right')
    th = interpolate_joint_path(R['rest'], R['raised_vertical'], 50)
    return planner, planner.plan_limb(ArmModel.default('right'), th, seed=0)


def dense_samples(traj, n=40):
    ts = np.concatenate([np.linspace(traj.times[k], traj.times[k + 1], n, endpoint=False)
                         for k in range(len(traj.times) - 1)] + [traj.times[-1:]])
    Q, DQ = zip(*(traj.sample(t) for t in ts))
    return ts, np.array(Q), np.array(DQ)


def test_planned_trajectory_respects_every_limit(planned):
    planner, res = planned
    traj, p = res.trajectory, planner.params.timing
    panda = planner.panda.with_hand_to_grasp(res.eMg)
    vmax = p.joint_speed_fraction * panda.dq_max
    # exact joint peaks per segment
    use = check_speed_limits(traj, panda.dq_max, p)
    assert use['joint'].shape == (len(traj.times) - 1,)
    assert np.all(use['joint'] <= 1.0 + 1e-9)
    # independent check: dense sampling, grasp speed by finite differences of forward kinematics
    ts, Q, DQ = dense_samples(traj)
    assert np.all(np.abs(DQ) <= vmax * (1 + 1e-9))
    d = panda.create_data()
    G = np.array([(res.wMb @ panda.grasp_pose(q, d))[:3, 3] for q in Q])
    dt = np.diff(ts)
    speed = np.linalg.norm(np.diff(G, axis=0), axis=1) / dt
    assert np.max(speed) <= p.max_grasp_speed * (1 + 1e-3)
    # and the motion really uses the budget (not trivially slow): above half the grasp limit
    assert np.max(speed) > 0.5 * p.max_grasp_speed
    # positions follow the IK waypoints, at rest at both ends
    np.testing.assert_array_equal(traj.positions, res.q)
    assert np.all(traj.velocities[0] == 0) and np.all(traj.velocities[-1] == 0)
    assert np.all(np.diff(traj.times) > 0) and traj.times[0] == 0.0


def test_segments_are_monotone_no_overshoot(panda):
    rng = np.random.default_rng(1)
    Q = np.cumsum(rng.normal(0, 0.02, (30, 7)), axis=0) + panda.q_neutral
    traj = time_parameterize(Q, panda.dq_max)
    ts, Qs, _ = dense_samples(traj, 25)
    seg = np.clip(np.searchsorted(traj.times, ts, side='right') - 1, 0, len(Q) - 2)
    lo = np.minimum(Q[seg], Q[seg + 1]) - 1e-12
    hi = np.maximum(Q[seg], Q[seg + 1]) + 1e-12
    assert np.all(Qs >= lo) and np.all(Qs <= hi)
    assert np.all(check_speed_limits(traj, panda.dq_max)['joint'] <= 1 + 1e-9)


def test_joint_limited_duration_scales_with_the_fraction(panda):
    Q = interpolate_joint_path(panda.q_neutral, panda.q_neutral + 0.5, 20)
    t1 = time_parameterize(Q, panda.dq_max, TimingParams(joint_speed_fraction=0.2)).duration
    t2 = time_parameterize(Q, panda.dq_max, TimingParams(joint_speed_fraction=0.1)).duration
    assert t2 == pytest.approx(2 * t1, rel=1e-6)


def test_grasp_chord_limit(panda):
    Q = interpolate_joint_path(panda.q_neutral, panda.q_neutral + 0.01, 11)
    G = np.zeros((11, 3))
    G[:, 0] = np.linspace(0.0, 0.5, 11)     # 0.5 m of grasp travel
    traj = time_parameterize(Q, panda.dq_max, grasp_positions=G)
    assert traj.duration >= 0.5 / 0.05 - 1e-9


def test_hermite_peak_matches_sampling():
    rng = np.random.default_rng(2)
    p0, p1 = rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    m0, m1 = rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    h = rng.uniform(0.5, 2.0, 5)
    peak = hermite_peak_speed(p0, p1, m0, m1, h)
    for k in range(5):
        tr = TimedTrajectory(np.array([0.0, h[k]]), np.stack([p0[k], p1[k]]),
                             np.stack([m0[k], m1[k]]), ('a', 'b', 'c'))
        u = np.linspace(0, 1, 2001) * h[k]
        # sample() holds the ends at rest outside (0, T): evaluate the interior only
        v = np.array([tr.sample(t)[1] for t in u[1:-1]])
        v = np.vstack([m0[k], v, m1[k]])
        np.testing.assert_allclose(np.abs(v).max(axis=0), peak[k], rtol=1e-4)


def test_points_for_the_message(panda):
    Q = interpolate_joint_path(panda.q_neutral, panda.q_neutral + 0.2, 5)
    traj = time_parameterize(Q, panda.dq_max)
    pts = traj.to_points()
    assert len(pts) == 5 and len(pts[0]['positions']) == 7 and len(pts[0]['velocities']) == 7
    for pt, t in zip(pts, traj.times):
        sec, nsec = pt['time_from_start']
        assert 0 <= nsec < 10**9 and sec + nsec * 1e-9 == pytest.approx(t, abs=1e-9)
    assert split_time(1.9999999999) == (2, 0)
    assert traj.joint_names == tuple(f'panda_joint{i}' for i in range(1, 8))


def test_single_waypoint_and_invalid(panda):
    tr = time_parameterize(panda.q_neutral[None], panda.dq_max)
    assert tr.duration == 0.0 and np.all(tr.velocities == 0)
    with pytest.raises(InvalidArgumentError):
        time_parameterize(np.full((3, 7), np.nan), panda.dq_max)
    with pytest.raises(InvalidArgumentError):
        time_parameterize(np.zeros((3, 7)), panda.dq_max[:6])
    with pytest.raises(InvalidArgumentError):
        TimingParams(joint_speed_fraction=1.5)
