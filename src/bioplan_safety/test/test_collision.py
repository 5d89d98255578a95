"""Collision model: known touching / separated / penetrating cases, signed distance sign and size."""

import math

import fcl
import numpy as np
import pytest

from bioplan_safety.biomech import (
    ArmModel, CasualtyBody, CollisionModel, arm_points, reference_poses,
    segment_box_signed_distance,
)

D = math.pi / 180.0


def _brute_segment_box(p0, p1, c, e, n=20001):
    """Sampled distance of an outside segment to a box (upper bound, converges from above)."""
    t = np.linspace(0.0, 1.0, n)[:, None]
    P = np.asarray(p0) + t * (np.asarray(p1) - np.asarray(p0))
    q = np.abs(P - np.asarray(c)) - np.asarray(e)
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    inside = np.minimum(q.max(axis=1), 0.0)
    return float((outside + inside).min())


def test_segment_box_closed_form():
    rng = np.random.default_rng(0)
    c, e = (0.1, -0.2, 0.3), (0.3, 0.15, 0.1)
    for _ in range(300):
        p0, p1 = rng.uniform(-1, 1, 3), rng.uniform(-1, 1, 3)
        d = segment_box_signed_distance(p0, p1, c, e)
        b = _brute_segment_box(p0, p1, c, e)
        if d > 0:
            assert d <= b + 1e-12 and b - d < 1e-4
        else:  # the deepest sampled point is never deeper than the penetration depth
            assert d <= b + 1e-12
    # known penetrations: a segment crossing the box centre along x: depth = min half extent
    assert segment_box_signed_distance((-1, -0.2, 0.3), (1, -0.2, 0.3), c, e) == pytest.approx(-0.1)
    # poking 2 cm into the top face
    assert segment_box_signed_distance((0.1, -0.2, 0.38), (0.1, -0.2, 0.9), c, e) == pytest.approx(-0.02)
    # parallel above the top face at 5 cm
    assert segment_box_signed_distance((-0.5, -0.2, 0.45), (0.5, -0.2, 0.45), c, e) == pytest.approx(0.05)


def test_touching_separated_penetrating_ground():
    arm = ArmModel.default()
    cm = CollisionModel(arm, contact_tolerance=0.01)
    rest = reference_poses("right")["rest"]
    d = cm.distances(rest)
    # touching: the humerus lies on the ground, the thinner forearm floats by the radius difference
    assert d[("upper_arm", "ground")] == pytest.approx(0.0, abs=1e-12)
    assert d[("forearm", "ground")] == pytest.approx(arm.upper_radius - arm.fore_radius)
    assert cm.signed_distance(rest) == pytest.approx(0.0, abs=1e-12)
    assert cm.is_collision_free(rest) and cm.clearance(rest) == pytest.approx(0.01)
    # separated: the raised arm is well above the ground
    up = reference_poses("right")["raised_vertical"]
    assert cm.distances(up)[("forearm", "ground")] == pytest.approx(
        arm.shoulder_position[2] + arm.upper_length - arm.fore_radius)
    # penetrating: shoulder extension pushes the elbow into the ground, depth = L_a sin(ext)
    for ext in (1.0, 3.0, 20.0):
        th = np.array([-ext * D, 0, 0, 0, 0])
        depth = arm.upper_length * math.sin(ext * D)
        assert cm.distances(th)[("upper_arm", "ground")] == pytest.approx(-depth, abs=1e-12)
        assert cm.is_collision_free(th) == (depth <= 0.01)
        assert cm.clearance(th) <= 0.01 - depth + 1e-12


def test_torso_and_head_contacts():
    body = CasualtyBody()
    arm = ArmModel.default("right", body=body)
    cm = CollisionModel(arm)
    rest = reference_poses("right")["rest"]
    gap = body.shoulder_half_width - body.torso_half_width - arm.upper_radius
    assert cm.distances(rest)[("upper_arm", "torso")] == pytest.approx(gap)
    # adduction swings the straight arm into the torso: penetration grows with the angle
    prev = None
    for add in (5.0, 10.0, 20.0):
        th = np.array([20 * D, -add * D, 0, 0, 0])
        d = cm.distances(th)[("forearm", "torso")]
        assert d < 0 and (prev is None or d < prev)
        prev = d
    assert not cm.is_collision_free(np.array([20 * D, -20 * D, 0, 0, 0]))
    # arm across above the face: the forearm passes over the head
    th = np.array([90 * D, -20 * D, 70 * D, 90 * D, 0])
    P = arm_points(arm, th)
    ref = min(np.linalg.norm(P["elbow"] + s * (P["wrist"] - P["elbow"]) - body.head_center)
              for s in np.linspace(0, 1, 2001)) - body.head_radius - arm.fore_radius
    assert cm.distances(th)[("forearm", "head")] == pytest.approx(ref, abs=1e-6)


def test_shoulder_joint_contact_is_excluded():
    arm = ArmModel.default()
    cm = CollisionModel(arm)
    # the proximal sphere rests on the ground at the joint in every pose; without the exclusion
    # the minimum signed distance would be pinned at 0 everywhere
    up = reference_poses("right")["raised_vertical"]
    assert cm.signed_distance(up) > 0.0
    assert CollisionModel(arm, shoulder_exclusion=0.0).distances(up)[("upper_arm", "ground")] \
        == pytest.approx(0.0, abs=1e-12)


def test_closed_form_matches_fcl_when_separated():
    arm = ArmModel.default("left")
    cm = CollisionModel(arm)
    rng = np.random.default_rng(2)
    checked = 0
    for _ in range(150):
        th = rng.uniform(arm.lower, arm.upper)
        mine, theirs = cm.distances(th), cm.fcl_body_distance(th)
        for k, v in theirs.items():
            if mine[k] > 1e-3:
                assert abs(mine[k] - v) < 1e-3, k  # FCL's GJK on cylinders is ~1e-4 accurate
                checked += 1
            elif mine[k] < -1e-3:
                assert v < 0.0, k  # both see the penetration
    assert checked > 100


def test_signed_distance_is_smooth_for_finite_differences():
    arm = ArmModel.default()
    cm = CollisionModel(arm)
    th = np.array([60 * D, 0.0, 70 * D, 95 * D, 0.0])  # forearm above the chest
    k = ("forearm", "torso")
    d0 = cm.distances(th)[k]
    for i in range(5):
        for eps in (1e-6, 1e-8):
            t = th.copy()
            t[i] += eps
            slope = (cm.distances(t)[k] - d0) / eps
            t[i] += eps
            slope2 = (cm.distances(t)[k] - cm.distances(th)[k]) / (2 * eps)
            assert abs(slope - slope2) < 1e-4


def test_mirror_symmetric_distances():
    right, left = CollisionModel(ArmModel.default("right")), CollisionModel(ArmModel.default("left"))
    rng = np.random.default_rng(3)
    for th in rng.uniform(right.arm.lower, right.arm.upper, size=(50, 5)):
        a, b = right.distances(th), left.distances(th)
        for k in a:
            assert a[k] == pytest.approx(b[k], abs=1e-12)


def test_obstacle_hook():
    arm = ArmModel.default()
    cm = CollisionModel(arm)
    up = reference_poses("right")["raised_vertical"]
    P = arm_points(arm, up)
    # a 5 cm sphere 10 cm beside the elbow, away from the body
    c = P["elbow"] + np.array([0.0, -0.10 - arm.upper_radius - 0.05, 0.0])
    M = np.eye(4)
    M[:3, 3] = c
    cm.add_obstacle("robot_link7", fcl.Sphere(0.05), M)
    assert cm.obstacles == ("robot_link7",)
    assert cm.distances(up)[("upper_arm", "robot_link7")] == pytest.approx(0.10, abs=1e-6)
    assert cm.is_collision_free(up)
    M[:3, 3] = P["elbow"] + np.array([0.0, -arm.upper_radius, 0.0])
    cm.set_obstacle_pose("robot_link7", M)
    assert not cm.is_collision_free(up) and cm.signed_distance(up) < -0.04
    cm.add_obstacle("robot_link7", fcl.Sphere(0.05), M, exclude=("upper_arm", "forearm"))
    assert cm.is_collision_free(up)
    cm.remove_obstacle("robot_link7")
    assert cm.obstacles == ()


def test_batch_equals_scalar():
    cm = CollisionModel(ArmModel.default())
    th = np.random.default_rng(5).uniform(cm.arm.lower, cm.arm.upper, size=(40, 5))
    free, sd, cl = cm.is_collision_free_batch(th), cm.signed_distance_batch(th), cm.clearance_batch(th)
    for i, t in enumerate(th):
        assert free[i] == cm.is_collision_free(t) == (cm.clearance(t) >= 0.0)
        assert sd[i] == cm.signed_distance(t) and cl[i] == cm.clearance(t)


@pytest.mark.parametrize("side", ["right", "left"])
def test_clearance_batch_equals_the_scalar_closed_forms(side):
    """The vectorised body pairs (the optimiser's constraint) against the scalar method, in
    both regimes, and its sign against the collision verdict."""
    arm = ArmModel.default(side)
    cm = CollisionModel(arm)
    rng = np.random.default_rng(5)
    X = rng.uniform(arm.lower, arm.upper, size=(1500, 5))
    exact = np.array([cm.clearance(x) for x in X])
    fast = cm.clearance_batch(X)
    assert np.mean(exact < 0) > 0.3 and np.mean(exact > 0) > 0.2   # both regimes covered
    np.testing.assert_allclose(fast, exact, atol=1e-9, rtol=0)
    free = np.array([cm.is_collision_free(x) for x in X])
    assert np.array_equal(fast >= 0, free)


def test_clearance_batch_with_an_obstacle_adds_its_pairs():
    arm = ArmModel.default()
    cm = CollisionModel(arm)
    # a box above the shoulder, where a raised arm passes
    M = np.eye(4)
    M[:3, 3] = (0.0, -0.25, 0.45)
    cm.add_obstacle("box", fcl.Box(0.1, 0.1, 0.1), M)
    rng = np.random.default_rng(6)
    X = rng.uniform(arm.lower, arm.upper, size=(200, 5))
    exact = np.array([cm.clearance(x) for x in X])
    np.testing.assert_allclose(cm.clearance_batch(X), exact, atol=1e-9, rtol=0)
    body_only = CollisionModel(arm).clearance_batch(X)
    assert np.any(exact < body_only - 1e-6), "the obstacle never mattered"
