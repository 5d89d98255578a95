"""Panda IK along grasp paths: accuracy, continuity, limits, collisions, failure causes."""
import numpy as np
import pinocchio as pin
import pytest

from bioplan_executor.robot.base_sampler import base_pose_matrix
from bioplan_safety.robot.panda import InvalidArgumentError, PandaModel, pose_from_xyz_rpy
from bioplan_executor.robot.collision import (Box, CapsuleSet, CollisionParams,
                                              RobotCollisionChecker, segment_distances)
from bioplan_executor.robot.ik import IKParams, IKSolver, pose_errors, tcp_targets_from_grasp_path
from bioplan_executor.robot.planner import (CasualtyScene, RobotPlanner, densify_joint_path,
                                            interpolate_joint_path)
from bioplan_safety.biomech.collision import segment_box_signed_distance
from bioplan_safety.biomech.model import ArmModel, grasp_pose_batch, reference_poses

DEFAULT_PATHS = [('rest', 'raised_vertical'), ('rest', 'abducted_90'),
                 ('rest', 'elbow_bent_90_raised')]


@pytest.fixture(scope='module')
def panda():
    return PandaModel.load()


@pytest.fixture(scope='module')
def planner(panda):
    return RobotPlanner(panda)


def fk_path(panda, Q):
    d = panda.create_data()
    return np.array([panda.tcp_pose(q, d) for q in Q])


def test_synthetic_path_accuracy_and_continuity(panda):
    rng = np.random.default_rng(4)
    solver = IKSolver(panda)
    tol = solver.params
    for _ in range(4):
        qa = panda.q_mid + rng.uniform(-0.5, 0.5, 7) * (panda.q_max - panda.q_min) * 0.5
        qb = np.clip(qa + rng.normal(0, 0.3, 7), panda.q_min + 0.2, panda.q_max - 0.2)
        T = fk_path(panda, interpolate_joint_path(qa, qb, 40))
        res = solver.solve_path(T, rng=rng)
        assert res.success, res.message
        # independent check by forward kinematics of the returned joints
        for q, Tk in zip(res.q, T):
            dp, dr = pose_errors(panda.tcp_pose(q), Tk)
            assert dp <= tol.position_tolerance and dr <= tol.orientation_tolerance
            assert panda.within_limits(q)
        assert np.max(np.abs(np.diff(res.q, axis=0))) <= tol.max_joint_step


def test_unreachable_target_is_rejected_with_cause(panda):
    solver = IKSolver(panda)
    T = np.repeat(pose_from_xyz_rpy((2.0, 0.0, 0.5), (np.pi, 0, 0))[None], 3, axis=0)
    res = solver.solve_path(T)
    assert not res.success and res.cause == 'ik' and res.failed_index == 0
    # without the reach prefilter the LM iteration itself fails
    res = solver.solve_path(T, prefilter=False)
    assert not res.success and res.cause in ('ik', 'joint_limits')


def test_discontinuity_is_detected(panda):
    # Two far-apart configurations as consecutive waypoints: any IK solution must jump.
    qa = panda.q_neutral
    qb = qa.copy()
    qb[0] += 1.0
    T = fk_path(panda, np.array([qa, qb]))
    solver = IKSolver(panda, IKParams(bisection_depth=0))
    res = solver.solve_path(T, q_seed=qa)
    assert not res.success and res.cause == 'discontinuity' and res.failed_index == 1


def test_input_validation(panda):
    solver = IKSolver(panda)
    with pytest.raises(InvalidArgumentError):
        solver.solve_path(np.zeros((3, 4)))
    bad = np.repeat(np.eye(4)[None], 2, axis=0)
    bad[1, 0, 3] = np.nan
    with pytest.raises(InvalidArgumentError) as e:
        solver.solve_path(bad)
    assert e.value.code == 'INVALID_ARGUMENT'
    with pytest.raises(InvalidArgumentError):
        IKParams(position_tolerance=0.0).validate()


def test_segment_distances_against_sampling():
    rng = np.random.default_rng(0)
    a1, b1, a2, b2 = (rng.normal(size=(4, 3)) for _ in range(4))
    a2[0] = b2[0]  # a point (sphere)
    D = segment_distances(a1, b1, a2, b2)
    s = np.linspace(0.0, 1.0, 801)
    for i in range(4):
        P = a1[i] + (b1[i] - a1[i]) * s[:, None]
        for j in range(4):
            Qs = a2[j] + (b2[j] - a2[j]) * s[:, None]
            brute = np.min(np.linalg.norm(P[:, None] - Qs[None], axis=-1))
            assert D[i, j] <= brute + 1e-12
            assert brute - D[i, j] < 5e-3


def test_collision_checker_detects_obstacle_and_matches_closed_form(panda):
    q = panda.q_neutral
    wMb = base_pose_matrix((0.0, 0.0, 0.3, 0, 0, 0))
    data = panda.create_data()
    pin.framesForwardKinematics(panda.model, data, q)
    free = RobotCollisionChecker(panda, wMb, CapsuleSet.empty(),
                                 params=CollisionParams(platform_size=(0.0, 0.0)))
    assert free.check_path(q[None]).ok
    # a box around the TCP collides
    tcp_w = (wMb @ panda.tcp_pose(q))[:3, 3]
    T = np.eye(4)
    T[:3, 3] = tcp_w
    hit = RobotCollisionChecker(panda, wMb, CapsuleSet.empty(), boxes=[Box(T, np.full(3, 0.1))],
                                params=CollisionParams(platform_size=(0.0, 0.0)))
    c = hit.check_path(q[None])
    assert not c.ok and c.worst == 'body' and c.failed_index == 0
    # FCL box distance vs the closed form of bioplan_safety for a box off to the side
    T[:3, 3] = tcp_w + np.array([0.0, 0.6, 0.0])
    size = np.array([0.2, 0.3, 0.4])
    # (a required clearance above the distance: exact FCL values, no bounding-sphere shortcut)
    chk = RobotCollisionChecker(panda, wMb, CapsuleSet.empty(), boxes=[Box(T, size)],
                                params=CollisionParams(platform_size=(0.0, 0.0), body_clearance=0.5))
    rc = chk.robot_capsules(data)
    closed = min(segment_box_signed_distance(a, b, T[:3, 3], size / 2) - r
                 for a, b, r in zip(rc.a, rc.b, rc.radius))
    assert chk.path_clearances(q[None])['body'][0] == pytest.approx(closed, abs=1e-4)


@pytest.mark.parametrize('side', ['right', 'left'])
@pytest.mark.parametrize('start,goal', DEFAULT_PATHS)
def test_default_paths_ik_accuracy_continuity_collision(planner, side, start, goal):
    arm = ArmModel.default(side)
    R = reference_poses(side)
    th = interpolate_joint_path(R[start], R[goal], 50)
    res = planner.plan_limb(arm, th, seed=0)
    p = planner.params.ik
    wMg = grasp_pose_batch(arm, res.limb_thetas)
    panda = planner.panda.with_hand_to_grasp(res.eMg)
    d = panda.create_data()
    for q, G in zip(res.q, wMg):
        dp, dr = pose_errors(res.wMb @ panda.grasp_pose(q, d), G)
        assert dp <= p.position_tolerance and dr <= p.orientation_tolerance
        assert panda.within_limits(q)
    assert np.max(np.abs(np.diff(res.q, axis=0))) <= p.max_joint_step
    # an independent collision re-check of the returned path
    scene = CasualtyScene.from_arm(arm, res.limb_thetas)
    chk = RobotCollisionChecker(panda, res.wMb, scene.static, scene.limb, planner.params.collision,
                                scene.boxes, scene.sweep())
    c = chk.check_path(res.q)
    assert c.ok, c
    # the robot stands on the limb's side of the body, outside the torso
    assert np.sign(res.base_pose[1]) == (-1.0 if side == 'right' else 1.0)
    assert abs(res.base_pose[1]) > arm.body.torso_half_width


def test_densify_joint_path_bounds_steps():
    th = np.array([[0.0] * 5, [0.3, 0.0, 0.0, 0.1, 0.0], [0.3, 0.2, 0.0, 0.1, 0.0]])
    dense, idx = densify_joint_path(th, 0.05)
    assert np.max(np.abs(np.diff(dense, axis=0))) <= 0.05 + 1e-12
    np.testing.assert_allclose(dense[np.isin(idx, [0.0, 1.0, 2.0])], th)
    assert np.all(np.diff(idx) > 0)


def test_collision_rejection_counts_with_a_wall(panda):
    # A wall between the robot and the limb path: every sample must be rejected for collision
    # (or never reach IK success), never accepted.
    planner = RobotPlanner(panda)
    arm = ArmModel.default('right')
    R = reference_poses('right')
    th = interpolate_joint_path(R['rest'], R['raised_vertical'], 20)
    wMg = grasp_pose_batch(arm, th)
    scene = CasualtyScene.from_arm(arm, th)
    T = np.eye(4)
    T[:3, 3] = (-0.2, -0.45, 0.5)
    scene.boxes.append(Box(T, np.array([1.5, 0.05, 1.0]), 'wall'))
    from bioplan_executor.errors import UnreachableError
    with pytest.raises(UnreachableError) as e:
        planner.plan(wMg, scene=scene, seed=1, max_samples=5, eMg=planner.hand_to_grasp('right'))
    rej = e.value.result.rejections
    assert e.value.code == 'UNREACHABLE'
    assert sum(rej.values()) == e.value.result.samples_tried == 5
    assert rej['collision'] > 0


def test_grasp_used_is_one_of_the_equivalent_holds(panda):
    from bioplan_executor.robot.planner import RobotPlannerParams
    arm = ArmModel.default('left')
    R = reference_poses('left')
    th = interpolate_joint_path(R['rest'], R['raised_vertical'], 30)
    for symmetric in (False, True):
        planner = RobotPlanner(panda, RobotPlannerParams(symmetric_grasp=symmetric))
        res = planner.plan_limb(arm, th, seed=3)
        e0 = planner.hand_to_grasp('left')
        flipped = pose_from_xyz_rpy((0, 0, 0), (0, 0, np.pi)) @ e0
        if symmetric:
            assert np.allclose(res.eMg, e0) or np.allclose(res.eMg, flipped)
            # both holds approach along the same axis with the fingers across the forearm
            np.testing.assert_allclose(np.linalg.inv(res.eMg)[:3, 2], np.linalg.inv(e0)[:3, 2],
                                       atol=1e-12)
        else:
            np.testing.assert_allclose(res.eMg, e0)
