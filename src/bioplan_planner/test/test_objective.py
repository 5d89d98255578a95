"""The paper's objective: exact on hand-computed paths, its lower bound, its smooth version."""

import math

import numpy as np
import pytest

from bioplan_planner.objective import (dense_path, lower_bound, path_cost, pose_distance,
                                       rotation_angle, smooth_segment_costs)


def _rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def _pose(R, p):
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


def test_hand_computed_path_cost():
    # translate 0.3 m along x, then 0.4 m along y while turning 90 deg about z, then turn
    # 30 deg about x in place: position 0.3 + 0.4, orientation pi/2 + pi/6.
    poses = np.stack([
        _pose(np.eye(3), [0, 0, 0]),
        _pose(np.eye(3), [0.3, 0, 0]),
        _pose(_rz(math.pi / 2), [0.3, 0.4, 0]),
        _pose(_rz(math.pi / 2) @ _rx(math.pi / 6), [0.3, 0.4, 0]),
    ])
    pc = path_cost(poses, c_p=1.0, c_o=1.0)
    assert pc.position == pytest.approx(0.7, abs=1e-12)
    assert pc.orientation == pytest.approx(math.pi / 2 + math.pi / 6, abs=1e-12)
    assert pc.total == pytest.approx(0.7 + 2 * math.pi / 3, abs=1e-12)
    weighted = path_cost(poses, c_p=2.0, c_o=0.5)
    assert weighted.total == pytest.approx(1.4 + math.pi / 3, abs=1e-12)
    # the relative rotation is taken in the moving frame: R_a^T R_b, so a rotation about the
    # body x axis after a world z turn still counts pi/6
    assert pose_distance(poses[2], poses[3]) == pytest.approx(math.pi / 6, abs=1e-12)


@pytest.mark.parametrize('angle', [0.0, 1e-9, 1e-4, 0.5, math.pi / 2, 3.0, math.pi - 1e-7, math.pi])
def test_rotation_angle_accurate_over_the_range(angle):
    axis = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    R = np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K
    assert float(rotation_angle(R)) == pytest.approx(angle, abs=1e-9)


def test_lower_bound_never_exceeds_a_path_cost():
    rng = np.random.default_rng(1)
    for _ in range(50):
        Rs = [_rz(a) @ _rx(b) for a, b in rng.uniform(-3, 3, size=(6, 2))]
        poses = np.stack([_pose(R, p) for R, p in zip(Rs, rng.normal(size=(6, 3)))])
        assert lower_bound(poses[0], poses[-1]) <= path_cost(poses).total + 1e-12


def test_smooth_cost_is_below_exact_within_eps_and_smooth_at_zero():
    eps = 1e-4
    Ta = _pose(np.eye(3), [0, 0, 0])
    for d, a in [(0.0, 0.0), (1e-6, 1e-6), (0.2, 0.3)]:
        Tb = _pose(_rz(a), [d, 0, 0])
        exact = float(pose_distance(Ta, Tb))
        smooth = float(smooth_segment_costs(Ta, Tb, 1.0, 1.0, eps))
        assert exact - 2 * eps - 1e-12 <= smooth <= exact + 1e-12
    # across a zero-length segment the exact cost has slopes -2 / +2 (a kink); the smooth one
    # has one-sided slopes that vanish with the step (x / eps)
    h = 1e-7
    f = lambda x: float(smooth_segment_costs(Ta, _pose(_rz(x), [x, 0, 0]), 1.0, 1.0, eps))
    g = lambda x: float(pose_distance(Ta, _pose(_rz(x), [x, 0, 0])))
    assert (g(h) - g(0)) / h == pytest.approx(2.0, abs=1e-6)
    assert (g(0) - g(-h)) / h == pytest.approx(-2.0, abs=1e-6)
    assert abs((f(h) - f(0)) / h) < 2e-3 and abs((f(0) - f(-h)) / h) < 2e-3


def test_dense_path_keeps_waypoints_and_bounds_the_step():
    wp = np.array([[0, 0, 0, 0, 0], [0.5, -0.2, 0, 0.1, 0], [0.5, -0.2, 0, 0.1, 0], [1, 1, 1, 1, 1.0]])
    res = math.radians(1.0)
    d = dense_path(wp, res)
    assert np.max(np.abs(np.diff(d, axis=0))) <= res + 1e-12
    for w in wp:
        assert np.min(np.max(np.abs(d - w), axis=1)) < 1e-15
    assert np.array_equal(d[0], wp[0]) and np.array_equal(d[-1], wp[-1])
