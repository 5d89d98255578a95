"""Base-pose rejection sampling: reproducibility, success on the defaults, statistics, budgets."""
import numpy as np
import pytest

from bioplan_executor.robot.base_sampler import (PAPER_SIGMA_DIAG, BaseSamplerParams,
                                                 BaseSampleStream, base_mean_facing,
                                                 base_pose_matrix, sample_base_pose)
from bioplan_safety.robot.panda import InvalidArgumentError, PandaModel, xyz_rpy_from_pose
from bioplan_executor.robot.planner import RobotPlanner, interpolate_joint_path
from bioplan_safety.biomech.model import ArmModel, grasp_pose_batch, reference_poses


@pytest.fixture(scope='module')
def planner():
    return RobotPlanner(PandaModel.load())


def limb_path(side, a='rest', b='raised_vertical', n=50):
    R = reference_poses(side)
    return ArmModel.default(side), interpolate_joint_path(R[a], R[b], n)


def test_same_seed_same_result_different_seed_different_samples(planner):
    arm, th = limb_path('right', 'rest', 'abducted_90')
    r1 = planner.plan_limb(arm, th, seed=7)
    r2 = planner.plan_limb(arm, th, seed=7)
    np.testing.assert_array_equal(r1.base_pose, r2.base_pose)
    np.testing.assert_array_equal(r1.q, r2.q)
    assert r1.samples_tried == r2.samples_tried and r1.rejections == r2.rejections
    r3 = planner.plan_limb(arm, th, seed=8)
    assert not np.array_equal(r1.base_pose, r3.base_pose)


@pytest.mark.parametrize('side', ['right', 'left'])
@pytest.mark.parametrize('goal', ['raised_vertical', 'abducted_90', 'elbow_bent_90_raised'])
def test_sampling_succeeds_on_default_paths(planner, side, goal):
    arm, th = limb_path(side, 'rest', goal)
    res = planner.plan_limb(arm, th, seed=0)
    assert res.samples_tried >= 1
    assert sum(res.rejections.values()) == res.samples_tried - 1
    np.testing.assert_allclose(base_pose_matrix(res.base_pose), res.wMb)
    # accepted sample is a plausible draw: within 5 sigma of mu in every coordinate
    z = (res.base_pose - res.mu) / np.sqrt(PAPER_SIGMA_DIAG)
    z[5] = (res.base_pose[5] - res.mu[5] + np.pi) % (2 * np.pi) - np.pi
    z[5] /= np.sqrt(PAPER_SIGMA_DIAG[5])
    assert np.all(np.abs(z) < 5.0)


def test_sample_stream_statistics():
    mu = np.array([0.3, -0.8, 0.2, 0.0, 0.0, 1.5])
    cov = np.diag(PAPER_SIGMA_DIAG)
    s = BaseSampleStream(mu, cov, np.random.default_rng(123))
    X = np.array([s.draw() for _ in range(20000)])
    n = len(X)
    sd = np.sqrt(np.diag(cov))
    # mean within 5 standard errors, variances within 5 % (chi-square spread ~1 % at n = 20000)
    assert np.all(np.abs(X.mean(axis=0) - mu) < 5 * sd / np.sqrt(n))
    np.testing.assert_allclose(X.var(axis=0), np.diag(cov), rtol=0.05)
    # singular covariance (fixed coordinate) is allowed
    cov0 = cov.copy()
    cov0[2, 2] = 0.0
    X0 = np.array([BaseSampleStream(mu, cov0, np.random.default_rng(1)).draw() for _ in range(10)])
    assert np.all(X0[:, 2] == mu[2])


def test_mean_faces_the_path_from_the_limb_side():
    for side in ('right', 'left'):
        arm, th = limb_path(side)
        G = grasp_pose_batch(arm, th)[:, :3, 3]
        mu = base_mean_facing(G, side_sign=-arm.sign)
        c = 0.5 * (G[:, :2].min(axis=0) + G[:, :2].max(axis=0))
        heading = np.array([np.cos(mu[5]), np.sin(mu[5])])
        to_c = (c - mu[:2]) / np.linalg.norm(c - mu[:2])
        assert heading @ to_c == pytest.approx(1.0)
        # beyond the limb, away from the body axis (y = 0)
        assert abs(mu[1]) > abs(c[1]) and np.sign(mu[1]) == np.sign(c[1])
        d = np.linalg.norm(G[:, :2] - mu[:2], axis=1)
        p = BaseSamplerParams()
        assert d.min() >= p.min_standoff - 1e-9 and d.max() <= p.max_reach + 1e-9
        assert mu[2] == p.base_height and mu[3] == mu[4] == 0.0


def test_budgets_and_rejection_counts(planner):
    panda = planner.panda
    # a grasp path 3 m away from the mean: every sample fails the reach test
    far = np.repeat(np.eye(4)[None], 5, axis=0)
    far[:, 0, 3] = 3.0
    mu = np.array([0.0, 0.0, 0.2, 0.0, 0.0, 0.0])
    res = sample_base_pose(panda, far, mu, BaseSamplerParams(max_samples=7), seed=1)
    assert not res.success and res.samples_tried == 7
    assert res.rejections['ik'] == 7 and sum(res.rejections.values()) == 7
    assert 'no feasible base pose' in res.message
    res = sample_base_pose(panda, far, mu, BaseSamplerParams(max_samples=10**6, time_budget=1e-9),
                           seed=1)
    assert not res.success and res.samples_tried == 1


def test_unreachable_error_carries_the_counts(planner):
    from bioplan_executor.errors import UnreachableError
    far = np.repeat(np.eye(4)[None], 3, axis=0)
    far[:, 0, 3] = 3.0
    with pytest.raises(UnreachableError) as e:
        planner.plan(far, mu=[0.0, 0.0, 0.2, 0.0, 0.0, 0.0], seed=0, max_samples=4)
    assert e.value.code == 'UNREACHABLE'
    assert e.value.result.samples_tried == 4


def test_invalid_arguments(planner):
    panda = planner.panda
    path = np.repeat(np.eye(4)[None], 2, axis=0)
    with pytest.raises(InvalidArgumentError):
        sample_base_pose(panda, path, [0.0] * 5)
    with pytest.raises(InvalidArgumentError):
        sample_base_pose(panda, path, [0.0] * 6, BaseSamplerParams(sigma=(1.0, -1.0, 0, 0, 0, 0)))
    with pytest.raises(InvalidArgumentError):
        sample_base_pose(panda, path, [0.0] * 6, BaseSamplerParams(max_samples=0))
    with pytest.raises(InvalidArgumentError):
        base_mean_facing(np.full((3, 3), np.nan))


def test_pose_matrix_round_trip():
    p = np.array([0.1, -0.7, 0.2, 0.001, -0.002, 1.3])
    np.testing.assert_allclose(xyz_rpy_from_pose(base_pose_matrix(p)), p, atol=1e-12)
