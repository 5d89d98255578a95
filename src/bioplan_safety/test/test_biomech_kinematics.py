"""Kinematics of the arm model: Pinocchio cross-checks, limb IK, named poses, anthropometry."""

import math
import os
import subprocess
import sys

import numpy as np
import pinocchio as pin
import pytest

from bioplan_safety.biomech import (
    FORCE_MODELS, JOINT_NAMES, ArmModel, CollisionModel, InvalidArgumentError, UnknownSideError,
    arm_points, arm_points_batch, arm_urdf, build_pinocchio_model, evaluate_safety,
    grasp_frame_and_jacobian, grasp_pose, grasp_pose_batch, limb_ik, reference_poses,
    solve_measured, solve_reactions,
)

D = math.pi / 180.0
SIDES = ["right", "left"]


def _thetas(arm, n, seed):
    return np.random.default_rng(seed).uniform(arm.lower, arm.upper, size=(n, 5))


@pytest.mark.parametrize("side", SIDES)
def test_pinocchio_fk_jacobian_com_equal_own_model(side):
    arm = ArmModel.from_anthropometry(70.0, 1.70, "female", side) if side == "left" \
        else ArmModel.default(side)
    model = build_pinocchio_model(arm)
    data = model.createData()
    assert model.nq == 5 and [model.names[i] for i in range(1, model.njoints)] == list(JOINT_NAMES)
    gid, eid, wid = (model.getFrameId(n) for n in ("grasp", "elbow", "wrist"))
    for th in _thetas(arm, 40, seed=1):
        pin.forwardKinematics(model, data, th)
        pin.updateFramePlacements(model, data)
        P = arm_points(arm, th)
        assert np.allclose(data.oMf[gid].homogeneous, grasp_pose(arm, th), atol=1e-12)
        assert np.allclose(data.oMf[eid].translation, P["elbow"], atol=1e-12)
        assert np.allclose(data.oMf[wid].translation, P["wrist"], atol=1e-12)
        M, J = grasp_frame_and_jacobian(arm, th)
        Jp = pin.computeFrameJacobian(model, data, th, gid, pin.LOCAL_WORLD_ALIGNED)
        assert np.allclose(J, Jp, atol=1e-12)
        com = pin.centerOfMass(model, data, th)
        mine = (arm.upper_mass * P["com_upper"] + arm.fore_mass * P["com_fore"]) / arm.total_mass
        assert np.allclose(com, mine, atol=1e-12)


@pytest.mark.parametrize("side", SIDES)
def test_every_force_solution_balances_pinocchio_gravity(side):
    """Passive joints: generalized gravity g(q) = J_grasp^T w_robot for every model's wrench.

    An independent check of the statics against Pinocchio's RNEA on the generated URDF.
    """
    arm = ArmModel.default(side)
    model = build_pinocchio_model(arm)
    data = model.createData()
    gid = model.getFrameId("grasp")
    for th in _thetas(arm, 25, seed=2):
        gq = pin.computeGeneralizedGravity(model, data, th)
        J = pin.computeFrameJacobian(model, data, th, gid, pin.LOCAL_WORLD_ALIGNED)
        for m in FORCE_MODELS:
            rx = solve_reactions(arm, th, m, ground_support=False)
            if not rx.well_posed:
                continue
            assert np.allclose(J.T @ rx.wrench, gq, atol=1e-9)
        # and measured mode sees a zero residual for any wrench that balances g(q)
        w = np.linalg.lstsq(J.T, gq, rcond=None)[0]
        assert solve_measured(arm, th, w).residual < 1e-8


@pytest.mark.parametrize("side", SIDES)
def test_batched_kinematics_equal_scalar(side):
    arm = ArmModel.default(side)
    th = _thetas(arm, 30, seed=3)
    B = arm_points_batch(arm, th)
    G = grasp_pose_batch(arm, th)
    for i, t in enumerate(th):
        P = arm_points(arm, t)
        assert set(P) == set(B)
        for k in P:
            assert np.allclose(P[k], B[k][i], atol=1e-14), k
        assert np.allclose(grasp_pose(arm, t), G[i], atol=1e-14)
        R = G[i, :3, :3]
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-12) and np.linalg.det(R) > 0


def test_zero_pose_conventions():
    for side, lateral in (("right", -1.0), ("left", 1.0)):
        arm = ArmModel.default(side)
        P = arm_points(arm, np.zeros(5))
        assert np.allclose(P["humerus_axis"], [-1, 0, 0])          # beside the body, to the feet
        assert np.sign(P["shoulder"][1]) == lateral
        assert np.allclose(grasp_pose(arm, np.zeros(5))[:3, :3], np.diag([-1.0, 1.0, -1.0]))
        # positive flexion raises the humerus, positive abduction moves it laterally
        assert arm_points(arm, [0.3, 0, 0, 0, 0])["humerus_axis"][2] > 0
        assert np.sign(arm_points(arm, [0, 0.3, 0, 0, 0])["humerus_axis"][1]) == lateral
        # elbow flexion lifts the forearm (anterior), internal rotation turns it medially
        assert arm_points(arm, [0, 0, 0, 0.5, 0])["forearm_axis"][2] > 0
        fa = arm_points(arm, [0, 0, 0.5, 90 * D, 0])["forearm_axis"]
        assert np.sign(fa[1]) == -lateral


@pytest.mark.parametrize("side", SIDES)
def test_limb_ik_round_trip(side):
    arm = ArmModel.default(side)
    rng = np.random.default_rng(4)
    lo, hi = np.array(arm.lower) + 0.05, np.array(arm.upper) - 0.05
    for _ in range(40):
        th = rng.uniform(lo, hi)
        T = grasp_pose(arm, th)
        sol, pe, re = limb_ik(arm, T, th + rng.normal(scale=0.03, size=5))
        assert pe < 1e-9 and re < 1e-9
        assert np.allclose(grasp_pose(arm, sol), T, atol=1e-9)
        assert arm.within_rom(sol)
    # warm start from the previous 1 kHz sample: few iterations are enough
    th = np.array([0.6, 0.2, 0.1, 0.8, -0.2])
    sol, pe, re = limb_ik(arm, grasp_pose(arm, th), th + 1e-4, max_iter=3)
    assert pe < 1e-10 and re < 1e-10
    # a pose off the arm's 5-DOF manifold: best fit with a reported residual
    T = grasp_pose(arm, th)
    T[:3, 3] += [0.0, 0.0, 0.01]
    sol, pe, re = limb_ik(arm, T, th)
    assert 0.0 < pe < 0.01 + 1e-9
    with pytest.raises(InvalidArgumentError):
        limb_ik(arm, np.full((4, 4), np.nan), th)


@pytest.mark.parametrize("side", SIDES)
def test_reference_poses_valid(side):
    arm = ArmModel.default(side)
    cm = CollisionModel(arm)
    poses = reference_poses(side)
    assert {"rest", "abducted_90", "raised_vertical", "across_chest", "above_head",
            "elbow_bent_90_raised"} <= set(poses)
    for name, th in poses.items():
        assert arm.within_rom(th), name
        assert cm.is_collision_free(th), name
        assert cm.clearance(th) >= 0.0
        for m in FORCE_MODELS:
            assert evaluate_safety(arm, th, m).safe, (name, m)
    P = {k: arm_points(arm, v) for k, v in poses.items()}
    assert np.allclose(P["raised_vertical"]["humerus_axis"], [0, 0, 1], atol=1e-12)
    assert np.allclose(P["above_head"]["humerus_axis"], [1, 0, 0], atol=1e-12)
    assert P["above_head"]["wrist"][0] > arm.body.head_x + arm.body.head_radius
    g = P["across_chest"]["grasp"]
    assert abs(g[1]) < arm.body.torso_half_width and g[2] > arm.body.torso_height


def test_anthropometry():
    male = ArmModel.from_anthropometry(80.0, 1.80, "male")
    female = ArmModel.from_anthropometry(80.0, 1.80, "female")
    assert male.upper_mass == pytest.approx(0.0271 * 80.0)
    assert male.fore_mass == pytest.approx((0.0162 + 0.0061) * 80.0)
    assert female.upper_mass < male.upper_mass
    tall = ArmModel.from_anthropometry(80.0, 2.0, "male")
    assert tall.upper_length / male.upper_length == pytest.approx(2.0 / 1.8)
    assert 0.4574 < male.fore_com_fraction < 1.0  # the hand moves the CoM distally
    assert male.upper_com_fraction == pytest.approx(0.5772)
    assert male.shoulder_position[2] == pytest.approx(male.upper_radius)
    with pytest.raises(InvalidArgumentError):
        ArmModel.from_anthropometry(80.0, 1.8, "other")
    with pytest.raises(UnknownSideError):
        ArmModel.default("middle")
    with pytest.raises(InvalidArgumentError):
        solve_reactions(male, [0.0, 0.0, np.nan, 0.0, 0.0])


def test_urdf_is_parseable_with_both_prefixes():
    import xml.etree.ElementTree as ET

    arm = ArmModel.default("left")
    for prefix in ("", "left_"):
        root = ET.fromstring(arm_urdf(arm, prefix))
        joints = [j.get("name") for j in root.findall("joint") if j.get("type") == "revolute"]
        assert joints == [prefix + n for n in JOINT_NAMES]
        lims = [(float(j.find("limit").get("lower")), float(j.find("limit").get("upper")))
                for j in root.findall("joint") if j.get("type") == "revolute"]
        assert np.allclose(lims, np.column_stack((arm.lower, arm.upper)))
    model = build_pinocchio_model(arm, "left_")
    assert model.getFrameId("left_grasp") < model.nframes


def test_biomech_imports_without_rclpy():
    code = ("import sys; sys.modules['rclpy'] = None\n"
            "import bioplan_safety.biomech as b, bioplan_safety.bench.force\n"
            "assert 'rclpy' not in [m for m in sys.modules if sys.modules[m] is not None]\n"
            "b.solve_reactions(b.ArmModel.default(), [0.5, 0, 0, 0.3, 0])\n")
    env = dict(os.environ)
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env["PYTHONPATH"] = here + os.pathsep + env.get("PYTHONPATH", "")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr


def test_warm_limb_ik_does_not_drift_along_the_straight_arm_null_space():
    # Straight arm: rotation and pronation share the forearm axis. Tracking a noisy grasp pose
    # with warm starts (the monitor and the mock driver do this at up to 1 kHz) must keep both
    # joints where they were, not walk them to their range-of-motion bounds.
    import numpy as np
    from bioplan_safety.biomech import ArmModel, grasp_pose, limb_ik
    arm = ArmModel.default('right')
    rng = np.random.default_rng(3)
    theta = np.array([np.deg2rad(60.0), 0.0, 0.0, 0.0, 0.0])
    target = grasp_pose(arm, theta)
    estimate = theta.copy()
    for _ in range(2000):
        noisy = target.copy()
        noisy[:3, 3] += rng.normal(0.0, 2e-4, 3)  # 0.2 mm of measurement noise
        estimate, pos_err, _ = limb_ik(arm, noisy, estimate, max_iter=3)
        assert pos_err < 2e-3
    assert abs(estimate[2]) < np.deg2rad(5.0) and abs(estimate[4]) < np.deg2rad(5.0), estimate


def test_warm_limb_ik_stops_when_the_grasp_no_longer_moves(monkeypatch):
    # Near-straight arm, a noisy grasp target (no exact fit, as on measured data): the fit
    # converges in a few iterations, after which the damped steps only creep along
    # rotation = -pronation, more than tol per step while the grasp does not move. The solver
    # must stop there, not run to max_iter (as it once did: docs/decisions.md), and fit as well
    # as the long run.
    import bioplan_safety.biomech.ik as ik_module
    arm = ArmModel.default('right')
    rng = np.random.default_rng(1)
    evaluations = []
    real_fk = ik_module._fk
    monkeypatch.setattr(ik_module, '_fk', lambda *a: evaluations.append(1) or real_fk(*a))
    for _ in range(20):
        start = np.array([rng.uniform(0.0, 1.5), rng.uniform(-0.2, 0.2), rng.uniform(-0.5, 0.5),
                          abs(rng.normal(0.0, 2e-3)), 0.0])
        start[4] = -start[2]
        target = grasp_pose(arm, start + rng.normal(0.0, 1e-3, 5) * np.array([1, 1, 0, 1, 0]))
        target[:3, 3] += rng.normal(0.0, 2e-4, 3)  # measurement noise: no exact fit
        evaluations.clear()
        _, pos_err, rot_err = limb_ik(arm, target, start, tol=1e-6)
        short_run = len(evaluations)
        evaluations.clear()
        _, pos_long, rot_long = limb_ik(arm, target, start, tol=0.0, max_iter=30)
        assert len(evaluations) == 31           # tol 0: the long run really is max_iter
        assert short_run <= 6, short_run        # 1 per iteration + the final evaluation
        assert pos_err <= pos_long + 1e-8 and rot_err <= rot_long + 1e-5
